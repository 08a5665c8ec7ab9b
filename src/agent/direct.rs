//! The fast update path: a plain MLP's DQN / Double DQN gradient on the
//! CPU with no libtorch call between the sampled batch and the optimiser's
//! step. The forward passes (the target net on s′, the online net on s and,
//! for Double DQN, s′ in the same product), the per-row target and loss
//! gradient (`agent::rows`) and the backward pass run on buffers this
//! struct keeps; the 14 matrix products go to the BLAS libtorch carries
//! (`agent::blas`); bias copies, ReLU, its mask and the bias gradients'
//! column sums are loops. At these sizes (16-64-16 on a batch of 64) the
//! wrapping of libtorch's calls costs more than their arithmetic
//! (`cargo bench --bench hot_path` measures both paths).
//!
//! The agent picks this path once, when it is built (`agent::dqn::UpdatePath`),
//! for a plain MLP (no dueling, noisy or C51 head) on the CPU; everything
//! else takes autograd. Both paths compute the same mathematics, so they
//! agree to float tolerance, not to the bit: their products and sums may
//! round in another order (`agent::dqn`'s tests compare them).

use std::ffi::c_int;

use tch::{Kind, Tensor};

use super::blas::{Aligned, Blas};
use super::rows::Rows;
use super::target::Target;
use crate::config::Loss;
use crate::error::{Error, Result};
use crate::model::Mlp;
use crate::replay::Batch;

/// One linear layer of the online net and where its gradient goes.
struct Layer {
    weight: Tensor,
    bias: Tensor,
    grad_weight: Tensor,
    grad_bias: Tensor,
}

/// The values of a contiguous CPU f32 tensor, in place.
fn f32s(t: &Tensor) -> Option<&[f32]> {
    if t.device() != tch::Device::Cpu || t.kind() != Kind::Float || !t.is_contiguous() {
        return None;
    }
    let n = t.numel();
    if n == 0 {
        return Some(&[]);
    }
    // SAFETY: a contiguous CPU f32 tensor holds `n` f32 at its data
    // pointer, alive while `t` is borrowed.
    Some(unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, n) })
}

/// As [`f32s`], to write into.
///
/// # Safety
/// No other reference to the tensor's memory may be alive while the slice
/// is. Here: the online net's gradient views, disjoint slices of the
/// optimiser's own gradient buffer, which nothing else reads or writes
/// during an update.
#[allow(clippy::mut_from_ref)]
unsafe fn f32s_mut(t: &Tensor) -> Option<&mut [f32]> {
    if t.device() != tch::Device::Cpu || t.kind() != Kind::Float || !t.is_contiguous() {
        return None;
    }
    let n = t.numel();
    if n == 0 {
        return Some(&mut []);
    }
    // SAFETY: as in `f32s`, with the caller's promise above.
    Some(unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) })
}

/// ReLU in place: x ≤ 0 (and −0) becomes +0, NaN stays (as `relu_`).
fn relu(z: &mut [f32]) {
    for v in z {
        // A select, not a branch: the signs are a coin toss.
        *v = if *v <= 0.0 { 0.0 } else { *v };
    }
}

/// Σ over the `rows` rows of `m` (`[rows, out.len()]`, row-major) into `out`.
fn column_sums(m: &[f32], rows: usize, out: &mut [f32]) {
    out.fill(0.0);
    for row in m.chunks_exact(out.len()).take(rows) {
        for (o, v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// The forward pass of `layers` (weight, bias) on `rows` rows of `input`:
/// each layer's output, ReLU'd but the last, into `outs`.
fn forward(
    blas: Blas,
    layers: &[(&[f32], &[f32])],
    widths: &[usize],
    input: &[f32],
    outs: &mut [Aligned],
    rows: usize,
) {
    let last = layers.len() - 1;
    for (l, &(w, bias)) in layers.iter().enumerate() {
        let (below, here) = outs.split_at_mut(l);
        let x = match below.last() {
            None => input,
            Some(h) => h.as_slice(),
        };
        let z = &mut here[0].as_mut_slice()[..rows * widths[l + 1]];
        blas.linear(&x[..rows * widths[l]], w, bias, z, rows);
        if l < last {
            relu(z);
        }
    }
}

/// What the online forward pass left for the backward one: its input
/// (s first) and each layer's output, over `rows` rows of s.
struct Passes<'a> {
    x: &'a [f32],
    outs: &'a [Aligned],
    rows: usize,
}

/// Back through the layers from ∂loss/∂Q (in `dz`), each weight and bias
/// gradient straight into the optimiser's buffer (`grads`); `dz` and `dh`
/// take turns as ∂loss/∂z of the layer being stepped back through.
fn backward(
    blas: Blas,
    online: &[(&[f32], &[f32])],
    widths: &[usize],
    passes: Passes,
    grads: &mut [(&mut [f32], &mut [f32])],
    (dz, dh): (&mut Aligned, &mut Aligned),
) {
    let b = passes.rows;
    for l in (0..online.len()).rev() {
        let (fan_in, fan_out) = (widths[l], widths[l + 1]);
        let (grad_weight, grad_bias) = &mut grads[l];
        let h = match l {
            0 => &passes.x[..b * fan_in],
            _ => &passes.outs[l - 1].as_slice()[..b * fan_in],
        };
        let dz_l = &dz.as_slice()[..b * fan_out];
        blas.weight_gradient(dz_l, h, grad_weight, b);
        column_sums(dz_l, b, grad_bias);
        if l > 0 {
            let dh_l = &mut dh.as_mut_slice()[..b * fan_in];
            blas.input_gradient(dz_l, online[l].0, dh_l, b);
            // h = relu(z) > 0 exactly where z > 0 (threshold_backward).
            for (g, &v) in dh_l.iter_mut().zip(h) {
                *g = if v <= 0.0 { 0.0 } else { *g };
            }
            std::mem::swap(dz, dh);
        }
    }
}

/// The online and target layers of a plain MLP and the update's buffers.
pub struct DirectUpdate {
    blas: Blas,
    online: Vec<Layer>,
    /// The target net's (weight, bias) per layer.
    target: Vec<(Tensor, Tensor)>,
    /// obs_dim, each hidden width, n_actions.
    widths: Vec<usize>,
    /// The rows the buffers hold (B; the online forward takes 2B).
    rows: usize,
    /// s then s′, `[2B, obs_dim]`.
    x: Aligned,
    /// Each online layer's output on s and s′, `[2B, width]`.
    online_out: Vec<Aligned>,
    /// Each target layer's output on s′, `[B, width]`.
    target_out: Vec<Aligned>,
    /// ∂loss/∂z of the layer being stepped back through, and of the one below.
    dz: Aligned,
    dh: Aligned,
}

impl DirectUpdate {
    /// For `online` (its gradient buffers from `grad_of`) and `target`, on
    /// batches of up to `batch_size` rows; the error says why the path
    /// cannot run (it names what the caller then tells the user).
    pub fn new(
        online: &Mlp,
        target: &Mlp,
        batch_size: usize,
        grad_of: impl Fn(&str) -> Option<Tensor>,
    ) -> std::result::Result<Self, String> {
        let blas = Blas::find().ok_or("this libtorch exports no LP64 sgemm_ to call")?;
        if online.streams().is_some() || target.streams().is_some() {
            return Err("dueling heads".into());
        }
        let mut widths = Vec::new();
        let mut layers = Vec::new();
        for (i, layer) in online.layers().iter().enumerate() {
            let name = format!("layer{i}");
            let bias = layer
                .bs
                .as_ref()
                .ok_or(format!("{name} has no bias"))?
                .shallow_clone();
            let grads = (
                grad_of(&format!("{name}.weight")),
                grad_of(&format!("{name}.bias")),
            );
            let (Some(grad_weight), Some(grad_bias)) = grads else {
                return Err(format!("the optimiser holds no gradient for {name}"));
            };
            let [fan_out, fan_in] = layer.ws.size()[..] else {
                return Err(format!("{name}'s weight is not a matrix"));
            };
            if widths.is_empty() {
                widths.push(fan_in as usize);
            }
            if widths.last() != Some(&(fan_in as usize)) {
                return Err(format!("{name} does not take the layer below's width"));
            }
            widths.push(fan_out as usize);
            let all = [&layer.ws, &bias, &grad_weight, &grad_bias];
            let shapes_fit = bias.size() == [fan_out]
                && grad_weight.size() == layer.ws.size()
                && grad_bias.size() == bias.size();
            if !all.iter().all(|t| f32s(t).is_some()) || !shapes_fit {
                return Err("a layer is not a contiguous f32 CPU tensor".into());
            }
            layers.push(Layer {
                weight: layer.ws.shallow_clone(),
                bias,
                grad_weight,
                grad_bias,
            });
        }
        let target: Option<Vec<(Tensor, Tensor)>> = target
            .layers()
            .iter()
            .zip(&layers)
            .map(|(t, o)| {
                let bias = t.bs.as_ref()?;
                let fits = t.ws.size() == o.weight.size() && bias.size() == o.bias.size();
                (fits && f32s(&t.ws).is_some() && f32s(bias).is_some())
                    .then(|| (t.ws.shallow_clone(), bias.shallow_clone()))
            })
            .collect();
        let target = target.ok_or("the target net is not the online net's shape")?;
        if layers.is_empty() || target.len() != layers.len() {
            return Err("the nets have no layers".into());
        }
        let widest = widths.iter().copied().max().unwrap_or(0);
        if batch_size.saturating_mul(2 * widest) > c_int::MAX as usize {
            return Err(format!(
                "batch_size = {batch_size} at width {widest} outgrows BLAS's 32-bit sizes"
            ));
        }
        Ok(Self {
            blas,
            online: layers,
            target,
            widths,
            rows: 0,
            x: Aligned::zeros(0),
            online_out: Vec::new(),
            target_out: Vec::new(),
            dz: Aligned::zeros(0),
            dh: Aligned::zeros(0),
        })
    }

    fn size_for(&mut self, rows: usize) {
        if self.rows == rows {
            return;
        }
        let w = &self.widths;
        self.x = Aligned::zeros(2 * rows * w[0]);
        self.online_out = w[1..].iter().map(|&n| Aligned::zeros(2 * rows * n)).collect();
        self.target_out = w[1..].iter().map(|&n| Aligned::zeros(rows * n)).collect();
        let widest = w.iter().copied().max().unwrap_or(0);
        self.dz = Aligned::zeros(rows * widest);
        self.dh = Aligned::zeros(rows * widest);
        self.rows = rows;
    }

    /// Writes ∂loss/∂θ of the batch's TD loss into the online net's
    /// gradient buffers; returns Q(s, a) and the targets y per row. A batch
    /// that does not fit the nets is an error, and nothing is written then
    /// (every check comes before the first write).
    pub fn gradient(
        &mut self,
        batch: &Batch,
        rule: Target,
        gamma: f64,
        loss: Loss,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let misfit = |what: &str| Error::Failed(format!("the direct update was handed {what}"));
        let rows = Rows::of(batch).ok_or_else(|| misfit("a batch that is not contiguous CPU rows"))?;
        let b = rows.len();
        let obs_dim = self.widths[0];
        let n = self.widths[self.widths.len() - 1];
        let shape = [b as i64, obs_dim as i64];
        if b == 0 || batch.obs.size() != shape || batch.next_obs.size() != shape || !rows.actions_below(n) {
            return Err(misfit("a batch of another shape than its nets'"));
        }
        if b.saturating_mul(2 * self.widths.iter().copied().max().unwrap_or(0)) > c_int::MAX as usize {
            return Err(misfit("a batch too large for BLAS's 32-bit sizes"));
        }
        let not_f32 = || misfit("tensors that are not contiguous f32 CPU tensors");
        let (obs, next_obs) = (
            f32s(&batch.obs).ok_or_else(not_f32)?,
            f32s(&batch.next_obs).ok_or_else(not_f32)?,
        );
        self.size_for(b);
        let online: Vec<(&[f32], &[f32])> = self
            .online
            .iter()
            .map(|l| Some((f32s(&l.weight)?, f32s(&l.bias)?)))
            .collect::<Option<_>>()
            .ok_or_else(not_f32)?;
        let target: Vec<(&[f32], &[f32])> = self
            .target
            .iter()
            .map(|(w, bias)| Some((f32s(w)?, f32s(bias)?)))
            .collect::<Option<_>>()
            .ok_or_else(not_f32)?;
        // SAFETY: the gradient views are disjoint and nothing else touches
        // them while these slices live (see `f32s_mut`).
        let mut grads: Vec<(&mut [f32], &mut [f32])> = self
            .online
            .iter()
            .map(|l| unsafe { Some((f32s_mut(&l.grad_weight)?, f32s_mut(&l.grad_bias)?)) })
            .collect::<Option<_>>()
            .ok_or_else(not_f32)?;
        let x = self.x.as_mut_slice();
        x[..b * obs_dim].copy_from_slice(obs);
        x[b * obs_dim..].copy_from_slice(next_obs);
        let (blas, widths) = (self.blas, &self.widths);
        forward(
            blas,
            &target,
            widths,
            &self.x.as_slice()[b * obs_dim..],
            &mut self.target_out,
            b,
        );
        // The online net on s and s′ (s alone for DQN).
        let online_rows = match rule {
            Target::Double => 2 * b,
            Target::Dqn => b,
        };
        forward(
            blas,
            &online,
            widths,
            self.x.as_slice(),
            &mut self.online_out,
            online_rows,
        );
        let last = online.len() - 1;
        let q_out = self.online_out[last].as_slice();
        let next_q_online = rule.needs_online_next().then(|| &q_out[b * n..2 * b * n]);
        let y = rows.targets(rule, self.target_out[last].as_slice(), next_q_online, n, gamma);
        let (q, dq) = rows.q_and_gradient(&q_out[..b * n], &y, n, loss);
        self.dz.as_mut_slice()[..b * n].copy_from_slice(&dq);
        let passes = Passes {
            x: self.x.as_slice(),
            outs: &self.online_out,
            rows: b,
        };
        backward(
            blas,
            &online,
            widths,
            passes,
            &mut grads,
            (&mut self.dz, &mut self.dh),
        );
        Ok((q, y))
    }
}
