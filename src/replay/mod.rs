//! Replay buffers: `uniform` holds vector observations in a preallocated
//! ring; `frames` holds stacked-frame observations one frame a transition.
//! [`Replay`] is whichever of the two a run's env needs. Both store one
//! step a slot and can draw in proportion to priorities (`prioritized`,
//! on a `sum_tree`) and put n-step returns together as they draw (`n_step`);
//! `augment` shifts sampled frames at random (DrQ).

pub mod augment;
pub mod frames;
pub mod n_step;
pub mod prioritized;
pub mod sum_tree;
pub mod uniform;

use rand::Rng;

pub use frames::FrameReplay;
pub use uniform::{Batch, ReplayBuffer};

use crate::config::Config;
use prioritized::Priorities;

/// How a buffer turns its steps into a minibatch: the window of its
/// returns and whether it draws by priority.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampling {
    /// Steps per return (1: the one-step target).
    pub n_step: usize,
    /// The discount inside an n-step return.
    pub gamma: f64,
    /// Prioritised replay's (α, ε); `None`: uniform.
    pub priority: Option<(f64, f64)>,
    /// The envs whose steps the buffer interleaves (`num_envs`), one slot
    /// each per vector step in env order: the next step of the same env is
    /// `streams` slots on, so an n-step window strides by it.
    pub streams: usize,
}

impl Default for Sampling {
    /// Uniform one-step sampling.
    fn default() -> Self {
        Self {
            n_step: 1,
            gamma: 0.99,
            priority: None,
            streams: 1,
        }
    }
}

impl Sampling {
    /// What `cfg` asks for.
    pub fn from_config(cfg: &Config) -> Self {
        let r = &cfg.rainbow;
        Self {
            n_step: r.n_step,
            gamma: cfg.common.gamma,
            priority: r.prioritized().then_some((r.priority_alpha, r.priority_eps)),
            streams: cfg.dqn.num_envs,
        }
    }

    /// The priorities of a buffer of `capacity` slots, when drawing by priority.
    fn priorities(&self, capacity: usize) -> Option<Priorities> {
        self.priority
            .map(|(alpha, eps)| Priorities::new(capacity, alpha, eps))
    }
}

/// One environment step, as both buffers store it.
#[derive(Debug, Clone, Copy)]
pub struct Transition<'a> {
    pub obs: &'a [f32],
    pub action: usize,
    /// The reward learnt from (clipped or shaped where the config says so).
    pub reward: f64,
    /// The observation the step led to (the true final one at an episode's end).
    pub next_obs: &'a [f32],
    /// The MDP ended: no bootstrap from `next_obs`.
    pub terminated: bool,
    /// Terminated or truncated: the next transition starts a new episode.
    pub episode_over: bool,
}

/// The replay a run uses: frames for pixel envs, vectors otherwise.
pub enum Replay {
    Vectors(ReplayBuffer),
    Frames(FrameReplay),
}

impl Replay {
    /// The replay `cfg` asks for: frames for a pixel env (shifted where
    /// `augment_shift` says), vectors of `obs_dim` otherwise.
    pub fn for_config(cfg: &Config, obs_dim: usize) -> Self {
        let sampling = Sampling::from_config(cfg);
        let p = &cfg.pixels;
        if cfg.common.env.is_pixels() {
            let frame = p.frame_size * p.width();
            Replay::Frames(
                FrameReplay::with_sampling(cfg.dqn.buffer_size, p.frame_stack, frame, sampling)
                    .with_shift((p.width(), p.frame_size), p.augment_shift),
            )
        } else {
            Replay::Vectors(ReplayBuffer::with_sampling(
                cfg.dqn.buffer_size,
                obs_dim,
                sampling,
            ))
        }
    }

    /// Stores one transition.
    pub fn push(&mut self, t: &Transition) {
        match self {
            Replay::Vectors(b) => b.push(t),
            Replay::Frames(b) => b.push(t),
        }
    }

    /// A minibatch (uniform, or by priority with importance exponent `beta`).
    pub fn sample(&mut self, batch_size: usize, beta: f64, rng: &mut impl Rng) -> Batch {
        match self {
            Replay::Vectors(b) => b.sample_weighted(batch_size, beta, rng),
            Replay::Frames(b) => b.sample_weighted(batch_size, beta, rng),
        }
    }

    /// After a gradient step on `batch`: the new priorities of the slots it
    /// drew, from their errors (nothing for uniform replay).
    pub fn update_priorities(&mut self, slots: &[usize], errors: &[f32]) {
        match self {
            Replay::Vectors(b) => b.update_priorities(slots, errors),
            Replay::Frames(b) => b.update_priorities(slots, errors),
        }
    }
}
