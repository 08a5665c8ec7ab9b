//! Replay buffers. `uniform` holds vector observations in a preallocated ring.

pub mod uniform;

pub use uniform::{Batch, ReplayBuffer};
