//! Uniform experience replay, as SB3's `ReplayBuffer`: a preallocated ring of
//! `capacity` transitions stored as a struct of arrays, sampled uniformly
//! with the run's seeded generator.
//!
//! It stores `terminated`, never `terminated || truncated`: a transition cut
//! by the time limit keeps its bootstrap term (SB3's
//! `handle_timeout_termination`).

use rand::Rng;
use tch::Tensor;

use super::Transition;

/// A minibatch as tensors: `obs`/`next_obs` `[B, D]` (f32 vectors, or u8
/// frames from the frame replay), `actions` `[B, 1]` i64,
/// `rewards`/`terminated` `[B]` f32.
pub struct Batch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
}

impl Batch {
    /// The same batch on `device`.
    pub fn to_device(&self, device: tch::Device) -> Batch {
        Batch {
            obs: self.obs.to_device(device),
            actions: self.actions.to_device(device),
            rewards: self.rewards.to_device(device),
            next_obs: self.next_obs.to_device(device),
            terminated: self.terminated.to_device(device),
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
    /// Next slot to write.
    pos: usize,
    len: usize,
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
}

impl ReplayBuffer {
    /// Allocates room for `capacity` transitions of `obs_dim` floats.
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        Self {
            capacity,
            obs_dim,
            obs: vec![0.0; capacity * obs_dim],
            next_obs: vec![0.0; capacity * obs_dim],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![0.0; capacity],
            pos: 0,
            len: 0,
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

    /// Stores one transition, overwriting the oldest once full.
    /// (`episode_over` is not needed here: each transition keeps its own `next_obs`.)
    pub fn push(&mut self, t: &Transition) {
        let d = self.obs_dim;
        let at = self.pos * d;
        self.obs[at..at + d].copy_from_slice(t.obs);
        self.next_obs[at..at + d].copy_from_slice(t.next_obs);
        self.actions[self.pos] = t.action as i64;
        self.rewards[self.pos] = t.reward as f32;
        self.terminated[self.pos] = if t.terminated { 1.0 } else { 0.0 };
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// A uniform minibatch as tensors. The buffer must not be empty.
    pub fn sample(&mut self, batch_size: usize, rng: &mut impl Rng) -> Batch {
        let d = self.obs_dim;
        let s = &mut self.scratch;
        s.obs.clear();
        s.next_obs.clear();
        s.actions.clear();
        s.rewards.clear();
        s.terminated.clear();
        for _ in 0..batch_size {
            let i = rng.random_range(0..self.len);
            s.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            s.next_obs.extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            s.actions.push(self.actions[i]);
            s.rewards.push(self.rewards[i]);
            s.terminated.push(self.terminated[i]);
        }
        let b = batch_size as i64;
        Batch {
            obs: Tensor::from_slice(&s.obs).view([b, d as i64]),
            actions: Tensor::from_slice(&s.actions).view([b, 1]),
            rewards: Tensor::from_slice(&s.rewards),
            next_obs: Tensor::from_slice(&s.next_obs).view([b, d as i64]),
            terminated: Tensor::from_slice(&s.terminated),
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
}
