//! DQN and Double DQN: the TD target, the gradient step and the target-network
//! sync, in the order the papers write them.
//!
//! ```text
//! DQN:         y = r + γ (1 − terminated) · max_a' Q_target(s', a')
//! Double DQN:  y = r + γ (1 − terminated) · Q_target(s', argmax_a Q_online(s', a))
//! loss = MSE or Huber(Q_online(s, a), y);  θ ← optimiser step
//! target sync: θ' ← τ θ + (1 − τ) θ'   (τ = 1 is a hard copy)
//! ```
//!
//! Only `terminated` zeroes the bootstrap: a transition cut by the time limit
//! still bootstraps from s'. With n-step returns (`replay::n_step`) r is the
//! window's discounted sum and γ becomes γ^m, row by row.
//!
//! An MLP's gradient is written out, a conv net's comes from autograd
//! (`agent::backprop::Gradient`); both land in the optimiser's flat
//! gradient buffer. On the CPU an MLP's per-row steps (the target, Q(s, a),
//! ∂loss/∂Q) are plain loops (`agent::rows`) instead of small tensor calls. A C51 head (`distributional = true`) learns by the
//! cross-entropy to its projected target (`agent::distributional`), through
//! autograd, with Double DQN's choice of a' under `ddqn` and `rainbow`.
//! Noisy layers draw new noise for every update (online and target nets
//! apart) and for every acting step; within an update the online net's one
//! draw serves both Q(s, a) and Double DQN's choice of a′ (the NoisyNet
//! paper draws a third sample for the latter).

use std::collections::HashMap;

use tch::{Kind, Tensor, nn};

use crate::agent::backprop::{Gradient, td_loss};
use crate::agent::direct::DirectUpdate;
use crate::agent::distributional;
use crate::agent::rows::{self, Rows};
use crate::checkpoint;
use crate::config::{Config, Loss};
use crate::model::layered::LayeredNet;
use crate::model::{InitRng, NoiseRng, QNetwork};
use crate::optim::Optimizer;
use crate::replay::Batch;

/// y = r + γ (1 − terminated) · next_value, all shaped `[B]`.
pub fn bootstrap(rewards: &Tensor, terminated: &Tensor, gamma: f64, next_value: &Tensor) -> Tensor {
    rewards + (1.0 - terminated) * next_value * gamma
}

/// The bootstrap's discount per row, (1 − terminated) · γ^m: `[B]`.
fn row_discounts(batch: &Batch, gamma: f64) -> Tensor {
    let alive = 1.0 - &batch.terminated;
    match &batch.discounts {
        Some(d) => alive * d,
        None => alive * gamma,
    }
}

/// DQN's value of s′: the target net both picks and values a′, `[B]`.
pub fn dqn_next_value(next_q_target: &Tensor) -> Tensor {
    next_q_target.max_dim(1, false).0
}

/// Double DQN's value of s′: the online net picks a′, the target net values it.
pub fn double_dqn_next_value(next_q_target: &Tensor, next_q_online: &Tensor) -> Tensor {
    let next_action = next_q_online.argmax(1, true);
    next_q_target.gather(1, &next_action, false).squeeze_dim(1)
}

/// DQN's target: the target net both picks and values the next action.
pub fn dqn_target(rewards: &Tensor, terminated: &Tensor, gamma: f64, next_q_target: &Tensor) -> Tensor {
    bootstrap(rewards, terminated, gamma, &dqn_next_value(next_q_target))
}

/// Double DQN's target: the online net picks the next action, the target net values it.
pub fn double_dqn_target(
    rewards: &Tensor,
    terminated: &Tensor,
    gamma: f64,
    next_q_target: &Tensor,
    next_q_online: &Tensor,
) -> Tensor {
    bootstrap(
        rewards,
        terminated,
        gamma,
        &double_dqn_next_value(next_q_target, next_q_online),
    )
}

/// θ' ← τ θ + (1 − τ) θ' for every pair, in place and without gradients.
/// τ = 1 copies exactly.
pub fn polyak_update(pairs: &[(Tensor, Tensor)], tau: f64) {
    tch::no_grad(|| {
        for (online, target) in pairs {
            let mut target = target.shallow_clone();
            if tau >= 1.0 {
                target.copy_(online);
            } else {
                let _ = target.g_mul_scalar_(1.0 - tau).g_add_(&(online * tau));
            }
        }
    });
}

/// What one gradient step saw, before the step: Q(s, a) and the targets
/// (or, for C51, each row's cross-entropy). The logged scalars are computed
/// from them only when asked for, so a step that is not logged pays
/// nothing for them.
pub struct UpdateStats {
    q: Tensor,
    seen: Seen,
    weights: Option<Tensor>,
}

enum Seen {
    Scalar { target: Tensor, loss: Loss },
    Distributional { cross_entropy: Tensor },
}

impl UpdateStats {
    /// What a step on Q(s, a) = `q` towards `target` under `loss` saw.
    pub fn new(q: Tensor, target: Tensor, loss: Loss) -> Self {
        Self {
            q,
            seen: Seen::Scalar { target, loss },
            weights: None,
        }
    }

    /// Another handle on the same tensors.
    pub fn shallow_clone(&self) -> Self {
        Self {
            q: self.q.shallow_clone(),
            seen: match &self.seen {
                Seen::Scalar { target, loss } => Seen::Scalar {
                    target: target.shallow_clone(),
                    loss: *loss,
                },
                Seen::Distributional { cross_entropy } => Seen::Distributional {
                    cross_entropy: cross_entropy.shallow_clone(),
                },
            },
            weights: self.weights.as_ref().map(Tensor::shallow_clone),
        }
    }

    /// The batch's mean TD loss (C51: the mean cross-entropy), unweighted.
    pub fn td_loss(&self) -> f64 {
        match &self.seen {
            Seen::Scalar { target, loss } => td_loss(*loss, &self.q, target).double_value(&[]),
            Seen::Distributional { cross_entropy } => cross_entropy.mean(Kind::Float).double_value(&[]),
        }
    }

    /// The batch's mean Q(s, a).
    pub fn q_mean(&self) -> f64 {
        self.q.mean(Kind::Float).double_value(&[])
    }

    /// Each row's error, the priority it goes back into the replay with:
    /// |Q(s, a) − y|, or C51's cross-entropy (as Rainbow).
    pub fn errors(&self) -> Vec<f32> {
        let e = match &self.seen {
            Seen::Scalar { target, .. } => (&self.q - target).abs(),
            Seen::Distributional { cross_entropy } => cross_entropy.shallow_clone(),
        };
        Vec::<f32>::try_from(e.to_device(tch::Device::Cpu)).unwrap_or_default()
    }

    /// The batch's mean importance weight (prioritised replay only).
    pub fn mean_weight(&self) -> Option<f64> {
        self.weights
            .as_ref()
            .map(|w| w.mean(Kind::Float).double_value(&[]))
    }
}

/// The online and target Q-networks with their optimiser.
pub struct DqnAgent {
    pub online: QNetwork,
    pub target: QNetwork,
    optimizer: Optimizer,
    /// How ∂loss/∂θ is computed: written out for an MLP, autograd for a conv net.
    gradient: Gradient,
    /// A plain MLP's gradient on the CPU without libtorch calls (`agent::direct`).
    direct: Option<DirectUpdate>,
    /// (online, target) variables paired by name, for the target sync.
    pairs: Vec<(Tensor, Tensor)>,
    /// Double DQN's target (the online net picks a'), else DQN's.
    double: bool,
    gamma: f64,
    loss: Loss,
    max_grad_norm: f64,
    /// The noisy layers' noise (unused without them).
    noise: NoiseRng,
    noisy: bool,
}

impl DqnAgent {
    /// Fresh networks (the online net drawn from `rng`, the target a copy
    /// of it) and optimiser, on `device`.
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        n_actions: usize,
        device: tch::Device,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let online = QNetwork::from_config(cfg, obs_dim, n_actions, device, rng)?;
        let mut target = QNetwork::from_config(cfg, obs_dim, n_actions, device, rng)?;
        target.vs.copy(&online.vs)?;
        target.vs.freeze();
        let optimizer = Optimizer::new(
            cfg.dqn.optimizer,
            cfg.common.learning_rate,
            online.vs.variables().into_iter().collect(),
        );
        let pairs = pair_by_name(&online.vs, &target.vs);
        let gradient = Gradient::for_network(&online, &optimizer);
        let direct = direct_update(&online, &target, &optimizer);
        Ok(Self {
            online,
            target,
            optimizer,
            gradient,
            direct,
            pairs,
            double: cfg.common.algo.is_double(),
            gamma: cfg.common.gamma,
            loss: cfg.dqn.loss,
            max_grad_norm: cfg.dqn.max_grad_norm,
            noise: NoiseRng::new(cfg.common.seed),
            noisy: cfg.rainbow.noisy,
        })
    }

    /// A new noise stream (a resumed run's, so that it does not replay the
    /// noise the interrupted run drew).
    pub fn reseed_noise(&mut self, seed: u64) {
        self.noise = NoiseRng::new(seed);
    }

    /// New noise for the online net's noisy layers (before an acting step).
    pub fn resample_acting_noise(&mut self) {
        if self.noisy {
            self.online.resample_noise(&mut self.noise);
        }
    }

    /// The TD target for a batch under this agent's algorithm.
    pub fn td_target(&self, batch: &Batch) -> Tensor {
        tch::no_grad(|| {
            let next_q_target = self.target.forward(&batch.next_obs);
            let next_value = if self.double {
                double_dqn_next_value(&next_q_target, &self.online.forward(&batch.next_obs))
            } else {
                dqn_next_value(&next_q_target)
            };
            match &batch.discounts {
                None => bootstrap(&batch.rewards, &batch.terminated, self.gamma, &next_value),
                Some(_) => &batch.rewards + row_discounts(batch, self.gamma) * next_value,
            }
        })
    }

    /// One gradient step on a batch (moved to the networks' device first):
    /// the target y, then Q(s, a) and the gradient of loss(Q(s, a), y),
    /// then the optimiser's step.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let moved;
        let device = self.online.vs.device();
        let batch = if device == tch::Device::Cpu {
            batch
        } else {
            moved = batch.to_device(device);
            &moved
        };
        if self.noisy {
            self.online.resample_noise(&mut self.noise);
            self.target.resample_noise(&mut self.noise);
        }
        if let (Some(online), Some(target)) = (self.online.as_layered(), self.target.as_layered())
            && online.atoms() > 1
        {
            let chooser = if self.double { &self.online } else { &self.target };
            let stats = c51_gradient(online, target, chooser, batch, self.gamma, &mut self.optimizer);
            self.optimizer.step(self.max_grad_norm);
            return stats;
        }
        if let Some(stats) = self.update_mlp_on_cpu(batch) {
            self.optimizer.step(self.max_grad_norm);
            return stats;
        }
        let target = self.td_target(batch);
        let q = self
            .gradient
            .q_and_gradient(&self.online, batch, &target, self.loss, &mut self.optimizer);
        self.optimizer.step(self.max_grad_norm);
        UpdateStats {
            q,
            seen: Seen::Scalar {
                target,
                loss: self.loss,
            },
            weights: batch.weights.as_ref().map(Tensor::shallow_clone),
        }
    }

    /// The update's gradient for an MLP on the CPU with the fewest
    /// libtorch calls (`None`, nothing done, for anything else): a plain
    /// MLP's takes none at all where `agent::direct` applies; otherwise one
    /// forward of s and s′ together through the online net (`[2B, obs]`:
    /// one pass over its weights where Double DQN needs both), one of s′
    /// through the target net, the per-row arithmetic in plain loops
    /// (`agent::rows`), the written-out backward. The same arithmetic as
    /// the tensor path below (its matrix products on 2B rows instead of
    /// twice B may round differently on some CPU; on this one they do not).
    fn update_mlp_on_cpu(&mut self, batch: &Batch) -> Option<UpdateStats> {
        let Gradient::WrittenOut(mlp) = &self.gradient else {
            return None;
        };
        if self.online.vs.device() != tch::Device::Cpu {
            return None;
        }
        let rows = Rows::of(batch)?;
        if let Some(direct) = &mut self.direct
            && let Some((q, y)) = direct.gradient(batch, &rows, self.double, self.gamma, self.loss)
        {
            return Some(UpdateStats {
                q: Tensor::from_slice(&q),
                seen: Seen::Scalar {
                    target: Tensor::from_slice(&y),
                    loss: self.loss,
                },
                weights: batch.weights.as_ref().map(Tensor::shallow_clone),
            });
        }
        let b = rows.len() as i64;
        if batch.obs.size().first() != Some(&b) || batch.next_obs.size().first() != Some(&b) {
            return None;
        }
        // The target net first: the online net's weights are then the
        // freshest in cache for its forward, backward and optimiser step.
        let next_q_target = tch::no_grad(|| self.target.forward(&batch.next_obs));
        let n = match next_q_target.size()[..] {
            [r, n] if r == b && n > 0 && rows.actions_below(n as usize) => n as usize,
            _ => return None,
        };
        let next_q_target = rows::host_f32(&next_q_target)?;
        let (q_all, inputs, next_q_online) = if self.double {
            let (q_both, inputs) = mlp.forward(&Tensor::cat(&[&batch.obs, &batch.next_obs], 0));
            let mut q_all = rows::host_f32(&q_both)?;
            // The rows of s: views of the first B rows of each layer's input.
            let inputs: Vec<Tensor> = inputs.iter().map(|h| h.narrow(0, 0, b)).collect();
            let next_q_online = q_all.split_off(q_all.len() / 2);
            (q_all, inputs, Some(next_q_online))
        } else {
            let (q_all, inputs) = mlp.forward(&batch.obs);
            (rows::host_f32(&q_all)?, inputs, None)
        };
        let y = rows.targets(&next_q_target, next_q_online.as_deref(), n, self.gamma);
        let (q, dq) = rows.q_and_gradient(&q_all, &y, n, self.loss);
        mlp.backward(&inputs, Tensor::from_slice(&dq).view([b, n as i64]));
        Some(UpdateStats {
            q: Tensor::from_slice(&q),
            seen: Seen::Scalar {
                target: Tensor::from_slice(&y),
                loss: self.loss,
            },
            weights: batch.weights.as_ref().map(Tensor::shallow_clone),
        })
    }

    /// Moves the online weights, their gradient buffer and the optimiser's
    /// moments into `online` (with `grad`, `m`, `v`) and the target weights
    /// into `target`: views of `parameter_count()` values each, one agent's
    /// slices of a group's buffers. Values are kept; this agent then reads
    /// and updates its weights there.
    pub fn rebase(&mut self, online: Tensor, grad: Tensor, m: Tensor, v: Tensor, target: Tensor) {
        let layout = self.optimizer.layout();
        self.optimizer.rebase(online, grad, m, v);
        let vars = self.target.vs.variables();
        tch::no_grad(|| {
            for (name, offset, shape) in &layout {
                if let Some(var) = vars.get(name) {
                    let n: i64 = shape.iter().product();
                    let slot = target.narrow(0, *offset, n).view(shape.as_slice());
                    slot.shallow_clone().copy_(var);
                    var.shallow_clone().set_data(&slot);
                }
            }
        });
        self.gradient = Gradient::for_network(&self.online, &self.optimizer);
        self.direct = direct_update(&self.online, &self.target, &self.optimizer);
    }

    /// True when [`DqnAgent::update`] takes the libtorch-free CPU path
    /// (`agent::direct`): a plain MLP on a libtorch with a BLAS to call.
    pub fn updates_directly(&self) -> bool {
        self.direct.is_some()
    }

    /// Makes [`DqnAgent::update`] take the libtorch path even where the
    /// direct one applies (for comparisons: tests and benchmarks), until
    /// the next [`DqnAgent::rebase`], which sets the path up afresh.
    pub fn use_libtorch_update(&mut self) {
        self.direct = None;
    }

    /// Values in the online network (and in each buffer `rebase` takes).
    pub fn parameter_count(&self) -> i64 {
        self.optimizer.len()
    }

    /// (name, offset, shape) of each online parameter in those buffers.
    pub fn layout(&self) -> Vec<(String, i64, Vec<i64>)> {
        self.optimizer.layout()
    }

    /// The optimiser's step from the gradient already in its buffer (for a
    /// group that computed it for all its agents at once).
    pub fn step_from_gradient(&mut self) {
        self.optimizer.step(self.max_grad_norm);
    }

    /// The loss, discount and target rule, for computing updates elsewhere.
    pub fn rule(&self) -> (Loss, f64, bool) {
        (self.loss, self.gamma, self.double)
    }

    /// Moves the target network towards the online one by `tau` (1: copy).
    pub fn sync_target(&mut self, tau: f64) {
        polyak_update(&self.pairs, tau);
    }

    /// Everything a resumed run needs: online and target weights and the
    /// optimiser's state, as named tensors.
    pub fn training_state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (prefix, vs) in [("online", &self.online.vs), ("target", &self.target.vs)] {
            for (name, t) in vs.variables() {
                out.push((format!("{prefix}.{name}"), t));
            }
        }
        out.extend(self.optimizer.state());
        out
    }

    /// Restores what [`DqnAgent::training_state`] wrote (read from `path`);
    /// names the first missing or mis-shaped tensor.
    pub fn load_training_state(
        &mut self,
        named: &HashMap<String, Tensor>,
        path: &std::path::Path,
        network: &str,
    ) -> crate::Result<()> {
        checkpoint::load_into(&self.online.vs, named, "online.", path, network)?;
        checkpoint::load_into(&self.target.vs, named, "target.", path, network)?;
        self.optimizer
            .load_state(named)
            .map_err(|m| crate::Error::Input(format!("checkpoint {}: {m}", path.display())))
    }
}

/// The libtorch-free CPU gradient of a plain MLP, where it applies.
fn direct_update(online: &QNetwork, target: &QNetwork, optimizer: &Optimizer) -> Option<DirectUpdate> {
    DirectUpdate::new(online.as_mlp()?, target.as_mlp()?, |name| optimizer.grad_of(name))
}

/// C51's gradient into `optimizer`'s buffer: the cross-entropy of
/// log p(s, a) to the projected target, weighted per row under prioritised
/// replay, through autograd. The target is the target net's distribution at
/// a′ (picked by `chooser`'s Q: the online net under Double DQN) through
/// y = r + γ^m (1 − terminated) z.
fn c51_gradient(
    online: &LayeredNet,
    target: &LayeredNet,
    chooser: &QNetwork,
    batch: &Batch,
    gamma: f64,
    optimizer: &mut Optimizer,
) -> UpdateStats {
    let atoms = online.atoms();
    let at = |actions: &Tensor| actions.unsqueeze(2).expand([-1, 1, atoms], false);
    let projected = tch::no_grad(|| {
        let next_action = chooser.forward(&batch.next_obs).argmax(1, true);
        let next_log_probs = target.log_probs(&batch.next_obs, true);
        let next_probs = next_log_probs
            .gather(1, &at(&next_action), false)
            .squeeze_dim(1)
            .exp();
        distributional::project(
            &next_probs,
            &batch.rewards,
            &row_discounts(batch, gamma),
            target.support(),
        )
    });
    let chosen = online
        .log_probs(&batch.obs, true)
        .gather(1, &at(&batch.actions), false)
        .squeeze_dim(1);
    let cross_entropy = distributional::cross_entropy(&projected, &chosen);
    let loss = match &batch.weights {
        Some(w) => (&cross_entropy * w).mean(Kind::Float),
        None => cross_entropy.mean(Kind::Float),
    };
    optimizer.backward(&loss);
    let q = tch::no_grad(|| (chosen.exp() * online.support()).sum_dim_intlist(1, false, Kind::Float));
    UpdateStats {
        q,
        seen: Seen::Distributional {
            cross_entropy: cross_entropy.detach(),
        },
        weights: batch.weights.as_ref().map(Tensor::shallow_clone),
    }
}

fn pair_by_name(online: &nn::VarStore, target: &nn::VarStore) -> Vec<(Tensor, Tensor)> {
    let online = online.variables();
    let mut target: Vec<(String, Tensor)> = target.variables().into_iter().collect();
    target.sort_by(|a, b| a.0.cmp(&b.0));
    target
        .into_iter()
        .filter_map(|(name, t)| online.get(&name).map(|o| (o.shallow_clone(), t)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;

    fn t1(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }
    fn t2(v: &[f32], cols: i64) -> Tensor {
        Tensor::from_slice(v).view([-1, cols])
    }
    fn vec(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t).unwrap_or_default()
    }

    #[test]
    fn dqn_and_ddqn_targets_differ_where_the_online_net_disagrees() {
        let rewards = t1(&[1.0, 1.0]);
        let terminated = t1(&[0.0, 0.0]);
        // Row 0: the online net prefers action 0, the target net values action 1 higher.
        // Row 1: both prefer action 1.
        let next_q_target = t2(&[2.0, 5.0, 1.0, 3.0], 2);
        let next_q_online = t2(&[9.0, 0.0, 0.0, 9.0], 2);
        let dqn = vec(&dqn_target(&rewards, &terminated, 0.5, &next_q_target));
        let ddqn = vec(&double_dqn_target(
            &rewards,
            &terminated,
            0.5,
            &next_q_target,
            &next_q_online,
        ));
        assert_eq!(dqn, vec![1.0 + 0.5 * 5.0, 1.0 + 0.5 * 3.0]);
        assert_eq!(ddqn, vec![1.0 + 0.5 * 2.0, 1.0 + 0.5 * 3.0]);
    }

    #[test]
    fn terminated_zeroes_the_bootstrap_and_truncated_does_not() {
        // The buffer stores `terminated` only: a truncated transition arrives as 0.
        let rewards = t1(&[1.0, 1.0]);
        let terminated = t1(&[1.0, 0.0]); // row 0 terminated, row 1 truncated
        let next_q = t2(&[4.0, 4.0, 4.0, 4.0], 2);
        let y = vec(&dqn_target(&rewards, &terminated, 0.9, &next_q));
        assert_eq!(y[0], 1.0);
        assert!((y[1] - (1.0 + 0.9 * 4.0)).abs() < 1e-6);
        let y = vec(&double_dqn_target(&rewards, &terminated, 0.9, &next_q, &next_q));
        assert_eq!(y[0], 1.0);
        assert!((y[1] - (1.0 + 0.9 * 4.0)).abs() < 1e-6);
    }

    fn agent(tau: f64) -> DqnAgent {
        let mut cfg = Config::default();
        cfg.dqn.tau = tau;
        DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent")
    }

    fn perturb(agent: &DqnAgent) {
        tch::no_grad(|| {
            for (_, mut v) in agent.online.vs.variables() {
                let _ = v.g_add_scalar_(0.25);
            }
        });
    }

    fn same_weights(a: &nn::VarStore, b: &nn::VarStore) -> bool {
        let b = b.variables();
        a.variables()
            .iter()
            .all(|(k, v)| b.get(k).is_some_and(|w| v.equal(w)))
    }

    #[test]
    fn soft_update_with_tau_one_equals_a_hard_copy() {
        let mut soft = agent(1.0);
        perturb(&soft);
        assert!(!same_weights(&soft.online.vs, &soft.target.vs));
        soft.sync_target(1.0);
        assert!(same_weights(&soft.online.vs, &soft.target.vs));

        let mut hard = agent(1.0);
        perturb(&hard);
        hard.target.vs.copy(&hard.online.vs).ok();
        assert!(same_weights(&soft.target.vs, &hard.target.vs));
    }

    #[test]
    fn soft_update_moves_a_tau_fraction_of_the_way() {
        let mut a = agent(0.1);
        let before: Vec<(Tensor, Tensor)> = a.pairs.iter().map(|(o, t)| (o.copy(), t.copy())).collect();
        perturb(&a);
        a.sync_target(0.1);
        for ((o0, t0), (o1, t1)) in before.iter().zip(&a.pairs) {
            let want = o1 * 0.1 + t0 * 0.9;
            assert!(t1.allclose(&want, 1e-6, 1e-7, false));
            assert!(o1.allclose(&(o0 + 0.25), 1e-6, 1e-7, false));
        }
    }

    fn fixed_batch() -> Batch {
        Batch::new(
            t2(
                &[0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4, 0.5, 0.0, -0.5, 1.0],
                4,
            ),
            Tensor::from_slice(&[0i64, 1, 1]).view([3, 1]),
            t1(&[1.0, -1.0, 2.0]),
            t2(&[0.0, 0.1, 0.0, -0.1, 0.2, 0.2, 0.2, 0.2, -1.0, 0.5, 0.0, 0.3], 4),
            t1(&[1.0, 0.0, 0.0]),
        )
    }

    #[test]
    fn the_written_out_gradient_steps_as_autograd_does() {
        // The last case: a dueling net, n-step discounts and importance weights.
        for (algo, loss, max_grad_norm, extras) in [
            (Algo::Ddqn, Loss::Mse, 0.0, false),
            (Algo::Dqn, Loss::Huber, 0.5, false),
            (Algo::Ddqn, Loss::Huber, 0.0, true),
        ] {
            let mut cfg = Config::default();
            (cfg.common.algo, cfg.common.learning_rate) = (algo, 1e-2);
            (cfg.dqn.loss, cfg.dqn.max_grad_norm) = (loss, max_grad_norm);
            cfg.rainbow.dueling = extras;
            let build = || DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(5)).expect("agent");
            let (mut manual, mut autograd) = (build(), build());
            autograd.gradient = Gradient::Autograd;
            assert!(
                matches!(manual.gradient, Gradient::WrittenOut(_)),
                "an MLP takes the written-out path"
            );
            let mut batch = fixed_batch();
            if extras {
                batch.discounts = Some(t1(&[0.99, 0.5, 0.970299]));
                batch.weights = Some(t1(&[0.3, 1.0, 0.7]));
            }
            // The CPU path of an MLP is the one under test (it writes the
            // gradient buffer only; the next update overwrites it).
            assert!(
                manual.update_mlp_on_cpu(&batch).is_some(),
                "{algo:?} takes the row loops"
            );
            for _ in 0..20 {
                let (a, b) = (manual.update(&batch), autograd.update(&batch));
                assert!((a.td_loss() - b.td_loss()).abs() < 1e-5 && (a.q_mean() - b.q_mean()).abs() < 1e-5);
                manual.sync_target(0.5);
                autograd.sync_target(0.5);
            }
            let theirs = autograd.online.vs.variables();
            for (name, ours) in manual.online.vs.variables() {
                assert!(
                    ours.allclose(&theirs[&name], 1e-4, 1e-6, false),
                    "{algo:?} {loss:?} {name}"
                );
            }
        }
    }

    /// The libtorch-free gradient (`agent::direct`) steps exactly as the
    /// libtorch path it stands in for: the same bits in every weight and
    /// every Q(s, a) over 30 updates, for DQN and Double DQN, both losses,
    /// clipping, n-step discounts with importance weights, a 16-64-16 and
    /// a 256-256 net, batches of 64 rows and of 3.
    #[test]
    fn the_direct_gradient_gives_the_libtorch_paths_bits() {
        if crate::agent::blas::Blas::find().is_none() {
            eprintln!("this libtorch has no sgemm_: the direct path is off");
            return;
        }
        let mut rng = InitRng::new(9);
        let mut draw =
            |shape: &[i64], scale: f64| rng.uniform_tensor(shape, scale, tch::Device::Cpu).expect("draw");
        let rows = 64;
        let mut big = Batch::new(
            draw(&[rows, 4], 1.0),
            draw(&[rows, 1], 1.0).ge(0.0).to_kind(Kind::Int64),
            draw(&[rows], 1.0),
            draw(&[rows, 4], 1.0),
            draw(&[rows], 1.0).ge(0.6).to_kind(Kind::Float),
        );
        let discounts = draw(&[rows], 0.2) + 0.8;
        let weights = draw(&[rows], 0.5) + 0.5;
        for (algo, loss, max_grad_norm, hidden, extras) in [
            (Algo::Ddqn, Loss::Mse, 0.0, vec![16, 64, 16], false),
            (Algo::Dqn, Loss::Huber, 0.5, vec![16, 64, 16], false),
            (Algo::Ddqn, Loss::Huber, 10.0, vec![256, 256], false),
            (Algo::Ddqn, Loss::Mse, 0.0, vec![64], true),
        ] {
            let mut cfg = Config::default();
            (cfg.common.algo, cfg.common.learning_rate) = (algo, 1e-2);
            (cfg.dqn.loss, cfg.dqn.max_grad_norm, cfg.dqn.hidden) = (loss, max_grad_norm, hidden.clone());
            let build = || DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(3)).expect("agent");
            let (mut direct, mut libtorch) = (build(), build());
            libtorch.direct = None;
            assert!(
                direct.direct.is_some(),
                "a plain MLP on the CPU takes the direct path"
            );
            let mut small = fixed_batch();
            (big.discounts, big.weights) = match extras {
                true => (Some(discounts.shallow_clone()), Some(weights.shallow_clone())),
                false => (None, None),
            };
            if extras {
                small.discounts = Some(t1(&[0.99, 0.5, 0.970299]));
                small.weights = Some(t1(&[0.3, 1.0, 0.7]));
            }
            for i in 0..30 {
                let batch = if i % 3 == 2 { &small } else { &big };
                let (a, b) = (direct.update(batch), libtorch.update(batch));
                assert_eq!(vec(&a.q), vec(&b.q), "{algo:?} {hidden:?}: Q(s, a) at update {i}");
                direct.sync_target(0.5);
                libtorch.sync_target(0.5);
            }
            let theirs = libtorch.online.vs.variables();
            for (name, ours) in direct.online.vs.variables() {
                assert_eq!(
                    vec(&ours.flatten(0, -1)),
                    vec(&theirs[&name].flatten(0, -1)),
                    "{algo:?} {hidden:?} {name}"
                );
            }
        }
    }

    #[test]
    fn a_gradient_step_lowers_the_loss_on_a_fixed_batch() {
        let mut cfg = Config::default();
        cfg.common.learning_rate = 1e-2;
        let mut a = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
        let batch = Batch::new(
            t2(&[0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4], 4),
            Tensor::from_slice(&[0i64, 1]).view([2, 1]),
            t1(&[1.0, -1.0]),
            t2(&[0.0; 8], 4),
            t1(&[1.0, 1.0]),
        );
        let first = a.update(&batch).td_loss();
        let mut last = first;
        for _ in 0..50 {
            last = a.update(&batch).td_loss();
        }
        assert!(last < first * 0.1, "loss {first} -> {last}");
    }

    #[test]
    fn n_step_discounts_take_the_place_of_gamma_row_by_row() {
        let a = agent(1.0);
        let mut batch = fixed_batch();
        let one_step = a.td_target(&batch);
        // Discounts of exactly γ give the one-step target.
        batch.discounts = Some(Tensor::from_slice(&[0.99f32, 0.99, 0.99]));
        assert!(a.td_target(&batch).allclose(&one_step, 1e-6, 1e-6, false));
        // γ³ on row 2: its bootstrap shrinks by γ²; row 0 is terminated either way.
        batch.discounts = Some(Tensor::from_slice(&[0.5f32, 0.99, 0.970299]));
        let y = vec(&a.td_target(&batch));
        let y1 = vec(&one_step);
        assert_eq!(y[0], y1[0]);
        let next_value = (y1[2] - 2.0) / 0.99;
        assert!((y[2] - (2.0 + 0.970299 * next_value)).abs() < 1e-5);
    }

    #[test]
    fn c51_and_noisy_agents_lower_their_loss_on_a_fixed_batch() {
        for set in [
            &["distributional=true"][..],
            &["noisy=true"],
            &["algo=rainbow", "replay=uniform", "n_step=1"],
        ] {
            let overrides: Vec<String> = set
                .iter()
                .map(|s| s.to_string())
                .chain(["learning_rate=0.01".to_string()])
                .collect();
            let cfg = crate::config::load(None, &overrides).expect("config");
            let mut a = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(3)).expect("agent");
            // Every row terminated: fixed targets (a C51 target then sits on at
            // most two atoms, so the cross-entropy can fall towards 0).
            let mut batch = fixed_batch();
            batch.terminated = t1(&[1.0, 1.0, 1.0]);
            batch.weights = Some(Tensor::from_slice(&[1.0f32, 0.5, 0.25]));
            let first = a.update(&batch);
            assert_eq!(first.errors().len(), 3);
            assert_eq!(first.mean_weight(), Some((1.75f64 / 3.0) as f32 as f64));
            let mut last = first.td_loss();
            for _ in 0..100 {
                last = a.update(&batch).td_loss();
            }
            assert!(
                last < first.td_loss() * 0.5,
                "{set:?}: loss {} -> {last}",
                first.td_loss()
            );
        }
    }
}
