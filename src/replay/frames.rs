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
//! vector buffer, `terminated` is stored apart from truncation; n-step
//! returns follow consecutive frames of one episode.
//!
//! A MinAtar game's state is stored here as one "frame" of its C·10·10
//! planes with a stack of one (`replay::frame_layout`): 0/1 as bytes, a
//! state a transition.

use rand::Rng;
use tch::Tensor;

use super::n_step::{self, Step};
use super::prioritized::{Priorities, importance_weights};
use super::{Batch, Sampling, Transition};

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
    sampling: Sampling,
    /// Prioritised replay's tree over the slots, when drawing by priority.
    pub(super) priorities: Option<Priorities>,
    /// Transitions whose n-step windows are not whole yet: not drawn.
    pending: n_step::Pending,
    scratch_obs: Vec<u8>,
    scratch_next: Vec<u8>,
    /// DrQ's random shift of each sampled state: the frames' (width,
    /// height) and the pad in pixels (`augment::random_shift`); None: off.
    shift: Option<((usize, usize), usize)>,
}

impl FrameReplay {
    /// Room for `capacity` transitions of `stack` frames of `frame_len`
    /// bytes. `capacity` must exceed `stack` (the config checks it), so that
    /// the newest transition can always be sampled.
    pub fn new(capacity: usize, stack: usize, frame_len: usize) -> Self {
        Self::with_sampling(capacity, stack, frame_len, Sampling::default())
    }

    /// As [`FrameReplay::new`], drawing batches as `sampling` says.
    pub fn with_sampling(capacity: usize, stack: usize, frame_len: usize, sampling: Sampling) -> Self {
        assert_eq!(sampling.streams, 1, "the frame replay stores one env's frames");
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
            priorities: sampling.priorities(capacity),
            pending: n_step::Pending::new(sampling.n_step),
            sampling,
            shift: None,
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
        // A transition's priority waits for its window (`push`).
        if let Some(p) = &mut self.priorities {
            p.clear(slot);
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
        let slot = (self.written % self.capacity as u64) as usize;
        self.write_frame(t.next_obs, start, Some((t.action, t.reward, t.terminated)));
        self.current_episode = (!t.episode_over).then_some(start);
        for whole in self.pending.push(slot, t.episode_over) {
            if let Some(p) = &mut self.priorities {
                p.add(whole);
            }
        }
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
    /// it has one, its n-step window is whole (or no transition's is yet),
    /// and every frame its state needs is still in the ring.
    fn sampleable(&self, n: u64) -> bool {
        let slot = (n % self.capacity as u64) as usize;
        if !self.has_transition[slot]
            || (self.pending.contains(slot) && self.pending.len() < self.transitions)
        {
            return false;
        }
        let oldest_kept = self.written.saturating_sub(self.capacity as u64);
        let oldest_needed = n.saturating_sub(self.stack as u64).max(self.episode_start[slot]);
        oldest_needed >= oldest_kept
    }

    /// [`FrameReplay::sample_weighted`] with β = 1 (a uniform one-step
    /// minibatch unless this buffer was made otherwise).
    pub fn sample(&mut self, batch_size: usize, rng: &mut impl Rng) -> Batch {
        self.sample_weighted(batch_size, 1.0, rng)
    }

    /// After a gradient step: the slots drawn get priorities from their
    /// errors (nothing under uniform replay).
    pub fn update_priorities(&mut self, slots: &[usize], errors: &[f32]) {
        if let Some(p) = &mut self.priorities {
            p.update(slots, errors);
        }
    }

    /// The frame number that slot `slot` holds now (the slot must hold one).
    fn frame_in(&self, slot: usize) -> u64 {
        let newest = self.written - 1;
        newest - (newest - slot as u64) % self.capacity as u64
    }

    /// The n-step window of the transition ending at frame `n`: its
    /// return and the frame its bootstrap state ends at.
    fn window(&self, n: u64) -> n_step::Window {
        let start = self.episode_start[(n % self.capacity as u64) as usize];
        n_step::window(self.sampling.n_step, self.sampling.gamma, |k| {
            let f = n + k as u64;
            let slot = (f % self.capacity as u64) as usize;
            let next = ((f + 1) % self.capacity as u64) as usize;
            Step {
                reward: self.rewards[slot],
                terminated: self.terminated[slot] != 0.0,
                continues: f + 1 < self.written
                    && self.has_transition[next]
                    && self.episode_start[next] == start,
            }
        })
    }

    /// A minibatch, `obs`/`next_obs` `[B, stack·frame_len]` u8, drawn as
    /// this buffer's sampling says (by priority: importance weights with
    /// exponent `beta`). The buffer must hold a transition.
    /// With each sampled state (s and s′ apart) shifted by up to `pad`
    /// pixels at random, DrQ's augmentation; frames are `width × height`.
    pub fn with_shift(mut self, (width, height): (usize, usize), pad: usize) -> Self {
        self.shift = (pad > 0).then_some(((width, height), pad));
        self
    }

    pub fn sample_weighted(&mut self, batch_size: usize, beta: f64, rng: &mut impl Rng) -> Batch {
        let stored = self.written.min(self.capacity as u64);
        let oldest = self.written - stored;
        let mut obs = std::mem::take(&mut self.scratch_obs);
        let mut next = std::mem::take(&mut self.scratch_next);
        obs.clear();
        next.clear();
        let (mut actions, mut rewards, mut terminated) = (Vec::new(), Vec::new(), Vec::new());
        let (mut discounts, mut probabilities, mut slots) = (Vec::new(), Vec::new(), Vec::new());
        let mut retry = false;
        // Until one window is whole, the pending transitions are drawn
        // uniformly (their priorities wait for their windows).
        let by_priority = self.pending.len() < self.transitions;
        while actions.len() < batch_size {
            let (n, probability) = match &self.priorities {
                Some(_) if !by_priority => (
                    oldest + rng.random_range(0..stored),
                    1.0 / self.transitions as f64,
                ),
                None => (oldest + rng.random_range(0..stored), 0.0),
                Some(p) => {
                    // One draw per stratum; after a stale slot (its stack
                    // partly overwritten) the next draw is from the whole mass.
                    let (j, strata) = if retry {
                        (0, 1)
                    } else {
                        (actions.len(), batch_size)
                    };
                    let (slot, probability) = p.draw(j, strata, rng);
                    (self.frame_in(slot), probability)
                }
            };
            retry = !self.sampleable(n);
            if retry {
                continue;
            }
            let slot = (n % self.capacity as u64) as usize;
            let start = self.episode_start[slot];
            self.append_state(n - 1, start, &mut obs);
            actions.push(self.actions[slot]);
            if self.sampling.n_step == 1 {
                self.append_state(n, start, &mut next);
                rewards.push(self.rewards[slot]);
                terminated.push(self.terminated[slot]);
            } else {
                let w = self.window(n);
                self.append_state(n + w.last as u64, start, &mut next);
                rewards.push(w.reward);
                terminated.push(if w.terminated { 1.0 } else { 0.0 });
                discounts.push(self.sampling.gamma.powi(w.steps as i32) as f32);
            }
            if self.priorities.is_some() {
                probabilities.push(probability);
                slots.push(slot);
            }
        }
        if let Some((size, pad)) = self.shift {
            for states in [&mut obs, &mut next] {
                super::augment::random_shift(states, size, self.stack, pad, rng);
            }
        }
        let (b, d) = (batch_size as i64, (self.stack * self.frame_len) as i64);
        let mut batch = Batch::new(
            Tensor::from_slice(&obs).view([b, d]),
            Tensor::from_slice(&actions).view([b, 1]),
            Tensor::from_slice(&rewards),
            Tensor::from_slice(&next).view([b, d]),
            Tensor::from_slice(&terminated),
        );
        if self.sampling.n_step > 1 {
            batch.discounts = Some(Tensor::from_slice(&discounts));
        }
        if self.priorities.is_some() {
            let sampleable = self.transitions;
            batch.weights = Some(Tensor::from_slice(&importance_weights(
                &probabilities,
                sampleable,
                beta,
            )));
        }
        batch.slots = slots;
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

    #[test]
    fn n_step_returns_follow_one_episode_and_stop_at_its_end() {
        // Episodes 0 and 2 terminate, episode 1 is truncated; step t of an
        // episode has reward t. A ring of 50 holds all 14 transitions; one of
        // 12 has wrapped (the oldest frames are gone); uniform and by priority.
        let lengths = [5usize, 2, 7];
        let (n, gamma) = (3, 0.5);
        for (capacity, priority) in [(50, None), (12, None), (12, Some((0.6, 1e-6)))] {
            let sampling = Sampling {
                n_step: n,
                gamma,
                priority,
                streams: 1,
            };
            let mut buffer = FrameReplay::with_sampling(capacity, 3, 1, sampling);
            let pushed = fill(&mut buffer, &lengths);
            let batch = buffer.sample_weighted(300, 0.5, &mut rand::rngs::StdRng::seed_from_u64(2));
            let obs = Vec::<u8>::try_from(batch.obs.reshape([-1])).expect("u8");
            let next = Vec::<u8>::try_from(batch.next_obs.reshape([-1])).expect("u8");
            let rewards = Vec::<f32>::try_from(&batch.rewards).expect("f32");
            let terminated = Vec::<f32>::try_from(&batch.terminated).expect("f32");
            let discounts = Vec::<f32>::try_from(batch.discounts.as_ref().expect("n-step")).expect("f32");
            let mut seen = std::collections::HashSet::new();
            for (row, (o, nx)) in obs.chunks(3).zip(next.chunks(3)).enumerate() {
                assert!(
                    pushed.iter().any(|(po, _)| po == o),
                    "capacity {capacity}: {o:?} was never pushed"
                );
                let (e, t) = ((o[2] / 20 - 1) as usize, (o[2] % 20 + 1) as usize);
                let len = lengths[e];
                let m = n.min(len - t + 1);
                let want: f64 = (0..m).map(|k| gamma.powi(k as i32) * (t + k) as f64).sum();
                let at = format!("capacity {capacity}, episode {e} step {t}");
                assert!(
                    (f64::from(rewards[row]) - want).abs() < 1e-5,
                    "{at}: {} vs {want}",
                    rewards[row]
                );
                assert_eq!(nx[2], (20 * (e + 1) + t + m - 1) as u8, "bootstrap state, {at}");
                let ends_terminated = t + m - 1 == len && e % 2 == 0;
                assert_eq!(terminated[row] == 1.0, ends_terminated, "{at}");
                assert!((f64::from(discounts[row]) - gamma.powi(m as i32)).abs() < 1e-7);
                seen.insert((e, t));
            }
            if capacity == 50 {
                assert_eq!(seen.len(), 14, "every transition drawn");
            } else {
                // 12 frame slots: the last 12 frames (all of episode 2 and
                // the end of episode 1), less those whose stack is gone.
                assert!(seen.iter().all(|&(e, _)| e >= 1), "{seen:?}");
                assert!(seen.len() >= 7, "{seen:?}");
            }
        }
    }

    #[test]
    fn prioritised_frames_draw_by_priority_and_skip_episode_starts() {
        let sampling = Sampling {
            n_step: 1,
            gamma: 0.99,
            priority: Some((1.0, 1e-6)),
            streams: 1,
        };
        let mut buffer = FrameReplay::with_sampling(50, 3, 1, sampling);
        fill(&mut buffer, &[5, 2]);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let batch = buffer.sample_weighted(64, 0.4, &mut rng);
        assert!(
            batch.slots.iter().all(|&s| buffer.has_transition[s]),
            "first frames are never drawn"
        );
        assert!(batch.weights.is_some());
        // One transition's error far above the rest: it takes most draws.
        let favourite = batch.slots[0];
        let others: Vec<usize> = (0..buffer.capacity)
            .filter(|&s| buffer.has_transition[s] && s != favourite)
            .collect();
        buffer
            .priorities
            .as_mut()
            .expect("priorities")
            .update(&[favourite], &[1000.0]);
        let errors = vec![0.001f32; others.len()];
        buffer
            .priorities
            .as_mut()
            .expect("priorities")
            .update(&others, &errors);
        let batch = buffer.sample_weighted(64, 1.0, &mut rng);
        let hits = batch.slots.iter().filter(|&&s| s == favourite).count();
        assert!(hits >= 60, "{hits} of 64 draws");
        let w = Vec::<f32>::try_from(batch.weights.expect("weights")).expect("f32");
        let (fav, other) = batch
            .slots
            .iter()
            .zip(&w)
            .fold((1.0f32, 0.0f32), |(f, o), (&s, &w)| {
                if s == favourite {
                    (f.min(w), o)
                } else {
                    (f, o.max(w))
                }
            });
        assert!(
            fav < other || hits == 64,
            "the most likely transition weighs least"
        );
    }
}
