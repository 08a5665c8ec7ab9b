//! The keys of the table learners (`qlearning`, `sarsa`): how observations
//! are binned, and where the table starts.

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};
use super::common::CommonKeys;

/// The keys of `qlearning` and `sarsa`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TabularKeys {
    /// Bins per observation dimension.
    pub bins: Vec<usize>,
    /// [low, high] per dimension that the bins span (empty: the env's default ranges).
    pub intervals: Vec<[f64; 2]>,
    /// The initial value of every Q-table entry.
    pub q_init: f64,
}

impl TabularKeys {
    /// These keys mean something only to the table learners.
    pub fn applies(common: &CommonKeys) -> Result<(), Invalid> {
        if common.algo.is_tabular() {
            Ok(())
        } else {
            Err(Invalid::Inapplicable(format!(
                "applies to qlearning and sarsa, not algo = '{}'",
                common.algo
            )))
        }
    }

    /// The bins themselves are checked against the env's observation by
    /// `Config::discretizer`.
    pub fn validate(&self) -> Result<(), Invalid> {
        check::finite("q_init", self.q_init)
    }
}
