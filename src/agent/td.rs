//! The maths of one TD update, as pure functions on tensors (the autograd
//! path records them) and on plain rows (the direct path writes them out):
//! the target, the loss and its gradient with respect to Q(s, a), and the
//! target network's sync.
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
}
