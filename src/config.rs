//! Training configuration: one flat struct of hyperparameters with defaults,
//! read from TOML, overridden by `--set key=value`, validated before any
//! work starts.
//!
//! Names follow CleanRL's `dqn.py` where CleanRL has one. The built-in default
//! *is* `configs/cartpole_ddqn.toml` (compiled in), so `trainer train` with no
//! flags and `trainer train --config configs/cartpole_ddqn.toml` cannot drift.
//! Every error is one line that names the key, the bad value and what is
//! allowed.

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::EnvId;
use crate::env::discretize::Discretizer;
use crate::shaping::Potential;

/// The text of `configs/cartpole_ddqn.toml`, the default configuration.
pub const DEFAULT_TOML: &str = include_str!("../configs/cartpole_ddqn.toml");
/// The text of `configs/mountaincar_qlearning.toml`, the default base of `trainer sweep`.
pub const SWEEP_DEFAULT_TOML: &str = include_str!("../configs/mountaincar_qlearning.toml");

/// The shipped config `trainer train` starts from when no `--config` is
/// given: the one for that env and kind of learner (table or network), so
/// `--env mountaincar --algo qlearning` gets MountainCar's bins and intervals
/// rather than CartPole's DDQN settings. `--algo` then picks within the kind.
pub fn builtin(env: Option<EnvId>, algo: Option<Algo>) -> &'static str {
    let tabular = algo.is_some_and(Algo::is_tabular);
    match (env.unwrap_or(EnvId::CartPole), tabular) {
        (EnvId::MountainCar, true) => SWEEP_DEFAULT_TOML,
        (EnvId::MountainCar, false) => include_str!("../configs/mountaincar_dqn.toml"),
        (EnvId::Acrobot, true) => include_str!("../configs/acrobot_qlearning.toml"),
        (EnvId::Acrobot, false) => include_str!("../configs/acrobot_ddqn.toml"),
        (EnvId::CartPole, true) => include_str!("../configs/cartpole_qlearning.toml"),
        (EnvId::CartPolePixels, false) => include_str!("../configs/cartpole_pixels_ddqn.toml"),
        // CartPole with a network; the other pixel envs start from it too
        // (and a table on pixels is refused by `validate`).
        _ => DEFAULT_TOML,
    }
}

/// Which value-based algorithm computes the TD target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// DQN: bootstrap from max_a' Q_target(s', a').
    Dqn,
    /// Double DQN: the online net picks a', the target net values it.
    Ddqn,
    /// Tabular Q-learning over discretised observations (off-policy max target).
    Qlearning,
    /// Tabular SARSA over discretised observations (on-policy target).
    Sarsa,
}

impl Algo {
    /// Q-learning and SARSA keep a table instead of a network.
    pub fn is_tabular(self) -> bool {
        matches!(self, Algo::Qlearning | Algo::Sarsa)
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Algo::Dqn => "dqn",
            Algo::Ddqn => "ddqn",
            Algo::Qlearning => "qlearning",
            Algo::Sarsa => "sarsa",
        })
    }
}

/// TD loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Loss {
    /// Mean squared error.
    Mse,
    /// Huber (smooth L1 with δ = 1), as in SB3 and the Nature DQN.
    Huber,
}

/// How an MLP's weights are drawn at the start (biases are U(±1/√fan_in) either way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WeightInit {
    /// PyTorch's `nn.Linear` default, U(±1/√fan_in): where SB3 and CleanRL start.
    Pytorch,
    /// He (Kaiming) uniform for ReLU, U(±√(6/fan_in)): tch's default, √6 times wider.
    Kaiming,
}

/// The Q-network's architecture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Network {
    /// An MLP over the observation vector, hidden widths from `hidden`.
    Mlp,
    /// The 2013 DQN paper's conv net on stacked frames: 16 8×8 stride 4,
    /// 32 4×4 stride 2, FC 256.
    Cnn2013,
    /// The 2015 Nature DQN conv net (SB3's NatureCNN): 32 8×8 stride 4,
    /// 64 4×4 stride 2, 64 3×3 stride 1, FC 512.
    Nature,
}

impl Network {
    pub fn is_conv(self) -> bool {
        self != Network::Mlp
    }

    pub fn name(self) -> &'static str {
        match self {
            Network::Mlp => "mlp",
            Network::Cnn2013 => "cnn2013",
            Network::Nature => "nature",
        }
    }
}

/// Where the networks live.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    /// CUDA when libtorch sees a GPU, else the CPU.
    Auto,
    Cpu,
    Cuda,
}

impl DeviceChoice {
    /// The libtorch device; `cuda` without a GPU is an error naming what libtorch sees.
    pub fn resolve(self) -> Result<tch::Device, String> {
        match self {
            DeviceChoice::Cpu => Ok(tch::Device::Cpu),
            DeviceChoice::Auto => Ok(tch::Device::cuda_if_available()),
            DeviceChoice::Cuda if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
            DeviceChoice::Cuda => {
                Err("device = 'cuda' but libtorch sees no CUDA device; allowed here: cpu, auto".to_string())
            }
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DeviceChoice::Auto => "auto",
            DeviceChoice::Cpu => "cpu",
            DeviceChoice::Cuda => "cuda",
        })
    }
}

/// Gradient optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    Adam,
    Rmsprop,
}

/// How ε moves from `start_e` to `end_e`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpsilonSchedule {
    /// ε = max(end_e, start_e · epsilon_decay^episode), per finished episode.
    Exponential,
    /// ε falls linearly over exploration_fraction · total_timesteps steps.
    Linear,
}

/// Every hyperparameter of a run. The TOML keys are the field names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Environment: `cartpole`, `mountaincar`, `acrobot` (or Gymnasium's
    /// ids `CartPole-v1`, `MountainCar-v0`, `Acrobot-v1`), or a pixel view
    /// `cartpole-pixels`, `mountaincar-pixels`, `acrobot-pixels`.
    pub env: EnvId,
    /// `dqn`, `ddqn` (networks) or `qlearning`, `sarsa` (a table over `bins`).
    pub algo: Algo,
    /// Seeds the env, exploration, replay sampling and network initialisation.
    pub seed: u64,
    /// Environment steps to train for (an upper bound when `early_stop` is on).
    pub total_timesteps: u64,
    /// Optimiser learning rate; for the tabular algorithms, the step size α.
    pub learning_rate: f64,
    /// Replay capacity (transitions).
    pub buffer_size: usize,
    /// Discount factor, in [0, 1].
    pub gamma: f64,
    /// Target update rate in (0, 1]: 1 copies the online net, less is Polyak averaging.
    pub tau: f64,
    /// Environment steps between target updates.
    pub target_network_frequency: u64,
    /// Transitions per gradient step.
    pub batch_size: usize,
    /// `mlp`, or on pixel envs `cnn2013` or `nature` (conv nets on stacked frames).
    pub network: Network,
    /// Hidden layer widths of the MLP Q-network (ReLU between layers).
    pub hidden: Vec<i64>,
    /// The MLP's initial weights: `pytorch` (U(±1/√fan_in), as SB3) or `kaiming` (U(±√(6/fan_in))).
    pub weight_init: WeightInit,
    /// `mse` or `huber`.
    pub loss: Loss,
    /// `adam` or `rmsprop`.
    pub optimizer: OptimizerKind,
    /// Clip the gradient's global norm to this; 0 turns clipping off.
    pub max_grad_norm: f64,
    /// Environment steps of pure collection before the first gradient step.
    pub learning_starts: u64,
    /// Environment steps between training rounds.
    pub train_frequency: u64,
    /// Gradient steps per training round.
    pub gradient_steps: u64,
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
    /// Episodes in the rolling mean of training returns used by the solved check.
    pub solved_window: usize,
    /// Rolling mean (return) that counts as solved.
    pub solved_threshold: f64,
    /// Stop training once the rolling mean reaches `solved_threshold`.
    pub early_stop: bool,
    /// Environment steps between greedy evaluations during training (0: none).
    /// The weights with the best greedy mean are kept as the result.
    pub eval_frequency: u64,
    /// Greedy episodes per evaluation during training.
    pub eval_during_episodes: usize,
    /// Stop training once an evaluation during training scores at least
    /// this (`inf`: never).
    pub eval_stop_at: f64,
    /// Greedy episodes in the final evaluation.
    pub eval_episodes: usize,
    /// Step cap per evaluation episode.
    pub eval_max_steps: usize,
    /// Stop after this many episodes (0: no limit besides `total_timesteps`).
    pub max_episodes: u64,
    /// Tabular: bins per observation dimension.
    pub bins: Vec<usize>,
    /// Tabular: [low, high] per dimension that the bins span (empty: the env's default ranges).
    pub intervals: Vec<[f64; 2]>,
    /// Tabular: the initial value of every Q-table entry.
    pub q_init: f64,
    /// Potential-based shaping of the reward learnt from: `none`, `height`,
    /// `energy` (MountainCar), `angle` (CartPole, Acrobot). Reported returns stay unshaped.
    pub shaping: Potential,
    /// Multiplies the potential.
    pub shaping_scale: f64,
    /// Write TensorBoard event files into the run folder.
    pub tensorboard: bool,
    /// Environment steps between TensorBoard points for losses, Q-values and SPS.
    pub log_frequency: u64,
    /// Environment steps between checkpoints (latest, resume state, rewards.png).
    pub checkpoint_frequency: u64,
    /// libtorch intra-op threads.
    pub torch_threads: i32,
    /// `auto` (CUDA when libtorch sees a GPU), `cpu` or `cuda`.
    pub device: DeviceChoice,
    /// Pixel envs (`cartpole-pixels`, ...): side of the square greyscale frame.
    pub frame_size: usize,
    /// Pixel envs: frames stacked into one observation.
    pub frame_stack: usize,
    /// Pixel envs: environment steps each action is repeated for, rewards summed.
    pub action_repeat: usize,
    /// Pixel envs: clip each summed reward to its sign (−1, 0 or 1). The env
    /// returns the clipped reward, so the reported returns are clipped too.
    pub clip_rewards: bool,
}

impl Default for Config {
    /// Neutral fallbacks for keys a file leaves out; the tuned values live
    /// in `configs/`.
    fn default() -> Self {
        Self {
            env: EnvId::CartPole,
            algo: Algo::Ddqn,
            seed: 0,
            total_timesteps: 100_000,
            learning_rate: 5e-4,
            buffer_size: 100_000,
            gamma: 0.99,
            tau: 0.05,
            target_network_frequency: 15,
            batch_size: 64,
            network: Network::Mlp,
            hidden: vec![16, 64, 16],
            weight_init: WeightInit::Pytorch,
            loss: Loss::Mse,
            optimizer: OptimizerKind::Adam,
            max_grad_norm: 0.0,
            learning_starts: 1_000,
            train_frequency: 1,
            gradient_steps: 1,
            epsilon_schedule: EpsilonSchedule::Exponential,
            start_e: 1.0,
            end_e: 0.01,
            epsilon_decay: 0.99,
            exploration_fraction: 0.1,
            solved_window: 40,
            solved_threshold: 200.0,
            early_stop: false,
            eval_frequency: 0,
            eval_during_episodes: 5,
            eval_stop_at: f64::INFINITY,
            eval_episodes: 10,
            eval_max_steps: 500,
            max_episodes: 0,
            bins: Vec::new(),
            intervals: Vec::new(),
            q_init: 0.0,
            shaping: Potential::None,
            shaping_scale: 1.0,
            tensorboard: true,
            log_frequency: 100,
            checkpoint_frequency: 10_000,
            torch_threads: 1,
            device: DeviceChoice::Auto,
            frame_size: 84,
            frame_stack: 4,
            action_repeat: 4,
            clip_rewards: false,
        }
    }
}

/// A config that could not be read or is out of range. The message is one line.
#[derive(Debug, thiserror::Error)]
#[error("{source_name}: {message}")]
pub struct ConfigError {
    /// Where the bad value came from: `config FILE`, `--set k=v`, `built-in default config`.
    pub source_name: String,
    pub message: String,
}

impl ConfigError {
    fn new(source_name: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            source_name: source_name.into(),
            message: message.into(),
        }
    }
}

/// Reads `path` (or the built-in default), applies `overrides` (`key=value`)
/// in order, and validates the result.
pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Config, ConfigError> {
    load_or(path, DEFAULT_TOML, overrides)
}

/// As [`load`], with `default_text` standing in when there is no `path`.
pub fn load_or(path: Option<&Path>, default_text: &str, overrides: &[String]) -> Result<Config, ConfigError> {
    let (source_name, text) = match path {
        Some(p) => {
            let name = format!("config {}", p.display());
            let text = std::fs::read_to_string(p)
                .map_err(|e| ConfigError::new(name.clone(), format!("cannot read: {e}")))?;
            (name, text)
        }
        None => ("built-in default config".to_string(), default_text.to_string()),
    };
    let mut table = parse_table(&source_name, &text)?;
    check_keys(&source_name, &table)?;
    for item in overrides {
        apply_override(&mut table, item)?;
    }
    // A bad value is blamed on the last `--set` of its key, else on the file.
    let blame = |key: &str| {
        overrides
            .iter()
            .rev()
            .find(|o| o.split_once('=').is_some_and(|(k, _)| k.trim() == key))
            .map(|o| format!("--set {o}"))
            .unwrap_or_else(|| source_name.clone())
    };
    let config: Config = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner().to_string();
        let message = inner.lines().next().unwrap_or("invalid value").to_string();
        ConfigError::new(blame(&key), format!("{key}: {message}"))
    })?;
    config.validate().map_err(|m| {
        let key = m.split([' ', '[']).next().unwrap_or_default();
        ConfigError::new(blame(key), m)
    })?;
    Ok(config)
}

fn parse_table(source_name: &str, text: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| {
        let line = e
            .span()
            .map(|s| format!(" at line {}", text[..s.start].lines().count().max(1)))
            .unwrap_or_default();
        ConfigError::new(
            source_name,
            format!("TOML syntax error{line}: {}", e.message().trim()),
        )
    })
}

fn known_keys() -> Vec<String> {
    match toml::Table::try_from(Config::default()) {
        Ok(t) => t.keys().cloned().collect(),
        Err(_) => Vec::new(),
    }
}

fn check_keys(source_name: &str, table: &toml::Table) -> Result<(), ConfigError> {
    let known = known_keys();
    match table.keys().find(|k| !known.contains(k)) {
        Some(key) => Err(ConfigError::new(
            source_name,
            format!("unknown key '{key}'; allowed: {}", known.join(", ")),
        )),
        None => Ok(()),
    }
}

/// `key=value`: the value is read as a TOML value (`0.5`, `true`, `[64, 64]`,
/// `"adam"`), and as a bare string when it is not one (`adam`).
fn apply_override(table: &mut toml::Table, item: &str) -> Result<(), ConfigError> {
    let source_name = format!("--set {item}");
    let Some((key, value)) = item.split_once('=') else {
        return Err(ConfigError::new(source_name, "expected key=value"));
    };
    let key = key.trim();
    let known = known_keys();
    if !known.iter().any(|k| k == key) {
        return Err(ConfigError::new(
            source_name,
            format!("unknown key '{key}'; allowed: {}", known.join(", ")),
        ));
    }
    let value = value.trim();
    let parsed = format!("v = {value}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    table.insert(key.to_string(), parsed);
    Ok(())
}

impl Config {
    /// Range checks the types alone cannot express. Returns the one-line reason.
    pub fn validate(&self) -> Result<(), String> {
        fn within(key: &str, v: f64, lo: f64, hi: f64, open_lo: bool) -> Result<(), String> {
            let ok = v.is_finite() && v <= hi && if open_lo { v > lo } else { v >= lo };
            if ok {
                Ok(())
            } else {
                let l = if open_lo { '(' } else { '[' };
                Err(format!("{key} = {v} is outside {l}{lo}, {hi}]"))
            }
        }
        fn positive(key: &str, v: u64) -> Result<(), String> {
            if v == 0 {
                Err(format!("{key} = 0 must be at least 1"))
            } else {
                Ok(())
            }
        }
        within("gamma", self.gamma, 0.0, 1.0, false)?;
        within("tau", self.tau, 0.0, 1.0, true)?;
        within("learning_rate", self.learning_rate, 0.0, f64::MAX, true)?;
        within("start_e", self.start_e, 0.0, 1.0, false)?;
        within("end_e", self.end_e, 0.0, 1.0, false)?;
        within("epsilon_decay", self.epsilon_decay, 0.0, 1.0, true)?;
        within("exploration_fraction", self.exploration_fraction, 0.0, 1.0, true)?;
        within("max_grad_norm", self.max_grad_norm, 0.0, f64::MAX, false)?;
        if !self.solved_threshold.is_finite() {
            return Err(format!(
                "solved_threshold = {} must be a finite number",
                self.solved_threshold
            ));
        }
        if self.eval_stop_at.is_nan() {
            return Err("eval_stop_at = nan must be a number or inf".to_string());
        }
        if self.eval_stop_at.is_finite() && self.eval_frequency == 0 {
            return Err(format!(
                "eval_stop_at = {} needs evaluations during training; set eval_frequency to at least 1",
                self.eval_stop_at
            ));
        }
        positive("total_timesteps", self.total_timesteps)?;
        positive("batch_size", self.batch_size as u64)?;
        positive("buffer_size", self.buffer_size as u64)?;
        positive("target_network_frequency", self.target_network_frequency)?;
        positive("train_frequency", self.train_frequency)?;
        positive("gradient_steps", self.gradient_steps)?;
        positive("solved_window", self.solved_window as u64)?;
        positive("eval_during_episodes", self.eval_during_episodes as u64)?;
        positive("eval_episodes", self.eval_episodes as u64)?;
        positive("eval_max_steps", self.eval_max_steps as u64)?;
        positive("log_frequency", self.log_frequency)?;
        positive("checkpoint_frequency", self.checkpoint_frequency)?;
        if self.buffer_size < self.batch_size {
            return Err(format!(
                "buffer_size = {} is smaller than batch_size = {}",
                self.buffer_size, self.batch_size
            ));
        }
        if let Some(w) = self.hidden.iter().find(|&&w| w <= 0) {
            return Err(format!(
                "hidden = {:?} has width {w}; every width must be at least 1",
                self.hidden
            ));
        }
        if !self.shaping_scale.is_finite() {
            return Err(format!(
                "shaping_scale = {} must be a finite number",
                self.shaping_scale
            ));
        }
        if !self.q_init.is_finite() {
            return Err(format!("q_init = {} must be a finite number", self.q_init));
        }
        if !Potential::allowed(self.env).contains(&self.shaping) {
            let allowed: Vec<&str> = Potential::allowed(self.env).iter().map(|p| p.name()).collect();
            return Err(format!(
                "shaping = '{}' is not defined for {}; allowed: {}",
                self.shaping.name(),
                self.env,
                allowed.join(", ")
            ));
        }
        let pixels = self.env.is_pixels();
        if pixels && self.algo.is_tabular() {
            return Err(format!(
                "algo = '{}' keeps a table over a few binned values; {} observes pixels, use dqn or ddqn",
                self.algo, self.env
            ));
        }
        if self.algo.is_tabular() {
            self.discretizer()?;
        }
        if self.device == DeviceChoice::Cuda {
            self.device.resolve()?;
        }
        if self.network.is_conv() && !pixels {
            return Err(format!(
                "network = '{}' reads stacked frames; use it with a pixel env ({}) or set network = 'mlp'",
                self.network.name(),
                EnvId::ALL
                    .iter()
                    .filter(|id| id.is_pixels())
                    .map(|id| id.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        if !(36..=512).contains(&self.frame_size) {
            return Err(format!(
                "frame_size = {} is outside [36, 512] (the conv nets need at least 36 pixels)",
                self.frame_size
            ));
        }
        if !(1..=16).contains(&self.frame_stack) {
            return Err(format!("frame_stack = {} is outside [1, 16]", self.frame_stack));
        }
        if pixels && self.buffer_size <= self.frame_stack {
            return Err(format!(
                "buffer_size = {} must exceed frame_stack = {}: a pixel transition needs its stack of frames in the buffer",
                self.buffer_size, self.frame_stack
            ));
        }
        if !(1..=100).contains(&self.action_repeat) {
            return Err(format!(
                "action_repeat = {} is outside [1, 100]",
                self.action_repeat
            ));
        }
        if !(1..=256).contains(&self.torch_threads) {
            return Err(format!(
                "torch_threads = {} is outside [1, 256]",
                self.torch_threads
            ));
        }
        Ok(())
    }

    /// The table index map for the tabular algorithms: `bins` over
    /// `intervals` (or the env's default ranges).
    pub fn discretizer(&self) -> Result<Discretizer, String> {
        let env = crate::env::make(self.env, 0, self.pixel_settings());
        let intervals = if self.intervals.is_empty() {
            env.observation_bounds()
        } else {
            self.intervals.clone()
        };
        if self.bins.is_empty() {
            return Err(format!(
                "bins is empty; {} needs one bin count per observation dimension ({} of them)",
                self.algo,
                env.observation_dim()
            ));
        }
        Discretizer::new(self.env.name(), env.observation_dim(), &self.bins, &intervals)
            .map_err(|e| e.to_string())
    }

    /// The pixel wrapper's settings, as the config gives them.
    pub fn pixel_settings(&self) -> crate::env::PixelSettings {
        crate::env::PixelSettings {
            frame_size: self.frame_size,
            frame_stack: self.frame_stack,
            action_repeat: self.action_repeat,
            clip_rewards: self.clip_rewards,
        }
    }

    /// The config as TOML, for the run folder's `config.toml`.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# could not serialise config: {e}\n"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(overrides: &[&str]) -> Result<Config, String> {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        load(None, &o).map_err(|e| e.to_string())
    }

    #[test]
    fn the_builtin_config_matches_the_env_and_kind_of_learner() {
        for env in [EnvId::CartPole, EnvId::MountainCar, EnvId::Acrobot] {
            for algo in [Algo::Dqn, Algo::Ddqn, Algo::Qlearning, Algo::Sarsa] {
                let overrides = [format!("env={env}"), format!("algo={algo}")];
                let cfg = load_or(None, builtin(Some(env), Some(algo)), &overrides).expect("builtin loads");
                let text = builtin(Some(env), Some(algo));
                assert!(text.contains(&format!("env = \"{env}\"")), "{env} {algo}");
                assert_eq!(cfg.algo.is_tabular(), algo.is_tabular());
                if algo.is_tabular() {
                    assert!(
                        cfg.discretizer().is_ok(),
                        "{env} {algo}: bins fit the observation"
                    );
                }
            }
        }
        assert_eq!(builtin(None, None), DEFAULT_TOML);
    }

    #[test]
    fn shipped_configs_load_and_the_default_is_cartpole_ddqn() {
        let default = with(&[]).expect("default config");
        assert_eq!(default.algo, Algo::Ddqn);
        for name in [
            "cartpole_ddqn",
            "cartpole_dqn",
            "course_ddqn",
            "mountaincar_dqn",
            "acrobot_ddqn",
            "mountaincar_qlearning",
            "cartpole_qlearning",
            "acrobot_qlearning",
            "cartpole_pixels_ddqn",
            "cartpole_ddqn_fast",
            "../bench/zoo_cartpole_dqn",
            "../bench/course_cartpole_dqn",
        ] {
            let path = format!("{}/configs/{name}.toml", env!("CARGO_MANIFEST_DIR"));
            let cfg = load(Some(Path::new(&path)), &[]).map_err(|e| e.to_string());
            assert!(cfg.is_ok(), "{name}: {cfg:?}");
        }
        let file = load(
            Some(Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/configs/cartpole_ddqn.toml"
            ))),
            &[],
        );
        assert_eq!(file.ok(), Some(default));
    }

    #[test]
    fn overrides_apply_in_order_and_accept_bare_strings() {
        let cfg = with(&["gamma=0.5", "optimizer=rmsprop", "hidden=[8, 8]", "gamma = 0.25"]).expect("valid");
        assert_eq!(cfg.gamma, 0.25);
        assert_eq!(cfg.optimizer, OptimizerKind::Rmsprop);
        assert_eq!(cfg.hidden, vec![8, 8]);
    }

    #[test]
    fn bad_values_name_the_key_and_what_is_allowed() {
        let cases = [
            ("gamma=1.5", "--set gamma=1.5: gamma = 1.5 is outside [0, 1]"),
            ("tau=0", "--set tau=0: tau = 0 is outside (0, 1]"),
            ("batch_size=0", "batch_size = 0 must be at least 1"),
            (
                "buffer_size=10",
                "buffer_size = 10 is smaller than batch_size = 64",
            ),
            ("gamma=abc", "gamma: invalid type: string \"abc\", expected f64"),
            ("lr=0.1", "--set lr=0.1: unknown key 'lr'; allowed: "),
            ("loss=l1", "loss: unknown variant `l1`, expected `mse` or `huber`"),
            (
                "weight_init=xavier",
                "weight_init: unknown variant `xavier`, expected `pytorch` or `kaiming`",
            ),
            (
                "env=pong",
                "--set env=pong: env: unknown env 'pong'; allowed: cartpole (CartPole-v1), mountaincar",
            ),
            (
                "shaping=height",
                "shaping = 'height' is not defined for cartpole; allowed: none, angle",
            ),
            ("gamma", "--set gamma: expected key=value"),
        ];
        for (set, want) in cases {
            let err = with(&[set]).err().unwrap_or_default();
            assert!(err.contains(want), "{set}: got '{err}', want '{want}'");
            assert!(!err.contains('\n'), "{set}: not one line: {err}");
        }
    }

    #[test]
    fn tabular_bins_are_checked_against_the_observation() {
        let base = ["env=mountaincar", "algo=qlearning"];
        let with_bins = |extra: &[&str]| {
            let mut o: Vec<&str> = base.to_vec();
            o.extend_from_slice(extra);
            with(&o)
        };
        assert!(with_bins(&["bins=[20, 20]"]).is_ok());
        let cases = [
            (
                vec!["bins=[20]"],
                "--set bins=[20]: bins has 1 entries but the mountaincar observation has 2 dimensions",
            ),
            (
                vec!["bins=[20, 0]"],
                "bins[1] = 0; every dimension needs at least one bin",
            ),
            (
                vec!["bins=[5, 5]", "intervals=[[0.0, 1.0], [0.5, 0.5]]"],
                "intervals[1] = [0.5, 0.5] needs low < high",
            ),
            (
                vec![],
                "bins is empty; qlearning needs one bin count per observation dimension (2 of them)",
            ),
        ];
        for (extra, want) in cases {
            let err = with_bins(&extra).err().unwrap_or_default();
            assert!(err.contains(want), "{extra:?}: got '{err}'");
        }
    }

    #[test]
    fn file_errors_are_one_line_and_name_the_file() {
        let dir = std::env::temp_dir().join(format!("trainer-config-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let cases = [
            ("syntax.toml", "gamma = = 1\n", "TOML syntax error at line 1"),
            (
                "unknown.toml",
                "gamma = 0.9\nepsilon = 0.1\n",
                "unknown key 'epsilon'",
            ),
            (
                "type.toml",
                "batch_size = \"big\"\n",
                "batch_size: invalid type: string \"big\"",
            ),
        ];
        for (file, text, want) in cases {
            let path = dir.join(file);
            std::fs::write(&path, text).ok();
            let err = load(Some(&path), &[])
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(err.starts_with(&format!("config {}", path.display())), "{err}");
            assert!(err.contains(want) && !err.contains('\n'), "{file}: {err}");
        }
        let missing = load(Some(&dir.join("nope.toml")), &[])
            .err()
            .map(|e| e.to_string());
        assert!(missing.unwrap_or_default().contains("cannot read"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn resolved_config_round_trips_through_toml() {
        let cfg = with(&["seed=3", "algo=dqn"]).expect("valid");
        let dir = std::env::temp_dir().join(format!("trainer-config-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("config.toml");
        std::fs::write(&path, cfg.to_toml()).ok();
        assert_eq!(load(Some(&path), &[]).ok(), Some(cfg));
        std::fs::remove_dir_all(&dir).ok();
    }
}
