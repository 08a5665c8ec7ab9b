//! Replay for stacked-frame observations that stores each frame once.
//!
//! A pixel observation is `stack` frames, and consecutive observations
//! share all but one, so storing `obs` and `next_obs` whole costs
//! 2 × stack frames a transition (56 KB at 84 × 84 × 4 as u8, four times
//! that as f32). Here a transition stores one frame, the newest of its
//! `next_obs`, as u8, plus the first frame of each episode; states are put
//! back together at sampling time from the frames before them.
//!
//! Episodes never mix: a state's frames stop at its episode's first frame,
//! which pads the stack as the pixel wrapper does at a reset. A transition
//! whose frames have partly been overwritten is never sampled. As in the
//! vector buffer, `terminated` is stored apart from truncation.

use rand::Rng;
use tch::Tensor;

use super::{Batch, Transition};

/// Fixed-capacity ring of frames, with the transition that led to each.
pub struct FrameReplay {
    /// Frame slots in the ring.
    capacity: usize,
    frame_len: usize,
    stack: usize,
    /// `capacity` frames of `frame_len` grey levels.
    frames: Vec<u8>,
    /// Per slot: the global number of the first frame of its episode.
    episode_start: Vec<u64>,
    /// Per slot: whether a transition ends in this frame (false for a
    /// frame that starts an episode).
    has_transition: Vec<bool>,
    actions: Vec<i64>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
    /// Frames written so far; frame number n lives in slot n % capacity.
    written: u64,
    /// Transitions stored and still sampleable slots (upper bound).
    transitions: usize,
    /// The first frame number of the episode under way; None between episodes.
    current_episode: Option<u64>,
    scratch_obs: Vec<u8>,
    scratch_next: Vec<u8>,
}

impl FrameReplay {
    /// Room for `capacity` transitions of `stack` frames of `frame_len`
    /// bytes. `capacity` must exceed `stack` (the config checks it), so that
    /// the newest transition can always be sampled.
    pub fn new(capacity: usize, stack: usize, frame_len: usize) -> Self {
        debug_assert!(
            capacity > stack,
            "capacity {capacity} must exceed the stack {stack}"
        );
        Self {
            capacity,
            frame_len,
            stack,
            frames: vec![0; capacity * frame_len],
            episode_start: vec![0; capacity],
            has_transition: vec![false; capacity],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![0.0; capacity],
            written: 0,
            transitions: 0,
            current_episode: None,
            scratch_obs: Vec::new(),
            scratch_next: Vec::new(),
        }
    }

    /// Transitions stored (at most `capacity`).
    pub fn len(&self) -> usize {
        self.transitions
    }

    pub fn is_empty(&self) -> bool {
        self.transitions == 0
    }

    /// Writes the newest frame of `stacked` into the next slot.
    fn write_frame(&mut self, stacked: &[f32], start: u64, transition: Option<(usize, f64, bool)>) {
        let n = self.written;
        let slot = (n % self.capacity as u64) as usize;
        if self.has_transition[slot] {
            self.transitions -= 1;
        }
        let newest = &stacked[stacked.len() - self.frame_len..];
        let at = slot * self.frame_len;
        for (dst, &g) in self.frames[at..at + self.frame_len].iter_mut().zip(newest) {
            *dst = g.clamp(0.0, 255.0) as u8;
        }
        self.episode_start[slot] = start;
        self.has_transition[slot] = transition.is_some();
        if let Some((action, reward, terminated)) = transition {
            self.actions[slot] = action as i64;
            self.rewards[slot] = reward as f32;
            self.terminated[slot] = if terminated { 1.0 } else { 0.0 };
            self.transitions += 1;
        }
        self.written += 1;
    }

    /// Stores one transition. `episode_over` (terminated or truncated) says
    /// that the next push starts a new episode, whose `obs` frame is then
    /// stored first. Observations are the pixel wrapper's: `stack` frames,
    /// oldest first, grey levels in [0, 255].
    pub fn push(&mut self, t: &Transition) {
        let start = match self.current_episode {
            Some(start) => start,
            None => {
                let start = self.written;
                self.write_frame(t.obs, start, None);
                start
            }
        };
        self.write_frame(t.next_obs, start, Some((t.action, t.reward, t.terminated)));
        self.current_episode = (!t.episode_over).then_some(start);
    }

    /// Appends the `stack` frames that end at frame number `end` to `out`,
    /// repeating the episode's first frame before it.
    fn append_state(&self, end: u64, start: u64, out: &mut Vec<u8>) {
        for k in (0..self.stack as u64).rev() {
            let n = end.saturating_sub(k).max(start);
            let at = (n % self.capacity as u64) as usize * self.frame_len;
            out.extend_from_slice(&self.frames[at..at + self.frame_len]);
        }
    }

    /// Whether the transition ending at frame number `n` can be sampled:
    /// it has one, and every frame its state needs is still in the ring.
    fn sampleable(&self, n: u64) -> bool {
        let slot = (n % self.capacity as u64) as usize;
        if !self.has_transition[slot] {
            return false;
        }
        let oldest_kept = self.written.saturating_sub(self.capacity as u64);
        let oldest_needed = n.saturating_sub(self.stack as u64).max(self.episode_start[slot]);
        oldest_needed >= oldest_kept
    }

    /// A uniform minibatch: `obs`/`next_obs` `[B, stack·frame_len]` u8.
    /// The buffer must hold a transition.
    pub fn sample(&mut self, batch_size: usize, rng: &mut impl Rng) -> Batch {
        let stored = self.written.min(self.capacity as u64);
        let oldest = self.written - stored;
        let mut obs = std::mem::take(&mut self.scratch_obs);
        let mut next = std::mem::take(&mut self.scratch_next);
        obs.clear();
        next.clear();
        let (mut actions, mut rewards, mut terminated) = (Vec::new(), Vec::new(), Vec::new());
        while actions.len() < batch_size {
            let n = oldest + rng.random_range(0..stored);
            if !self.sampleable(n) {
                continue;
            }
            let slot = (n % self.capacity as u64) as usize;
            let start = self.episode_start[slot];
            self.append_state(n - 1, start, &mut obs);
            self.append_state(n, start, &mut next);
            actions.push(self.actions[slot]);
            rewards.push(self.rewards[slot]);
            terminated.push(self.terminated[slot]);
        }
        let (b, d) = (batch_size as i64, (self.stack * self.frame_len) as i64);
        let batch = Batch {
            obs: Tensor::from_slice(&obs).view([b, d]),
            actions: Tensor::from_slice(&actions).view([b, 1]),
            rewards: Tensor::from_slice(&rewards),
            next_obs: Tensor::from_slice(&next).view([b, d]),
            terminated: Tensor::from_slice(&terminated),
        };
        self.scratch_obs = obs;
        self.scratch_next = next;
        batch
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A stack of `stack` one-byte "frames" from the values given, oldest first.
    fn stacked(values: &[u8]) -> Vec<f32> {
        values.iter().map(|&v| v as f32).collect()
    }

    /// Feeds episodes of one-byte frames (episode e's frame at step t is
    /// 20·(e + 1) + t, episodes shorter than 20) into a buffer, stacked as
    /// the pixel wrapper stacks them, and returns every (obs, next_obs) pushed.
    fn fill(buffer: &mut FrameReplay, episodes: &[usize]) -> Vec<(Vec<u8>, Vec<u8>)> {
        let mut pushed = Vec::new();
        for (e, &len) in episodes.iter().enumerate() {
            let frame = |t: usize| (20 * (e + 1) + t) as u8;
            let mut stack = vec![frame(0); 3];
            for t in 1..=len {
                let mut next = stack[1..].to_vec();
                next.push(frame(t));
                let over = t == len;
                buffer.push(&Transition {
                    obs: &stacked(&stack),
                    action: t % 2,
                    reward: t as f64,
                    next_obs: &stacked(&next),
                    terminated: over && e % 2 == 0,
                    episode_over: over,
                });
                pushed.push((stack.clone(), next.clone()));
                stack = next;
            }
        }
        pushed
    }

    #[test]
    fn sampled_states_are_stored_stacks_and_never_cross_an_episode_start() {
        let mut buffer = FrameReplay::new(50, 3, 1);
        let pushed = fill(&mut buffer, &[5, 2, 7, 1, 4]);
        assert_eq!(buffer.len(), 19);
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let batch = buffer.sample(200, &mut rng);
        let obs = Vec::<u8>::try_from(batch.obs.reshape([-1])).expect("u8");
        let next = Vec::<u8>::try_from(batch.next_obs.reshape([-1])).expect("u8");
        for (o, n) in obs.chunks(3).zip(next.chunks(3)) {
            assert!(
                pushed.iter().any(|(po, pn)| po == o && pn == n),
                "sampled {o:?} → {n:?} was never pushed"
            );
        }
    }

    #[test]
    fn overwritten_frames_are_never_sampled_and_rewards_follow_their_frames() {
        // 8 frame slots, episodes longer than the ring: old frames go.
        let mut buffer = FrameReplay::new(8, 3, 1);
        let pushed = fill(&mut buffer, &[6, 9, 3]);
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let batch = buffer.sample(100, &mut rng);
        let obs = Vec::<u8>::try_from(batch.obs.reshape([-1])).expect("u8");
        let next = Vec::<u8>::try_from(batch.next_obs.reshape([-1])).expect("u8");
        let rewards = Vec::<f32>::try_from(batch.rewards).expect("f32");
        for ((o, n), r) in obs.chunks(3).zip(next.chunks(3)).zip(rewards) {
            assert!(pushed.iter().any(|(po, pn)| po == o && pn == n), "{o:?} → {n:?}");
            // The reward pushed with a transition is its step t, the newest frame's offset.
            assert_eq!(r as u8, n[2] % 20, "reward of {n:?}");
        }
    }
}
