//! The fast update path: a plain MLP's DQN / Double DQN gradient on the
//! CPU with no libtorch call between the sampled batch and the optimiser's
//! step. The forward passes (the target net on s′, the online net on s and,
//! for Double DQN, s′ in the same product), the per-row target and loss
//! gradient (`agent::td`'s `Rows` and its pure functions) and the
//! backward pass run on buffers this struct keeps; the 14 matrix products
//! go to the BLAS libtorch carries (`agent::blas`); bias copies, ReLU, its
//! mask and the bias gradients' column sums are loops. At these sizes
//! (16-64-16 on a batch of 64) the wrapping of libtorch's calls costs more
//! than their arithmetic (`cargo bench --bench hot_path` measures both
//! paths), and each per-row step is a few hundred flops, less than one
//! libtorch call.
//!
//! MinAtar's net is one conv layer in front of such an MLP: the conv layer
//! (`agent::conv`) turns the batch's planes into the MLP's input features,
//! and takes the MLP's input gradient back to its own weight gradient.
//!
//! The agent picks this path once, when it is built (`agent::dqn::UpdatePath`),
//! for a plain MLP (no dueling, noisy or C51 head) or DQN's MinAtar net on
//! the CPU; everything else takes autograd. Both paths compute the same mathematics, so they
//! agree to float tolerance, not to the bit: their products and sums may
//! round in another order (`agent::dqn`'s tests compare them).

use std::ffi::c_int;

use tch::{Tensor, nn};

use super::blas::{Aligned, Blas, Pinned, Values, f32s, f32s_mut, values};
use super::conv::{ConvFront, Net};
use super::td::{Rows, Target};
use crate::config::Loss;
use crate::error::{Error, Result};
use crate::model::layered::PlainConv;
use crate::model::{Mlp, first_argmax};
use crate::replay::Batch;

/// One linear layer of the online net and where its gradient goes.
struct Layer {
    weight: Tensor,
    bias: Tensor,
    grad_weight: Tensor,
    grad_bias: Tensor,
    /// The weight and bias as acting reads them (see [`Pinned`]).
    acting: (Pinned, Pinned),
}

/// ReLU in place: x ≤ 0 (and −0) becomes +0, NaN stays (as `relu_`).
pub(super) fn relu(z: &mut [f32]) {
    for v in z {
        // A select, not a branch: the signs are a coin toss.
        *v = if *v <= 0.0 { 0.0 } else { *v };
    }
}

/// Σ over the `rows` rows of `m` (`[rows, out.len()]`, row-major) into `out`.
pub(super) fn column_sums(m: &[f32], rows: usize, out: &mut [f32]) {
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
/// take turns as ∂loss/∂z of the layer being stepped back through. With
/// `to_input`, ∂loss/∂x of the first layer's input is left in `dh` (for a
/// conv layer below it).
fn backward(
    blas: Blas,
    online: &[(&[f32], &[f32])],
    widths: &[usize],
    passes: Passes,
    grads: &mut [(&mut [f32], &mut [f32])],
    (dz, dh): (&mut Aligned, &mut Aligned),
    to_input: bool,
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
        if l == 0 && to_input {
            blas.input_gradient(dz_l, online[0].0, &mut dh.as_mut_slice()[..b * fan_in], b);
        } else if l > 0 {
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

/// Why the direct path cannot run on these nets, as the agent reports it.
fn unfit(why: impl std::fmt::Display) -> Error {
    Error::Failed(format!("the direct update cannot run: {why}"))
}

/// The online net's dense layers (named `names`) with their gradient
/// views in the optimiser's buffer, and the widths they chain (input, each
/// hidden, n_actions); the error says which layer does not fit.
fn online_layers(
    online: &[&nn::Linear],
    names: &[String],
    grad_of: impl Fn(&str) -> Option<Tensor>,
) -> Result<(Vec<Layer>, Vec<usize>)> {
    let mut widths = Vec::new();
    let mut layers = Vec::new();
    for (layer, name) in online.iter().zip(names) {
        let bias = layer
            .bs
            .as_ref()
            .ok_or_else(|| unfit(format!("{name} has no bias")))?
            .shallow_clone();
        let grads = (
            grad_of(&format!("{name}.weight")),
            grad_of(&format!("{name}.bias")),
        );
        let (Some(grad_weight), Some(grad_bias)) = grads else {
            return Err(unfit(format!("the optimiser holds no gradient for {name}")));
        };
        let [fan_out, fan_in] = layer.ws.size()[..] else {
            return Err(unfit(format!("{name}'s weight is not a matrix")));
        };
        if widths.is_empty() {
            widths.push(fan_in as usize);
        }
        if widths.last() != Some(&(fan_in as usize)) {
            return Err(unfit(format!("{name} does not take the layer below's width")));
        }
        widths.push(fan_out as usize);
        let all = [&layer.ws, &bias, &grad_weight, &grad_bias];
        let shapes_fit = bias.size() == [fan_out]
            && grad_weight.size() == layer.ws.size()
            && grad_bias.size() == bias.size();
        let acting = (Pinned::of(&layer.ws), Pinned::of(&bias));
        let (Some(weight_view), Some(bias_view)) = acting else {
            return Err(unfit(format!("{name} is not a contiguous f32 CPU tensor")));
        };
        if !all.iter().all(|t| f32s(t).is_some()) || !shapes_fit {
            return Err(unfit(format!("{name} is not a contiguous f32 CPU tensor")));
        }
        layers.push(Layer {
            weight: layer.ws.shallow_clone(),
            bias,
            grad_weight,
            grad_bias,
            acting: (weight_view, bias_view),
        });
    }
    if layers.is_empty() {
        return Err(unfit("the nets have no layers"));
    }
    Ok((layers, widths))
}

/// The target net's (weight, bias) per layer, each the shape of the
/// online layer it follows.
fn target_layers(target: &[&nn::Linear], online: &[Layer]) -> Result<Vec<(Tensor, Tensor)>> {
    let layers: Option<Vec<(Tensor, Tensor)>> = target
        .iter()
        .zip(online)
        .map(|(t, o)| {
            let bias = t.bs.as_ref()?;
            let fits = t.ws.size() == o.weight.size() && bias.size() == o.bias.size();
            (fits && f32s(&t.ws).is_some() && f32s(bias).is_some())
                .then(|| (t.ws.shallow_clone(), bias.shallow_clone()))
        })
        .collect();
    layers
        .filter(|l| l.len() == online.len())
        .ok_or_else(|| unfit("the target net is not the online net's shape"))
}

/// The online and target layers of a plain MLP (or of a conv layer and a
/// plain MLP) and the update's buffers.
pub struct DirectUpdate {
    blas: Blas,
    /// The conv layer in front of the dense ones (`agent::conv`), if any.
    front: Option<ConvFront>,
    online: Vec<Layer>,
    /// The target net's (weight, bias) per layer.
    target: Vec<(Tensor, Tensor)>,
    /// The dense layers' input width, each hidden width, n_actions.
    widths: Vec<usize>,
    /// The rows the buffers hold (B; the online forward takes 2B).
    rows: usize,
    /// The dense layers' input on s then s′, `[2B, widths[0]]`: the
    /// observations, or the online conv layer's features of them.
    x: Aligned,
    /// The target conv layer's features of s′, `[B, widths[0]]` (with a
    /// conv layer only).
    target_x: Aligned,
    /// Each online layer's output on s and s′, `[2B, width]`.
    online_out: Vec<Aligned>,
    /// Each target layer's output on s′, `[B, width]`.
    target_out: Vec<Aligned>,
    /// ∂loss/∂z of the layer being stepped back through, and of the one below.
    dz: Aligned,
    dh: Aligned,
    /// Acting on one observation: its values, then each layer's output.
    acting: Vec<Aligned>,
    /// Acting on several (one a vector env's copy): the rows, then each
    /// layer's output, for `acting_rows` rows.
    acting_batch: Vec<Aligned>,
    acting_rows: usize,
}

impl DirectUpdate {
    /// For `online` (its gradient buffers from `grad_of`) and `target`, on
    /// batches of up to `batch_size` rows; the error says why the path
    /// cannot run.
    pub fn new(
        online: &Mlp,
        target: &Mlp,
        batch_size: usize,
        grad_of: impl Fn(&str) -> Option<Tensor>,
    ) -> Result<Self> {
        if online.streams().is_some() || target.streams().is_some() {
            return Err(unfit("dueling heads"));
        }
        let names: Vec<String> = (0..online.layers().len()).map(|i| format!("layer{i}")).collect();
        let (online, target): (Vec<_>, Vec<_>) =
            (online.layers().iter().collect(), target.layers().iter().collect());
        Self::build(None, (&online, &target), &names, batch_size, grad_of)
    }

    /// For a conv net's `online` and `target` (one conv layer, then plain
    /// dense ones `fc` …, `out`), as [`DirectUpdate::new`].
    pub fn conv(
        online: &PlainConv,
        target: &PlainConv,
        batch_size: usize,
        grad_of: impl Fn(&str) -> Option<Tensor>,
    ) -> Result<Self> {
        let front = ConvFront::new(online, target, &grad_of)?;
        if online.dense.len() != 2 {
            return Err(unfit("a conv net without exactly one hidden dense layer"));
        }
        let names = ["fc".to_string(), "out".to_string()];
        Self::build(
            Some(front),
            (&online.dense, &target.dense),
            &names,
            batch_size,
            grad_of,
        )
    }

    fn build(
        front: Option<ConvFront>,
        (online, target): (&[&nn::Linear], &[&nn::Linear]),
        names: &[String],
        batch_size: usize,
        grad_of: impl Fn(&str) -> Option<Tensor>,
    ) -> Result<Self> {
        let blas = Blas::find().ok_or_else(|| unfit("this libtorch exports no LP64 sgemm_ to call"))?;
        let (layers, widths) = online_layers(online, names, grad_of)?;
        if let Some(front) = &front
            && front.shape().features() != widths[0]
        {
            return Err(unfit("fc does not take the conv layer's features"));
        }
        let target = target_layers(target, &layers)?;
        let widest = widths.iter().copied().max().unwrap_or(0);
        if batch_size.saturating_mul(2 * widest) > c_int::MAX as usize {
            return Err(unfit(format!(
                "batch_size = {batch_size} at width {widest} outgrows BLAS's 32-bit sizes"
            )));
        }
        let acting = widths.iter().map(|&n| Aligned::zeros(n)).collect();
        Ok(Self {
            blas,
            front,
            online: layers,
            target,
            widths,
            rows: 0,
            x: Aligned::zeros(0),
            target_x: Aligned::zeros(0),
            online_out: Vec::new(),
            target_out: Vec::new(),
            dz: Aligned::zeros(0),
            dh: Aligned::zeros(0),
            acting,
            acting_batch: Vec::new(),
            acting_rows: 0,
        })
    }

    /// The online net's greedy action for one observation: each layer as a
    /// one-observation forward steps it (`Blas::linear_one`, ReLU between
    /// them, as `Mlp::forward` on one observation), then the first action
    /// of the largest Q.
    pub fn greedy_action(&mut self, obs: &[f32]) -> Result<usize> {
        let obs_dim = self.obs_dim();
        let Self {
            blas,
            front,
            online,
            acting,
            ..
        } = self;
        let Some((input, _)) = acting.split_first_mut() else {
            return Err(misfit("a net without layers"));
        };
        if obs.len() != obs_dim {
            return Err(misfit("an observation of another width than its net's"));
        }
        match front {
            Some(front) => front.forward(Net::Online, Values::F32(obs), 1, false, input.as_mut_slice())?,
            None => input.as_mut_slice().copy_from_slice(obs),
        }
        for (l, layer) in online.iter().enumerate() {
            let (w, bias) = (layer.acting.0.values(), layer.acting.1.values());
            let (below, here) = acting.split_at_mut(l + 1);
            let z = here[0].as_mut_slice();
            blas.linear_one(below[l].as_slice(), w, bias, z);
            if l + 1 < online.len() {
                relu(z);
            }
        }
        Ok(first_argmax(acting[online.len()].as_slice()))
    }

    /// The greedy action of each of `n` observations (`rows`, one after
    /// another) into `actions`: one forward of the `n` rows (a matrix
    /// product a layer, as the update's), then each row's first largest Q.
    pub fn greedy_actions(&mut self, rows: &[f32], n: usize, actions: &mut Vec<usize>) -> Result<()> {
        let (obs_dim, n_actions) = (self.obs_dim(), self.widths[self.widths.len() - 1]);
        actions.clear();
        if n == 0 {
            return Ok(());
        }
        if rows.len() != n * obs_dim
            || n.saturating_mul(self.widths.iter().copied().max().unwrap_or(0)) > c_int::MAX as usize
        {
            return Err(misfit("observations of another shape than its net's"));
        }
        if self.acting_rows != n {
            self.acting_batch = self.widths.iter().map(|&w| Aligned::zeros(n * w)).collect();
            self.acting_rows = n;
        }
        let online: Vec<(&[f32], &[f32])> = self
            .online
            .iter()
            .map(|l| (l.acting.0.values(), l.acting.1.values()))
            .collect();
        let (input, outs) = self.acting_batch.split_at_mut(1);
        match &mut self.front {
            Some(front) => {
                front.forward(Net::Online, Values::F32(rows), n, false, input[0].as_mut_slice())?
            }
            None => input[0].as_mut_slice().copy_from_slice(rows),
        }
        forward(self.blas, &online, &self.widths, input[0].as_slice(), outs, n);
        let q = outs[outs.len() - 1].as_slice();
        actions.extend(q.chunks_exact(n_actions).map(first_argmax));
        Ok(())
    }

    /// Values per observation: the conv layer's input, else the first
    /// dense layer's.
    pub fn obs_dim(&self) -> usize {
        self.front
            .as_ref()
            .map_or(self.widths[0], |f| f.shape().input_len())
    }

    fn size_for(&mut self, rows: usize) {
        if self.rows == rows {
            return;
        }
        let w = &self.widths;
        self.x = Aligned::zeros(2 * rows * w[0]);
        if self.front.is_some() {
            self.target_x = Aligned::zeros(rows * w[0]);
        }
        self.online_out = w[1..].iter().map(|&n| Aligned::zeros(2 * rows * n)).collect();
        self.target_out = w[1..].iter().map(|&n| Aligned::zeros(rows * n)).collect();
        let widest = w.iter().copied().max().unwrap_or(0);
        self.dz = Aligned::zeros(rows * widest);
        self.dh = Aligned::zeros(rows * widest);
        self.rows = rows;
    }

    /// The batch's rows, s and s′, once they are checked to fit the nets
    /// (f32s, or bytes where a conv layer reads them).
    fn checked<'b>(&self, batch: &'b Batch) -> Result<(Rows, Values<'b>, Values<'b>)> {
        let rows = Rows::of(batch).ok_or_else(|| misfit("a batch that is not contiguous CPU rows"))?;
        let b = rows.len();
        let n = self.widths[self.widths.len() - 1];
        let shape = [b as i64, self.obs_dim() as i64];
        if b == 0 || batch.obs.size() != shape || batch.next_obs.size() != shape || !rows.actions_below(n) {
            return Err(misfit("a batch of another shape than its nets'"));
        }
        if b.saturating_mul(2 * self.widths.iter().copied().max().unwrap_or(0)) > c_int::MAX as usize {
            return Err(misfit("a batch too large for BLAS's 32-bit sizes"));
        }
        match (values(&batch.obs), values(&batch.next_obs)) {
            (Some(obs @ Values::F32(_)), Some(next @ Values::F32(_))) => Ok((rows, obs, next)),
            (Some(obs @ Values::U8(_)), Some(next @ Values::U8(_))) if self.front.is_some() => {
                Ok((rows, obs, next))
            }
            _ => Err(misfit(
                "observations that are neither f32s nor, for a conv layer, bytes",
            )),
        }
    }

    /// The online net's input rows into `x` (s, then s′ under Double DQN)
    /// and the target net's s′ into `target_x`: the observations
    /// themselves, or with a conv layer in front its features.
    fn inputs(&mut self, obs: &Values, next_obs: &Values, b: usize, double: bool) -> Result<()> {
        let (width, x) = (self.widths[0], self.x.as_mut_slice());
        match &mut self.front {
            None => {
                let (Values::F32(obs), Values::F32(next_obs)) = (obs, next_obs) else {
                    return Err(not_f32());
                };
                x[..b * width].copy_from_slice(obs);
                x[b * width..].copy_from_slice(next_obs);
            }
            Some(front) => {
                let (on_s, on_next) = x.split_at_mut(b * width);
                front.forward(Net::Online, *obs, b, true, on_s)?;
                if double {
                    front.forward(Net::Online, *next_obs, b, false, on_next)?;
                }
                front.forward(Net::Target, *next_obs, b, false, self.target_x.as_mut_slice())?;
            }
        }
        Ok(())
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
        let (rows, obs, next_obs) = self.checked(batch)?;
        let (b, width) = (rows.len(), self.widths[0]);
        let n = self.widths[self.widths.len() - 1];
        self.size_for(b);
        // The online net on s and s′ (s alone for DQN).
        let online_rows = match rule {
            Target::Double => 2 * b,
            Target::Dqn => b,
        };
        self.inputs(&obs, &next_obs, b, online_rows > b)?;
        let blas = self.blas;
        let online = views(self.online.iter().map(|l| (&l.weight, &l.bias)))?;
        let pinned =
            |(l, (w, bias)): (&Layer, &(&[f32], &[f32]))| l.acting.0.still_at(w) && l.acting.1.still_at(bias);
        if !self.online.iter().zip(&online).all(pinned) {
            return Err(misfit("online weights that moved since the path was built"));
        }
        let target = views(self.target.iter().map(|(w, bias)| (w, bias)))?;
        // SAFETY: the gradient views are disjoint and nothing else touches
        // them while these slices live (see `f32s_mut`).
        let mut grads: Vec<(&mut [f32], &mut [f32])> = self
            .online
            .iter()
            .map(|l| unsafe { Some((f32s_mut(&l.grad_weight)?, f32s_mut(&l.grad_bias)?)) })
            .collect::<Option<_>>()
            .ok_or_else(not_f32)?;
        let widths = &self.widths;
        let next_s = match self.front {
            None => &self.x.as_slice()[b * width..],
            Some(_) => self.target_x.as_slice(),
        };
        forward(blas, &target, widths, next_s, &mut self.target_out, b);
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
            self.front.is_some(),
        );
        if let Some(front) = &mut self.front {
            let features = &self.x.as_slice()[..b * width];
            front.weight_gradient(&self.dh.as_slice()[..b * width], features)?;
        }
        Ok((q, y))
    }
}

/// A batch the direct update cannot take (the agent built it for its nets,
/// so this is a bug, not bad input).
fn misfit(what: &str) -> Error {
    Error::Failed(format!("the direct update was handed {what}"))
}

/// Each layer's (weight, bias) values, in place.
fn views<'t>(layers: impl Iterator<Item = (&'t Tensor, &'t Tensor)>) -> Result<Vec<(&'t [f32], &'t [f32])>> {
    layers
        .map(|(w, bias)| Some((f32s(w)?, f32s(bias)?)))
        .collect::<Option<_>>()
        .ok_or_else(not_f32)
}

fn not_f32() -> Error {
    misfit("tensors that are not contiguous f32 CPU tensors")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::td::host_f32;
    use crate::agent::td::{td_target, weighted_td_loss};
    use crate::model::InitRng;
    use tch::Kind;

    fn vec(t: &Tensor) -> Vec<f32> {
        host_f32(&t.contiguous()).expect("a CPU f32 tensor")
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                "{what} row {i}: {x} against {y}"
            );
        }
    }

    /// Targets, Q(s, a) and ∂loss/∂Q from the loops against the tensor
    /// target and autograd's gradient of the tensor loss (1e-5 relative),
    /// for DQN and Double DQN, one-step and n-step rows, both losses,
    /// with and without importance weights; ties in Q(s′) included.
    #[test]
    fn the_loops_agree_with_the_tensor_target_and_autograd() {
        let mut rng = InitRng::new(11);
        let (b, n) = (64i64, 3i64);
        let mut draw =
            |shape: &[i64], scale: f64| rng.uniform_tensor(shape, scale, tch::Device::Cpu).expect("draw");
        let next_q_target = draw(&[b, n], 40.0);
        // Rows 0–7 tie between two actions, so the first argmax matters.
        let next_q_online = draw(&[b, n], 3.0);
        next_q_online
            .narrow(0, 0, 8)
            .narrow(1, 1, 1)
            .copy_(&next_q_online.narrow(0, 0, 8).narrow(1, 2, 1));
        let q_all = draw(&[b, n], 40.0);
        let rewards = draw(&[b], 2.0);
        let terminated = draw(&[b], 1.0).ge(0.5).to_kind(Kind::Float);
        let discounts = draw(&[b], 0.5) + 0.5;
        let weights = draw(&[b], 0.5) + 0.5;
        let actions = (draw(&[b, 1], 1.0) + 1.0)
            .g_mul_scalar(1.499)
            .to_kind(Kind::Int64);
        let gamma = 0.99;
        for rule in [Target::Dqn, Target::Double] {
            for n_step in [false, true] {
                let mut batch = Batch::new(
                    Tensor::zeros([b, 1], (Kind::Float, tch::Device::Cpu)),
                    actions.shallow_clone(),
                    rewards.shallow_clone(),
                    Tensor::zeros([b, 1], (Kind::Float, tch::Device::Cpu)),
                    terminated.shallow_clone(),
                );
                if n_step {
                    batch.discounts = Some(discounts.shallow_clone());
                }
                let want_y = td_target(
                    rule,
                    &rewards,
                    &terminated,
                    batch.discounts.as_ref(),
                    gamma,
                    &next_q_target,
                    Some(&next_q_online),
                );
                let rows = Rows::of(&batch).expect("CPU rows");
                let online = vec(&next_q_online);
                let y = rows.targets(
                    rule,
                    &vec(&next_q_target),
                    Some(online.as_slice()),
                    n as usize,
                    gamma,
                );
                close(&y, &vec(&want_y), &format!("targets: {rule:?}, n-step {n_step}"));

                for (loss, weighted) in [(Loss::Mse, false), (Loss::Huber, false), (Loss::Huber, true)] {
                    batch.weights = weighted.then(|| weights.shallow_clone());
                    let rows = Rows::of(&batch).expect("CPU rows");
                    let leaf = q_all.copy().set_requires_grad(true);
                    let q = leaf.gather(1, &actions, false).squeeze_dim(1);
                    weighted_td_loss(loss, &q, &want_y, batch.weights.as_ref()).backward();
                    let (got_q, got_dq) = rows.q_and_gradient(&vec(&q_all), &y, n as usize, loss);
                    close(&got_q, &vec(&q.detach()), &format!("{loss:?} Q"));
                    close(
                        &got_dq,
                        &vec(&leaf.grad()),
                        &format!("{loss:?} weighted {weighted}"),
                    );
                }
            }
        }
    }
}
