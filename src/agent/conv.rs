//! The direct update's conv layer: the one conv layer of MinAtar's net
//! (`network = "minatar"`, 16 filters 3 × 3, stride 1, on 10 × 10 planes)
//! as two matrix products on libtorch's BLAS, its patches and reorders as
//! loops, in front of the direct path's dense layers (`agent::direct`).
//!
//! The patches of `rows` inputs are laid out filter-input-major, `[C·k·k,
//! rows·P]` for P output positions (a row per weight of a filter, a column
//! per place the filter sits), so that:
//! - the forward is one product, W `[F, C·k·k]` times the patches, giving
//!   `[F, rows·P]`, then each row's F·P features copied out in the order
//!   libtorch's `flatten` of `[rows, F, H′, W′]` has (bias added, ReLU'd);
//! - the weight gradient is one product, the patches times the transpose
//!   of ∂loss/∂z `[F, rows·P]`, giving `[C·k·k, F]` (MKL takes this order
//!   faster at these shapes than ∂loss/∂z times the patches' transpose),
//!   transposed into W's layout; the bias gradient is the row sums of
//!   ∂loss/∂z.
//!
//! The net's input gradient is never needed (the conv layer is the first),
//! so nothing is scattered back. At 10 × 10 libtorch's conv (oneDNN) spends
//! longer setting up each call than multiplying; `bench/vs_minatar_dqn`
//! measures the whole update against its FLOP floor and `cargo bench
//! --bench hot_path -- minatar` against the autograd path. The products agree
//! with libtorch's `conv2d` and its gradients to float tolerance (tests
//! below, and `agent::dqn`'s against autograd).

use tch::Tensor;

use super::blas::{Aligned, Blas, Values, f32s, f32s_mut};
use crate::error::{Error, Result};
use crate::model::layered::PlainConv;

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

/// The patches of `rows` inputs `x` (`[rows, C·H·W]`, each divided by
/// `scale`) into `col` `[C·k·k, rows·P]`: entry ((c, i, j), (r, p)) is the
/// input value under weight (c, i, j) of a filter sitting at position p.
pub fn patches<T: Copy + Into<f32>>(shape: &ConvShape, x: &[T], scale: f32, rows: usize, col: &mut [f32]) {
    let (out_rows, out_cols) = shape.out_side();
    let (positions, input) = (shape.positions(), shape.input_len());
    let (k, s, w) = (shape.kernel, shape.stride, shape.width);
    let span = rows * positions;
    for c in 0..shape.channels {
        for ki in 0..k {
            for kj in 0..k {
                let line = &mut col[((c * k + ki) * k + kj) * span..][..span];
                for r in 0..rows {
                    let plane = &x[r * input + c * shape.height * w..];
                    for oi in 0..out_rows {
                        let from = &plane[(oi * s + ki) * w + kj..];
                        let to = &mut line[r * positions + oi * out_cols..][..out_cols];
                        if let (1, Ok(to)) = (s, <&mut [f32; 8]>::try_from(&mut *to)) {
                            // MinAtar's 8 columns as one fixed-size copy, inlined
                            // (a memmove call for 32 bytes costs more than they do).
                            for (v, &x) in to.iter_mut().zip(&from[..8]) {
                                *v = x.into();
                            }
                        } else {
                            for (oj, v) in to.iter_mut().enumerate() {
                                *v = from[oj * s].into();
                            }
                        }
                        if scale != 1.0 {
                            for v in to.iter_mut() {
                                *v /= scale;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Each row's features (`out`, `[rows, F·P]`, filter-major as `flatten`
/// of `[rows, F, H′, W′]`) from the products `z` `[F, rows·P]`: bias
/// added, then ReLU (x ≤ 0 becomes +0).
pub fn features(z: &[f32], bias: &[f32], positions: usize, rows: usize, out: &mut [f32]) {
    let filters = bias.len();
    for (f, &b) in bias.iter().enumerate() {
        let line = &z[f * rows * positions..][..rows * positions];
        for r in 0..rows {
            let from = &line[r * positions..][..positions];
            let to = &mut out[(r * filters + f) * positions..][..positions];
            for (o, &v) in to.iter_mut().zip(from) {
                let v = v + b;
                *o = if v <= 0.0 { 0.0 } else { v };
            }
        }
    }
}

/// ∂loss/∂z `[F, rows·P]` (into `dz`) from ∂loss/∂features `[rows, F·P]`
/// and the features the forward gave: zero where ReLU cut (feature ≤ 0).
pub fn masked_gradient(
    d_features: &[f32],
    features: &[f32],
    filters: usize,
    positions: usize,
    rows: usize,
    dz: &mut [f32],
) {
    for f in 0..filters {
        let line = &mut dz[f * rows * positions..][..rows * positions];
        for r in 0..rows {
            let at = (r * filters + f) * positions;
            let (g, h) = (&d_features[at..][..positions], &features[at..][..positions]);
            for ((o, &g), &h) in line[r * positions..][..positions].iter_mut().zip(g).zip(h) {
                *o = if h <= 0.0 { 0.0 } else { g };
            }
        }
    }
}

/// Σ of each of `out.len()` rows of `m` (row-major, `columns` wide), each
/// summed in eight interleaved partial sums (one vector register), then those.
fn row_sums(m: &[f32], columns: usize, out: &mut [f32]) {
    for (o, row) in out.iter_mut().zip(m.chunks_exact(columns)) {
        let mut lanes = [0f32; 8];
        let chunks = row.chunks_exact(8);
        let rest: f32 = chunks.remainder().iter().sum();
        for chunk in chunks {
            for (lane, v) in lanes.iter_mut().zip(chunk) {
                *lane += v;
            }
        }
        *o = lanes.iter().sum::<f32>() + rest;
    }
}

/// `out` ← the transpose of `m` (`[rows, out.len() / rows]`, row-major).
fn transpose(m: &[f32], rows: usize, out: &mut [f32]) {
    let columns = out.len() / rows;
    for (i, row) in m.chunks_exact(columns).take(rows).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            out[j * rows + i] = v;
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
    /// The patches of the last `keep`-ing forward (the update's s), for
    /// the weight gradient.
    kept: Aligned,
    kept_rows: usize,
    /// The patches of any other forward.
    scratch: Aligned,
    /// The products before bias and ReLU, then ∂loss/∂z.
    z: Aligned,
    /// ∂loss/∂Wᵀ, `[C·k·k, F]`.
    dw_t: Aligned,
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
            kept: Aligned::zeros(0),
            kept_rows: 0,
            scratch: Aligned::zeros(0),
            z: Aligned::zeros(0),
            dw_t: Aligned::zeros(shape.patch() * shape.filters),
        })
    }

    pub fn shape(&self) -> &ConvShape {
        &self.shape
    }

    /// The features (`out`, `[rows, F·P]`) of `rows` inputs `x` through
    /// `net`'s conv layer and ReLU; with `keep`, the patches stay for
    /// [`ConvFront::weight_gradient`].
    pub fn forward(
        &mut self,
        blas: Blas,
        net: Net,
        x: Values,
        rows: usize,
        keep: bool,
        out: &mut [f32],
    ) -> Result<()> {
        let shape = self.shape;
        let (patch, positions) = (shape.patch(), shape.positions());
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
        let col = if keep {
            self.kept_rows = rows;
            room(&mut self.kept, patch * rows * positions)
        } else {
            room(&mut self.scratch, patch * rows * positions)
        };
        match x {
            Values::F32(x) => patches(&shape, x, self.scale, rows, col),
            Values::U8(x) => patches(&shape, x, self.scale, rows, col),
        }
        let z = room(&mut self.z, shape.filters * rows * positions);
        blas.product(w, col, z, (shape.filters, patch, rows * positions), false);
        features(z, b, positions, rows, out);
        Ok(())
    }

    /// ∂loss/∂W and ∂loss/∂b of the conv layer into the optimiser's
    /// buffer, from ∂loss/∂features of the kept forward's rows and the
    /// features it gave.
    pub fn weight_gradient(&mut self, blas: Blas, d_features: &[f32], features_out: &[f32]) -> Result<()> {
        let shape = self.shape;
        let (rows, positions) = (self.kept_rows, shape.positions());
        let n = rows * shape.features();
        if d_features.len() < n || features_out.len() < n {
            return Err(Error::Failed(
                "the conv layer's gradient was handed too few rows".into(),
            ));
        }
        let dz = room(&mut self.z, shape.filters * rows * positions);
        masked_gradient(
            &d_features[..n],
            &features_out[..n],
            shape.filters,
            positions,
            rows,
            dz,
        );
        // SAFETY: the gradient views are disjoint slices of the optimiser's
        // buffer, which nothing else touches during an update (`f32s_mut`).
        let (dw, db) = unsafe {
            (
                f32s_mut(&self.grad_weight).ok_or_else(not_f32)?,
                f32s_mut(&self.grad_bias).ok_or_else(not_f32)?,
            )
        };
        let col = &self.kept.as_slice()[..shape.patch() * rows * positions];
        let dw_t = self.dw_t.as_mut_slice();
        blas.product(
            col,
            dz,
            dw_t,
            (shape.patch(), rows * positions, shape.filters),
            true,
        );
        transpose(dw_t, shape.patch(), dw);
        row_sums(dz, rows * positions, db);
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

    /// The patches, one product and the reorder give libtorch's
    /// `relu(conv2d(x / scale))` flattened, and the masked product and row
    /// sums its weight and bias gradients under autograd, on MinAtar's
    /// shape and on a strided one with a non-square input.
    #[test]
    fn the_products_are_libtorchs_conv_and_its_gradients() {
        let Some(blas) = Blas::find() else {
            return;
        };
        let mut rng = InitRng::new(5);
        for (shape, rows, scale) in [
            (
                ConvShape {
                    channels: 4,
                    height: 10,
                    width: 10,
                    kernel: 3,
                    stride: 1,
                    filters: 16,
                },
                7,
                1.0f32,
            ),
            (
                ConvShape {
                    channels: 2,
                    height: 9,
                    width: 12,
                    kernel: 4,
                    stride: 2,
                    filters: 3,
                },
                3,
                255.0,
            ),
        ] {
            let mut draw = |s: &[i64], bound: f64| rng.uniform_tensor(s, bound, Device::Cpu).expect("draw");
            let (c, h, w, k, f) = (
                shape.channels,
                shape.height,
                shape.width,
                shape.kernel,
                shape.filters,
            );
            let x = draw(&[rows as i64, (c * h * w) as i64], 3.0);
            let weight = draw(&[f as i64, c as i64, k as i64, k as i64], 0.5).set_requires_grad(true);
            let bias = draw(&[f as i64], 0.5).set_requires_grad(true);
            let y = (&x / scale as f64)
                .view([rows as i64, c as i64, h as i64, w as i64])
                .conv2d(&weight, Some(&bias), [shape.stride as i64; 2], [0, 0], [1, 1], 1)
                .relu()
                .flatten(1, -1);
            let upstream = draw(&y.size(), 1.0);
            (&y * &upstream).sum(Kind::Float).backward();

            let p = shape.positions();
            let mut col = vec![0f32; shape.patch() * rows * p];
            patches(&shape, &values(&x), scale, rows, &mut col);
            let mut z = vec![0f32; f * rows * p];
            blas.product(
                &values(&weight.detach()),
                &col,
                &mut z,
                (f, shape.patch(), rows * p),
                false,
            );
            let mut out = vec![0f32; rows * shape.features()];
            features(&z, &values(&bias.detach()), p, rows, &mut out);
            close(&out, &values(&y.detach()), "features");

            let mut dz = vec![0f32; f * rows * p];
            masked_gradient(&values(&upstream), &out, f, p, rows, &mut dz);
            let mut dw_t = vec![0f32; shape.patch() * f];
            blas.product(&col, &dz, &mut dw_t, (shape.patch(), rows * p, f), true);
            let mut dw = vec![0f32; f * shape.patch()];
            transpose(&dw_t, shape.patch(), &mut dw);
            let mut db = vec![0f32; f];
            row_sums(&dz, rows * p, &mut db);
            close(&dw, &values(&weight.grad()), "weight gradient");
            close(&db, &values(&bias.grad()), "bias gradient");
        }
    }
}
