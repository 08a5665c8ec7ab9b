//! The environment contract every env in this crate follows, and the lookup
//! from a name (`cartpole`) to an env.
//!
//! It mirrors Gymnasium's `step` API with one deliberate strictness: `step`
//! never resets. The training loop sees the true final observation, stores it,
//! and then calls `reset` itself. `terminated` (the MDP ended) and
//! `truncated` (the time limit cut the episode) are kept apart everywhere,
//! because only `terminated` may zero the bootstrap term.

pub mod acrobot;
pub mod cartpole;
pub mod catch;
pub mod custom;
pub mod discretize;
pub mod gym;
pub mod id;
pub mod mountain_car;
pub mod time_limit;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use catch::Catch;
pub use id::{EnvId, UnknownEnv};
pub use mountain_car::MountainCar;
pub use time_limit::TimeLimit;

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
    #[error(transparent)]
    UnknownEnv(#[from] UnknownEnv),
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

/// A discrete-action environment; [`make_base`] adds Gymnasium's time limit.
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

/// Builds env `id`'s physics as Gymnasium registers it (with its time
/// limit), its resets seeded by `seed`: a pixel id's underlying env, a
/// Gymnasium env as its child process gives it. `crate::envs::make` adds
/// the pixel view where the id asks for one. Fails only for a Gymnasium env
/// whose child process cannot start, or a name no one registered.
pub fn make_base(id: EnvId, seed: u64) -> Result<Box<dyn Env>, EnvError> {
    match id {
        EnvId::Gym(name) => return Ok(Box::new(gym::GymEnv::new(name, seed)?)),
        EnvId::Custom(name) => {
            return custom::make(name, seed).ok_or_else(|| EnvError::Failed {
                env: name.to_string(),
                why: "no such env is registered in this program".into(),
            });
        }
        _ => {}
    }
    let (env, limit): (Box<dyn Env>, usize) = match id.base() {
        EnvId::MountainCar => (Box::new(MountainCar::new(seed)), mountain_car::MAX_EPISODE_STEPS),
        EnvId::Acrobot => (Box::new(Acrobot::new(seed)), acrobot::MAX_EPISODE_STEPS),
        EnvId::Catch => (Box::new(Catch::new(seed)), catch::MAX_EPISODE_STEPS),
        _ => (Box::new(CartPole::new(seed)), cartpole::MAX_EPISODE_STEPS),
    };
    Ok(Box::new(TimeLimit::new(env, limit)))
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
