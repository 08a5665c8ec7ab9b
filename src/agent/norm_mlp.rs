//! PQN's fast path: an MLP with LayerNorm (or without) on the CPU, its
//! forward passes and its minibatch gradient with no libtorch call. The
//! matrix products go to the BLAS libtorch carries (`agent::blas`); the
//! norms, ReLU and the per-row loss gradient are loops over buffers this
//! struct keeps; the gradient lands in the optimiser's own buffer, whose
//! fused step follows. At PQN's sizes (a 120-84 net, minibatches of 128,
//! acting on 4 rows) libtorch's per-call cost outweighs the arithmetic
//! (`cargo bench --bench hot_path` measures both paths).
//!
//! ```text
//! hidden layer:  z = x Wᵀ + b;  x̂ = (z − mean(z)) / √(var(z) + ε);  h = relu(γ ⊙ x̂ + β)
//! backward:      du = dh ⊙ [h > 0];  dγ = Σ du ⊙ x̂;  dβ = Σ du;  dx̂ = du ⊙ γ
//!                dz = (dx̂ − mean(dx̂) − x̂ · mean(dx̂ ⊙ x̂)) / √(var(z) + ε)
//! ```
//!
//! `PqnAgent` picks this path once, for an MLP on the CPU (`agent::dqn::plan`
//! names it `direct`); conv nets and other devices take autograd. The two
//! agree to float tolerance (the tests below), not to the bit.

use std::collections::HashMap;
use std::ffi::c_int;

use tch::Tensor;

use super::blas::{Aligned, Blas, f32s, f32s_mut};
use super::direct::{column_sums, relu};
use super::td::row_gradient;
use crate::config::Loss;
use crate::error::{Error, Result};
use crate::model::first_argmax;

/// PyTorch's `nn.LayerNorm` ε, as the autograd net's.
const NORM_EPS: f32 = crate::model::layered::NORM_EPS as f32;

/// Σ v in eight running sums (a loop the compiler vectorises; one order
/// of summation whatever the machine).
fn sum(v: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let chunks = v.chunks_exact(8);
    let rest: f32 = chunks.remainder().iter().sum();
    for chunk in chunks {
        for (lane, &x) in lanes.iter_mut().zip(chunk) {
            *lane += x;
        }
    }
    lanes.iter().sum::<f32>() + rest
}

/// Σ a ⊙ b, summed as [`sum`] sums.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let rest: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            lanes[k] += x[k] * y[k];
        }
    }
    lanes.iter().sum::<f32>() + rest
}

/// Normalises each of the rows of `z` (`width` values a row) and applies
/// gain and shift then ReLU: x̂ into `xhat`, 1/√(var + ε) per row into
/// `rstd`, the activation into `h`. The variance is the biased one, as
/// LayerNorm's, summed over the centred values (two passes).
pub fn layer_norm_relu(
    z: &[f32],
    width: usize,
    (gain, shift): (&[f32], &[f32]),
    xhat: &mut [f32],
    rstd: &mut [f32],
    h: &mut [f32],
) {
    let rows = z.len() / width;
    for (r, rstd) in rstd.iter_mut().enumerate().take(rows) {
        let span = r * width..(r + 1) * width;
        let (row, xh, hr) = (&z[span.clone()], &mut xhat[span.clone()], &mut h[span]);
        let mean = sum(row) / width as f32;
        for (x, &v) in xh.iter_mut().zip(row) {
            *x = v - mean;
        }
        let inv = 1.0 / (dot(xh, xh) / width as f32 + NORM_EPS).sqrt();
        *rstd = inv;
        for (((x, out), &g), &b) in xh.iter_mut().zip(hr.iter_mut()).zip(gain).zip(shift) {
            *x *= inv;
            let u = g * *x + b;
            *out = if u <= 0.0 { 0.0 } else { u };
        }
    }
}

/// Back through ReLU, gain and shift and the norm of each row: from
/// ∂loss/∂h (`dh`, overwritten by ∂loss/∂z) given the forward's `h`,
/// `xhat` and `rstd`; the gain's and shift's gradients into `dgain` and `dshift`.
pub fn layer_norm_relu_backward(
    dh: &mut [f32],
    (h, xhat, rstd): (&[f32], &[f32], &[f32]),
    gain: &[f32],
    width: usize,
    (dgain, dshift): (&mut [f32], &mut [f32]),
) {
    dgain.fill(0.0);
    dshift.fill(0.0);
    let rows = dh.len() / width;
    for (r, &inv) in rstd.iter().enumerate().take(rows) {
        let span = r * width..(r + 1) * width;
        let (d, hr, xh) = (&mut dh[span.clone()], &h[span.clone()], &xhat[span]);
        let sums = dgain.iter_mut().zip(dshift.iter_mut());
        for ((((g, &v), &x), (dg, ds)), &gn) in d.iter_mut().zip(hr).zip(xh).zip(sums).zip(gain) {
            let du = if v <= 0.0 { 0.0 } else { *g };
            *dg += du * x;
            *ds += du;
            *g = du * gn;
        }
        let (mean, mean_dot) = (sum(d) / width as f32, dot(d, xh) / width as f32);
        for (g, &x) in d.iter_mut().zip(xh.iter()) {
            *g = inv * (*g - mean - x * mean_dot);
        }
    }
}

/// A parameter of the net and where its gradient goes.
struct Param {
    value: Tensor,
    grad: Tensor,
}

/// A linear layer and, for a hidden one under `layer_norm`, its norm.
struct Layer {
    weight: Param,
    bias: Param,
    norm: Option<(Param, Param)>,
}

/// One forward's buffers for `rows` rows: the input, each layer's linear
/// output, and each hidden layer's x̂, 1/σ and activation.
struct Pass {
    rows: usize,
    x: Aligned,
    z: Vec<Aligned>,
    xhat: Vec<Aligned>,
    rstd: Vec<Vec<f32>>,
    h: Vec<Aligned>,
}

impl Pass {
    fn new(widths: &[usize], rows: usize) -> Self {
        let hidden = &widths[1..widths.len() - 1];
        Self {
            rows,
            x: Aligned::zeros(rows * widths[0]),
            z: widths[1..].iter().map(|&w| Aligned::zeros(rows * w)).collect(),
            xhat: hidden.iter().map(|&w| Aligned::zeros(rows * w)).collect(),
            rstd: hidden.iter().map(|_| vec![0f32; rows]).collect(),
            h: hidden.iter().map(|&w| Aligned::zeros(rows * w)).collect(),
        }
    }
}

/// The net's layers, its widths and the passes' buffers.
pub struct NormMlp {
    blas: Blas,
    layers: Vec<Layer>,
    /// obs_dim, each hidden width, n_actions.
    widths: Vec<usize>,
    /// Acting (N rows), the rollout's bootstrap values, a minibatch: each its own buffers.
    acting: Option<Pass>,
    bootstrap: Option<Pass>,
    train: Option<Pass>,
    /// ∂loss/∂z of the layer stepped back through, and of the one below.
    dz: Aligned,
    dh: Aligned,
}

fn unfit(why: impl std::fmt::Display) -> Error {
    Error::Failed(format!("the direct pqn update cannot run: {why}"))
}

fn misfit(what: &str) -> Error {
    Error::Failed(format!("the direct pqn path was handed {what}"))
}

impl NormMlp {
    /// For the MLP whose variables are `vars` (`layer0.weight`, …,
    /// `layer0_norm.weight`, …), the gradient views from `grad_of`.
    pub fn new(vars: &HashMap<String, Tensor>, grad_of: impl Fn(&str) -> Option<Tensor>) -> Result<Self> {
        let blas = Blas::find().ok_or_else(|| unfit("this libtorch exports no LP64 sgemm_ to call"))?;
        let param = |name: String| -> Result<Param> {
            let value = vars.get(&name).ok_or_else(|| unfit(format!("no {name}")))?;
            let grad = grad_of(&name).ok_or_else(|| unfit(format!("no gradient for {name}")))?;
            if f32s(value).is_none() || f32s(&grad).is_none() || value.size() != grad.size() {
                return Err(unfit(format!("{name} is not a contiguous f32 CPU tensor")));
            }
            Ok(Param {
                value: value.shallow_clone(),
                grad,
            })
        };
        let count = (0..)
            .take_while(|i| vars.contains_key(&format!("layer{i}.weight")))
            .count();
        if count == 0 {
            return Err(unfit("the net has no layers"));
        }
        let mut layers = Vec::new();
        let mut widths = Vec::new();
        for i in 0..count {
            let weight = param(format!("layer{i}.weight"))?;
            let [fan_out, fan_in] = weight.value.size()[..] else {
                return Err(unfit(format!("layer{i}'s weight is not a matrix")));
            };
            if widths.is_empty() {
                widths.push(fan_in as usize);
            }
            if widths.last() != Some(&(fan_in as usize)) {
                return Err(unfit(format!("layer{i} does not take the layer below's width")));
            }
            widths.push(fan_out as usize);
            let norm = match vars.contains_key(&format!("layer{i}_norm.weight")) {
                true => Some((
                    param(format!("layer{i}_norm.weight"))?,
                    param(format!("layer{i}_norm.bias"))?,
                )),
                false => None,
            };
            layers.push(Layer {
                weight,
                bias: param(format!("layer{i}.bias"))?,
                norm,
            });
        }
        if vars.len()
            != layers
                .iter()
                .map(|l| 2 + 2 * usize::from(l.norm.is_some()))
                .sum::<usize>()
        {
            return Err(unfit("the net has variables besides its linear layers and norms"));
        }
        Ok(Self {
            blas,
            layers,
            widths,
            acting: None,
            bootstrap: None,
            train: None,
            dz: Aligned::zeros(0),
            dh: Aligned::zeros(0),
        })
    }

    fn n_actions(&self) -> usize {
        self.widths[self.widths.len() - 1]
    }

    /// The forward pass of `rows` observations (`input`) through `pass`'s
    /// buffers (made for that many rows when they are not); Q in its last `z`.
    fn forward(
        blas: Blas,
        layers: &[Layer],
        widths: &[usize],
        slot: &mut Option<Pass>,
        input: &[f32],
        rows: usize,
    ) -> Result<()> {
        let fits = rows.saturating_mul(widths.iter().copied().max().unwrap_or(0)) <= c_int::MAX as usize;
        if input.len() != rows * widths[0] || !fits {
            return Err(misfit("observations of another shape than its net's"));
        }
        if slot.as_ref().is_none_or(|p| p.rows != rows) {
            *slot = Some(Pass::new(widths, rows));
        }
        let Some(pass) = slot.as_mut() else {
            return Err(misfit("no buffers"));
        };
        pass.x.as_mut_slice().copy_from_slice(input);
        let last = layers.len() - 1;
        for (l, layer) in layers.iter().enumerate() {
            let w = f32s(&layer.weight.value).ok_or_else(|| misfit("a weight off the CPU"))?;
            let b = f32s(&layer.bias.value).ok_or_else(|| misfit("a bias off the CPU"))?;
            let x = if l == 0 {
                pass.x.as_slice()
            } else {
                pass.h[l - 1].as_slice()
            };
            blas.linear(x, w, b, pass.z[l].as_mut_slice(), rows);
            if l == last {
                break;
            }
            let (z, h) = (pass.z[l].as_slice(), pass.h[l].as_mut_slice());
            match &layer.norm {
                Some((gain, shift)) => {
                    let g = f32s(&gain.value).ok_or_else(|| misfit("a norm off the CPU"))?;
                    let s = f32s(&shift.value).ok_or_else(|| misfit("a norm off the CPU"))?;
                    let (xhat, rstd) = (pass.xhat[l].as_mut_slice(), &mut pass.rstd[l]);
                    layer_norm_relu(z, widths[l + 1], (g, s), xhat, rstd, h);
                }
                None => {
                    h.copy_from_slice(z);
                    relu(h);
                }
            }
        }
        Ok(())
    }

    /// The greedy action of each of `n` observations (`rows`) into `actions`.
    pub fn greedy_actions(&mut self, rows: &[f32], n: usize, actions: &mut Vec<usize>) -> Result<()> {
        actions.clear();
        if n == 0 {
            return Ok(());
        }
        Self::forward(self.blas, &self.layers, &self.widths, &mut self.acting, rows, n)?;
        let a = self.n_actions();
        if let Some(pass) = &self.acting {
            actions.extend(
                pass.z[pass.z.len() - 1]
                    .as_slice()
                    .chunks_exact(a)
                    .map(first_argmax),
            );
        }
        Ok(())
    }

    /// max_a Q(s, a) of each of the `n` observations in `rows`.
    pub fn max_q(&mut self, rows: &[f32], n: usize) -> Result<Vec<f32>> {
        if n == 0 {
            return Ok(Vec::new());
        }
        Self::forward(
            self.blas,
            &self.layers,
            &self.widths,
            &mut self.bootstrap,
            rows,
            n,
        )?;
        let a = self.n_actions();
        let q = self
            .bootstrap
            .as_ref()
            .map_or(&[][..], |p| p.z[p.z.len() - 1].as_slice());
        Ok(q.chunks_exact(a)
            .map(|row| row.iter().copied().fold(f32::NEG_INFINITY, f32::max))
            .collect())
    }

    /// The gradient of the minibatch's mean `loss(Q(s, a), G)` into the
    /// optimiser's buffer, from `obs` (`rows` rows), `actions` and
    /// `returns`. Returns the loss and the mean Q(s, a).
    pub fn gradient(
        &mut self,
        obs: &[f32],
        actions: &[i64],
        returns: &[f32],
        loss: Loss,
    ) -> Result<(f64, f64)> {
        let b = returns.len();
        let a = self.n_actions();
        if actions.len() != b || actions.iter().any(|&x| x < 0 || x as usize >= a) {
            return Err(misfit("actions outside the net's"));
        }
        Self::forward(self.blas, &self.layers, &self.widths, &mut self.train, obs, b)?;
        let Some(pass) = self.train.as_ref() else {
            return Err(misfit("no buffers"));
        };
        let widest = self.widths.iter().copied().max().unwrap_or(0);
        if self.dz.len() < b * widest {
            (self.dz, self.dh) = (Aligned::zeros(b * widest), Aligned::zeros(b * widest));
        }
        let q = pass.z[pass.z.len() - 1].as_slice();
        let dq = &mut self.dz.as_mut_slice()[..b * a];
        let (total, q_sum) = loss_rows(q, actions, returns, loss, dq);
        let (blas, widths) = (self.blas, &self.widths);
        for l in (0..self.layers.len()).rev() {
            let layer = &self.layers[l];
            let (fan_in, fan_out) = (widths[l], widths[l + 1]);
            let h = if l == 0 {
                pass.x.as_slice()
            } else {
                pass.h[l - 1].as_slice()
            };
            let dz = &self.dz.as_slice()[..b * fan_out];
            // SAFETY: the gradient views are disjoint slices of the
            // optimiser's gradient buffer, written by nothing else during
            // this update.
            let (gw, gb) = unsafe {
                (
                    f32s_mut(&layer.weight.grad).ok_or_else(|| misfit("a gradient off the CPU"))?,
                    f32s_mut(&layer.bias.grad).ok_or_else(|| misfit("a gradient off the CPU"))?,
                )
            };
            blas.weight_gradient(dz, &h[..b * fan_in], gw, b);
            column_sums(dz, b, gb);
            if l == 0 {
                break;
            }
            let w = f32s(&layer.weight.value).ok_or_else(|| misfit("a weight off the CPU"))?;
            let dh = &mut self.dh.as_mut_slice()[..b * fan_in];
            blas.input_gradient(dz, w, dh, b);
            let below = &self.layers[l - 1];
            match &below.norm {
                Some((gain, shift)) => {
                    let g = f32s(&gain.value).ok_or_else(|| misfit("a norm off the CPU"))?;
                    // SAFETY: as above.
                    let (dg, ds) = unsafe {
                        (
                            f32s_mut(&gain.grad).ok_or_else(|| misfit("a gradient off the CPU"))?,
                            f32s_mut(&shift.grad).ok_or_else(|| misfit("a gradient off the CPU"))?,
                        )
                    };
                    let kept = (
                        pass.h[l - 1].as_slice(),
                        pass.xhat[l - 1].as_slice(),
                        &pass.rstd[l - 1][..],
                    );
                    layer_norm_relu_backward(dh, kept, g, fan_in, (dg, ds));
                }
                None => {
                    for (d, &v) in dh.iter_mut().zip(pass.h[l - 1].as_slice()) {
                        *d = if v <= 0.0 { 0.0 } else { *d };
                    }
                }
            }
            std::mem::swap(&mut self.dz, &mut self.dh);
        }
        Ok((total / b as f64, q_sum / b as f64))
    }
}

/// Per row r, the loss of Q(s_r, a_r) (in `q`, `[B · n]` row-major)
/// against the return G_r, its ∂loss/∂Q into `dq` (zero but at the
/// action taken); returns the sum of the losses and of Q(s, a).
fn loss_rows(q: &[f32], actions: &[i64], returns: &[f32], loss: Loss, dq: &mut [f32]) -> (f64, f64) {
    let (b, a) = (returns.len(), dq.len() / returns.len().max(1));
    dq.fill(0.0);
    let (mut total, mut q_sum) = (0f64, 0f64);
    for r in 0..b {
        let k = r * a + actions[r] as usize;
        let diff = q[k] - returns[r];
        dq[k] = row_gradient(loss, diff, b, 1.0);
        let d = f64::from(diff);
        total += match loss {
            Loss::Mse => d * d,
            Loss::Huber if d.abs() <= 1.0 => 0.5 * d * d,
            Loss::Huber => d.abs() - 0.5,
        };
        q_sum += f64::from(q[k]);
    }
    (total, q_sum)
}

#[cfg(test)]
mod tests {
    use tch::nn;

    use super::*;
    use crate::config::WeightInit;
    use crate::model::layered::{Heads, LayeredNet};
    use crate::model::{Architecture, InitRng};
    use crate::optim::Optimizer;

    fn values(t: &Tensor) -> Vec<f32> {
        let t = t.contiguous().view([-1]);
        let n = t.numel();
        let mut out = vec![0f32; n];
        t.copy_data(&mut out, n);
        out
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-4 + 1e-4 * y.abs(),
                "{what}[{i}]: {x} against {y}"
            );
        }
    }

    /// A LayerNorm MLP as autograd sees it and as this path does, on the
    /// same weights: the same Q-values and greedy actions, the same
    /// loss, and the same gradient of every weight, bias, gain and shift
    /// (to 1e-4: the two sum in other orders). The gains and shifts are
    /// moved off 1 and 0 first, so their gradients are tested where it counts.
    #[test]
    fn the_loops_agree_with_autograd_on_a_layer_norm_mlp() {
        for norm in [true, false] {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let arch = Architecture::Mlp {
                obs_dim: 6,
                hidden: vec![12, 10],
                init: WeightInit::Orthogonal,
            };
            let heads = Heads {
                layer_norm: norm,
                ..Heads::PLAIN
            };
            let mut rng = InitRng::new(3);
            let net = LayeredNet::new(&vs.root(), &arch, &heads, 3, &mut rng).expect("net");
            tch::no_grad(|| {
                for (name, t) in vs.variables() {
                    if name.contains("_norm") {
                        t.shallow_clone()
                            .copy_(&(rng.uniform_tensor(&t.size(), 0.5, tch::Device::Cpu).expect("u") + 1.0));
                    }
                }
            });
            let mut optimizer = Optimizer::new(
                crate::config::OptimizerKind::Radam,
                1e-3,
                vs.variables().into_iter().collect(),
            );
            let mut direct = NormMlp::new(&vs.variables(), |n| optimizer.grad_of(n)).expect("direct");
            let b = 9;
            let obs: Vec<f32> = (0..b * 6).map(|_| rng.uniform(-2.0, 2.0)).collect();
            let actions: Vec<i64> = (0..b as i64).map(|i| i % 3).collect();
            let returns: Vec<f32> = (0..b).map(|_| rng.uniform(-1.0, 3.0)).collect();
            let x = Tensor::from_slice(&obs).view([b as i64, 6]);
            let q_autograd = net.q_values(&x, false);
            let mut greedy = Vec::new();
            direct.greedy_actions(&obs, b, &mut greedy).expect("act");
            let q_all = values(&q_autograd);
            let want: Vec<usize> = q_all.chunks_exact(3).map(first_argmax).collect();
            assert_eq!(greedy, want, "norm {norm}: greedy actions");
            let max_q: Vec<f32> = q_all
                .chunks_exact(3)
                .map(|r| r.iter().copied().fold(f32::MIN, f32::max))
                .collect();
            close(&direct.max_q(&obs, b).expect("max"), &max_q, "max Q");
            let (loss, _) = direct
                .gradient(&obs, &actions, &returns, Loss::Mse)
                .expect("gradient");
            let mine: HashMap<String, Vec<f32>> = vs
                .variables()
                .keys()
                .map(|n| (n.clone(), values(&optimizer.grad_of(n).expect("grad"))))
                .collect();
            let q = q_autograd
                .gather(1, &Tensor::from_slice(&actions).unsqueeze(1), false)
                .squeeze_dim(1);
            let autograd_loss = q.mse_loss(&Tensor::from_slice(&returns), tch::Reduction::Mean);
            assert!((autograd_loss.double_value(&[]) - loss).abs() < 1e-5, "loss");
            optimizer.backward(&autograd_loss);
            let names: Vec<String> = vs.variables().keys().cloned().collect();
            assert_eq!(names.len(), if norm { 10 } else { 6 });
            for name in names {
                close(
                    &mine[&name],
                    &values(&optimizer.grad_of(&name).expect("grad")),
                    &format!("norm {norm}: {name}"),
                );
            }
        }
    }
}
