//! The direct update's conv layer: the one conv layer of MinAtar's net
//! (`network = "minatar"`, 16 filters 3 × 3, stride 1, on 10 × 10 planes)
//! as loops over the input lines that hold a nonzero value, in front of
//! the direct path's dense layers (`agent::direct`).
//!
//! MinAtar's planes are booleans with a few cells set (a paddle, a ball, a
//! wall of bricks), so most of a batch's input lines (a channel's row of
//! cells) are all zero and add nothing to any output. The layer keeps the
//! others (`Lines`, each as the windows the kernel's columns see along
//! it) and works output line by output line:
//! - the forward adds, for each filter, each kept line's windows times
//!   the weights of the kernel row it falls on to the output line that
//!   row sits on, in the layout libtorch's `flatten` of `[rows, F, H′, W′]`
//!   has; then bias and ReLU;
//! - the weight gradient adds ∂loss/∂z of that output line times the same
//!   windows into a lane per output column of each weight, then sums the
//!   lanes; the bias gradient is ∂loss/∂z summed over positions.
//!
//! A dense input takes as many multiply-adds as an im2col product, in
//! vector loops instead of a tuned kernel; a MinAtar state keeps few of
//! its lines (docs/minatar.md counts them by game).
//! MinAtar's 3-wide kernel on 8 output columns is compiled with both sizes
//! known (each output line one vector register); other shapes take the
//! same loops over slices. Every sum runs in one order, element by
//! element, so its bits do not depend on the vector width. The net's
//! input gradient is never needed (the conv layer is the first).
//! `bench/vs_minatar_dqn` measures the whole update against its FLOP floor
//! and `cargo bench --bench hot_path -- minatar` against the autograd
//! path; the sums agree with libtorch's `conv2d` and its gradients to
//! float tolerance (tests below, and `agent::dqn`'s against autograd).

use tch::Tensor;

use super::blas::{Aligned, Values, f32s, f32s_mut};
use crate::error::{Error, Result};
use crate::model::layered::PlainConv;
use crate::optim::fused::widest_vectors;

/// A conv layer's sizes: input `channels × height × width`, `filters` of
/// `kernel × kernel` moved by `stride`, no padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub kernel: usize,
    pub stride: usize,
    pub filters: usize,
}

impl ConvShape {
    /// Output rows and columns.
    pub fn out_side(&self) -> (usize, usize) {
        (
            (self.height - self.kernel) / self.stride + 1,
            (self.width - self.kernel) / self.stride + 1,
        )
    }

    /// Output positions per input (P).
    pub fn positions(&self) -> usize {
        let (r, c) = self.out_side();
        r * c
    }

    /// Weights per filter (C·k·k).
    pub fn patch(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }

    /// Values per input (C·H·W).
    pub fn input_len(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Features per input after the layer (F·P).
    pub fn features(&self) -> usize {
        self.filters * self.positions()
    }
}

/// The input lines of a batch that hold a nonzero value (most of a
/// MinAtar plane's lines are empty), each as the `k` windows the filter's
/// columns see along it: window j of a line holds its values under kernel
/// column j at each output column (divided by the layer's scale).
#[derive(Default)]
struct Lines {
    /// Per (row, channel, line y): where its windows start in `windows`,
    /// or `EMPTY` for a line of zeros.
    slot: Vec<usize>,
    windows: Vec<f32>,
    rows: usize,
    /// One input line as f32s, scaled (scratch for `gather`).
    line: Vec<f32>,
}

const EMPTY: usize = usize::MAX;

impl Lines {
    /// The nonzero lines of `x`'s `rows` rows (a line with a NaN is kept:
    /// NaN is not zero).
    fn gather(&mut self, shape: &ConvShape, x: Values, rows: usize, scale: f32) {
        let (k, s, width, out_cols) = (shape.kernel, shape.stride, shape.width, shape.out_side().1);
        let Self {
            slot,
            windows,
            rows: kept_rows,
            line,
        } = self;
        slot.clear();
        windows.clear();
        *kept_rows = rows;
        line.resize(width, 0.0);
        for start in (0..rows * shape.channels * shape.height).map(|l| l * width) {
            // An OR over the line, not an early exit: it vectorises.
            let any = match x {
                Values::U8(x) => x[start..][..width].iter().fold(0, |a, &v| a | v) != 0,
                Values::F32(x) => x[start..][..width].iter().any(|&v| v != 0.0),
            };
            if !any {
                slot.push(EMPTY);
                continue;
            }
            match x {
                Values::U8(x) => {
                    let from = &x[start..][..width];
                    line.iter_mut()
                        .zip(from)
                        .for_each(|(l, &v)| *l = f32::from(v) / scale);
                }
                Values::F32(x) => {
                    let from = &x[start..][..width];
                    line.iter_mut().zip(from).for_each(|(l, &v)| *l = v / scale);
                }
            }
            slot.push(windows.len());
            for j in 0..k {
                windows.extend((0..out_cols).map(|oj| line[oj * s + j]));
            }
        }
    }
}

/// `visit(r, (at_out, at_w), windows)` for each term of the conv layer:
/// each row r, output line oi (starting at `at_out` = oi·W′ of a filter's
/// plane) and nonzero input line under it, in (channel, kernel row) order,
/// with where that kernel row's weights start among a filter's (`at_w`)
/// and the line's windows.
#[inline(always)]
fn each_term(shape: &ConvShape, lines: &Lines, mut visit: impl FnMut(usize, (usize, usize), &[f32])) {
    let (k, (out_rows, out_cols)) = (shape.kernel, shape.out_side());
    for r in 0..lines.rows {
        for oi in 0..out_rows {
            for c in 0..shape.channels {
                for ki in 0..k {
                    let at = lines.slot[(r * shape.channels + c) * shape.height + oi * shape.stride + ki];
                    if at != EMPTY {
                        visit(
                            r,
                            (oi * out_cols, (c * k + ki) * k),
                            &lines.windows[at..][..k * out_cols],
                        );
                    }
                }
            }
        }
    }
}

/// A term of a forward, for every filter: each filter's output line (at
/// `at_out` in its `[H′·W′]` plane of `z_r`, `[F, H′·W′]`) += Σ_j weight
/// j of the term's kernel row (at `at_w` in the filter's `[C·k·k]`
/// weights, `w`) · window j (`windows`, `k` of them), in order of j,
/// element by element.
#[inline(always)]
fn add_term(
    z_r: &mut [f32],
    (positions, n): (usize, usize),
    w: &[f32],
    patch: usize,
    (at_out, at_w): (usize, usize),
    windows: &[f32],
) {
    let k = windows.len() / n.max(1);
    for (plane, weights) in z_r.chunks_exact_mut(positions).zip(w.chunks_exact(patch)) {
        let to = &mut plane[at_out..][..n];
        for (&weight, window) in weights[at_w..][..k].iter().zip(windows.chunks_exact(n)) {
            for (t, &v) in to.iter_mut().zip(window) {
                *t += weight * v;
            }
        }
    }
}

/// [`add_term`] for a kernel `K` wide and windows `N` wide known when
/// compiled: the loops unrolled, each line's sums in a vector register.
#[inline(always)]
fn add_term_of<const K: usize, const N: usize>(
    z_r: &mut [f32],
    positions: usize,
    w: &[f32],
    patch: usize,
    (at_out, at_w): (usize, usize),
    windows: &[f32],
) {
    let Ok(windows) = <&[[f32; N]; K]>::try_from(windows.as_chunks::<N>().0) else {
        return add_term(z_r, (positions, N), w, patch, (at_out, at_w), windows);
    };
    for (plane, weights) in z_r.chunks_exact_mut(positions).zip(w.chunks_exact(patch)) {
        let (to, weights) = (&mut plane[at_out..][..N], &weights[at_w..][..K]);
        let mut sums = [0f32; N];
        sums.copy_from_slice(to);
        for (&weight, window) in weights.iter().zip(windows) {
            for j in 0..N {
                sums[j] += weight * window[j];
            }
        }
        to.copy_from_slice(&sums);
    }
}

widest_vectors! {
    /// The sums before bias and ReLU of the `lines`' rows (`z`, `[rows, F,
    /// H′·W′]`, the features' layout): each nonzero line's windows times
    /// the weights (`w`, `[F, C·k·k]`, the tensor's own layout) of each
    /// kernel row it falls on, added to the output line that kernel row
    /// sits on.
    fn products(shape: &ConvShape, w: &[f32], lines: &Lines, z: &mut [f32]) -> () {
        let (k, out_cols, per_row) = (shape.kernel, shape.out_side().1, shape.features());
        let positions = shape.positions();
        let patch = shape.patch();
        z[..lines.rows * per_row].fill(0.0);
        each_term(shape, lines, #[inline(always)] |r, at, windows| {
            let z_r = &mut z[r * per_row..][..per_row];
            match (k, out_cols) {
                (3, 8) => add_term_of::<3, 8>(z_r, positions, w, patch, at, windows),
                _ => add_term(z_r, (positions, out_cols), w, patch, at, windows),
            }
        });
    }
}

/// Each row's features (`out`, `[rows, F·P]`, as `flatten` of `[rows, F,
/// H′, W′]`) from the sums `z` of the same layout: bias added, then ReLU
/// (x ≤ 0 becomes +0).
fn features(z: &[f32], bias: &[f32], positions: usize, out: &mut [f32]) {
    let lines = out.chunks_exact_mut(positions).zip(z.chunks_exact(positions));
    for ((to, from), &b) in lines.zip(bias.iter().cycle()) {
        for (o, &v) in to.iter_mut().zip(from) {
            let v = v + b;
            *o = if v <= 0.0 { 0.0 } else { v };
        }
    }
}

/// ∂loss/∂z (into `dz`, the features' layout) from ∂loss/∂features and
/// the features the forward gave (zero where ReLU cut: feature ≤ 0), and
/// the bias gradient, its sum over rows and positions (into `db`;
/// `lanes`, one a position, hold each filter's sums over rows).
fn masked_gradient(d_features: &[f32], features: &[f32], lanes: &mut [f32], dz: &mut [f32], db: &mut [f32]) {
    for ((o, &g), &h) in dz.iter_mut().zip(d_features).zip(features) {
        *o = if h <= 0.0 { 0.0 } else { g };
    }
    // Per filter, a lane per position summed over rows, then the lanes.
    let (positions, filters) = (lanes.len(), db.len());
    for (f, d) in db.iter_mut().enumerate() {
        lanes.fill(0.0);
        for line in dz.chunks_exact(positions).skip(f).step_by(filters) {
            lanes.iter_mut().zip(line).for_each(|(l, &v)| *l += v);
        }
        *d = lanes.iter().sum();
    }
}

/// A term of the weight gradient, for every filter: the lanes of the
/// term's kernel row (at `at_w`·n in each filter's `[C·k·k, n]` lanes of
/// `lanes`) += ∂loss/∂z of the output line it fell on (at `at_out` in
/// each filter's plane of `dz_r`, `[F, H′·W′]`) · the term's windows,
/// element by element.
#[inline(always)]
fn add_gradient_term(
    lanes: &mut [f32],
    patch: usize,
    dz_r: &[f32],
    (positions, n): (usize, usize),
    (at_out, at_w): (usize, usize),
    windows: &[f32],
) {
    let k = windows.len() / n.max(1);
    for (lanes, plane) in lanes
        .chunks_exact_mut(patch * n)
        .zip(dz_r.chunks_exact(positions))
    {
        let g = &plane[at_out..][..n];
        for (lane, window) in lanes[at_w * n..][..k * n]
            .chunks_exact_mut(n)
            .zip(windows.chunks_exact(n))
        {
            for ((l, &g), &v) in lane.iter_mut().zip(g).zip(window) {
                *l += g * v;
            }
        }
    }
}

/// [`add_gradient_term`] for a kernel `K` wide and windows `N` wide known
/// when compiled.
#[inline(always)]
fn add_gradient_term_of<const K: usize, const N: usize>(
    lanes: &mut [f32],
    patch: usize,
    dz_r: &[f32],
    positions: usize,
    (at_out, at_w): (usize, usize),
    windows: &[f32],
) {
    let Ok(windows) = <&[[f32; N]; K]>::try_from(windows.as_chunks::<N>().0) else {
        return add_gradient_term(lanes, patch, dz_r, (positions, N), (at_out, at_w), windows);
    };
    for (lanes, plane) in lanes
        .chunks_exact_mut(patch * N)
        .zip(dz_r.chunks_exact(positions))
    {
        let (g, lanes) = (&plane[at_out..][..N], &mut lanes[at_w * N..][..K * N]);
        let mut g8 = [0f32; N];
        g8.copy_from_slice(g);
        for (lane, window) in lanes.chunks_exact_mut(N).zip(windows) {
            for j in 0..N {
                lane[j] += g8[j] * window[j];
            }
        }
    }
}

widest_vectors! {
    /// ∂loss/∂W `[F, C·k·k]` (into `dw`) from the kept lines and ∂loss/∂z
    /// (`[rows, F, H′·W′]`): per weight, a lane per output column (in
    /// `lanes`, `[F, C·k·k, W′]`) summed over the lines it meets, then the
    /// lanes.
    fn weight_sums(shape: &ConvShape, lines: &Lines, dz: &[f32], lanes: &mut [f32], dw: &mut [f32]) -> () {
        let (k, out_cols, per_row) = (shape.kernel, shape.out_side().1, shape.features());
        let positions = shape.positions();
        let patch = shape.patch();
        lanes.fill(0.0);
        each_term(shape, lines, #[inline(always)] |r, at, windows| {
            let dz_r = &dz[r * per_row..][..per_row];
            match (k, out_cols) {
                (3, 8) => add_gradient_term_of::<3, 8>(lanes, patch, dz_r, positions, at, windows),
                _ => add_gradient_term(lanes, patch, dz_r, (positions, out_cols), at, windows),
            }
        });
        for (d, lane) in dw.iter_mut().zip(lanes.chunks_exact(out_cols)) {
            *d = lane.iter().sum();
        }
    }
}

/// Which net's conv weights a forward uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Net {
    Online,
    Target,
}

/// The conv layer of the online and target nets, the online one's
/// gradient views in the optimiser's buffer, and the buffers its passes
/// work in.
pub struct ConvFront {
    shape: ConvShape,
    scale: f32,
    weight: Tensor,
    bias: Tensor,
    grad_weight: Tensor,
    grad_bias: Tensor,
    target: (Tensor, Tensor),
    /// The nonzero lines of the last `keep`-ing forward (the update's
    /// s), for the weight gradient.
    kept: Lines,
    /// The nonzero lines of any other forward.
    scratch: Lines,
    /// The sums before bias and ReLU, then ∂loss/∂z, `[rows, F, H′·W′]`.
    z: Aligned,
    /// The weight gradient's lanes, `[F, C·k·k, W′]`.
    lanes: Vec<f32>,
    /// The bias gradient's lanes, one a position.
    position_lanes: Vec<f32>,
}

fn unfit(why: impl std::fmt::Display) -> Error {
    Error::Failed(format!("the direct update cannot run: {why}"))
}

/// `buffer` with room for `len` values (grown, never shrunk).
fn room(buffer: &mut Aligned, len: usize) -> &mut [f32] {
    if buffer.len() < len {
        *buffer = Aligned::zeros(len);
    }
    &mut buffer.as_mut_slice()[..len]
}

impl ConvFront {
    /// The conv layers of `online` (its gradients from `grad_of`, named
    /// `conv0.weight` and `conv0.bias`) and `target`; the error says why
    /// they do not fit.
    pub fn new(
        online: &PlainConv,
        target: &PlainConv,
        grad_of: impl Fn(&str) -> Option<Tensor>,
    ) -> Result<Self> {
        let conv = online.conv;
        let bias = conv
            .bs
            .as_ref()
            .ok_or_else(|| unfit("conv0 has no bias"))?
            .shallow_clone();
        let [filters, channels, kernel, kernel_w] = conv.ws.size()[..] else {
            return Err(unfit("conv0's weight is not 4-d"));
        };
        let (stack, height, width) = online.input;
        let stride = online.stride;
        if kernel != kernel_w || stride < 1 || channels != stack || kernel > height.min(width) {
            return Err(unfit("conv0 is not a square conv on its input"));
        }
        let as_usize = |v: i64| v as usize;
        let shape = ConvShape {
            channels: as_usize(channels),
            height: as_usize(height),
            width: as_usize(width),
            kernel: as_usize(kernel),
            stride: as_usize(stride),
            filters: as_usize(filters),
        };
        let (Some(grad_weight), Some(grad_bias)) = (grad_of("conv0.weight"), grad_of("conv0.bias")) else {
            return Err(unfit("the optimiser holds no gradient for conv0"));
        };
        let t = target.conv;
        let target_bias =
            t.bs.as_ref()
                .ok_or_else(|| unfit("the target's conv0 has no bias"))?;
        let fits = grad_weight.size() == conv.ws.size()
            && grad_bias.size() == bias.size()
            && t.ws.size() == conv.ws.size()
            && target_bias.size() == bias.size()
            && target.input == online.input;
        let all = [&conv.ws, &bias, &grad_weight, &grad_bias, &t.ws, target_bias];
        if !fits || !all.iter().all(|t| f32s(t).is_some()) {
            return Err(unfit(
                "conv0 is not a contiguous f32 CPU tensor of the target's shape",
            ));
        }
        Ok(Self {
            shape,
            scale: online.scale as f32,
            weight: conv.ws.shallow_clone(),
            bias,
            grad_weight,
            grad_bias,
            target: (t.ws.shallow_clone(), target_bias.shallow_clone()),
            kept: Lines::default(),
            scratch: Lines::default(),
            z: Aligned::zeros(0),
            lanes: vec![0.0; shape.filters * shape.patch() * shape.out_side().1],
            position_lanes: vec![0.0; shape.positions()],
        })
    }

    pub fn shape(&self) -> &ConvShape {
        &self.shape
    }

    /// The features (`out`, `[rows, F·P]`) of `rows` inputs `x` through
    /// `net`'s conv layer and ReLU; with `keep`, the inputs' nonzero
    /// lines stay for [`ConvFront::weight_gradient`].
    pub fn forward(&mut self, net: Net, x: Values, rows: usize, keep: bool, out: &mut [f32]) -> Result<()> {
        let shape = self.shape;
        if x.len() != rows * shape.input_len() || out.len() != rows * shape.features() {
            return Err(Error::Failed(
                "the conv layer was handed inputs of another shape".into(),
            ));
        }
        let (weight, bias) = match net {
            Net::Online => (&self.weight, &self.bias),
            Net::Target => (&self.target.0, &self.target.1),
        };
        let (w, b) = (f32s(weight).ok_or_else(not_f32)?, f32s(bias).ok_or_else(not_f32)?);
        let lines = if keep { &mut self.kept } else { &mut self.scratch };
        lines.gather(&shape, x, rows, self.scale);
        let z = room(&mut self.z, rows * shape.features());
        products(&shape, w, lines, z);
        features(z, b, shape.positions(), out);
        Ok(())
    }

    /// ∂loss/∂W and ∂loss/∂b of the conv layer into the optimiser's
    /// buffer, from ∂loss/∂features of the kept forward's rows and the
    /// features it gave.
    pub fn weight_gradient(&mut self, d_features: &[f32], features_out: &[f32]) -> Result<()> {
        let shape = self.shape;
        let n = self.kept.rows * shape.features();
        if d_features.len() < n || features_out.len() < n {
            return Err(Error::Failed(
                "the conv layer's gradient was handed too few rows".into(),
            ));
        }
        // SAFETY: the gradient views are disjoint slices of the optimiser's
        // buffer, which nothing else touches during an update (`f32s_mut`).
        let (dw, db) = unsafe {
            (
                f32s_mut(&self.grad_weight).ok_or_else(not_f32)?,
                f32s_mut(&self.grad_bias).ok_or_else(not_f32)?,
            )
        };
        let dz = room(&mut self.z, n);
        masked_gradient(
            &d_features[..n],
            &features_out[..n],
            &mut self.position_lanes,
            dz,
            db,
        );
        weight_sums(&shape, &self.kept, dz, &mut self.lanes, dw);
        Ok(())
    }
}

fn not_f32() -> Error {
    Error::Failed("the conv layer's tensors are not contiguous f32 CPU tensors".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::InitRng;
    use tch::{Device, Kind};

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(&t.contiguous().view(-1)).expect("CPU f32")
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                "{what} [{i}]: {x} against {y}"
            );
        }
    }

    /// MinAtar's conv layer, and a strided one on a non-square input.
    const MINATAR: ConvShape = ConvShape {
        channels: 4,
        height: 10,
        width: 10,
        kernel: 3,
        stride: 1,
        filters: 16,
    };
    const STRIDED: ConvShape = ConvShape {
        channels: 2,
        height: 9,
        width: 12,
        kernel: 4,
        stride: 2,
        filters: 3,
    };

    /// The sums over nonzero inputs and the reorder give libtorch's
    /// `relu(conv2d(x / scale))` flattened, and the masked gradient and
    /// the sums over kept inputs its weight and bias gradients under
    /// autograd: on MinAtar's shape with byte planes mostly zero (as the
    /// games' are) and with every input set, and on a strided, non-square
    /// shape with f32 inputs, a third of them zero.
    #[test]
    fn the_sums_are_libtorchs_conv_and_its_gradients() {
        let mut rng = InitRng::new(5);
        // (shape, rows, scale, the share of inputs set, bytes)
        for (shape, rows, scale, set, bytes) in [
            (MINATAR, 7, 1.0f32, 0.1, true),
            (MINATAR, 3, 1.0, 1.0, true),
            (STRIDED, 3, 255.0, 0.67, false),
        ] {
            let mut draw = |s: &[i64], bound: f64| rng.uniform_tensor(s, bound, Device::Cpu).expect("draw");
            let (c, h, w, k, f) = (
                shape.channels,
                shape.height,
                shape.width,
                shape.kernel,
                shape.filters,
            );
            let len = [rows as i64, (c * h * w) as i64];
            // |u| < set for a share `set` of uniform draws u in (−1, 1).
            let on = draw(&len, 1.0).abs().lt(set);
            let x = match bytes {
                true => on.to_kind(Kind::Uint8),
                false => draw(&len, 3.0) * on.to_kind(Kind::Float),
            };
            let weight = draw(&[f as i64, c as i64, k as i64, k as i64], 0.5).set_requires_grad(true);
            let bias = draw(&[f as i64], 0.5).set_requires_grad(true);
            let y = (x.to_kind(Kind::Float) / scale as f64)
                .view([rows as i64, c as i64, h as i64, w as i64])
                .conv2d(&weight, Some(&bias), [shape.stride as i64; 2], [0, 0], [1, 1], 1)
                .relu()
                .flatten(1, -1);
            let upstream = draw(&y.size(), 1.0);
            (&y * &upstream).sum(Kind::Float).backward();

            let (x_bytes, x_f32) = match bytes {
                true => (Vec::<u8>::try_from(&x.view(-1)).expect("bytes"), Vec::new()),
                false => (Vec::new(), values(&x)),
            };
            let x = match bytes {
                true => Values::U8(&x_bytes),
                false => Values::F32(&x_f32),
            };
            let p = shape.positions();
            let mut lines = Lines::default();
            lines.gather(&shape, x, rows, scale);
            let mut z = vec![0f32; rows * p * f];
            products(&shape, &values(&weight.detach()), &lines, &mut z);
            let mut out = vec![0f32; rows * shape.features()];
            features(&z, &values(&bias.detach()), p, &mut out);
            close(&out, &values(&y.detach()), "features");

            let (mut dz, mut db) = (vec![0f32; rows * p * f], vec![0f32; f]);
            masked_gradient(&values(&upstream), &out, &mut vec![0f32; p], &mut dz, &mut db);
            let mut lanes = vec![0f32; f * shape.patch() * shape.out_side().1];
            let mut dw = vec![0f32; f * shape.patch()];
            weight_sums(&shape, &lines, &dz, &mut lanes, &mut dw);
            close(&dw, &values(&weight.grad()), "weight gradient");
            close(&db, &values(&bias.grad()), "bias gradient");
        }
    }

    /// The forward's and the weight gradient's sums are the plain loops'
    /// to the bit (each output summed over channel, kernel row and column
    /// in that order; each weight over rows and output lines per column,
    /// then over columns), so no vector width changes them: on MinAtar's
    /// shape (the loops compiled for its sizes) and on a strided one.
    #[test]
    fn the_sums_run_in_one_order() {
        for (shape, rows) in [(MINATAR, 5), (STRIDED, 3)] {
            let (c_n, h, w, k, s, f_n) = (
                shape.channels,
                shape.height,
                shape.width,
                shape.kernel,
                shape.stride,
                shape.filters,
            );
            let ((out_rows, out_cols), p) = (shape.out_side(), shape.positions());
            // A third of the inputs set; weights and ∂loss/∂z spread.
            let x: Vec<u8> = (0..rows * shape.input_len())
                .map(|i| u8::from(i * 7 % 3 == 0))
                .collect();
            let wave = |n: usize, a: usize| -> Vec<f32> {
                (0..n).map(|i| ((i * a % 17) as f32 - 8.0) / 7.0).collect()
            };
            let (weights, dz) = (wave(f_n * shape.patch(), 5), wave(rows * f_n * p, 11));
            let mut lines = Lines::default();
            lines.gather(&shape, Values::U8(&x), rows, 2.0);
            let mut z = vec![0f32; rows * f_n * p];
            products(&shape, &weights, &lines, &mut z);
            let mut lanes = vec![0f32; f_n * shape.patch() * out_cols];
            let mut dw = vec![0f32; f_n * shape.patch()];
            weight_sums(&shape, &lines, &dz, &mut lanes, &mut dw);

            let input = |r: usize, c: usize, y: usize, x_: usize| {
                f32::from(x[((r * c_n + c) * h + y) * w + x_]) / 2.0
            };
            for r in 0..rows {
                for f in 0..f_n {
                    for (oi, oj) in (0..out_rows).flat_map(|oi| (0..out_cols).map(move |oj| (oi, oj))) {
                        let mut sum = 0f32;
                        for (c, ki, kj) in (0..c_n)
                            .flat_map(|c| (0..k).flat_map(move |ki| (0..k).map(move |kj| (c, ki, kj))))
                        {
                            sum += weights[f * shape.patch() + (c * k + ki) * k + kj]
                                * input(r, c, oi * s + ki, oj * s + kj);
                        }
                        let at = (r * f_n + f) * p + oi * out_cols + oj;
                        assert_eq!(z[at].to_bits(), sum.to_bits(), "sum {at}");
                    }
                }
            }
            for f in 0..f_n {
                for (c, ki, kj) in
                    (0..c_n).flat_map(|c| (0..k).flat_map(move |ki| (0..k).map(move |kj| (c, ki, kj))))
                {
                    let lane: Vec<f32> = (0..out_cols)
                        .map(|oj| {
                            let mut sum = 0f32;
                            for (r, oi) in (0..rows).flat_map(|r| (0..out_rows).map(move |oi| (r, oi))) {
                                sum += dz[(r * f_n + f) * p + oi * out_cols + oj]
                                    * input(r, c, oi * s + ki, oj * s + kj);
                            }
                            sum
                        })
                        .collect();
                    let at = f * shape.patch() + (c * k + ki) * k + kj;
                    assert_eq!(
                        dw[at].to_bits(),
                        lane.iter().sum::<f32>().to_bits(),
                        "weight {at}"
                    );
                }
            }
        }
    }
}
