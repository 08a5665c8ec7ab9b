//! The keys every run has, whatever learns: the env, the algorithm, the seed,
//! the budget, the learning rate and discount, reward shaping and the
//! solved check.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};
use crate::envs::EnvId;
use crate::envs::table::Table;
use crate::shaping::Potential;

/// Which value-based algorithm computes the TD target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// DQN: bootstrap from max_a' Q_target(s', a').
    Dqn,
    /// Double DQN: the online net picks a', the target net values it.
    Ddqn,
    /// Rainbow (Hessel et al. 2018): Double DQN with dueling heads,
    /// prioritised replay, 3-step returns, noisy nets and C51, each of
    /// which a key can turn back off (see `config/rainbow.rs`).
    Rainbow,
    /// Tabular Q-learning over discretised observations (off-policy max target).
    Qlearning,
    /// Tabular SARSA over discretised observations (on-policy target).
    Sarsa,
    /// PQN (Gallici et al. 2025, CleanRL's `pqn.py`): no replay and no
    /// target network; Q(λ) returns over short rollouts of `num_envs` envs,
    /// learnt in shuffled minibatches by a LayerNorm MLP (`config/pqn.rs`).
    Pqn,
}

impl Algo {
    /// Q-learning and SARSA keep a table instead of a network.
    pub fn is_tabular(self) -> bool {
        matches!(self, Algo::Qlearning | Algo::Sarsa)
    }

    /// The online net picks the bootstrap action and the target net values
    /// it (Double DQN, and Rainbow, which keeps Double DQN's rule).
    pub fn is_double(self) -> bool {
        matches!(self, Algo::Ddqn | Algo::Rainbow)
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Algo::Dqn => "dqn",
            Algo::Ddqn => "ddqn",
            Algo::Rainbow => "rainbow",
            Algo::Qlearning => "qlearning",
            Algo::Sarsa => "sarsa",
            Algo::Pqn => "pqn",
        })
    }
}

/// The keys of every run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommonKeys {
    /// Environment: `cartpole`, `mountaincar`, `acrobot`, `catch` (or
    /// Gymnasium's ids `CartPole-v1`, `MountainCar-v0`, `Acrobot-v1`), a pixel
    /// view `cartpole-pixels`, `mountaincar-pixels`, `acrobot-pixels`,
    /// `catch-pixels`, any Gymnasium env as `gym:<id>` (`gym:LunarLander-v3`),
    /// or a name a program registered (`envs::custom::register`).
    pub env: EnvId,
    /// `dqn`, `ddqn`, `rainbow`, `pqn` (networks) or `qlearning`, `sarsa` (a table over `bins`).
    pub algo: Algo,
    /// Seeds the env, exploration, replay sampling and network initialisation.
    pub seed: u64,
    /// Environment steps to train for (an upper bound when `early_stop` or
    /// `max_episodes` ends the run first).
    pub total_timesteps: u64,
    /// Stop after this many episodes (0: no limit besides `total_timesteps`).
    pub max_episodes: u64,
    /// Optimiser learning rate; for the tabular algorithms, the step size α.
    pub learning_rate: f64,
    /// Discount factor, in [0, 1].
    pub gamma: f64,
    /// Potential-based shaping of the reward learnt from: `none`, `height`,
    /// `energy` (MountainCar), `angle` (CartPole, Acrobot). Reported returns stay unshaped.
    pub shaping: Potential,
    /// Multiplies the potential.
    pub shaping_scale: f64,
    /// Episodes in the rolling mean of training returns used by the solved check.
    pub solved_window: usize,
    /// Rolling mean (return) that counts as solved.
    pub solved_threshold: f64,
    /// Stop training once the rolling mean reaches `solved_threshold`.
    pub early_stop: bool,
}

impl Default for CommonKeys {
    fn default() -> Self {
        Self {
            env: EnvId::CartPole,
            algo: Algo::Ddqn,
            seed: 0,
            total_timesteps: 100_000,
            max_episodes: 0,
            learning_rate: 5e-4,
            gamma: 0.99,
            shaping: Potential::None,
            shaping_scale: 1.0,
            solved_window: 40,
            solved_threshold: 200.0,
            early_stop: false,
        }
    }
}

impl CommonKeys {
    /// The checks these keys need, given each other.
    pub fn validate(&self) -> Result<(), Invalid> {
        check::count("total_timesteps", self.total_timesteps, 1, u64::MAX)?;
        check::above_zero("learning_rate", self.learning_rate)?;
        check::within("gamma", self.gamma, 0.0, 1.0)?;
        check::finite("shaping_scale", self.shaping_scale)?;
        check::count("solved_window", self.solved_window as u64, 1, u64::MAX)?;
        check::finite("solved_threshold", self.solved_threshold)?;
        let potentials = match self.env.base().row() {
            Some(row) if self.env == self.env.base() => row.allowed_potentials(),
            _ => vec![Potential::None],
        };
        if !potentials.contains(&self.shaping) {
            let allowed: Vec<&str> = potentials.iter().map(|p| p.name()).collect();
            return Err(Invalid::Rule(format!(
                "shaping = '{}' is not defined for {}; allowed: {}",
                self.shaping.name(),
                self.env,
                allowed.join(", ")
            )));
        }
        if let Some(Table::Refused(why)) = self.env.row().map(|r| r.table)
            && self.algo.is_tabular()
        {
            return Err(Invalid::Rule(format!(
                "algo = '{}' {why}, use dqn, ddqn or rainbow",
                self.algo
            )));
        }
        if self.env.is_external() && self.algo.is_tabular() {
            return Err(Invalid::Rule(format!(
                "algo = '{}' trains on trainer's own envs; {} takes dqn, ddqn or rainbow",
                self.algo, self.env
            )));
        }
        if self.env.is_pixels() && self.algo.is_tabular() {
            return Err(Invalid::Rule(format!(
                "algo = '{}' keeps a table over a few binned values; {} observes pixels, use dqn, ddqn or rainbow",
                self.algo, self.env
            )));
        }
        Ok(())
    }
}
