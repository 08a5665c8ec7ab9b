//! A batch's per-row values on the host, and the direct path's per-row
//! steps of a DQN / Double DQN update (the TD target from Q(s′), then
//! Q(s, a) and ∂loss/∂Q) as plain loops over them, through the pure
//! functions of `agent::target` and `agent::loss`. On a batch of 64 each
//! of these steps is a few hundred flops, less than one libtorch call
//! costs (`cargo bench --bench hot_path` measures the update).

use tch::{Kind, Tensor};

use super::loss::row_gradient;
use super::target::{Target, row_target};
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
    use crate::agent::loss::weighted_td_loss;
    use crate::agent::target::td_target;
    use crate::model::InitRng;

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
