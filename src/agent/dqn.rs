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
//! still bootstraps from s'.
//!
//! An MLP's gradient is written out, a conv net's comes from autograd
//! (`agent::backprop::Gradient`); both land in the optimiser's flat
//! gradient buffer.

use std::collections::HashMap;

use tch::{Kind, Tensor, nn};

use crate::agent::backprop::{Gradient, td_loss};
use crate::checkpoint;
use crate::config::{Algo, Config, Loss};
use crate::model::{Architecture, InitRng, QNetwork};
use crate::optim::Optimizer;
use crate::replay::Batch;

/// y = r + γ (1 − terminated) · next_value, all shaped `[B]`.
pub fn bootstrap(rewards: &Tensor, terminated: &Tensor, gamma: f64, next_value: &Tensor) -> Tensor {
    rewards + (1.0 - terminated) * next_value * gamma
}

/// DQN's target: the target net both picks and values the next action.
pub fn dqn_target(rewards: &Tensor, terminated: &Tensor, gamma: f64, next_q_target: &Tensor) -> Tensor {
    let (next_value, _) = next_q_target.max_dim(1, false);
    bootstrap(rewards, terminated, gamma, &next_value)
}

/// Double DQN's target: the online net picks the next action, the target net values it.
pub fn double_dqn_target(
    rewards: &Tensor,
    terminated: &Tensor,
    gamma: f64,
    next_q_target: &Tensor,
    next_q_online: &Tensor,
) -> Tensor {
    let next_action = next_q_online.argmax(1, true);
    let next_value = next_q_target.gather(1, &next_action, false).squeeze_dim(1);
    bootstrap(rewards, terminated, gamma, &next_value)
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

/// What one gradient step saw, before the step: Q(s, a) and the targets.
/// The logged scalars are computed from them only when asked for, so a
/// step that is not logged pays nothing for them.
pub struct UpdateStats {
    q: Tensor,
    target: Tensor,
    loss: Loss,
}

impl UpdateStats {
    /// What a step on Q(s, a) = `q` towards `target` under `loss` saw.
    pub fn new(q: Tensor, target: Tensor, loss: Loss) -> Self {
        Self { q, target, loss }
    }

    /// The batch's mean TD loss.
    pub fn td_loss(&self) -> f64 {
        td_loss(self.loss, &self.q, &self.target).double_value(&[])
    }

    /// The batch's mean Q(s, a).
    pub fn q_mean(&self) -> f64 {
        self.q.mean(Kind::Float).double_value(&[])
    }
}

/// The online and target Q-networks with their optimiser.
pub struct DqnAgent {
    pub online: QNetwork,
    pub target: QNetwork,
    optimizer: Optimizer,
    /// How ∂loss/∂θ is computed: written out for an MLP, autograd for a conv net.
    gradient: Gradient,
    /// (online, target) variables paired by name, for the target sync.
    pairs: Vec<(Tensor, Tensor)>,
    /// Double DQN's target (the online net picks a'), else DQN's.
    double: bool,
    gamma: f64,
    loss: Loss,
    max_grad_norm: f64,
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
        let arch = Architecture::from_config(cfg, obs_dim);
        let online = QNetwork::build(&arch, n_actions, device, rng)?;
        let mut target = QNetwork::build(&arch, n_actions, device, rng)?;
        target.vs.copy(&online.vs)?;
        target.vs.freeze();
        let optimizer = Optimizer::new(
            cfg.dqn.optimizer,
            cfg.common.learning_rate,
            online.vs.variables().into_iter().collect(),
        );
        let pairs = pair_by_name(&online.vs, &target.vs);
        let gradient = Gradient::for_network(&online, &optimizer);
        Ok(Self {
            online,
            target,
            optimizer,
            gradient,
            pairs,
            double: cfg.common.algo == Algo::Ddqn,
            gamma: cfg.common.gamma,
            loss: cfg.dqn.loss,
            max_grad_norm: cfg.dqn.max_grad_norm,
        })
    }

    /// The TD target for a batch under this agent's algorithm.
    pub fn td_target(&self, batch: &Batch) -> Tensor {
        tch::no_grad(|| {
            let next_q_target = self.target.forward(&batch.next_obs);
            if self.double {
                let next_q_online = self.online.forward(&batch.next_obs);
                double_dqn_target(
                    &batch.rewards,
                    &batch.terminated,
                    self.gamma,
                    &next_q_target,
                    &next_q_online,
                )
            } else {
                dqn_target(&batch.rewards, &batch.terminated, self.gamma, &next_q_target)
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
        let target = self.td_target(batch);
        let q = self
            .gradient
            .q_and_gradient(&self.online, batch, &target, self.loss, &mut self.optimizer);
        self.optimizer.step(self.max_grad_norm);
        UpdateStats {
            q,
            target,
            loss: self.loss,
        }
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
        Batch {
            obs: t2(
                &[0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4, 0.5, 0.0, -0.5, 1.0],
                4,
            ),
            actions: Tensor::from_slice(&[0i64, 1, 1]).view([3, 1]),
            rewards: t1(&[1.0, -1.0, 2.0]),
            next_obs: t2(&[0.0, 0.1, 0.0, -0.1, 0.2, 0.2, 0.2, 0.2, -1.0, 0.5, 0.0, 0.3], 4),
            terminated: t1(&[1.0, 0.0, 0.0]),
        }
    }

    #[test]
    fn the_written_out_gradient_steps_as_autograd_does() {
        for (algo, loss, max_grad_norm) in [(Algo::Ddqn, Loss::Mse, 0.0), (Algo::Dqn, Loss::Huber, 0.5)] {
            let mut cfg = Config::default();
            (cfg.common.algo, cfg.common.learning_rate) = (algo, 1e-2);
            (cfg.dqn.loss, cfg.dqn.max_grad_norm) = (loss, max_grad_norm);
            let build = || DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(5)).expect("agent");
            let (mut manual, mut autograd) = (build(), build());
            autograd.gradient = Gradient::Autograd;
            assert!(
                matches!(manual.gradient, Gradient::WrittenOut(_)),
                "an MLP takes the written-out path"
            );
            let batch = fixed_batch();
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

    #[test]
    fn a_gradient_step_lowers_the_loss_on_a_fixed_batch() {
        let mut cfg = Config::default();
        cfg.common.learning_rate = 1e-2;
        let mut a = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
        let batch = Batch {
            obs: t2(&[0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4], 4),
            actions: Tensor::from_slice(&[0i64, 1]).view([2, 1]),
            rewards: t1(&[1.0, -1.0]),
            next_obs: t2(&[0.0; 8], 4),
            terminated: t1(&[1.0, 1.0]),
        };
        let first = a.update(&batch).td_loss();
        let mut last = first;
        for _ in 0..50 {
            last = a.update(&batch).td_loss();
        }
        assert!(last < first * 0.1, "loss {first} -> {last}");
    }
}
