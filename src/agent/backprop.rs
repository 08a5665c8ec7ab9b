//! The TD loss's gradient for an MLP Q-network, written out layer by layer
//! with libtorch matrix products instead of recorded by autograd.
//!
//! For nets this small (16-64-16 on a batch of 64) autograd's graph
//! recording and its per-node bookkeeping cost more than the arithmetic:
//! `cargo bench --bench hot_path` measured the whole Double DQN update at
//! 197 µs with autograd and 88 µs with this. The chain rule below is the
//! same mathematics in a dozen calls; the network, its variables and
//! their checkpoint names stay as `model::Mlp` builds them, the forward
//! pass is the network's own (`Mlp::forward_keeping`), and
//! `matches_autograd` below checks every gradient against autograd's.
//! [`Gradient`] is the one choice between this and autograd (conv nets);
//! a plain MLP on the CPU goes one step further, with no libtorch call at
//! all (`agent::direct`, the same bits).
//!
//! ```text
//! forward:   h_0 = s,  z_l = h_{l-1} W_lᵀ + b_l,  h_l = relu(z_l),  Q = z_L
//! backward:  dz_L = ∂loss/∂Q   (non-zero only at the actions taken; with
//!                               prioritised replay, times each row's weight)
//!            dW_l = dz_lᵀ h_{l-1},  db_l = Σ_batch dz_l,
//!            dz_{l-1} = (dz_l W_l) ⊙ [h_{l-1} > 0]
//! dueling:   Q = V + A − mean_a A:  dV = Σ_a dQ,  dA = dQ − mean_a dQ; each
//!            stream back to the shared layers' output h, where dh = dh_V + dh_A
//! ```

use tch::{Kind, Tensor};

use crate::config::Loss;
use crate::model::{Mlp, QNetwork};
use crate::optim::Optimizer;
use crate::replay::Batch;

/// How the TD loss's gradient reaches the optimiser's gradient buffer.
pub enum Gradient {
    /// An MLP: the chain rule below, in a dozen libtorch calls.
    WrittenOut(MlpGradient),
    /// Anything else (the conv nets): recorded by autograd.
    Autograd,
}

impl Gradient {
    /// Written out for an MLP whose every variable the optimiser holds, else autograd.
    pub fn for_network(net: &QNetwork, optimizer: &Optimizer) -> Self {
        net.as_mlp()
            .and_then(|mlp| MlpGradient::new(mlp, |name| optimizer.grad_of(name)))
            .map_or(Gradient::Autograd, Gradient::WrittenOut)
    }

    /// Q(s, a) for the batch (detached), after writing ∂loss/∂θ of
    /// `loss(Q(s, a), y)` into the optimiser's gradient buffer.
    pub fn q_and_gradient(
        &self,
        net: &QNetwork,
        batch: &Batch,
        y: &Tensor,
        loss: Loss,
        optimizer: &mut Optimizer,
    ) -> Tensor {
        match self {
            Gradient::WrittenOut(mlp) => {
                let (q_all, inputs) = mlp.forward(&batch.obs);
                let q = q_all.gather(1, &batch.actions, false).squeeze_dim(1);
                let mut dq = loss_gradient(loss, &(&q - y));
                if let Some(w) = &batch.weights {
                    dq *= w;
                }
                let dq = dq.unsqueeze(1);
                mlp.backward(&inputs, q_all.zeros_like().scatter_(1, &batch.actions, &dq));
                q
            }
            Gradient::Autograd => {
                let q = net
                    .forward(&batch.obs)
                    .gather(1, &batch.actions, false)
                    .squeeze_dim(1);
                optimizer.backward(&weighted_td_loss(loss, &q, y, batch.weights.as_ref()));
                q.detach()
            }
        }
    }
}

/// The mean TD loss of Q(s, a) against the targets y, both `[B]`.
pub fn td_loss(loss: Loss, q: &Tensor, y: &Tensor) -> Tensor {
    match loss {
        Loss::Mse => q.mse_loss(y, tch::Reduction::Mean),
        Loss::Huber => q.huber_loss(y, tch::Reduction::Mean, 1.0),
    }
}

/// As [`td_loss`], each row's loss times its importance weight when there
/// are weights (prioritised replay): mean_i w_i · loss(q_i, y_i).
pub fn weighted_td_loss(loss: Loss, q: &Tensor, y: &Tensor, weights: Option<&Tensor>) -> Tensor {
    let Some(w) = weights else {
        return td_loss(loss, q, y);
    };
    let each = match loss {
        Loss::Mse => q.mse_loss(y, tch::Reduction::None),
        Loss::Huber => q.huber_loss(y, tch::Reduction::None, 1.0),
    };
    (each * w).mean(Kind::Float)
}

/// One linear layer's weight `[out, in]` and bias `[out]`, and where its
/// gradients go.
struct Layer {
    weight: Tensor,
    grad_weight: Tensor,
    grad_bias: Tensor,
}

/// An MLP's layers, each paired with the gradient buffers the optimiser reads.
pub struct MlpGradient {
    mlp: Mlp,
    /// The shared layers (every layer without dueling streams).
    layers: Vec<Layer>,
    /// The dueling streams' layers (value, advantage).
    streams: Option<(Vec<Layer>, Vec<Layer>)>,
}

/// `layers` (named `{prefix}layer{first}`, `{prefix}layer{first + 1}`, …)
/// paired with their gradient buffers from `grad_of`.
fn paired(
    layers: &[tch::nn::Linear],
    prefix: &str,
    first: usize,
    grad_of: &impl Fn(&str) -> Option<Tensor>,
) -> Option<Vec<Layer>> {
    layers
        .iter()
        .enumerate()
        .map(|(i, layer)| {
            layer.bs.as_ref()?;
            let name = format!("{prefix}layer{}", first + i);
            Some(Layer {
                weight: layer.ws.shallow_clone(),
                grad_weight: grad_of(&format!("{name}.weight"))?,
                grad_bias: grad_of(&format!("{name}.bias"))?,
            })
        })
        .collect()
}

/// Writes dW and db of `layers` from `dz` (∂loss/∂ of the last layer's
/// output) and `inputs` (each layer's input), and returns ∂loss/∂ of the
/// first layer's input when `input_gradient` (else `None`).
fn chain_backward(layers: &[Layer], inputs: &[Tensor], dz: Tensor, input_gradient: bool) -> Option<Tensor> {
    let mut dz = dz;
    for (l, layer) in layers.iter().enumerate().rev() {
        let h = &inputs[l];
        let _ = dz.tr().mm_out(&layer.grad_weight, h);
        let _ = dz.sum_intlist_out(&layer.grad_bias, [0i64].as_slice(), false, Kind::Float);
        if l > 0 {
            // h = relu(z) > 0 exactly where z > 0.
            dz = h.threshold_backward(&dz.mm(&layer.weight), 0.0);
        } else if input_gradient {
            return Some(dz.mm(&layer.weight));
        }
    }
    None
}

impl MlpGradient {
    /// The layers of `mlp` (`layer0`, `layer1`, …, and a dueling net's
    /// `value.layer…` and `advantage.layer…`), with gradient buffers from
    /// `grad_of` (a variable's name to a tensor of its shape that the
    /// optimiser steps from). `None` where a layer has no bias or no buffer.
    pub fn new(mlp: &Mlp, grad_of: impl Fn(&str) -> Option<Tensor>) -> Option<Self> {
        let layers = paired(mlp.layers(), "", 0, &grad_of)?;
        let shared = layers.len();
        let streams = match mlp.streams() {
            Some((value, advantage)) => Some((
                paired(value, "value.", shared, &grad_of)?,
                paired(advantage, "advantage.", shared, &grad_of)?,
            )),
            None => None,
        };
        (!layers.is_empty() || streams.is_some()).then(|| Self {
            mlp: mlp.shallow_clone(),
            layers,
            streams,
        })
    }

    /// Q-values of `obs` and the input of every layer (`h_0 … h_{L-1}`),
    /// which the backward pass needs: the network's own forward.
    pub fn forward(&self, obs: &Tensor) -> (Tensor, Vec<Tensor>) {
        tch::no_grad(|| {
            let mut inputs = Vec::with_capacity(self.layers.len());
            let q = self.mlp.forward_keeping(obs, Some(&mut inputs));
            (q, inputs)
        })
    }

    /// Writes ∂loss/∂θ for every layer into its gradient buffers, given
    /// `inputs` from [`MlpGradient::forward`] and `dq` = ∂loss/∂Q, `[B, n_actions]`.
    pub fn backward(&self, inputs: &[Tensor], dq: Tensor) {
        tch::no_grad(|| {
            let Some((value, advantage)) = &self.streams else {
                chain_backward(&self.layers, inputs, dq, false);
                return;
            };
            let (shared, v) = (self.layers.len(), value.len());
            let dv = dq.sum_dim_intlist(1, true, Kind::Float);
            let da = &dq - dq.mean_dim(1, true, Kind::Float);
            let trunk_out = shared > 0;
            let dh_v = chain_backward(value, &inputs[shared..shared + v], dv, trunk_out);
            let dh_a = chain_backward(advantage, &inputs[shared + v..], da, trunk_out);
            if let (Some(dh_v), Some(dh_a)) = (dh_v, dh_a) {
                // The streams' input is the last shared layer's ReLU output.
                let dz = inputs[shared].threshold_backward(&(dh_v + dh_a), 0.0);
                chain_backward(&self.layers, &inputs[..shared], dz, false);
            }
        })
    }
}

/// ∂loss/∂q for `diff` = q − y, `[B]`, of the mean loss over the batch:
/// MSE 2·diff/B; Huber (δ = 1) clamp(diff, −1, 1)/B.
pub fn loss_gradient(loss: Loss, diff: &Tensor) -> Tensor {
    loss_gradient_over(loss, diff, diff.size()[0])
}

/// As [`loss_gradient`] for the mean over `batch` values (a group's
/// `[K, B]` differences, each agent's loss its own batch's mean).
pub fn loss_gradient_over(loss: Loss, diff: &Tensor, batch: i64) -> Tensor {
    let b = batch as f64;
    match loss {
        Loss::Mse => diff * (2.0 / b),
        Loss::Huber => diff.clamp(-1.0, 1.0) * (1.0 / b),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
    use tch::Reduction;

    use crate::model::{InitRng, QNetwork};

    /// Gradients of `loss(Q(s)[a], y)` from autograd and from this module
    /// agree, for a plain and a dueling MLP, with and without importance weights.
    fn matches_autograd(loss: Loss, hidden: &[i64]) {
        for (dueling, weighted) in [(false, false), (true, false), (false, true), (true, true)] {
            matches_autograd_with(loss, hidden, dueling, weighted);
        }
    }

    fn matches_autograd_with(loss: Loss, hidden: &[i64], dueling: bool, weighted: bool) {
        let mut rng = InitRng::new(7);
        let arch = crate::model::Architecture::Mlp {
            obs_dim: 4,
            hidden: hidden.to_vec(),
            init: crate::config::WeightInit::Pytorch,
        };
        let heads = crate::model::Heads {
            dueling,
            ..crate::model::Heads::PLAIN
        };
        let net = QNetwork::build_with(&arch, &heads, 3, tch::Device::Cpu, &mut rng).expect("net");
        let obs = rng.uniform_tensor(&[8, 4], 2.0, tch::Device::Cpu).expect("obs");
        // Targets far enough away that Huber's clipped branch is taken too.
        let y = rng.uniform_tensor(&[8], 5.0, tch::Device::Cpu).expect("targets");
        let buffers: HashMap<String, Tensor> = net
            .vs
            .variables()
            .into_iter()
            .map(|(k, v)| (k, v.zeros_like()))
            .collect();
        let grad = MlpGradient::new(net.as_mlp().expect("an mlp"), |name| {
            buffers.get(name).map(Tensor::shallow_clone)
        })
        .expect("buffers for every layer");
        let actions = Tensor::from_slice(&[0i64, 1, 2, 0, 1, 2, 2, 1]).view([8, 1]);

        let weights = weighted.then(|| rng.uniform_tensor(&[8], 0.5, tch::Device::Cpu).expect("w") + 0.5);
        let q = net.forward(&obs).gather(1, &actions, false).squeeze_dim(1);
        let value = match (loss, &weights) {
            (Loss::Mse, None) => q.mse_loss(&y, Reduction::Mean),
            (Loss::Huber, None) => q.huber_loss(&y, Reduction::Mean, 1.0),
            (loss, Some(w)) => weighted_td_loss(loss, &q, &y, Some(w)),
        };
        let vars: Vec<(String, Tensor)> = net.vs.variables().into_iter().collect();
        let inputs: Vec<&Tensor> = vars.iter().map(|(_, v)| v).collect();
        let want = Tensor::run_backward(&[value], &inputs, false, false);

        let (q_all, saved) = grad.forward(&obs);
        assert!(
            q_all.allclose(&net.forward(&obs), 1e-6, 1e-6, false),
            "same forward"
        );
        let diff = q_all.gather(1, &actions, false).squeeze_dim(1) - &y;
        let mut dq = loss_gradient(loss, &diff);
        if let Some(w) = &weights {
            dq *= w;
        }
        let dq = q_all.zeros_like().scatter(1, &actions, &dq.unsqueeze(1));
        grad.backward(&saved, dq);
        for ((name, _), want) in vars.iter().zip(&want) {
            let got = &buffers[name];
            assert!(
                got.allclose(want, 1e-5, 1e-6, false),
                "{loss:?} {hidden:?} dueling {dueling} weighted {weighted} {name}: {got:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn mse_gradients_match_autograd() {
        matches_autograd(Loss::Mse, &[16, 64, 16]);
        matches_autograd(Loss::Mse, &[5]);
    }

    #[test]
    fn huber_gradients_match_autograd() {
        matches_autograd(Loss::Huber, &[16, 64, 16]);
        matches_autograd(Loss::Huber, &[256, 256]);
        matches_autograd(Loss::Huber, &[]);
    }

    #[test]
    fn mlps_are_written_out_and_conv_nets_use_autograd() {
        let mut rng = InitRng::new(0);
        let net = QNetwork::mlp(4, &[8], 2, &mut rng).expect("net");
        let all = |_: &str| Some(Tensor::zeros([1], (Kind::Float, tch::Device::Cpu)));
        let mlp = net.as_mlp().expect("an mlp");
        assert!(MlpGradient::new(mlp, all).is_some());
        assert!(
            MlpGradient::new(mlp, |_| None).is_none(),
            "no buffers, no gradient"
        );
        let opt = Optimizer::new(
            crate::config::OptimizerKind::Adam,
            1e-3,
            net.vs.variables().into_iter().collect(),
        );
        assert!(matches!(
            Gradient::for_network(&net, &opt),
            Gradient::WrittenOut(_)
        ));
        let arch = crate::model::Architecture::Conv {
            network: crate::config::Network::Cnn2013,
            stack: 2,
            height: 36,
            width: 36,
        };
        let conv = QNetwork::build(&arch, 2, tch::Device::Cpu, &mut rng).expect("conv");
        let opt = Optimizer::new(
            crate::config::OptimizerKind::Adam,
            1e-3,
            conv.vs.variables().into_iter().collect(),
        );
        assert!(matches!(Gradient::for_network(&conv, &opt), Gradient::Autograd));
    }
}
