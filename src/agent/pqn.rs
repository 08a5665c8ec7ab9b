//! PQN's learner (Gallici et al. 2025; CleanRL's `pqn.py`): one Q-network,
//! no target network, no replay. A rollout of `num_steps` steps in each of
//! `num_envs` envs is turned into Q(λ) returns (`q_lambda_returns`, pure),
//! and the network regresses Q(s, a) onto them in shuffled minibatches.
//!
//! ```text
//! G_t = r_t                                            the episode terminated at t
//! G_t = r_t + γ max_a Q(s'_t, a)                       truncated at t, or t the rollout's last step
//! G_t = r_t + γ (λ G_{t+1} + (1 − λ) max_a Q(s'_t, a))  otherwise
//! ```
//!
//! s'_t is the step's true next observation (the final one where the
//! episode ended), so a truncated episode bootstraps from where it stopped;
//! CleanRL's `pqn.py` treats truncation as termination, which Gymnasium's
//! time limit makes the common case on CartPole.
//!
//! Two paths, chosen once when the agent is built and named as DQN's are
//! (`agent::dqn::plan`): `direct` for an MLP on the CPU (`agent::norm_mlp`:
//! acting, the bootstrap values and the gradient without libtorch), and
//! autograd for conv nets and other devices.

use std::collections::HashMap;

use tch::{Kind, Tensor};

use crate::agent::dqn::{Plan, plan};
use crate::agent::norm_mlp::NormMlp;
use crate::agent::td;
use crate::checkpoint;
use crate::config::{Config, Loss};
use crate::error::{Error, Result};
use crate::model::{InitRng, QNetwork};
use crate::optim::Optimizer;

/// Peng's Q(λ) returns of one rollout, backwards in time. Every slice is
/// time-major, `[t · envs + i]` for env `i` at step `t`: the reward learnt
/// from, whether the episode terminated there, whether it ended there
/// (terminated or truncated), and max_a Q(s'_t, a) of its next observation.
pub fn q_lambda_returns(
    rewards: &[f32],
    terminated: &[bool],
    ended: &[bool],
    next_max_q: &[f32],
    envs: usize,
    gamma: f64,
    lambda: f64,
) -> Vec<f32> {
    let len = rewards.len();
    let mut returns = vec![0f32; len];
    let steps = len / envs.max(1);
    for t in (0..steps).rev() {
        for i in 0..envs {
            let k = t * envs + i;
            let bootstrap = f64::from(next_max_q[k]);
            let tail = if terminated[k] {
                0.0
            } else if ended[k] || t + 1 == steps {
                bootstrap
            } else {
                lambda * f64::from(returns[k + envs]) + (1.0 - lambda) * bootstrap
            };
            returns[k] = (f64::from(rewards[k]) + gamma * tail) as f32;
        }
    }
    returns
}

/// How the agent acts and learns: chosen once, in [`PqnAgent::new`].
enum Path {
    Direct(Box<NormMlp>),
    Autograd,
}

/// The online network, its optimiser and the path that runs them.
pub struct PqnAgent {
    pub online: QNetwork,
    optimizer: Optimizer,
    path: Path,
    path_name: String,
    loss: Loss,
    max_grad_norm: f64,
}

/// A minibatch gathered from a rollout: observations (one row each), actions, Q(λ) returns.
pub struct Minibatch<'m> {
    pub obs: &'m [f32],
    pub actions: &'m [i64],
    pub returns: &'m [f32],
}

impl PqnAgent {
    /// A fresh network drawn from `rng` and its optimiser (`optimizer`,
    /// `learning_rate`, `adam_eps`).
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        n_actions: usize,
        device: tch::Device,
        rng: &mut InitRng,
    ) -> Result<Self> {
        let online = QNetwork::from_config(cfg, obs_dim, n_actions, device, rng)?;
        let optimizer = Optimizer::new(
            cfg.dqn.optimizer,
            cfg.common.learning_rate,
            online.vs.variables().into_iter().collect(),
        )
        .with_adam_eps(cfg.dqn.adam_eps)
        .with_rms(cfg.dqn.rms());
        let plan = plan(cfg, device)?;
        let path = match plan {
            Plan::Direct => Path::Direct(Box::new(NormMlp::new(&online.vs.variables(), |name| {
                optimizer.grad_of(name)
            })?)),
            Plan::Autograd(_) => Path::Autograd,
        };
        Ok(Self {
            online,
            optimizer,
            path,
            path_name: plan.to_string(),
            loss: cfg.dqn.loss,
            max_grad_norm: cfg.dqn.max_grad_norm,
        })
    }

    /// The path's name: `direct`, or `autograd (why)`.
    pub fn path_name(&self) -> &str {
        &self.path_name
    }

    /// The greedy action of each of `n` observations (`rows`) into `actions`.
    pub fn greedy_actions(&mut self, rows: &[f32], n: usize, actions: &mut Vec<usize>) -> Result<()> {
        match &mut self.path {
            Path::Direct(direct) => direct.greedy_actions(rows, n, actions),
            Path::Autograd => {
                *actions = self.online.greedy_actions(rows, n);
                Ok(())
            }
        }
    }

    /// The learning rate of the next updates.
    pub fn set_lr(&mut self, lr: f64) {
        self.optimizer.set_lr(lr);
    }

    /// max_a Q(s, a) of each of the `n` observations in `rows`, from one forward.
    pub fn max_q(&mut self, rows: &[f32], n: usize) -> Result<Vec<f32>> {
        if let Path::Direct(direct) = &mut self.path {
            return direct.max_q(rows, n);
        }
        if n == 0 {
            return Ok(Vec::new());
        }
        Ok(tch::no_grad(|| {
            let device = self.online.vs.device();
            let input = Tensor::from_slice(rows).view([n as i64, -1]).to_device(device);
            let (max, _) = self.online.forward_mean(&input).max_dim(1, false);
            let max = max.to_device(tch::Device::Cpu).contiguous();
            let mut out = vec![0f32; n];
            max.copy_data(&mut out, n);
            out
        }))
    }

    /// One gradient step on `batch` (its mean loss of Q(s, a) against the
    /// returns, the gradient's norm clipped at `max_grad_norm`); the loss
    /// and mean Q(s, a) come back when `report` asks (autograd then reads
    /// them out of libtorch).
    pub fn learn(&mut self, batch: &Minibatch, report: bool) -> Result<Option<(f64, f64)>> {
        let stats = match &mut self.path {
            Path::Direct(direct) => {
                let stats = direct.gradient(batch.obs, batch.actions, batch.returns, self.loss)?;
                self.optimizer.step(self.max_grad_norm);
                Some(stats)
            }
            Path::Autograd => {
                let device = self.online.vs.device();
                let b = batch.returns.len() as i64;
                let obs = Tensor::from_slice(batch.obs).view([b, -1]).to_device(device);
                let actions = Tensor::from_slice(batch.actions).to_device(device);
                let returns = Tensor::from_slice(batch.returns).to_device(device);
                let (loss, q) = self.update(&obs, &actions, &returns);
                report.then(|| (loss.double_value(&[]), q.mean(Kind::Float).double_value(&[])))
            }
        };
        Ok(stats.filter(|_| report))
    }

    /// Autograd's gradient step on a minibatch: Q(s, a) of `obs` `[B, obs_dim]`
    /// and `actions` `[B]` (i64) regressed onto `returns` `[B]`, the
    /// gradient's norm clipped at `max_grad_norm`. Returns the loss and
    /// Q(s, a) as tensors, read only when logged.
    fn update(&mut self, obs: &Tensor, actions: &Tensor, returns: &Tensor) -> (Tensor, Tensor) {
        let q = self
            .online
            .forward(obs)
            .gather(1, &actions.unsqueeze(1), false)
            .squeeze_dim(1);
        let loss = td::td_loss(self.loss, &q, returns);
        self.optimizer.backward_step(&loss, self.max_grad_norm);
        (loss.detach(), q.detach())
    }

    /// The weights and the optimiser state, for a resume checkpoint.
    pub fn training_state(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> = self
            .online
            .vs
            .variables()
            .into_iter()
            .map(|(name, t)| (format!("online.{name}"), t))
            .collect();
        out.extend(self.optimizer.state());
        out
    }

    /// Restores what [`PqnAgent::training_state`] saved in `path`.
    pub fn load_training_state(
        &mut self,
        named: &HashMap<String, Tensor>,
        path: &std::path::Path,
        network: &str,
    ) -> Result<()> {
        checkpoint::load_into(&self.online.vs, named, "online.", path, network)?;
        self.optimizer
            .load_state(named)
            .map_err(|m| Error::Input(format!("checkpoint {}: {m}", path.display())))
    }
}

/// The rows `picked` of a rollout (`obs_dim` values a row in `obs`),
/// their actions and returns, gathered into `into`'s buffers.
pub fn gather(
    picked: &[usize],
    (obs, obs_dim): (&[f32], usize),
    actions: &[i64],
    returns: &[f32],
    into: &mut (Vec<f32>, Vec<i64>, Vec<f32>),
) {
    let (rows, acts, rets) = into;
    rows.clear();
    acts.clear();
    rets.clear();
    for &k in picked {
        rows.extend_from_slice(&obs[k * obs_dim..(k + 1) * obs_dim]);
        acts.push(actions[k]);
        rets.push(returns[k]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GAMMA: f64 = 0.9;

    fn close(a: &[f32], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((f64::from(*x) - y).abs() < 1e-5, "{a:?} against {b:?}");
        }
    }

    /// One env, four steps, no episode end: λ = 0 is the one-step target,
    /// λ = 1 the discounted rewards bootstrapped at the rollout's end, and
    /// λ = 0.5 mixes them as the recursion says, worked by hand.
    #[test]
    fn q_lambda_returns_match_hand_computed_values() {
        let r = [1.0, 2.0, 3.0, 4.0];
        let q = [10.0, 20.0, 30.0, 40.0];
        let none = [false; 4];
        let one_step: Vec<f64> = (0..4)
            .map(|t| f64::from(r[t]) + GAMMA * f64::from(q[t]))
            .collect();
        close(&q_lambda_returns(&r, &none, &none, &q, 1, GAMMA, 0.0), &one_step);
        // λ = 1: G_3 = 4 + 0.9·40 = 40; G_2 = 3 + 0.9·40 = 39; G_1 = 2 + 0.9·39 = 37.1; G_0 = 1 + 0.9·37.1 = 34.39.
        close(
            &q_lambda_returns(&r, &none, &none, &q, 1, GAMMA, 1.0),
            &[34.39, 37.1, 39.0, 40.0],
        );
        // λ = 0.5: G_3 = 40; G_2 = 3 + 0.9(0.5·40 + 0.5·30) = 34.5;
        // G_1 = 2 + 0.9(0.5·34.5 + 0.5·20) = 26.525; G_0 = 1 + 0.9(0.5·26.525 + 0.5·10) = 17.43625.
        close(
            &q_lambda_returns(&r, &none, &none, &q, 1, GAMMA, 0.5),
            &[17.43625, 26.525, 34.5, 40.0],
        );
    }

    /// A termination cuts the return to its reward; a truncation
    /// bootstraps from the final observation's value; neither reaches into
    /// the next episode, whatever λ is.
    #[test]
    fn termination_and_truncation_end_the_return_each_its_own_way() {
        let r = [1.0, 1.0, 1.0, 1.0];
        let q = [5.0, 6.0, 7.0, 8.0];
        let terminated = [false, true, false, false];
        let truncated_at_1 = [false, true, false, false];
        for lambda in [0.0, 0.65, 1.0] {
            let g = q_lambda_returns(&r, &terminated, &terminated, &q, 1, GAMMA, lambda);
            assert!((g[1] - 1.0).abs() < 1e-6, "terminated: the reward alone");
            let want0 = 1.0 + GAMMA * (lambda * 1.0 + (1.0 - lambda) * 5.0);
            assert!((f64::from(g[0]) - want0).abs() < 1e-5, "λ {lambda}: {}", g[0]);
            let g = q_lambda_returns(&r, &[false; 4], &truncated_at_1, &q, 1, GAMMA, lambda);
            assert!(
                (f64::from(g[1]) - (1.0 + GAMMA * 6.0)).abs() < 1e-5,
                "truncated: bootstrap from s'"
            );
            let after = q_lambda_returns(&r[2..], &[false; 2], &[false; 2], &q[2..], 1, GAMMA, lambda);
            assert_eq!(
                &g[2..],
                &after[..],
                "the next episode's returns do not see the last one"
            );
        }
    }

    /// Two envs interleaved time-major give each env's own returns.
    #[test]
    fn envs_interleaved_time_major_are_independent() {
        let (ra, rb) = ([1.0, 0.0, 2.0], [0.5, 3.0, 1.0]);
        let (qa, qb) = ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]);
        let (ea, eb) = ([false, false, false], [false, true, false]);
        let zip = |a: &[f32; 3], b: &[f32; 3]| -> Vec<f32> { (0..3).flat_map(|t| [a[t], b[t]]).collect() };
        let zipb =
            |a: &[bool; 3], b: &[bool; 3]| -> Vec<bool> { (0..3).flat_map(|t| [a[t], b[t]]).collect() };
        let both = q_lambda_returns(
            &zip(&ra, &rb),
            &zipb(&ea, &eb),
            &zipb(&ea, &eb),
            &zip(&qa, &qb),
            2,
            GAMMA,
            0.65,
        );
        let a = q_lambda_returns(&ra, &ea, &ea, &qa, 1, GAMMA, 0.65);
        let b = q_lambda_returns(&rb, &eb, &eb, &qb, 1, GAMMA, 0.65);
        assert_eq!(both, zip(&[a[0], a[1], a[2]], &[b[0], b[1], b[2]]));
    }
}
