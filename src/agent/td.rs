//! The maths of one TD update, as pure functions on tensors (the autograd
//! path records them) and on plain rows (the direct path writes them out):
//! the target, the loss and its gradient with respect to Q(s, a), and the
//! target network's sync. `Rows` carries a sampled batch's per-row values
//! out of its CPU tensors to the row functions.
//!
//! ```text
//! DQN:         y = r + γ^m (1 − terminated) · max_a' Q_target(s', a')
//! Double DQN:  y = r + γ^m (1 − terminated) · Q_target(s', argmax_a Q_online(s', a))
//! MSE:         loss = mean_i w_i (q_i − y_i)²         ∂loss/∂q_i = 2 w_i (q_i − y_i) / B
//! Huber:       loss = mean_i w_i huber_1(q_i − y_i)   ∂loss/∂q_i = w_i clamp(q_i − y_i, −1, 1) / B
//! target sync: θ' ← τ θ + (1 − τ) θ'   (τ = 1 is a hard copy)
//! ```
//!
//! Only `terminated` zeroes the bootstrap: a transition cut by the time
//! limit still bootstraps from s'. m is 1 but under n-step returns, where
//! the replay hands each row its own γ^m (`Batch::discounts`). w_i is the
//! row's importance weight under prioritised replay, else 1.

use tch::{Kind, Tensor};

use crate::config::{Algo, Loss};
use crate::model::first_argmax;
use crate::replay::Batch;

/// Which net picks the next action a′ of the bootstrap. Matched
/// exhaustively wherever a target is computed, so a new rule cannot be
/// forgotten by one update path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The target net both picks and values a′.
    Dqn,
    /// The online net picks a′, the target net values it (van Hasselt et al. 2016).
    Double,
}

impl Target {
    /// The rule `algo` trains with (`rainbow` takes Double DQN's).
    pub fn of(algo: Algo) -> Self {
        if algo.is_double() {
            Target::Double
        } else {
            Target::Dqn
        }
    }

    /// Whether the rule needs Q_online(s′).
    pub fn needs_online_next(self) -> bool {
        match self {
            Target::Dqn => false,
            Target::Double => true,
        }
    }
}

/// y = r + γ (1 − terminated) · next_value, all shaped `[B]`.
pub fn bootstrap(rewards: &Tensor, terminated: &Tensor, gamma: f64, next_value: &Tensor) -> Tensor {
    rewards + (1.0 - terminated) * next_value * gamma
}

/// The bootstrap's discount per row, (1 − terminated) · γ^m: `[B]`.
pub fn row_discounts(terminated: &Tensor, discounts: Option<&Tensor>, gamma: f64) -> Tensor {
    let alive = 1.0 - terminated;
    match discounts {
        Some(d) => alive * d,
        None => alive * gamma,
    }
}

/// The value of s′ under `rule`, `[B]`, from Q_target(s′) and (Double DQN) Q_online(s′).
pub fn next_value(rule: Target, next_q_target: &Tensor, next_q_online: Option<&Tensor>) -> Tensor {
    match (rule, next_q_online) {
        (Target::Double, Some(online)) => {
            let next_action = online.argmax(1, true);
            next_q_target.gather(1, &next_action, false).squeeze_dim(1)
        }
        (Target::Double, None) => panic!("Double DQN's target needs Q_online(s')"),
        (Target::Dqn, _) => next_q_target.max_dim(1, false).0,
    }
}

/// The TD target under `rule` on tensors, `[B]`: y = r + (1 − terminated) γ^m · value(s′).
pub fn td_target(
    rule: Target,
    rewards: &Tensor,
    terminated: &Tensor,
    discounts: Option<&Tensor>,
    gamma: f64,
    next_q_target: &Tensor,
    next_q_online: Option<&Tensor>,
) -> Tensor {
    let value = next_value(rule, next_q_target, next_q_online);
    match discounts {
        None => bootstrap(rewards, terminated, gamma, &value),
        Some(_) => rewards + row_discounts(terminated, discounts, gamma) * value,
    }
}

/// One row's TD target from its Q_target(s′) and (Double DQN) Q_online(s′)
/// over the n actions: r + alive · discount · Q_target(s′, a′), with
/// `discount` γ or the row's γ^m.
pub fn row_target(
    rule: Target,
    reward: f32,
    alive: f32,
    discount: f32,
    next_q_target: &[f32],
    next_q_online: Option<&[f32]>,
) -> f32 {
    let chooser = match (rule, next_q_online) {
        (Target::Double, Some(online)) => online,
        (Target::Double, None) => panic!("Double DQN's target needs Q_online(s')"),
        (Target::Dqn, _) => next_q_target,
    };
    reward + alive * discount * next_q_target[first_argmax(chooser)]
}

/// θ' ← τ θ + (1 − τ) θ' for every (online, target) pair, in place and
/// without gradients; τ = 1 copies exactly.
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

/// ∂loss/∂q for one row whose difference q − y is `diff`, in a batch of
/// `batch` rows, times the row's importance `weight`.
pub fn row_gradient(loss: Loss, diff: f32, batch: usize, weight: f32) -> f32 {
    let g = match loss {
        Loss::Mse => diff * (2.0 / batch as f64) as f32,
        Loss::Huber => diff.clamp(-1.0, 1.0) * (1.0 / batch as f64) as f32,
    };
    g * weight
}

/// A batch's per-row values, copied out of its CPU tensors.
pub struct Rows {
    actions: Vec<i64>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
    /// γ^m per row (n-step returns), else `None` (every row γ).
    discounts: Option<Vec<f32>>,
    /// Importance weights (prioritised replay), else `None`.
    weights: Option<Vec<f32>>,
}

/// The values of a contiguous CPU tensor of `kind`, else `None`.
fn copied<T: tch::kind::Element + Default + Clone>(t: &Tensor, kind: Kind) -> Option<Vec<T>> {
    if t.device() != tch::Device::Cpu || t.kind() != kind || !t.is_contiguous() {
        return None;
    }
    let n = t.numel();
    let mut out = vec![T::default(); n];
    t.f_copy_data(&mut out, n).ok()?;
    Some(out)
}

/// The values of a contiguous CPU f32 tensor (`None` for anything else).
pub fn host_f32(t: &Tensor) -> Option<Vec<f32>> {
    copied(t, Kind::Float)
}

impl Rows {
    /// The rows of `batch`; `None` unless every per-row tensor is a
    /// contiguous CPU tensor of the kind the sampler makes.
    pub fn of(batch: &Batch) -> Option<Self> {
        let optional = |t: &Option<Tensor>| match t {
            None => Some(None),
            Some(t) => host_f32(t).map(Some),
        };
        let rows = Self {
            actions: copied(&batch.actions, Kind::Int64)?,
            rewards: host_f32(&batch.rewards)?,
            terminated: host_f32(&batch.terminated)?,
            discounts: optional(&batch.discounts)?,
            weights: optional(&batch.weights)?,
        };
        let b = rows.rewards.len();
        let all = [
            rows.actions.len(),
            rows.terminated.len(),
            rows.discounts.as_ref().map_or(b, Vec::len),
            rows.weights.as_ref().map_or(b, Vec::len),
        ];
        all.iter().all(|&n| n == b).then_some(rows)
    }

    /// How many rows.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// True for a batch without rows.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// The TD targets y, one per row, under `rule` from Q_target(s′) and,
    /// for Double DQN, Q_online(s′) (each `[B · n]`, row-major, n actions).
    pub fn targets(
        &self,
        rule: Target,
        next_q_target: &[f32],
        next_q_online: Option<&[f32]>,
        n: usize,
        gamma: f64,
    ) -> Vec<f32> {
        let gamma = gamma as f32;
        (0..self.len())
            .map(|i| {
                let discount = self.discounts.as_ref().map_or(gamma, |d| d[i]);
                row_target(
                    rule,
                    self.rewards[i],
                    1.0 - self.terminated[i],
                    discount,
                    &next_q_target[i * n..(i + 1) * n],
                    next_q_online.map(|q| &q[i * n..(i + 1) * n]),
                )
            })
            .collect()
    }

    /// Q(s, a) per row and ∂loss/∂Q `[B · n]` (zero but at the action
    /// taken) of the batch's mean `loss(Q(s, a), y)`, each row times its
    /// importance weight where there are weights.
    pub fn q_and_gradient(&self, q_all: &[f32], y: &[f32], n: usize, loss: Loss) -> (Vec<f32>, Vec<f32>) {
        let b = self.len();
        let mut q = Vec::with_capacity(b);
        let mut dq = vec![0f32; b * n];
        for i in 0..b {
            let a = self.actions[i] as usize;
            let q_sa = q_all[i * n + a];
            let weight = self.weights.as_ref().map_or(1.0, |w| w[i]);
            q.push(q_sa);
            dq[i * n + a] = row_gradient(loss, q_sa - y[i], b, weight);
        }
        (q, dq)
    }

    /// True when every action is below `n` (a batch from this env's replay).
    pub fn actions_below(&self, n: usize) -> bool {
        self.actions.iter().all(|&a| a >= 0 && (a as usize) < n)
    }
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
        let (rewards, terminated) = (t1(&[1.0, 1.0]), t1(&[0.0, 0.0]));
        // Row 0: the online net prefers action 0, the target net values action 1 higher.
        // Row 1: both prefer action 1.
        let next_q_target = t2(&[2.0, 5.0, 1.0, 3.0], 2);
        let next_q_online = t2(&[9.0, 0.0, 0.0, 9.0], 2);
        let y = |rule, online| {
            vec(&td_target(
                rule,
                &rewards,
                &terminated,
                None,
                0.5,
                &next_q_target,
                online,
            ))
        };
        assert_eq!(y(Target::Dqn, None), vec![1.0 + 0.5 * 5.0, 1.0 + 0.5 * 3.0]);
        assert_eq!(
            y(Target::Double, Some(&next_q_online)),
            vec![1.0 + 0.5 * 2.0, 1.0 + 0.5 * 3.0]
        );
        // The same rows through the row function.
        for (rule, want) in [(Target::Dqn, [3.5, 2.5]), (Target::Double, [2.0, 2.5])] {
            for (i, &w) in want.iter().enumerate() {
                let target = &vec(&next_q_target.flatten(0, -1))[2 * i..2 * i + 2];
                let online = &vec(&next_q_online.flatten(0, -1))[2 * i..2 * i + 2];
                assert_eq!(row_target(rule, 1.0, 1.0, 0.5, target, Some(online)), w);
            }
        }
    }

    #[test]
    fn terminated_zeroes_the_bootstrap_and_truncated_does_not() {
        // The buffer stores `terminated` only: a truncated transition arrives as 0.
        let (rewards, terminated) = (t1(&[1.0, 1.0]), t1(&[1.0, 0.0]));
        let next_q = t2(&[4.0, 4.0, 4.0, 4.0], 2);
        for rule in [Target::Dqn, Target::Double] {
            let y = vec(&td_target(
                rule,
                &rewards,
                &terminated,
                None,
                0.9,
                &next_q,
                Some(&next_q),
            ));
            assert_eq!(y[0], 1.0);
            assert!((y[1] - (1.0 + 0.9 * 4.0)).abs() < 1e-6);
            assert_eq!(
                row_target(rule, 1.0, 0.0, 0.9, &[4.0, 4.0], Some(&[4.0, 4.0])),
                1.0
            );
        }
    }

    #[test]
    fn n_step_discounts_take_the_place_of_gamma_row_by_row() {
        let (rewards, terminated) = (t1(&[1.0, 2.0]), t1(&[0.0, 0.0]));
        let next_q = t2(&[1.0, 3.0, 2.0, 0.0], 2);
        let gamma = td_target(Target::Dqn, &rewards, &terminated, None, 0.99, &next_q, None);
        let same = t1(&[0.99, 0.99]);
        let with = td_target(
            Target::Dqn,
            &rewards,
            &terminated,
            Some(&same),
            0.99,
            &next_q,
            None,
        );
        assert!(with.allclose(&gamma, 1e-6, 1e-6, false));
        let cubed = t1(&[0.5, 0.970299]);
        let y = vec(&td_target(
            Target::Dqn,
            &rewards,
            &terminated,
            Some(&cubed),
            0.99,
            &next_q,
            None,
        ));
        assert!((y[0] - (1.0 + 0.5 * 3.0)).abs() < 1e-6 && (y[1] - (2.0 + 0.970299 * 2.0)).abs() < 1e-6);
    }

    #[test]
    fn polyak_moves_a_tau_fraction_and_tau_one_copies() {
        let online = t1(&[1.0, 2.0]);
        let target = t1(&[0.0, 0.0]);
        polyak_update(&[(online.shallow_clone(), target.shallow_clone())], 0.25);
        assert_eq!(vec(&target), vec![0.25, 0.5]);
        polyak_update(&[(online.shallow_clone(), target.shallow_clone())], 1.0);
        assert_eq!(vec(&target), vec![1.0, 2.0]);
    }

    /// Each row's written-out gradient against autograd's on the same loss.
    #[test]
    fn the_row_gradient_is_autograds() {
        let q = [0.5f32, -2.0, 3.0, 0.1];
        let y = [1.0f32, 0.5, 0.0, 0.1];
        let w = [1.0f32, 0.5, 2.0, 1.0];
        for loss in [Loss::Mse, Loss::Huber] {
            for weighted in [false, true] {
                let qt = Tensor::from_slice(&q).set_requires_grad(true);
                let wt = Tensor::from_slice(&w);
                let l = weighted_td_loss(loss, &qt, &Tensor::from_slice(&y), weighted.then_some(&wt));
                l.backward();
                let want = Vec::<f32>::try_from(qt.grad()).unwrap_or_default();
                for i in 0..4 {
                    let weight = if weighted { w[i] } else { 1.0 };
                    let got = row_gradient(loss, q[i] - y[i], 4, weight);
                    assert!(
                        (got - want[i]).abs() <= 1e-6,
                        "{loss:?} row {i}: {got} against {}",
                        want[i]
                    );
                }
            }
        }
    }

    #[test]
    fn batches_that_are_not_contiguous_cpu_rows_are_refused() {
        let f = |n: i64| Tensor::zeros([n], (Kind::Float, tch::Device::Cpu));
        let actions = Tensor::zeros([4, 1], (Kind::Int64, tch::Device::Cpu));
        assert!(Rows::of(&Batch::new(f(4), actions.shallow_clone(), f(4), f(4), f(4))).is_some());
        assert!(
            Rows::of(&Batch::new(f(4), actions.shallow_clone(), f(4), f(4), f(3))).is_none(),
            "mismatched rows"
        );
        let float_actions = Tensor::zeros([4, 1], (Kind::Float, tch::Device::Cpu));
        assert!(
            Rows::of(&Batch::new(f(4), float_actions, f(4), f(4), f(4))).is_none(),
            "actions not i64"
        );
        let strided = Tensor::zeros([8], (Kind::Float, tch::Device::Cpu)).slice(0, 0, 8, 2);
        assert!(
            Rows::of(&Batch::new(f(4), actions, strided, f(4), f(4))).is_none(),
            "not contiguous"
        );
    }
}
