//! Replay buffers: `uniform` holds vector observations in a preallocated
//! ring; `frames` holds stacked-frame observations one frame a transition.
//! [`Replay`] is whichever of the two a run's env needs.

pub mod frames;
pub mod uniform;

use rand::Rng;

pub use frames::FrameReplay;
pub use uniform::{Batch, ReplayBuffer};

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
    /// Stores one transition.
    pub fn push(&mut self, t: &Transition) {
        match self {
            Replay::Vectors(b) => b.push(t),
            Replay::Frames(b) => b.push(t),
        }
    }

    /// A uniform minibatch.
    pub fn sample(&mut self, batch_size: usize, rng: &mut impl Rng) -> Batch {
        match self {
            Replay::Vectors(b) => b.sample(batch_size, rng),
            Replay::Frames(b) => b.sample(batch_size, rng),
        }
    }
}
