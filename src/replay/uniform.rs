//! Uniform experience replay, as SB3's `ReplayBuffer`: a preallocated ring of
//! `capacity` transitions stored as a struct of arrays, sampled uniformly
//! with the run's seeded generator.
//!
//! It stores `terminated`, never `terminated || truncated`: a transition cut
//! by the time limit keeps its bootstrap term (SB3's
//! `handle_timeout_termination`). With `n_step > 1` it also keeps where each
//! episode ended, so that no return runs into the next one.

use rand::Rng;
use tch::Tensor;

use super::n_step::{self, Step};
use super::prioritized::{Priorities, importance_weights};
use super::{Sampling, Transition};

/// A minibatch as tensors: `obs`/`next_obs` `[B, D]` (f32 vectors, or u8
/// frames from the frame replay), `actions` `[B, 1]` i64,
/// `rewards`/`terminated` `[B]` f32; with n-step returns `rewards` are the
/// windows' discounted sums and `discounts` the γ^m their bootstraps take
/// (m the window's length); with prioritised replay `weights` are the
/// importance weights.
pub struct Batch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
    /// `[B]` f32 γ^m, the discount of each row's bootstrap; `None` when every
    /// row is one step (γ).
    pub discounts: Option<Tensor>,
    /// `[B]` f32 importance weights; `None` for uniform replay.
    pub weights: Option<Tensor>,
    /// The ring slots drawn, row by row, for the priority update
    /// (prioritised replay only; empty for uniform replay).
    pub slots: Vec<usize>,
}

impl Batch {
    /// A one-step, uniformly drawn batch of these tensors.
    pub fn new(obs: Tensor, actions: Tensor, rewards: Tensor, next_obs: Tensor, terminated: Tensor) -> Self {
        Self {
            obs,
            actions,
            rewards,
            next_obs,
            terminated,
            discounts: None,
            weights: None,
            slots: Vec::new(),
        }
    }

    /// The same batch on `device`.
    pub fn to_device(&self, device: tch::Device) -> Batch {
        let moved = |t: &Option<Tensor>| t.as_ref().map(|t| t.to_device(device));
        Batch {
            obs: self.obs.to_device(device),
            actions: self.actions.to_device(device),
            rewards: self.rewards.to_device(device),
            next_obs: self.next_obs.to_device(device),
            terminated: self.terminated.to_device(device),
            discounts: moved(&self.discounts),
            weights: moved(&self.weights),
            slots: self.slots.clone(),
        }
    }
}

/// Fixed-capacity ring of transitions.
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<i64>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
    /// Terminated or truncated: the next slot starts another episode.
    episode_over: Vec<bool>,
    /// Next slot to write.
    pos: usize,
    len: usize,
    sampling: Sampling,
    /// Prioritised replay's tree, when drawing by priority.
    pub(super) priorities: Option<Priorities>,
    /// Per env, the transitions whose n-step windows are not whole yet: not drawn.
    pending: Vec<n_step::Pending>,
    /// Scratch space for one batch, reused between samples.
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<i64>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
    discounts: Vec<f32>,
    probabilities: Vec<f64>,
    slots: Vec<usize>,
}

impl Scratch {
    /// Empties every vector, keeping its room.
    fn clear(&mut self) {
        for v in [
            &mut self.obs,
            &mut self.next_obs,
            &mut self.rewards,
            &mut self.terminated,
            &mut self.discounts,
        ] {
            v.clear();
        }
        self.actions.clear();
        self.probabilities.clear();
        self.slots.clear();
    }
}

impl ReplayBuffer {
    /// Allocates room for `capacity` transitions of `obs_dim` floats,
    /// sampled uniformly one step at a time.
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        Self::with_sampling(capacity, obs_dim, Sampling::default())
    }

    /// As [`ReplayBuffer::new`], drawing batches as `sampling` says; the
    /// capacity is rounded down to whole vector steps of `sampling.streams`.
    pub fn with_sampling(capacity: usize, obs_dim: usize, sampling: Sampling) -> Self {
        let streams = sampling.streams.max(1);
        assert!(
            capacity >= streams,
            "capacity {capacity} holds no vector step of {streams} envs"
        );
        let capacity = capacity - capacity % streams;
        Self {
            capacity,
            obs_dim,
            obs: vec![0.0; capacity * obs_dim],
            next_obs: vec![0.0; capacity * obs_dim],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![0.0; capacity],
            episode_over: vec![false; capacity],
            pos: 0,
            len: 0,
            priorities: sampling.priorities(capacity),
            pending: vec![n_step::Pending::new(sampling.n_step); streams],
            sampling,
            scratch: Scratch::default(),
        }
    }

    /// Transitions stored (at most `capacity`).
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stores one transition, overwriting the oldest once full (and, for
    /// the n-step windows, whether its episode ended there).
    pub fn push(&mut self, t: &Transition) {
        let d = self.obs_dim;
        let at = self.pos * d;
        self.obs[at..at + d].copy_from_slice(t.obs);
        self.next_obs[at..at + d].copy_from_slice(t.next_obs);
        self.actions[self.pos] = t.action as i64;
        self.rewards[self.pos] = t.reward as f32;
        self.terminated[self.pos] = if t.terminated { 1.0 } else { 0.0 };
        self.episode_over[self.pos] = t.episode_over;
        // Drawable, and under prioritised replay at the largest priority so
        // far, once its n-step window is whole.
        if let Some(p) = &mut self.priorities {
            p.clear(self.pos);
        }
        let stream = self.pos % self.pending.len();
        for whole in self.pending[stream].push(self.pos, t.episode_over) {
            if let Some(p) = &mut self.priorities {
                p.add(whole);
            }
        }
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// [`ReplayBuffer::sample_weighted`] with β = 1 (a uniform one-step
    /// minibatch unless this buffer was made otherwise).
    pub fn sample(&mut self, batch_size: usize, rng: &mut impl Rng) -> Batch {
        self.sample_weighted(batch_size, 1.0, rng)
    }

    /// A minibatch as this buffer's sampling says: uniform or by priority
    /// (importance weights with exponent `beta`), one step or n-step
    /// returns. The buffer must not be empty.
    pub fn sample_weighted(&mut self, batch_size: usize, beta: f64, rng: &mut impl Rng) -> Batch {
        let d = self.obs_dim;
        let mut s = std::mem::take(&mut self.scratch);
        s.clear();
        let streams = self.pending.len();
        // The newest step of each env: the last vector step's slots.
        let newest = |at: usize| (self.pos + self.capacity - 1 - at) % self.capacity < streams;
        // Until one window is whole (the first steps of the first episode),
        // the pending ones are drawn uniformly, their windows cut at the
        // newest step.
        let wait = self.pending.iter().map(n_step::Pending::len).sum::<usize>() < self.len;
        for j in 0..batch_size {
            let i = match (&self.priorities, wait) {
                (Some(p), true) => {
                    let (i, probability) = p.draw(j, batch_size, rng);
                    s.probabilities.push(probability);
                    s.slots.push(i);
                    i
                }
                (priorities, _) => {
                    let i = loop {
                        let i = rng.random_range(0..self.len);
                        if !(wait && self.pending[i % streams].contains(i)) {
                            break i;
                        }
                    };
                    if priorities.is_some() {
                        s.probabilities.push(1.0 / self.len as f64);
                        s.slots.push(i);
                    }
                    i
                }
            };
            s.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            s.actions.push(self.actions[i]);
            let mut last = i;
            if self.sampling.n_step == 1 {
                s.rewards.push(self.rewards[i]);
                s.terminated.push(self.terminated[i]);
            } else {
                let w = n_step::window(self.sampling.n_step, self.sampling.gamma, |k| {
                    let at = (i + k * streams) % self.capacity;
                    Step {
                        reward: self.rewards[at],
                        terminated: self.terminated[at] != 0.0,
                        continues: !self.episode_over[at] && !newest(at),
                    }
                });
                last = (i + w.last * streams) % self.capacity;
                s.rewards.push(w.reward);
                s.terminated.push(if w.terminated { 1.0 } else { 0.0 });
                s.discounts.push(self.sampling.gamma.powi(w.steps as i32) as f32);
            }
            s.next_obs
                .extend_from_slice(&self.next_obs[last * d..(last + 1) * d]);
        }
        let b = batch_size as i64;
        let mut batch = Batch::new(
            Tensor::from_slice(&s.obs).view([b, d as i64]),
            Tensor::from_slice(&s.actions).view([b, 1]),
            Tensor::from_slice(&s.rewards),
            Tensor::from_slice(&s.next_obs).view([b, d as i64]),
            Tensor::from_slice(&s.terminated),
        );
        if self.sampling.n_step > 1 {
            batch.discounts = Some(Tensor::from_slice(&s.discounts));
        }
        if self.priorities.is_some() {
            batch.weights = Some(Tensor::from_slice(&importance_weights(
                &s.probabilities,
                self.len,
                beta,
            )));
        }
        batch.slots = s.slots.clone();
        self.scratch = s;
        batch
    }

    /// After a gradient step: the slots drawn get priorities from their
    /// errors (nothing under uniform replay).
    pub fn update_priorities(&mut self, slots: &[usize], errors: &[f32]) {
        if let Some(p) = &mut self.priorities {
            p.update(slots, errors);
        }
    }

    /// The stored transition at ring slot `i` (for tests and inspection).
    pub fn get(&self, i: usize) -> (&[f32], i64, f32, &[f32], bool) {
        let d = self.obs_dim;
        (
            &self.obs[i * d..(i + 1) * d],
            self.actions[i],
            self.rewards[i],
            &self.next_obs[i * d..(i + 1) * d],
            self.terminated[i] != 0.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn filled(capacity: usize, n: usize) -> ReplayBuffer {
        let mut buf = ReplayBuffer::new(capacity, 2);
        for t in 0..n {
            let v = t as f32;
            buf.push(&Transition {
                obs: &[v, -v],
                action: t % 2,
                reward: t as f64,
                next_obs: &[v + 1.0, -v - 1.0],
                terminated: t % 3 == 0,
                episode_over: t % 3 == 0,
            });
        }
        buf
    }

    #[test]
    fn wraps_around_overwriting_the_oldest() {
        let buf = filled(3, 5);
        assert_eq!(buf.len(), 3);
        // Transitions 3 and 4 overwrote slots 0 and 1; slot 2 still holds 2.
        assert_eq!(buf.get(0).0, &[3.0, -3.0]);
        assert_eq!(buf.get(1).0, &[4.0, -4.0]);
        assert_eq!(buf.get(2).0, &[2.0, -2.0]);
        assert!(buf.get(0).4);
        assert!(!buf.get(1).4);
    }

    #[test]
    fn samples_are_seeded_and_rows_stay_together() {
        let mut a = filled(10, 25);
        let mut b = filled(10, 25);
        let (ba, bb) = (
            a.sample(32, &mut StdRng::seed_from_u64(1)),
            b.sample(32, &mut StdRng::seed_from_u64(1)),
        );
        assert!(ba.obs.equal(&bb.obs) && ba.actions.equal(&bb.actions));
        assert_eq!(ba.obs.size(), vec![32, 2]);
        assert_eq!(ba.actions.size(), vec![32, 1]);
        // Every row's parts come from one transition t: obs = (t, −t), next = t + 1, reward = t.
        let obs = Vec::<f32>::try_from(ba.obs.flatten(0, 1)).unwrap_or_default();
        let next = Vec::<f32>::try_from(ba.next_obs.flatten(0, 1)).unwrap_or_default();
        let rewards = Vec::<f32>::try_from(&ba.rewards).unwrap_or_default();
        let term = Vec::<f32>::try_from(&ba.terminated).unwrap_or_default();
        for r in 0..32 {
            let t = obs[2 * r];
            assert!((15.0..25.0).contains(&t), "only the newest 10 remain");
            assert_eq!(obs[2 * r + 1], -t);
            assert_eq!(next[2 * r], t + 1.0);
            assert_eq!(rewards[r], t);
            assert_eq!(term[r], if (t as usize).is_multiple_of(3) { 1.0 } else { 0.0 });
        }
    }

    /// Episodes of one-float observations [t]: t = 0..=4 (rewards 1..=5, t = 4
    /// terminates), 5..=7 (rewards 10, 20, 30, truncated at 7), then 8, 9
    /// (rewards 100, 200, the episode still under way).
    fn episodes(capacity: usize, sampling: Sampling) -> ReplayBuffer {
        let mut buf = ReplayBuffer::with_sampling(capacity, 1, sampling);
        let rewards = [1.0, 2.0, 3.0, 4.0, 5.0, 10.0, 20.0, 30.0, 100.0, 200.0];
        for (t, &reward) in rewards.iter().enumerate() {
            buf.push(&Transition {
                obs: &[t as f32],
                action: 0,
                reward,
                next_obs: &[t as f32 + 1.0],
                terminated: t == 4,
                episode_over: t == 4 || t == 7,
            });
        }
        buf
    }

    /// Two envs' steps interleaved slot by slot give each env the n-step
    /// windows it would get alone: the same returns, bootstraps and
    /// discounts, the same starts left out while their windows are not
    /// whole, and never a window that mixes the two envs.
    #[test]
    fn interleaved_envs_keep_their_own_n_step_windows() {
        let sampling = |streams| Sampling {
            n_step: 3,
            gamma: 0.5,
            priority: None,
            streams,
        };
        // Env e's step t: obs 100·e + t, reward 10·e + t + 1; env 0's
        // episodes end at t = 4 (terminated) and 9 (truncated), env 1's at 6.
        let ends = |e: usize, t: usize| match e {
            0 => (t == 4, t == 4 || t == 9),
            _ => (t == 6, t == 6),
        };
        let transition = |e: usize, t: usize, obs: &mut [f32; 2]| {
            let (terminated, over) = ends(e, t);
            obs[0] = (100 * e + t) as f32;
            obs[1] = obs[0] + 0.5;
            (10 * e + t + 1, terminated, over)
        };
        let mut both = ReplayBuffer::with_sampling(40, 1, sampling(2));
        let mut alone = [
            ReplayBuffer::with_sampling(20, 1, sampling(1)),
            ReplayBuffer::with_sampling(20, 1, sampling(1)),
        ];
        for t in 0..12 {
            for (e, single) in alone.iter_mut().enumerate() {
                let mut obs = [0f32; 2];
                let (reward, terminated, over) = transition(e, t, &mut obs);
                let step = Transition {
                    obs: &obs[..1],
                    action: 0,
                    reward: reward as f64,
                    next_obs: &obs[1..],
                    terminated,
                    episode_over: over,
                };
                both.push(&step);
                single.push(&step);
            }
        }
        type Row = (u32, u32, bool, u32, u32);
        let rows = |buf: &mut ReplayBuffer| -> std::collections::BTreeSet<Row> {
            let batch = buf.sample(2000, &mut StdRng::seed_from_u64(3));
            let v = |t: &Tensor| Vec::<f32>::try_from(&t.reshape([-1])).expect("f32");
            let (obs, next, rewards, term) = (
                v(&batch.obs),
                v(&batch.next_obs),
                v(&batch.rewards),
                v(&batch.terminated),
            );
            let discounts = v(batch.discounts.as_ref().expect("n-step"));
            (0..2000)
                .map(|r| {
                    let bits = |x: f32| (x * 8.0) as u32;
                    (
                        bits(obs[r]),
                        bits(rewards[r]),
                        term[r] == 1.0,
                        bits(next[r]),
                        bits(discounts[r]),
                    )
                })
                .collect()
        };
        let mut expected = rows(&mut alone[0]);
        expected.extend(rows(&mut alone[1]));
        assert_eq!(rows(&mut both), expected);
        assert!(expected.len() > 15, "most starts drawn ({})", expected.len());
    }

    #[test]
    fn n_step_targets_equal_hand_computed_windows() {
        let sampling = Sampling {
            n_step: 3,
            gamma: 0.5,
            priority: None,
            streams: 1,
        };
        // start t: (return, terminated, bootstrap state, m)
        let want = [
            (0, 2.75, false, 3.0, 3), // 1 + 0.5·2 + 0.25·3
            (1, 4.5, false, 4.0, 3),  // 2 + 0.5·3 + 0.25·4
            (2, 6.25, true, 5.0, 3),  // 3 + 0.5·4 + 0.25·5, the termination at t = 4
            (3, 6.5, true, 5.0, 2),   // a termination inside the window
            (4, 5.0, true, 5.0, 1),
            (5, 27.5, false, 8.0, 3), // 10 + 0.5·20 + 0.25·30, truncated at its last step
            (6, 35.0, false, 8.0, 2), // a truncation inside the window: bootstrap from it
            (7, 30.0, false, 8.0, 1), // never into the next episode
                                      // 8 and 9 start the episode under way: their windows would be cut
                                      // at the newest step, so they wait (never drawn here).
        ];
        // 10 slots, and 6 (the ring wrapped: t = 4..=9 remain, windows cross its end).
        for capacity in [10, 6] {
            let mut buf = episodes(capacity, sampling);
            let batch = buf.sample(400, &mut StdRng::seed_from_u64(4));
            let obs = Vec::<f32>::try_from(&batch.obs.reshape([-1])).expect("f32");
            let next = Vec::<f32>::try_from(&batch.next_obs.reshape([-1])).expect("f32");
            let rewards = Vec::<f32>::try_from(&batch.rewards).expect("f32");
            let term = Vec::<f32>::try_from(&batch.terminated).expect("f32");
            let discounts = Vec::<f32>::try_from(batch.discounts.as_ref().expect("n-step")).expect("f32");
            let mut seen = std::collections::HashSet::new();
            for row in 0..400 {
                let t = obs[row] as usize;
                assert!(t < 8, "capacity {capacity}: start {t}'s window is not whole yet");
                let (_, g, terminated, bootstrap, m) = want[t];
                assert_eq!(
                    (rewards[row], term[row] == 1.0, next[row]),
                    (g, terminated, bootstrap),
                    "capacity {capacity}, start {t}"
                );
                assert_eq!(discounts[row], 0.5f32.powi(m));
                seen.insert(t);
            }
            assert_eq!(
                seen.len(),
                capacity - 2,
                "capacity {capacity}: every stored start with a whole window drawn"
            );
        }
        // One more step of the episode under way makes 8's window whole.
        let mut buf = episodes(10, sampling);
        buf.push(&Transition {
            obs: &[10.0],
            action: 0,
            reward: 400.0,
            next_obs: &[11.0],
            terminated: false,
            episode_over: false,
        });
        let batch = buf.sample(400, &mut StdRng::seed_from_u64(4));
        let obs = Vec::<f32>::try_from(&batch.obs.reshape([-1])).expect("f32");
        let rewards = Vec::<f32>::try_from(&batch.rewards).expect("f32");
        let eight: Vec<f32> = (0..400).filter(|&r| obs[r] == 8.0).map(|r| rewards[r]).collect();
        assert!(!eight.is_empty() && eight.iter().all(|&g| g == 100.0 + 0.5 * 200.0 + 0.25 * 400.0));
        assert!(obs.iter().all(|&t| t != 9.0 && t != 10.0), "9 and 10 still wait");
    }

    #[test]
    fn prioritised_sampling_favours_large_errors_and_weights_them_least() {
        let sampling = Sampling {
            n_step: 1,
            gamma: 0.99,
            priority: Some((0.6, 1e-6)),
            streams: 1,
        };
        let mut buf = episodes(10, sampling);
        let mut rng = StdRng::seed_from_u64(5);
        let first = buf.sample_weighted(10, 0.4, &mut rng);
        // Everything at the same (largest) priority: one draw per stratum, weights 1.
        let w = Vec::<f32>::try_from(first.weights.expect("weights")).expect("f32");
        assert!(w.iter().all(|&x| (x - 1.0).abs() < 1e-6), "{w:?}");
        let mut sorted = first.slots.clone();
        sorted.sort();
        assert_eq!(sorted, (0..10).collect::<Vec<_>>(), "stratified: each slot once");
        let errors: Vec<f32> = (0..10).map(|s| if s == 3 { 50.0 } else { 0.1 }).collect();
        buf.priorities
            .as_mut()
            .expect("priorities")
            .update(&(0..10).collect::<Vec<_>>(), &errors);
        let batch = buf.sample_weighted(1000, 1.0, &mut rng);
        let hits = batch.slots.iter().filter(|&&s| s == 3).count();
        // P(3) = 50^0.6 / (50^0.6 + 9 · 0.1^0.6) = 0.822 (binomial sd 12).
        assert!((780..865).contains(&hits), "{hits} of 1000");
        let w = Vec::<f32>::try_from(batch.weights.expect("weights")).expect("f32");
        for (&s, &wi) in batch.slots.iter().zip(&w) {
            // β = 1: w ∝ 1/P, the least likely (P = 0.01975) at 1.
            let want = if s == 3 { 0.019_752 / 0.822_232 } else { 1.0 };
            assert!((f64::from(wi) - want).abs() < 2e-3, "slot {s}: {wi}");
        }
    }
}
