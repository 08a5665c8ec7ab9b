//! The per-row arithmetic of an MLP's DQN / Double DQN update on the CPU
//! (the TD target from Q(s′), then Q(s, a) and ∂loss/∂Q) as plain loops
//! over the batch's rows instead of a dozen libtorch calls.
//!
//! On a batch of 64 each of those calls does a few hundred flops, and
//! between the update's matrix products each costs 2–4 µs of dispatch and
//! allocation (`cargo bench --bench hot_path`, this CPU): together about
//! 40 µs of a 256-256 net's update. The loops below do the same arithmetic
//! in the same order and rounding as the tensor expressions in
//! `agent::dqn` and `agent::backprop` (f64 constants rounded to f32 first,
//! as libtorch does with a scalar), so they give the same bits
//! (`same_bits_as_the_tensor_expressions` checks it).

use tch::{Kind, Tensor};

use crate::config::Loss;
use crate::replay::Batch;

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

    /// The TD targets y, one per row, from Q_target(s′) and, for Double
    /// DQN, Q_online(s′) (each `[B · n]`, row-major, n actions):
    /// y = r + (1 − terminated) · γ^m · Q_target(s′, a′), with a′ the
    /// first argmax of Q_online(s′) (Double DQN) or of Q_target(s′) (DQN).
    pub fn targets(
        &self,
        next_q_target: &[f32],
        next_q_online: Option<&[f32]>,
        n: usize,
        gamma: f64,
    ) -> Vec<f32> {
        let gamma = gamma as f32;
        (0..self.len())
            .map(|i| {
                let target = &next_q_target[i * n..(i + 1) * n];
                let chooser = next_q_online.map_or(target, |q| &q[i * n..(i + 1) * n]);
                let next_value = target[first_argmax(chooser)];
                let alive = 1.0 - self.terminated[i];
                // The same products in the same order as `dqn::bootstrap`
                // and `dqn::row_discounts`.
                match &self.discounts {
                    None => self.rewards[i] + alive * next_value * gamma,
                    Some(d) => self.rewards[i] + alive * d[i] * next_value,
                }
            })
            .collect()
    }

    /// Q(s, a) per row and ∂loss/∂Q `[B · n]` (zero but at the action
    /// taken) of the batch's mean `loss(Q(s, a), y)`, each row times its
    /// importance weight where there are weights.
    pub fn q_and_gradient(&self, q_all: &[f32], y: &[f32], n: usize, loss: Loss) -> (Vec<f32>, Vec<f32>) {
        let b = self.len();
        let scale = match loss {
            Loss::Mse => (2.0 / b as f64) as f32,
            Loss::Huber => (1.0 / b as f64) as f32,
        };
        let mut q = Vec::with_capacity(b);
        let mut dq = vec![0f32; b * n];
        for i in 0..b {
            let a = self.actions[i] as usize;
            let q_sa = q_all[i * n + a];
            let diff = q_sa - y[i];
            let mut g = match loss {
                Loss::Mse => diff * scale,
                Loss::Huber => diff.clamp(-1.0, 1.0) * scale,
            };
            if let Some(w) = &self.weights {
                g *= w[i];
            }
            q.push(q_sa);
            dq[i * n + a] = g;
        }
        (q, dq)
    }

    /// True when every action is below `n` (a batch from this env's replay).
    pub fn actions_below(&self, n: usize) -> bool {
        self.actions.iter().all(|&a| a >= 0 && (a as usize) < n)
    }
}

/// The index of the first largest value (libtorch's `argmax` on ties; a
/// NaN counts as the largest, as there).
fn first_argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (j, &v) in values.iter().enumerate().skip(1) {
        let b = values[best];
        if v > b || (v.is_nan() && !b.is_nan()) {
            best = j;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::backprop::loss_gradient;
    use crate::agent::dqn::{bootstrap, double_dqn_next_value, dqn_next_value};
    use crate::model::InitRng;

    fn vec(t: &Tensor) -> Vec<f32> {
        host_f32(&t.contiguous()).expect("a CPU f32 tensor")
    }

    /// Targets, Q(s, a) and ∂loss/∂Q from the loops equal, bit for bit,
    /// the tensor expressions the update otherwise uses, for DQN and
    /// Double DQN, one-step and n-step rows, both losses, with and
    /// without importance weights; ties in Q(s′) included.
    #[test]
    fn same_bits_as_the_tensor_expressions() {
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
        for double in [false, true] {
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
                let next_value = if double {
                    double_dqn_next_value(&next_q_target, &next_q_online)
                } else {
                    dqn_next_value(&next_q_target)
                };
                let want_y = if n_step {
                    &rewards + (1.0 - &terminated) * &discounts * next_value
                } else {
                    bootstrap(&rewards, &terminated, gamma, &next_value)
                };
                let rows = Rows::of(&batch).expect("CPU rows");
                let online = vec(&next_q_online);
                let y = rows.targets(
                    &vec(&next_q_target),
                    double.then_some(online.as_slice()),
                    n as usize,
                    gamma,
                );
                assert_eq!(y, vec(&want_y), "targets: double {double}, n-step {n_step}");

                for (loss, weighted) in [(Loss::Mse, false), (Loss::Huber, false), (Loss::Huber, true)] {
                    batch.weights = weighted.then(|| weights.shallow_clone());
                    let rows = Rows::of(&batch).expect("CPU rows");
                    let q = q_all.gather(1, &actions, false).squeeze_dim(1);
                    let mut want_dq = loss_gradient(loss, &(&q - &want_y));
                    if weighted {
                        want_dq *= &weights;
                    }
                    let want_dq = q_all.zeros_like().scatter(1, &actions, &want_dq.unsqueeze(1));
                    let (got_q, got_dq) = rows.q_and_gradient(&vec(&q_all), &y, n as usize, loss);
                    assert_eq!(got_q, vec(&q), "{loss:?}");
                    assert_eq!(got_dq, vec(&want_dq), "{loss:?} weighted {weighted}");
                }
            }
        }
    }

    #[test]
    fn the_first_largest_value_wins_as_in_libtorch() {
        assert_eq!(first_argmax(&[1.0, 3.0, 3.0]), 1);
        assert_eq!(first_argmax(&[2.0]), 0);
        assert_eq!(first_argmax(&[1.0, f32::NAN, 5.0]), 1);
        let t = Tensor::from_slice(&[1.0f32, 3.0, 3.0, f32::NAN, 7.0]);
        assert_eq!(t.narrow(0, 0, 3).argmax(0, false).int64_value(&[]), 1);
        assert_eq!(t.argmax(0, false).int64_value(&[]), 3);
        assert_eq!(first_argmax(&vec(&t)), 3);
    }

    #[test]
    fn gpu_or_odd_batches_are_left_to_the_tensor_path() {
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
