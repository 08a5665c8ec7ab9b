//! Replay buffers: `uniform` holds vector observations in a preallocated
//! ring; `frames` holds stacked-frame observations one frame a transition.
//! [`Replay`] is whichever of the two a run's env needs.

pub mod frames;
pub mod uniform;

use rand::Rng;

pub use frames::FrameReplay;
pub use uniform::{Batch, ReplayBuffer};

/// The replay a run uses: frames for pixel envs, vectors otherwise.
pub enum Replay {
    Vectors(ReplayBuffer),
    Frames(FrameReplay),
}

impl Replay {
    /// Stores one transition; `episode_over` (terminated or truncated)
    /// marks the last of an episode.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: usize,
        reward: f64,
        next_obs: &[f32],
        terminated: bool,
        episode_over: bool,
    ) {
        match self {
            Replay::Vectors(b) => b.push(obs, action, reward, next_obs, terminated),
            Replay::Frames(b) => b.push(obs, action, reward, next_obs, terminated, episode_over),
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
