//! K MLP agents trained in one set of batched tensors. For networks this
//! small libtorch's per-call cost, not the arithmetic, set the time of an
//! update (a 16-64-16 step was ~90 µs where its products need ~10 µs), so
//! K agents' forward and backward passes as `[K, …]` batched products cost
//! about what one agent's did. Since an agent's own update stopped calling
//! libtorch (`agent::direct`: 28.6 µs at 16-64-16), K of those beat the
//! batched products at every K, and `BatchedAgents::update` takes them
//! where every agent has one; acting stays one batched greedy call.
//!
//! Each agent stays an ordinary `DqnAgent`: its weights, target weights,
//! gradient buffer and Adam moments are re-seated (`DqnAgent::rebase`) as
//! slices of group buffers laid out `[K, P]`, so checkpoints, evaluation
//! and resume see the agent as they always do, while the layer weights of
//! all K are strided `[K, out, in]` views of the same memory. Per agent,
//! everything stays its own: its batch (sampled from its own replay with
//! its own generator), its mean loss, its gradient's clipping and its
//! optimiser step (the same fused loop a lone agent runs, on its slice).
//!
//! ```text
//! forward:  h_0 = s [K, B, in];  z_l = b_l + h_{l-1} W_lᵀ (baddbmm);  h_l = relu(z_l)
//! backward: dW_l = dz_lᵀ h_{l-1} (bmm);  db_l = Σ_B dz_l;  dz_{l-1} = (dz_l W_l) ⊙ [h_{l-1} > 0]
//! ```

use tch::{Kind, Tensor};

use crate::agent::DqnAgent;
use crate::agent::backprop::loss_gradient_over;
use crate::agent::dqn::{UpdateStats, double_dqn_target, dqn_target};
use crate::agent::rows::{Rows, host_f32};
use crate::config::Loss;
use crate::replay::Batch;

/// What one batched step saw: Q(s, a) and the targets of every agent, `[K, B]`.
pub enum GroupStats {
    /// From the batched products, `[K, B]` each.
    Stacked { q: Tensor, y: Tensor, loss: Loss },
    /// From each agent's own update.
    Each(Vec<UpdateStats>),
}

impl GroupStats {
    /// Agent `i`'s part, sliced only when asked for (at log points).
    pub fn of(&self, i: usize) -> UpdateStats {
        match self {
            GroupStats::Stacked { q, y, loss } => UpdateStats::new(q.get(i as i64), y.get(i as i64), *loss),
            GroupStats::Each(each) => each[i].shallow_clone(),
        }
    }
}

/// One layer's weight and bias as `[K, out, in]` and `[K, 1, out]` views.
struct StackedLayer {
    weight: Tensor,
    bias: Tensor,
    grad_weight: Tensor,
    grad_bias: Tensor,
}

/// The group's buffers and the views of them the batched passes use.
pub struct BatchedAgents {
    online: Tensor,
    target: Tensor,
    layers: Vec<StackedLayer>,
    target_layers: Vec<StackedLayer>,
    loss: Loss,
    gamma: f64,
    double: bool,
}

impl BatchedAgents {
    /// Re-seats `agents` (MLPs of one architecture, fresh or loaded) into
    /// group buffers. `None` when they are not MLPs of one shape.
    pub fn adopt(agents: &mut [&mut DqnAgent]) -> Option<Self> {
        let first = agents.first()?;
        let layout = first.layout();
        let rule = first.rule();
        let p = first.parameter_count();
        if agents
            .iter()
            .any(|a| a.layout() != layout || a.online.as_mlp().is_none())
        {
            return None;
        }
        let k = agents.len() as i64;
        let zeros = || Tensor::zeros([k * p], (Kind::Float, tch::Device::Cpu));
        let (online, target, grad, m, v) = (zeros(), zeros(), zeros(), zeros(), zeros());
        for (i, agent) in agents.iter_mut().enumerate() {
            let slice = |t: &Tensor| t.narrow(0, i as i64 * p, p);
            agent.rebase(slice(&online), slice(&grad), slice(&m), slice(&v), slice(&target));
        }
        let layers = stacked_layers(&online, &grad, &layout, k, p)?;
        let target_layers = stacked_layers(&target, &grad, &layout, k, p)?;
        Some(Self {
            online,
            target,
            layers,
            target_layers,
            loss: rule.0,
            gamma: rule.1,
            double: rule.2,
        })
    }

    /// Q-values of `obs` `[K, B, in]` through `layers`, keeping each layer's input.
    fn forward(layers: &[StackedLayer], obs: &Tensor, keep: Option<&mut Vec<Tensor>>) -> Tensor {
        let mut keep = keep;
        let last = layers.len() - 1;
        let mut h = obs.shallow_clone();
        for (l, layer) in layers.iter().enumerate() {
            let mut z = layer.bias.baddbmm(&h, &layer.weight.transpose(1, 2), 1.0, 1.0);
            if l < last {
                z = z.relu_();
            }
            let input = std::mem::replace(&mut h, z);
            if let Some(kept) = keep.as_deref_mut() {
                kept.push(input);
            }
        }
        h
    }

    /// Each agent's greedy action for its observation (`obs`: K rows of
    /// `in` values), ties to the first action as `QNetwork::greedy_action`.
    pub fn greedy_actions(&self, obs: &[f32], k: usize) -> Vec<usize> {
        tch::no_grad(|| {
            let x = Tensor::from_slice(obs).view([k as i64, 1, -1]);
            let q = Self::forward(&self.layers, &x, None);
            let n = q.numel();
            let mut values = vec![0f32; n];
            q.copy_data(&mut values, n);
            values
                .chunks(n / k.max(1))
                .map(|row| {
                    row.iter()
                        .enumerate()
                        .fold(
                            (0, f32::NEG_INFINITY),
                            |best, (a, &v)| if v > best.1 { (a, v) } else { best },
                        )
                        .0
                })
                .collect()
        })
    }

    /// One gradient step for every agent, agent `i` on `batches[i]`: the
    /// targets, Q(s, a) and ∂loss/∂θ for all at once, then each agent's own
    /// optimiser step (its clipping, its moments) on its slice. Where every
    /// agent has the libtorch-free update (`agent::direct`), each takes its
    /// own instead, on the same weights in the group's buffers: at 16-64-16
    /// ten of those cost 280 µs against 521 µs for the batched products
    /// (`cargo bench --bench hot_path`), and each agent's step is then its
    /// lone run's, bit for bit.
    pub fn update(&self, agents: &mut [&mut DqnAgent], batches: &[Batch]) -> GroupStats {
        if agents.iter().all(|a| a.updates_directly()) {
            let each = agents.iter_mut().zip(batches).map(|(a, b)| a.update(b)).collect();
            return GroupStats::Each(each);
        }
        // Groups are one-step uniform replay only (`group::not_batchable`):
        // the tensor path below has no n-step discounts or weights.
        debug_assert!(
            batches
                .iter()
                .all(|b| b.discounts.is_none() && b.weights.is_none()),
            "a batched group draws one-step uniform batches"
        );
        let stack = |f: fn(&Batch) -> &Tensor| Tensor::stack(&batches.iter().map(f).collect::<Vec<_>>(), 0);
        let obs = stack(|b| &b.obs);
        let next_obs = stack(|b| &b.next_obs);
        let (k, b) = (
            batches.len() as i64,
            batches.first().map_or(0, |x| x.obs.size()[0]),
        );
        let mut inputs = Vec::with_capacity(self.layers.len());
        let (q, y, dz) = tch::no_grad(|| {
            let next_target = Self::forward(&self.target_layers, &next_obs, None);
            let next_online = self.double.then(|| Self::forward(&self.layers, &next_obs, None));
            let q_all = Self::forward(&self.layers, &obs, Some(&mut inputs));
            match self.rows_of(batches, &q_all, &next_target, next_online.as_ref()) {
                Some(rows) => rows,
                None => self.tensor_rows(batches, &q_all, &next_target, next_online.as_ref()),
            }
        });
        tch::no_grad(|| {
            let mut dz = dz;
            for (l, layer) in self.layers.iter().enumerate().rev() {
                let h = &inputs[l];
                layer
                    .grad_weight
                    .shallow_clone()
                    .copy_(&dz.transpose(1, 2).bmm(h));
                layer.grad_bias.shallow_clone().copy_(&dz.sum_dim_intlist(
                    [1i64].as_slice(),
                    true,
                    Kind::Float,
                ));
                if l > 0 {
                    dz = h.threshold_backward(&dz.bmm(&layer.weight), 0.0);
                }
            }
        });
        for agent in agents.iter_mut() {
            agent.step_from_gradient();
        }
        debug_assert_eq!(q.size(), [k, b]);
        GroupStats::Stacked {
            q,
            y,
            loss: self.loss,
        }
    }

    /// Q(s, a) and y `[K, B]` and ∂loss/∂Q `[K, B, n]` of every agent, by
    /// the per-row loops of `agent::rows` on each agent's batch (CPU
    /// batches; `None` for anything else).
    fn rows_of(
        &self,
        batches: &[Batch],
        q_all: &Tensor,
        next_target: &Tensor,
        next_online: Option<&Tensor>,
    ) -> Option<(Tensor, Tensor, Tensor)> {
        let rows: Vec<Rows> = batches.iter().map(Rows::of).collect::<Option<_>>()?;
        let (k, b) = (rows.len(), rows.first()?.len());
        let [qk, qb, n] = q_all.size()[..] else {
            return None;
        };
        if (qk, qb) != (k as i64, b as i64) || next_target.size() != q_all.size() {
            return None;
        }
        let (q_all, next_target) = (host_f32(q_all)?, host_f32(next_target)?);
        let next_online = match next_online {
            Some(t) => Some(host_f32(t)?),
            None => None,
        };
        let n = n as usize;
        if n == 0 || rows.iter().any(|r| r.len() != b || !r.actions_below(n)) {
            return None;
        }
        let (mut q, mut y, mut dq) = (Vec::new(), Vec::new(), Vec::new());
        for (i, rows) in rows.iter().enumerate() {
            let span = i * b * n..(i + 1) * b * n;
            let online = next_online.as_ref().map(|v| &v[span.clone()]);
            let yi = rows.targets(&next_target[span.clone()], online, n, self.gamma);
            let (qi, dqi) = rows.q_and_gradient(&q_all[span], &yi, n, self.loss);
            q.extend(qi);
            y.extend(yi);
            dq.extend(dqi);
        }
        let (k, b, n) = (k as i64, b as i64, n as i64);
        Some((
            Tensor::from_slice(&q).view([k, b]),
            Tensor::from_slice(&y).view([k, b]),
            Tensor::from_slice(&dq).view([k, b, n]),
        ))
    }

    /// As [`BatchedAgents::rows_of`] in tensor expressions, for any device.
    fn tensor_rows(
        &self,
        batches: &[Batch],
        q_all: &Tensor,
        next_target: &Tensor,
        next_online: Option<&Tensor>,
    ) -> (Tensor, Tensor, Tensor) {
        let stack = |f: fn(&Batch) -> &Tensor| Tensor::stack(&batches.iter().map(f).collect::<Vec<_>>(), 0);
        let actions = stack(|b| &b.actions); // [K, B, 1]
        let rewards = stack(|b| &b.rewards); // [K, B]
        let terminated = stack(|b| &b.terminated);
        let (k, b) = (rewards.size()[0], rewards.size()[1]);
        let flat = |t: &Tensor| t.reshape([k * b, -1]);
        let (r, d) = (rewards.reshape([k * b]), terminated.reshape([k * b]));
        let y = match next_online {
            Some(online) => double_dqn_target(&r, &d, self.gamma, &flat(next_target), &flat(online)),
            None => dqn_target(&r, &d, self.gamma, &flat(next_target)),
        }
        .view([k, b]);
        let q = q_all.gather(2, &actions, false).squeeze_dim(2);
        let dq = loss_gradient_over(self.loss, &(&q - &y), b).unsqueeze(2);
        let dz = q_all.zeros_like().scatter_(2, &actions, &dq);
        (q, y, dz)
    }

    /// Every agent's target towards its online net by `tau` (1: copy).
    pub fn sync_targets(&self, tau: f64) {
        tch::no_grad(|| {
            let mut target = self.target.shallow_clone();
            if tau >= 1.0 {
                target.copy_(&self.online);
            } else {
                let _ = target.g_mul_scalar_(1.0 - tau).g_add_(&(&self.online * tau));
            }
        });
    }
}

/// The `[K, out, in]` / `[K, 1, out]` views of `layer{l}.weight` and
/// `layer{l}.bias` in `params` (and the same in `grad`), laid out `[K, p]`.
fn stacked_layers(
    params: &Tensor,
    grad: &Tensor,
    layout: &[(String, i64, Vec<i64>)],
    k: i64,
    p: i64,
) -> Option<Vec<StackedLayer>> {
    let find = |name: &str| layout.iter().find(|(n, _, _)| n == name);
    let view = |t: &Tensor, offset: i64, shape: &[i64]| {
        let n: i64 = shape.iter().product();
        let mut dims = vec![k];
        dims.extend_from_slice(shape);
        t.view([k, p]).narrow(1, offset, n).view(dims.as_slice())
    };
    let mut out = Vec::new();
    for l in 0.. {
        let Some((_, w_at, w_shape)) = find(&format!("layer{l}.weight")) else {
            break;
        };
        let (_, b_at, b_shape) = find(&format!("layer{l}.bias"))?;
        let bias_shape = [1, b_shape[0]];
        out.push(StackedLayer {
            weight: view(params, *w_at, w_shape),
            bias: view(params, *b_at, &bias_shape),
            grad_weight: view(grad, *w_at, w_shape),
            grad_bias: view(grad, *b_at, &bias_shape),
        });
    }
    (!out.is_empty()).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::InitRng;

    fn agents(seeds: &[u64], set: &[&str]) -> Vec<DqnAgent> {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        let cfg = crate::config::load(None, &set).expect("config");
        seeds
            .iter()
            .map(|&s| DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(s)).expect("agent"))
            .collect()
    }

    /// A batch of `b` transitions drawn from `rng`.
    fn batch(rng: &mut InitRng, b: i64) -> Batch {
        let mut t =
            |shape: &[i64], scale: f64| rng.uniform_tensor(shape, scale, tch::Device::Cpu).expect("draw");
        let actions = t(&[b, 1], 1.0).gt(0.0).to_kind(Kind::Int64);
        let terminated = t(&[b], 1.0).gt(0.6).to_kind(Kind::Float);
        let (obs, rewards, next_obs) = (t(&[b, 4], 2.0), t(&[b], 1.0), t(&[b, 4], 2.0));
        Batch::new(obs, actions, rewards, next_obs, terminated)
    }

    /// Agents trained together and the same agents alone, on the same
    /// batches, stay equal to float tolerance over hundreds of updates
    /// through the batched products, and bit for bit where each agent
    /// takes its own direct update: nothing of one agent reaches another.
    #[test]
    fn agents_trained_together_match_the_same_agents_alone() {
        for (set, direct) in [
            (&["algo=ddqn", "max_grad_norm=0"][..], false),
            (
                &["algo=dqn", "loss=huber", "max_grad_norm=0.5", "optimizer=rmsprop"],
                false,
            ),
            (&["algo=ddqn", "max_grad_norm=0"][..], true),
        ] {
            let seeds = [0, 1, 2, 3];
            let mut alone = agents(&seeds, set);
            let mut together = agents(&seeds, set);
            let mut refs: Vec<&mut DqnAgent> = together.iter_mut().collect();
            let group = BatchedAgents::adopt(&mut refs).expect("MLPs of one shape");
            if !direct {
                refs.iter_mut().for_each(|a| a.use_libtorch_update());
            } else if !refs.iter().all(|a| a.updates_directly()) {
                eprintln!("this libtorch has no BLAS to call: no direct updates to compare");
                continue;
            }
            let mut rng = InitRng::new(99);
            for step in 0..300 {
                let batches: Vec<Batch> = seeds.iter().map(|_| batch(&mut rng, 16)).collect();
                let stats = group.update(&mut refs, &batches);
                assert_eq!(matches!(stats, GroupStats::Each(_)), direct);
                for (i, agent) in alone.iter_mut().enumerate() {
                    let (solo, theirs) = (agent.update(&batches[i]).td_loss(), stats.of(i).td_loss());
                    if direct {
                        assert_eq!(solo, theirs, "{set:?} step {step}");
                    }
                    assert!((solo - theirs).abs() < 1e-4 * (1.0 + solo), "{set:?} step {step}");
                }
                if step % 15 == 14 {
                    group.sync_targets(0.05);
                    alone.iter_mut().for_each(|a| a.sync_target(0.05));
                }
            }
            for (a, b) in alone.iter().zip(refs.iter()) {
                for (name, w) in a.online.vs.variables() {
                    let v = &b.online.vs.variables()[&name];
                    assert!(w.allclose(v, 1e-4, 1e-5, false), "{set:?} {name}");
                    if direct {
                        assert!(w.equal(v), "{set:?} {name}: bit for bit");
                    }
                }
                let obs = [0.1f32, -0.2, 0.03, 0.4];
                assert_eq!(a.online.greedy_action(&obs), b.online.greedy_action(&obs));
            }
            let obs: Vec<f32> = (0..16).map(|i| (i as f32 * 0.37).sin()).collect();
            let batched = group.greedy_actions(&obs, 4);
            let each: Vec<usize> = refs
                .iter()
                .zip(obs.chunks(4))
                .map(|(a, o)| a.online.greedy_action(o))
                .collect();
            assert_eq!(batched, each);
        }
    }

    /// The per-row loops (CPU batches) and the tensor expressions (any
    /// device) give a group the same Q(s, a), targets and ∂loss/∂Q.
    #[test]
    fn the_row_loops_and_the_tensor_path_agree() {
        for set in [&["algo=ddqn"][..], &["algo=dqn", "loss=huber"]] {
            let seeds = [0, 1, 2];
            let mut together = agents(&seeds, set);
            let mut refs: Vec<&mut DqnAgent> = together.iter_mut().collect();
            let group = BatchedAgents::adopt(&mut refs).expect("MLPs of one shape");
            let mut rng = InitRng::new(7);
            let batches: Vec<Batch> = seeds.iter().map(|_| batch(&mut rng, 16)).collect();
            let stack =
                |f: fn(&Batch) -> &Tensor| Tensor::stack(&batches.iter().map(f).collect::<Vec<_>>(), 0);
            let (obs, next_obs) = (stack(|b| &b.obs), stack(|b| &b.next_obs));
            tch::no_grad(|| {
                let q_all = BatchedAgents::forward(&group.layers, &obs, None);
                let target = BatchedAgents::forward(&group.target_layers, &next_obs, None);
                let online = group
                    .double
                    .then(|| BatchedAgents::forward(&group.layers, &next_obs, None));
                let loops = group
                    .rows_of(&batches, &q_all, &target, online.as_ref())
                    .expect("CPU rows");
                let tensors = group.tensor_rows(&batches, &q_all, &target, online.as_ref());
                for (a, b, what) in [
                    (&loops.0, &tensors.0, "q"),
                    (&loops.1, &tensors.1, "y"),
                    (&loops.2, &tensors.2, "dq"),
                ] {
                    assert_eq!(a.size(), b.size(), "{set:?} {what}");
                    assert!(a.allclose(b, 1e-6, 1e-7, false), "{set:?} {what}");
                }
            });
        }
    }
}
