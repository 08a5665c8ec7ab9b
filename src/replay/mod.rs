//! Replay buffers: `uniform` holds vector observations in a preallocated
//! ring; `frames` holds stacked-frame observations one frame a transition,
//! as bytes (and MinAtar's 0/1 planes as one-plane-set "frames", so that
//! a transition costs one state of bytes, not two of f32s).
//! [`Replay`] is whichever of the two a run's env needs ([`frame_layout`]). Both store one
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
pub use prioritized::Priorities;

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

/// The frames a run's replay stores, (stack, values a frame), when it
/// stores frames: a pixel env's grey frames; a MinAtar game's planes
/// (one "frame" of C·10·10 values, no stack) under `network = "minatar"`,
/// whose net reads bytes as it reads f32s. Anything else (an MLP over the
/// planes, which reads f32s) stores f32 vectors. Several envs' frames go
/// to lanes of one ring (`frames`).
pub fn frame_layout(cfg: &Config) -> Option<(usize, usize)> {
    let p = &cfg.pixels;
    if cfg.common.env.is_pixels() {
        return Some((p.frame_stack, p.frame_size * p.width()));
    }
    let planes = cfg.common.env.planes()?;
    (cfg.dqn.network == crate::config::Network::Minatar).then_some((1, planes.0 * planes.1 * planes.2))
}

/// The replay a run uses: frames for pixel envs and MinAtar's planes
/// ([`frame_layout`]), vectors otherwise.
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
        if let Some((stack, frame)) = frame_layout(cfg) {
            let frames = FrameReplay::with_sampling(cfg.dqn.buffer_size, stack, frame, sampling);
            Replay::Frames(match cfg.common.env.is_pixels() {
                true => frames.with_shift((p.width(), p.frame_size), p.augment_shift),
                false => frames,
            })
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

    /// The priorities, when the buffer draws by them.
    pub fn priorities(&self) -> Option<&Priorities> {
        match self {
            Replay::Vectors(b) => b.priorities.as_ref(),
            Replay::Frames(b) => b.priorities.as_ref(),
        }
    }

    /// As [`Replay::priorities`], to change them.
    pub fn priorities_mut(&mut self) -> Option<&mut Priorities> {
        match self {
            Replay::Vectors(b) => b.priorities.as_mut(),
            Replay::Frames(b) => b.priorities.as_mut(),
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
