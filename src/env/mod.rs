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
pub mod discretize;
pub mod mountain_car;
pub mod pixels;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use mountain_car::MountainCar;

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
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error("unknown env '{0}'; allowed: {allowed}", allowed = ENV_NAMES.join(", "))]
    UnknownEnv(String),
    #[error("{env} state needs {expected} values ({names}), got {got}")]
    StateLength {
        env: &'static str,
        expected: usize,
        names: &'static str,
        got: usize,
    },
    #[error("{env} state value {value} is not a finite number")]
    StateNotFinite { env: &'static str, value: f64 },
}

/// A discrete-action environment with a Gymnasium-style time limit built in.
pub trait Env {
    /// Short name, as given on the command line.
    fn name(&self) -> &'static str;
    /// Length of the observation vector.
    fn observation_dim(&self) -> usize;
    /// Number of discrete actions; valid actions are `0..n_actions()`.
    fn n_actions(&self) -> usize;
    /// The time limit (steps) after which `truncated` is set.
    fn max_episode_steps(&self) -> usize;
    /// Gymnasium's `reward_threshold`: the mean return that counts as solved.
    fn reward_threshold(&self) -> f64;
    /// Per observation dimension, the range a discretisation spans by
    /// default (the observation space's bounds, or a practical range where
    /// Gymnasium's is unbounded).
    fn observation_bounds(&self) -> Vec<[f64; 2]>;
    /// Starts a new episode from the env's seeded random start distribution.
    fn reset(&mut self) -> Vec<f32>;
    /// Advances one step. `action` must be below `n_actions()`; callers that
    /// take actions from a user check that first.
    fn step(&mut self, action: usize) -> Step;
    /// The internal (f64) state.
    fn state(&self) -> Vec<f64>;
    /// Starts an episode from a given internal state (as a reset would) and
    /// returns its observation.
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError>;
}

/// Every env name `make` accepts: the vector envs, then their pixel views.
pub const ENV_NAMES: &[&str] = &[
    "cartpole",
    "mountaincar",
    "acrobot",
    "cartpole-pixels",
    "mountaincar-pixels",
    "acrobot-pixels",
];

/// Builds the env called `name`, its resets seeded by `seed`; a pixel env
/// with the Atari defaults (84 × 84, 4 frames, action repeat 4).
pub fn make(name: &str, seed: u64) -> Result<Box<dyn Env>, EnvError> {
    make_with(name, seed, pixels::PixelSettings::default())
}

/// As [`make`], with a pixel env's settings from `cfg`.
pub fn from_config(cfg: &crate::config::Config, seed: u64) -> Result<Box<dyn Env>, EnvError> {
    make_with(&cfg.env, seed, cfg.pixel_settings())
}

fn make_with(name: &str, seed: u64, settings: pixels::PixelSettings) -> Result<Box<dyn Env>, EnvError> {
    match name {
        "cartpole" | "CartPole-v1" => Ok(Box::new(CartPole::new(seed))),
        "mountaincar" | "MountainCar-v0" => Ok(Box::new(MountainCar::new(seed))),
        "acrobot" | "Acrobot-v1" => Ok(Box::new(Acrobot::new(seed))),
        other => match pixels::PIXEL_ENV_NAMES.iter().find(|&&n| n == other) {
            Some(&pixel_name) => {
                let inner = make_with(pixel_name.trim_end_matches("-pixels"), seed, settings)?;
                Ok(Box::new(pixels::PixelEnv::new(inner, pixel_name, settings)?))
            }
            None => Err(EnvError::UnknownEnv(other.to_string())),
        },
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn make_knows_cartpole_and_names_the_allowed_envs() {
        assert_eq!(make("cartpole", 0).map(|e| e.name()).ok(), Some("cartpole"));
        let pixels = make("acrobot-pixels", 0).expect("pixel env");
        assert_eq!(
            (pixels.name(), pixels.observation_dim()),
            ("acrobot-pixels", 4 * 84 * 84)
        );
        let err = make("pong", 0).err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some(
                "unknown env 'pong'; allowed: cartpole, mountaincar, acrobot, \
                 cartpole-pixels, mountaincar-pixels, acrobot-pixels"
            )
        );
    }
}
