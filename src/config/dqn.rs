//! The keys of the network learners (`dqn`, `ddqn`, `rainbow`, `pqn`):
//! replay, target network, Q-network, loss, optimiser, training cadence and
//! where it all runs. PQN has neither replay nor target network: those keys
//! are refused under it (`Config::unused_keys`).

use std::fmt;

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};
use super::common::CommonKeys;
use crate::envs::EnvId;

/// TD loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Loss {
    /// Mean squared error.
    Mse,
    /// Huber (smooth L1 with δ = 1), as in SB3 and the Nature DQN.
    Huber,
}

/// How an MLP's weights are drawn at the start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WeightInit {
    /// PyTorch's `nn.Linear` default, U(±1/√fan_in): where SB3 and CleanRL start.
    Pytorch,
    /// He (Kaiming) uniform for ReLU, U(±√(6/fan_in)): tch's default, √6 times wider.
    Kaiming,
    /// Orthogonal with gain √2 and zero biases: CleanRL's `layer_init`, where its `pqn.py` starts.
    Orthogonal,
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
    /// MinAtar's net (Young & Tian 2019): 16 3×3 stride 1, FC 128.
    Minatar,
}

impl Network {
    pub fn is_conv(self) -> bool {
        self != Network::Mlp
    }

    /// The conv layers as (filters, kernel, stride), and the width of the
    /// hidden FC layer that follows them (the 2013 net's for `mlp`, which has none).
    pub fn conv_shapes(self) -> (&'static [(i64, i64, i64)], i64) {
        match self {
            Network::Nature => (&[(32, 8, 4), (64, 4, 2), (64, 3, 1)], 512),
            Network::Minatar => (&[(16, 3, 1)], 128),
            Network::Cnn2013 | Network::Mlp => (&[(16, 8, 4), (32, 4, 2)], 256),
        }
    }

    /// What a conv net's input is divided by: grey levels 0–255 for the
    /// frame nets, MinAtar's 0/1 planes as they are.
    pub fn input_scale(self) -> f64 {
        match self {
            Network::Minatar => 1.0,
            _ => 255.0,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Network::Mlp => "mlp",
            Network::Cnn2013 => "cnn2013",
            Network::Nature => "nature",
            Network::Minatar => "minatar",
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
    pub fn resolve(self) -> Result<tch::Device, Invalid> {
        match self {
            DeviceChoice::Cpu => Ok(tch::Device::Cpu),
            DeviceChoice::Auto => Ok(tch::Device::cuda_if_available()),
            DeviceChoice::Cuda if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
            DeviceChoice::Cuda => Err(Invalid::Rule(
                "device = 'cuda' but libtorch sees no CUDA device; allowed here: cpu, auto".to_string(),
            )),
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

/// Which update path computes the gradient (`agent::dqn::UpdatePath`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpdateChoice {
    /// `direct` where it can run (a plain MLP on the CPU), else `autograd`.
    Auto,
    /// libtorch's autograd, for every network and device.
    Autograd,
    /// The direct CPU update of a plain MLP (`agent::direct`); refused where it cannot run.
    Direct,
}

/// Gradient optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    Adam,
    Rmsprop,
    /// Rectified Adam (Liu et al. 2020), PyTorch's `RAdam`: Adam whose
    /// adaptive step is switched on as its variance estimate becomes
    /// reliable; CleanRL's `pqn.py` learns with it.
    Radam,
}

/// RMSProp's settings; PyTorch's defaults are α 0.99, ε 1e-8, not centred.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rms {
    /// Decay of the squared-gradient average.
    pub alpha: f64,
    /// Added to the root of the average (outside the square root, as PyTorch).
    pub eps: f64,
    /// Divide by the gradient's standard deviation (the square average less
    /// the squared mean gradient) rather than its root mean square.
    pub centered: bool,
}

impl Default for Rms {
    fn default() -> Self {
        Self {
            alpha: 0.99,
            eps: 1e-8,
            centered: false,
        }
    }
}

/// The most envs one run steps in lockstep: more is memory and seeds
/// (seed + i) without a use on one machine.
pub const MAX_ENVS: usize = 4096;

/// The keys of `dqn` and `ddqn`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnKeys {
    /// Replay capacity (transitions).
    pub buffer_size: usize,
    /// Resume exactly: the resume state also keeps the actions each env
    /// was given, the generators' positions and the replay priorities, from
    /// which `--resume` rebuilds the envs and the replay buffer step for
    /// step and continues as if the run had never stopped (`false`: an
    /// empty buffer and a fresh episode, a new random stream).
    pub save_replay: bool,
    /// Transitions per gradient step.
    pub batch_size: usize,
    /// Target update rate in (0, 1]: 1 copies the online net, less is Polyak averaging.
    pub tau: f64,
    /// Environment steps between target updates.
    pub target_network_frequency: u64,
    /// `mlp`, or on pixel envs `cnn2013` or `nature` (conv nets on stacked frames).
    pub network: Network,
    /// Hidden layer widths of the MLP Q-network (ReLU between layers).
    pub hidden: Vec<i64>,
    /// The MLP's initial weights: `pytorch` (U(±1/√fan_in), as SB3),
    /// `kaiming` (U(±√(6/fan_in))) or `orthogonal` (gain √2, zero biases, as CleanRL's `layer_init`).
    pub weight_init: WeightInit,
    /// LayerNorm after each hidden linear layer of the MLP, before its ReLU (PQN's network).
    pub layer_norm: bool,
    /// `mse` or `huber`.
    pub loss: Loss,
    /// `adam`, `radam` or `rmsprop`.
    pub optimizer: OptimizerKind,
    /// Adam's (and RAdam's) ε, the floor of its step's denominator: PyTorch's 1e-8 (Rainbow's Atari runs used 1.5e-4).
    pub adam_eps: f64,
    /// RMSProp's squared-gradient decay α (PyTorch's 0.99; the MinAtar and Nature DQN papers' 0.95).
    pub rmsprop_alpha: f64,
    /// RMSProp's ε, added to the root of the average (PyTorch's 1e-8; MinAtar's 0.01).
    pub rmsprop_eps: f64,
    /// Centred RMSProp (divide by the gradient's standard deviation), as MinAtar's DQN.
    pub rmsprop_centered: bool,
    /// Clip the gradient's global norm to this; 0 turns clipping off.
    pub max_grad_norm: f64,
    /// Environment steps of pure collection before the first gradient step.
    pub learning_starts: u64,
    /// Environment steps between training rounds.
    pub train_frequency: u64,
    /// Gradient steps per training round.
    pub gradient_steps: u64,
    /// Copies of the env stepped in lockstep (env i seeded seed + i), acted
    /// on by one batched greedy forward; every step count above is in env
    /// steps, a vector step counting `num_envs`.
    pub num_envs: usize,
    /// libtorch intra-op threads.
    pub torch_threads: i32,
    /// `auto` (CUDA when libtorch sees a GPU), `cpu` or `cuda`.
    pub device: DeviceChoice,
    /// The update path: `auto` (`direct` for a plain MLP on the CPU, else `autograd`), `autograd` or `direct`.
    pub update: UpdateChoice,
}

impl DqnKeys {
    /// The optimiser's RMSProp settings.
    pub fn rms(&self) -> Rms {
        Rms {
            alpha: self.rmsprop_alpha,
            eps: self.rmsprop_eps,
            centered: self.rmsprop_centered,
        }
    }
}

impl Default for DqnKeys {
    fn default() -> Self {
        Self {
            buffer_size: 100_000,
            save_replay: true,
            batch_size: 64,
            tau: 0.05,
            target_network_frequency: 15,
            network: Network::Mlp,
            hidden: vec![16, 64, 16],
            weight_init: WeightInit::Pytorch,
            layer_norm: false,
            loss: Loss::Mse,
            optimizer: OptimizerKind::Adam,
            adam_eps: 1e-8,
            rmsprop_alpha: 0.99,
            rmsprop_eps: 1e-8,
            rmsprop_centered: false,
            max_grad_norm: 0.0,
            learning_starts: 1_000,
            train_frequency: 1,
            gradient_steps: 1,
            num_envs: 1,
            torch_threads: 1,
            device: DeviceChoice::Auto,
            update: UpdateChoice::Auto,
        }
    }
}

impl DqnKeys {
    /// These keys mean something only to the network learners.
    pub fn applies(common: &CommonKeys) -> Result<(), Invalid> {
        if common.algo.is_tabular() {
            Err(Invalid::Inapplicable(format!(
                "applies to dqn, ddqn, rainbow and pqn, not algo = '{}'",
                common.algo
            )))
        } else {
            Ok(())
        }
    }

    pub fn validate(&self, common: &CommonKeys) -> Result<(), Invalid> {
        if common.algo != super::Algo::Pqn {
            self.validate_replay()?;
        }
        check::within_open_low("adam_eps", self.adam_eps, 0.0, 1.0)?;
        check::within("rmsprop_alpha", self.rmsprop_alpha, 0.0, 1.0)?;
        check::within_open_low("rmsprop_eps", self.rmsprop_eps, 0.0, 1.0)?;
        check::non_negative("max_grad_norm", self.max_grad_norm)?;
        check::count("num_envs", self.num_envs as u64, 1, MAX_ENVS as u64)?;
        if self.num_envs > 1 {
            // A Gymnasium env's images go through the pixel pipeline one
            // env at a time.
            let gym_images = matches!(common.env, EnvId::Gym(_)) && common.env.is_pixels();
            if gym_images {
                return Err(Invalid::Rule(format!(
                    "num_envs = {} steps copies of an env observed as a vector; {} steps one env (num_envs = 1)",
                    self.num_envs, common.env
                )));
            }
            if self.buffer_size < self.num_envs * 2 && common.algo != super::Algo::Pqn {
                return Err(Invalid::Rule(format!(
                    "buffer_size = {} holds less than two vector steps of num_envs = {}",
                    self.buffer_size, self.num_envs
                )));
            }
        }
        if !(1..=256).contains(&self.torch_threads) {
            return Err(Invalid::Rule(format!(
                "torch_threads = {} is outside [1, 256]",
                self.torch_threads
            )));
        }
        if let Some(w) = self.hidden.iter().find(|&&w| w <= 0) {
            return Err(Invalid::Rule(format!(
                "hidden = {:?} has width {w}; every width must be at least 1",
                self.hidden
            )));
        }
        self.validate_network(common)?;
        // `device = "cuda"` without a GPU is refused when a run starts
        // (`trainer train` resolves the device), not when a config is read:
        // `eval` and a group's report read CUDA runs on any machine.
        Ok(())
    }

    /// The network against what the env observes (a vector, frames or
    /// MinAtar's planes).
    fn validate_network(&self, common: &CommonKeys) -> Result<(), Invalid> {
        let pixels = common.env.is_pixels();
        if let Some((channels, rows, columns)) = common.env.planes() {
            // Planes of 10 × 10 cells: MinAtar's net or an MLP over them.
            if matches!(self.network, Network::Cnn2013 | Network::Nature) {
                return Err(Invalid::Rule(format!(
                    "network = '{}' reads 84 × 84 frames; {} observes {channels} planes of {rows} × {columns} cells: use network = 'minatar' or 'mlp'",
                    self.network.name(),
                    common.env
                )));
            }
            return Ok(());
        }
        if self.network == Network::Minatar {
            return Err(Invalid::Rule(format!(
                "network = 'minatar' reads a MinAtar game's 0/1 planes ({}); {} observes {}: use {}",
                minatar_envs(),
                common.env,
                if pixels { "grey frames" } else { "a vector" },
                if pixels {
                    "cnn2013 or nature"
                } else {
                    "network = 'mlp'"
                }
            )));
        }
        if self.network.is_conv() && !pixels {
            return Err(Invalid::Rule(format!(
                "network = '{}' reads stacked frames; use it with a pixel env ({}) or set network = 'mlp'",
                self.network.name(),
                pixel_envs()
            )));
        }
        if !self.network.is_conv() && pixels {
            return Err(Invalid::Rule(format!(
                "network = 'mlp' reads an observation vector, but {} observes frames; allowed there: cnn2013, nature",
                common.env
            )));
        }
        Ok(())
    }

    /// The replay learners' keys (PQN refuses them as unused instead).
    fn validate_replay(&self) -> Result<(), Invalid> {
        check::count("buffer_size", self.buffer_size as u64, 1, u64::MAX)?;
        check::count("batch_size", self.batch_size as u64, 1, u64::MAX)?;
        if self.buffer_size < self.batch_size {
            return Err(Invalid::Rule(format!(
                "buffer_size = {} is smaller than batch_size = {}",
                self.buffer_size, self.batch_size
            )));
        }
        check::within_open_low("tau", self.tau, 0.0, 1.0)?;
        check::count(
            "target_network_frequency",
            self.target_network_frequency,
            1,
            u64::MAX,
        )?;
        check::count("train_frequency", self.train_frequency, 1, u64::MAX)?;
        // More gradient steps a round than this is hours of updates on a
        // handful of transitions, not a setting anyone trains with.
        check::count("gradient_steps", self.gradient_steps, 1, 1000)
    }
}

/// The pixel envs' names, for messages.
/// The MinAtar games' names (minimal action sets), for messages.
fn minatar_envs() -> String {
    EnvId::all()
        .iter()
        .filter(|id| matches!(id, EnvId::MinAtar { minimal: true, .. }))
        .map(|id| id.name())
        .collect::<Vec<_>>()
        .join(", ")
}

pub(super) fn pixel_envs() -> String {
    EnvId::all()
        .iter()
        .filter(|id| id.is_pixels())
        .map(|id| id.name())
        .collect::<Vec<_>>()
        .join(", ")
}
