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
//!
//! With several envs (`num_envs`), each env's frames go to a lane of their
//! own, an equal share of the ring, because a state is put back together
//! from the frames just before it in its env. A vector step pushes one
//! transition an env in env order, so push k belongs to env k mod
//! `num_envs`; a draw is uniform over every lane's frames (or by priority
//! over all slots), as one env's draw is over its ring.

use rand::Rng;
use tch::Tensor;

use super::n_step::{self, Step};
use super::prioritized::{Priorities, importance_weights};
use super::{Batch, Sampling, Transition};

/// Fixed-capacity ring of frames, with the transition that led to each.
pub struct FrameReplay {
    /// Frame slots a lane; the ring holds `lanes.len()` lanes of them.
    lane_capacity: usize,
    frame_len: usize,
    stack: usize,
    /// Every slot's frame of `frame_len` grey levels.
    frames: Vec<u8>,
    /// Per slot: the number (in its lane) of the first frame of its episode.
    episode_start: Vec<u64>,
    /// Per slot: whether a transition ends in this frame (false for a
    /// frame that starts an episode).
    has_transition: Vec<bool>,
    actions: Vec<i64>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
    /// One env's frames each.
    lanes: Vec<Lane>,
    /// The lane the next push is for (pushes come in env order).
    next_lane: usize,
    /// Transitions stored and still sampleable slots (upper bound).
    transitions: usize,
    sampling: Sampling,
    /// Prioritised replay's tree over the slots, when drawing by priority.
    pub(super) priorities: Option<Priorities>,
    scratch_obs: Vec<u8>,
    scratch_next: Vec<u8>,
    /// DrQ's random shift of each sampled state: the frames' (width,
    /// height) and the pad in pixels (`augment::random_shift`); None: off.
    shift: Option<((usize, usize), usize)>,
}

/// One env's share of the ring: its frame number n lives in slot
/// `lane · lane_capacity + n % lane_capacity`.
struct Lane {
    /// Frames this env has written so far.
    written: u64,
    /// The first frame number of its episode under way; None between episodes.
    current_episode: Option<u64>,
    /// Its transitions whose n-step windows are not whole yet: not drawn.
    pending: n_step::Pending,
}

impl FrameReplay {
    /// Room for `capacity` transitions of `stack` frames of `frame_len`
    /// bytes. `capacity` must exceed `stack` (the config checks it), so that
    /// the newest transition can always be sampled.
    pub fn new(capacity: usize, stack: usize, frame_len: usize) -> Self {
        Self::with_sampling(capacity, stack, frame_len, Sampling::default())
    }

    /// As [`FrameReplay::new`], drawing batches as `sampling` says; with
    /// `sampling.streams` envs, each gets `capacity / streams` frame slots
    /// (the config checks that they exceed the stack).
    pub fn with_sampling(capacity: usize, stack: usize, frame_len: usize, sampling: Sampling) -> Self {
        let streams = sampling.streams.max(1);
        let lane_capacity = capacity / streams;
        debug_assert!(
            lane_capacity > stack,
            "capacity {capacity} over {streams} envs must exceed the stack {stack}"
        );
        let capacity = lane_capacity * streams;
        let lane = || Lane {
            written: 0,
            current_episode: None,
            pending: n_step::Pending::new(sampling.n_step),
        };
        Self {
            lane_capacity,
            frame_len,
            stack,
            frames: vec![0; capacity * frame_len],
            episode_start: vec![0; capacity],
            has_transition: vec![false; capacity],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![0.0; capacity],
            lanes: (0..streams).map(|_| lane()).collect(),
            next_lane: 0,
            transitions: 0,
            priorities: sampling.priorities(capacity),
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

    /// The slot lane `lane`'s frame number `n` lives in.
    fn slot(&self, lane: usize, n: u64) -> usize {
        lane * self.lane_capacity + (n % self.lane_capacity as u64) as usize
    }

    /// Writes the newest frame of `stacked` into lane `lane`'s next slot.
    fn write_frame(
        &mut self,
        lane: usize,
        stacked: &[f32],
        start: u64,
        transition: Option<(usize, f64, bool)>,
    ) {
        let n = self.lanes[lane].written;
        let slot = self.slot(lane, n);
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
        self.lanes[lane].written += 1;
    }

    /// Stores one transition, of the env whose turn it is (pushes come one
    /// an env, in env order). `episode_over` (terminated or truncated) says
    /// that that env's next push starts a new episode, whose `obs` frame is
    /// then stored first. Observations are the pixel wrapper's: `stack`
    /// frames, oldest first, grey levels in [0, 255].
    pub fn push(&mut self, t: &Transition) {
        let lane = self.next_lane;
        self.next_lane = (lane + 1) % self.lanes.len();
        let start = match self.lanes[lane].current_episode {
            Some(start) => start,
            None => {
                let start = self.lanes[lane].written;
                self.write_frame(lane, t.obs, start, None);
                start
            }
        };
        let slot = self.slot(lane, self.lanes[lane].written);
        self.write_frame(lane, t.next_obs, start, Some((t.action, t.reward, t.terminated)));
        self.lanes[lane].current_episode = (!t.episode_over).then_some(start);
        for whole in self.lanes[lane].pending.push(slot, t.episode_over) {
            if let Some(p) = &mut self.priorities {
                p.add(whole);
            }
        }
    }

    /// Appends the `stack` frames of lane `lane` that end at its frame
    /// number `end` to `out`, repeating the episode's first frame before it.
    fn append_state(&self, lane: usize, end: u64, start: u64, out: &mut Vec<u8>) {
        for k in (0..self.stack as u64).rev() {
            let n = end.saturating_sub(k).max(start);
            let at = self.slot(lane, n) * self.frame_len;
            out.extend_from_slice(&self.frames[at..at + self.frame_len]);
        }
    }

    /// Whether the transition ending at lane `lane`'s frame number `n` can
    /// be sampled: it has one, its n-step window is whole (or no
    /// transition's is yet), and every frame its state needs is still in
    /// the ring.
    fn sampleable(&self, lane: usize, n: u64) -> bool {
        let slot = self.slot(lane, n);
        if !self.has_transition[slot] || (self.is_pending(slot) && self.pending() < self.transitions) {
            return false;
        }
        let oldest_kept = self.lanes[lane].written.saturating_sub(self.lane_capacity as u64);
        let oldest_needed = n.saturating_sub(self.stack as u64).max(self.episode_start[slot]);
        oldest_needed >= oldest_kept
    }

    /// Transitions whose n-step windows are not whole yet, over every lane.
    fn pending(&self) -> usize {
        self.lanes.iter().map(|l| l.pending.len()).sum()
    }

    fn is_pending(&self, slot: usize) -> bool {
        self.lanes[slot / self.lane_capacity].pending.contains(slot)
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

    /// The (lane, frame number) that slot `slot` holds now (the slot must hold one).
    fn frame_in(&self, slot: usize) -> (usize, u64) {
        let (lane, at) = (slot / self.lane_capacity, (slot % self.lane_capacity) as u64);
        let newest = self.lanes[lane].written - 1;
        (lane, newest - (newest - at) % self.lane_capacity as u64)
    }

    /// The n-step window of the transition ending at lane `lane`'s frame
    /// `n`: its return and the frame its bootstrap state ends at.
    fn window(&self, lane: usize, n: u64) -> n_step::Window {
        let start = self.episode_start[self.slot(lane, n)];
        let written = self.lanes[lane].written;
        n_step::window(self.sampling.n_step, self.sampling.gamma, |k| {
            let f = n + k as u64;
            let (slot, next) = (self.slot(lane, f), self.slot(lane, f + 1));
            Step {
                reward: self.rewards[slot],
                terminated: self.terminated[slot] != 0.0,
                continues: f + 1 < written && self.has_transition[next] && self.episode_start[next] == start,
            }
        })
    }

    /// A uniform draw over every lane's stored frames: (lane, frame number).
    fn uniform_frame(&self, rng: &mut impl Rng) -> (usize, u64) {
        let stored = |l: &Lane| l.written.min(self.lane_capacity as u64);
        let total: u64 = self.lanes.iter().map(stored).sum();
        let mut r = rng.random_range(0..total);
        for (lane, l) in self.lanes.iter().enumerate() {
            let here = stored(l);
            if r < here {
                return (lane, l.written - here + r);
            }
            r -= here;
        }
        unreachable!("a draw below the frames stored")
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
        let mut obs = std::mem::take(&mut self.scratch_obs);
        let mut next = std::mem::take(&mut self.scratch_next);
        obs.clear();
        next.clear();
        let (mut actions, mut rewards, mut terminated) = (Vec::new(), Vec::new(), Vec::new());
        let (mut discounts, mut probabilities, mut slots) = (Vec::new(), Vec::new(), Vec::new());
        let mut retry = false;
        // Until one window is whole, the pending transitions are drawn
        // uniformly (their priorities wait for their windows).
        let by_priority = self.pending() < self.transitions;
        while actions.len() < batch_size {
            let ((lane, n), probability) = match &self.priorities {
                Some(_) if !by_priority => (self.uniform_frame(rng), 1.0 / self.transitions as f64),
                None => (self.uniform_frame(rng), 0.0),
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
            retry = !self.sampleable(lane, n);
            if retry {
                continue;
            }
            let slot = self.slot(lane, n);
            let start = self.episode_start[slot];
            self.append_state(lane, n - 1, start, &mut obs);
            actions.push(self.actions[slot]);
            if self.sampling.n_step == 1 {
                self.append_state(lane, n, start, &mut next);
                rewards.push(self.rewards[slot]);
                terminated.push(self.terminated[slot]);
            } else {
                let w = self.window(lane, n);
                self.append_state(lane, n + w.last as u64, start, &mut next);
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

    /// (obs, action, reward, next_obs, terminated, episode_over).
    type Pushed = (Vec<f32>, usize, f64, Vec<f32>, bool, bool);

    /// Env `env`'s stream of transitions: episodes of one-byte frames
    /// (frame t of episode e is 40·env + 10·e + t), step t rewarded t,
    /// even episodes terminated, odd ones truncated.
    fn stream(env: u8, lengths: &[usize]) -> Vec<Pushed> {
        let mut steps = Vec::new();
        for (e, &len) in lengths.iter().enumerate() {
            let frame = |t: usize| f32::from(40 * env + 10 * e as u8 + t as u8);
            let mut stack = vec![frame(0); 3];
            for t in 1..=len {
                let mut next = stack[1..].to_vec();
                next.push(frame(t));
                let over = t == len;
                steps.push((
                    stack.clone(),
                    t % 2,
                    t as f64,
                    next.clone(),
                    over && e % 2 == 0,
                    over,
                ));
                stack = next;
            }
        }
        steps
    }

    /// Two envs pushed in turn (as a vector step pushes them), their
    /// episodes ending at other steps: every sampled state is one env's
    /// stack, and every n-step return sums one env's steps of one episode,
    /// uniform and by priority, before and after the ring wraps.
    #[test]
    fn two_envs_frames_stay_in_their_own_lanes() {
        let (n, gamma) = (3, 0.5);
        let streams = [stream(0, &[5, 2, 7]), stream(1, &[3, 8, 3])];
        for (capacity, priority) in [(60, None), (24, None), (24, Some((0.6, 1e-6)))] {
            let sampling = Sampling {
                n_step: n,
                gamma,
                priority,
                streams: 2,
            };
            let mut buffer = FrameReplay::with_sampling(capacity, 3, 1, sampling);
            for k in 0..14 {
                for s in &streams {
                    let (obs, action, reward, next, terminated, over) = &s[k];
                    buffer.push(&Transition {
                        obs,
                        action: *action,
                        reward: *reward,
                        next_obs: next,
                        terminated: *terminated,
                        episode_over: *over,
                    });
                }
            }
            let batch = buffer.sample_weighted(400, 0.5, &mut rand::rngs::StdRng::seed_from_u64(4));
            let obs = Vec::<u8>::try_from(batch.obs.reshape([-1])).expect("u8");
            let next = Vec::<u8>::try_from(batch.next_obs.reshape([-1])).expect("u8");
            let rewards = Vec::<f32>::try_from(&batch.rewards).expect("f32");
            let terminated = Vec::<f32>::try_from(&batch.terminated).expect("f32");
            let mut seen = std::collections::HashSet::new();
            for (row, (o, nx)) in obs.chunks(3).zip(next.chunks(3)).enumerate() {
                let (env, e, t) = (o[2] / 40, (o[2] % 40 / 10) as usize, (o[2] % 10 + 1) as usize);
                let at = format!("capacity {capacity}, env {env} episode {e} step {t}");
                let steps = &streams[env as usize];
                let first = steps.iter().position(|s| s.0[2] as u8 == o[2]).expect(&at);
                assert!(
                    o.iter().zip(&steps[first].0).all(|(&a, &b)| f32::from(a) == b),
                    "{at}: {o:?}"
                );
                let len = [[5, 2, 7], [3, 8, 3]][env as usize][e];
                let m = n.min(len - t + 1);
                let want: f64 = (0..m).map(|k| gamma.powi(k as i32) * (t + k) as f64).sum();
                assert!(
                    (f64::from(rewards[row]) - want).abs() < 1e-5,
                    "{at}: {} vs {want}",
                    rewards[row]
                );
                assert_eq!(nx[2], o[2] + m as u8, "bootstrap state, {at}");
                assert_eq!(terminated[row] == 1.0, t + m - 1 == len && e % 2 == 0, "{at}");
                seen.insert((env, e, t));
            }
            match capacity {
                60 => assert_eq!(seen.len(), 28, "every transition drawn"),
                // 12 frame slots an env: its last 12 frames, less those whose stack is gone.
                _ => assert!(
                    seen.len() >= 14 && seen.iter().all(|&(_, e, _)| e >= 1),
                    "{seen:?}"
                ),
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
        let others: Vec<usize> = (0..buffer.has_transition.len())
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
