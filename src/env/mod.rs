//! The environment contract every env in this crate follows, and the
//! physics of ours (the facts about each, and the factory, are `envs`).
//!
//! It mirrors Gymnasium's `step` API with one deliberate strictness: `step`
//! never resets. The training loop sees the true final observation, stores it,
//! and then calls `reset` itself. `terminated` (the MDP ended) and
//! `truncated` (the time limit cut the episode) are kept apart everywhere,
//! because only `terminated` may zero the bootstrap term.

pub mod acrobot;
pub mod cartpole;
pub mod catch;
pub mod discretize;
pub mod gym;
pub mod history;
pub mod minatar;
pub mod mountain_car;
pub mod time_limit;
pub mod vector;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use catch::Catch;
pub use mountain_car::MountainCar;
pub use time_limit::TimeLimit;
pub use vector::VectorEnv;

/// What one call of [`Env::step`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Observation after the action.
    pub obs: Vec<f32>,
    /// Reward for this transition.
    pub reward: f64,
    /// The episode reached a terminal state of the MDP (pole fell, flag reached).
    pub terminated: bool,
    /// The time limit cut the episode; the state is not terminal.
    pub truncated: bool,
}

impl Step {
    /// Either flag: the episode is over and the env must be reset.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Errors an env reports for input a user controls.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("{env} state needs {expected} values ({names}), got {got}")]
    StateLength {
        env: &'static str,
        expected: usize,
        names: &'static str,
        got: usize,
    },
    #[error("{env} state value {value} is not a finite number")]
    StateNotFinite { env: &'static str, value: f64 },
    /// The Gymnasium bridge cannot do what was asked.
    #[error("env {env}: {why}")]
    Failed { env: String, why: String },
    /// A name a library user asked to register.
    #[error("env name '{name}' {why}")]
    BadName { name: String, why: &'static str },
    /// The Gymnasium bridge's child process failed.
    #[error("env {env}: {cause}")]
    Bridge { env: String, cause: gym::BridgeError },
    #[error("{env} state: {name} = {value:e} is outside [{lo:.4}, {hi:.4}]")]
    StateOutOfRange {
        env: &'static str,
        name: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
    },
}

/// A discrete-action environment; `envs::make` adds Gymnasium's time limit.
pub trait Env {
    /// Short name, as given on the command line.
    fn name(&self) -> &'static str;
    /// Length of the observation vector.
    fn observation_dim(&self) -> usize;
    /// Number of discrete actions; valid actions are `0..n_actions()`.
    fn n_actions(&self) -> usize;
    /// The time limit (steps) after which `truncated` is set, if any
    /// (a [`TimeLimit`] wrapper sets it).
    fn max_episode_steps(&self) -> Option<usize> {
        None
    }
    /// Gymnasium's `reward_threshold`: the mean return that counts as solved.
    fn reward_threshold(&self) -> f64;
    /// Per observation dimension, the range a discretisation spans by
    /// default (the observation space's bounds, or a practical range where
    /// Gymnasium's is unbounded).
    fn observation_bounds(&self) -> Vec<[f64; 2]>;
    /// Starts a new episode from the env's seeded random start distribution.
    /// Only an env that runs outside this process can fail (the Gymnasium
    /// bridge); the error names the env and what happened.
    fn reset(&mut self) -> Result<Vec<f32>, EnvError>;
    /// Advances one step. `action` must be below `n_actions()`; callers that
    /// take actions from a user check that first. Fails as `reset` can.
    fn step(&mut self, action: usize) -> Result<Step, EnvError>;
    /// The internal (f64) state.
    fn state(&self) -> Vec<f64>;
    /// Starts an episode from a given internal state (as a reset would) and
    /// returns its observation.
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError>;
}

/// Checks a user-given state: right length, all finite.
pub(crate) fn check_state(
    env: &'static str,
    names: &'static str,
    expected: usize,
    state: &[f64],
) -> Result<(), EnvError> {
    if state.len() != expected {
        return Err(EnvError::StateLength {
            env,
            expected,
            names,
            got: state.len(),
        });
    }
    if let Some(&value) = state.iter().find(|v| !v.is_finite()) {
        return Err(EnvError::StateNotFinite { env, value });
    }
    Ok(())
}
