//! The ε-greedy exploration keys, shared by the networks and the tables;
//! `crate::schedule` turns them into ε.

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};

/// How ε moves from `start_e` to `end_e`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpsilonSchedule {
    /// ε = max(end_e, start_e · epsilon_decay^episode), per finished episode.
    Exponential,
    /// ε falls linearly over exploration_fraction · total_timesteps steps.
    Linear,
}

/// ε from `start_e` to `end_e`. Both schedules' keys may stand in one file,
/// so that `--set epsilon_schedule=...` can switch between them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExplorationKeys {
    /// `exponential` (per episode) or `linear` (over steps).
    pub epsilon_schedule: EpsilonSchedule,
    /// ε at the start, in [0, 1].
    pub start_e: f64,
    /// ε floor at the end, in [0, 1].
    pub end_e: f64,
    /// Exponential schedule: ε is multiplied by this after every episode, in (0, 1].
    pub epsilon_decay: f64,
    /// Linear schedule: fraction of `total_timesteps` over which ε anneals, in (0, 1].
    pub exploration_fraction: f64,
}

impl Default for ExplorationKeys {
    fn default() -> Self {
        Self {
            epsilon_schedule: EpsilonSchedule::Exponential,
            start_e: 1.0,
            end_e: 0.01,
            epsilon_decay: 0.99,
            exploration_fraction: 0.1,
        }
    }
}

impl ExplorationKeys {
    pub fn validate(&self) -> Result<(), Invalid> {
        check::within("start_e", self.start_e, 0.0, 1.0)?;
        check::within("end_e", self.end_e, 0.0, 1.0)?;
        if self.end_e > self.start_e {
            return Err(Invalid::Rule(format!(
                "end_e = {} is above start_e = {}: ε anneals down from start_e to end_e",
                check::short(self.end_e),
                check::short(self.start_e)
            )));
        }
        check::within_open_low("epsilon_decay", self.epsilon_decay, 0.0, 1.0)?;
        check::within_open_low("exploration_fraction", self.exploration_fraction, 0.0, 1.0)
    }
}
