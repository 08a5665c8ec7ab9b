//! The keys of PQN (`algo = "pqn"`, Gallici et al. 2025, "Simplifying Deep
//! Temporal Difference Learning"), named and defaulted as CleanRL's
//! `pqn.py`: rollouts of `num_steps` steps in each of `num_envs` envs, their
//! Q(λ) returns, then `update_epochs` passes of `num_minibatches` shuffled
//! minibatches, the learning rate annealed linearly to zero.

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};
use super::common::{Algo, CommonKeys};

/// The keys of `pqn`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PqnKeys {
    /// Steps each env takes per rollout; a rollout is `num_steps · num_envs` transitions.
    pub num_steps: usize,
    /// Minibatches a rollout is shuffled into, every epoch.
    pub num_minibatches: usize,
    /// Passes over each rollout.
    pub update_epochs: usize,
    /// λ of the Q(λ) returns, in [0, 1]: 0 is the one-step target, 1 the
    /// rollout's discounted return bootstrapped at its end.
    pub q_lambda: f64,
    /// Anneal the learning rate linearly from `learning_rate` towards 0 over the run's rollouts.
    pub anneal_lr: bool,
}

impl Default for PqnKeys {
    fn default() -> Self {
        Self {
            num_steps: 128,
            num_minibatches: 4,
            update_epochs: 4,
            q_lambda: 0.65,
            anneal_lr: true,
        }
    }
}

impl PqnKeys {
    /// These keys mean something only to PQN.
    pub fn applies(common: &CommonKeys) -> Result<(), Invalid> {
        if common.algo == Algo::Pqn {
            Ok(())
        } else {
            Err(Invalid::Inapplicable(format!(
                "applies to pqn, not algo = '{}'",
                common.algo
            )))
        }
    }

    /// The checks, given the run's `num_envs` and step budget.
    pub fn validate(&self, num_envs: usize, total_timesteps: u64) -> Result<(), Invalid> {
        check::count("num_steps", self.num_steps as u64, 1, 1 << 20)?;
        check::count("num_minibatches", self.num_minibatches as u64, 1, 1 << 20)?;
        check::count("update_epochs", self.update_epochs as u64, 1, 1000)?;
        check::within("q_lambda", self.q_lambda, 0.0, 1.0)?;
        let rollout = self.num_steps * num_envs;
        if !rollout.is_multiple_of(self.num_minibatches) {
            return Err(Invalid::Rule(format!(
                "num_minibatches = {} does not divide a rollout of num_steps · num_envs = {} · {num_envs} = {rollout} transitions",
                self.num_minibatches, self.num_steps
            )));
        }
        if (rollout as u64) > total_timesteps {
            return Err(Invalid::Rule(format!(
                "total_timesteps = {total_timesteps} is less than one rollout of num_steps · num_envs = {rollout} env steps"
            )));
        }
        Ok(())
    }

    /// Transitions a minibatch holds.
    pub fn minibatch(&self, num_envs: usize) -> usize {
        self.num_steps * num_envs / self.num_minibatches
    }
}
