//! The keys of greedy evaluation: during training (which keeps the best
//! weights or table) and at the end.

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};

/// The keys of greedy evaluation, for every algo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalKeys {
    /// Environment steps between greedy evaluations during training (0: none).
    /// The weights (or table) with the best greedy mean are kept beside the
    /// final ones and scored with them at the end; the final ones are the
    /// headline.
    pub eval_frequency: u64,
    /// Greedy episodes per evaluation during training.
    pub eval_during_episodes: usize,
    /// Stop training once an evaluation during training scores at least
    /// this (`inf`: never): a stopping rule; the score reported is the
    /// final evaluation's.
    pub eval_stop_at: f64,
    /// Greedy episodes, on fresh start states, on which the final weights
    /// and the best checkpoint are each scored at the end.
    pub eval_episodes: usize,
    /// Step cap per evaluation episode.
    pub eval_max_steps: usize,
}

impl Default for EvalKeys {
    fn default() -> Self {
        Self {
            eval_frequency: 0,
            eval_during_episodes: 5,
            eval_stop_at: f64::INFINITY,
            eval_episodes: 100,
            eval_max_steps: 500,
        }
    }
}

impl EvalKeys {
    pub fn validate(&self) -> Result<(), Invalid> {
        if self.eval_stop_at.is_nan() {
            return Err(Invalid::Rule(
                "eval_stop_at = nan must be a number or inf".to_string(),
            ));
        }
        if self.eval_stop_at.is_finite() && self.eval_frequency == 0 {
            return Err(Invalid::Rule(format!(
                "eval_stop_at = {} needs evaluations during training; set eval_frequency to at least 1",
                check::short(self.eval_stop_at)
            )));
        }
        check::count(
            "eval_during_episodes",
            self.eval_during_episodes as u64,
            1,
            u64::MAX,
        )?;
        check::count("eval_episodes", self.eval_episodes as u64, 1, u64::MAX)?;
        check::count("eval_max_steps", self.eval_max_steps as u64, 1, u64::MAX)
    }
}
