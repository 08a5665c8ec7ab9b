//! The keys of what a run writes as it goes: TensorBoard, and how often
//! points and checkpoints are written.

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};

/// The keys of logging and checkpointing, for every algo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogKeys {
    /// Write TensorBoard event files into the run folder.
    pub tensorboard: bool,
    /// Environment steps between TensorBoard points for losses, Q-values and SPS.
    pub log_frequency: u64,
    /// Environment steps between checkpoints (latest, resume state, rewards.png).
    pub checkpoint_frequency: u64,
}

impl Default for LogKeys {
    fn default() -> Self {
        Self {
            tensorboard: true,
            log_frequency: 100,
            checkpoint_frequency: 10_000,
        }
    }
}

impl LogKeys {
    pub fn validate(&self) -> Result<(), Invalid> {
        check::count("log_frequency", self.log_frequency, 1, u64::MAX)?;
        check::count("checkpoint_frequency", self.checkpoint_frequency, 1, u64::MAX)
    }
}
