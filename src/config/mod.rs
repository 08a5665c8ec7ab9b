//! Training configuration: flat TOML keys (what users type with `--set`),
//! read into one group per concern. Each group documents its keys, holds
//! their defaults, validates itself and says which runs it applies to:
//!
//! - `common.rs`: env, algo, seed, budget, learning rate, discount, shaping, solved check
//! - `exploration.rs`: the ε schedule
//! - `dqn.rs`: replay, target net, Q-network, loss, optimiser (network learners)
//! - `rainbow.rs`: dueling, prioritised replay, n-step, noisy nets, C51 (replay learners)
//! - `pqn.rs`: rollouts, minibatches, epochs and λ (pqn only)
//! - `tabular.rs`: bins, intervals, initial Q (qlearning, sarsa only)
//! - `pixels.rs`: frame size, stack, action repeat, reward clipping (pixel envs only)
//! - `eval.rs`: greedy evaluation during and after training
//! - `log.rs`: TensorBoard, logging and checkpoint cadence
//!
//! `load.rs` reads files and `--set` items, and refuses in one line a key of
//! a group that does not apply (`bins` with `algo = "ddqn"`). Names follow
//! CleanRL's `dqn.py` where CleanRL has one. The built-in default *is*
//! `configs/cartpole_ddqn.toml` (compiled in), so `trainer train` with no
//! flags and `trainer train --config configs/cartpole_ddqn.toml` cannot drift.

mod check;
mod common;
mod dqn;
mod eval;
mod exploration;
mod load;
mod log;
mod pixels;
mod pqn;
mod rainbow;
mod tabular;

pub use check::{Invalid, short as short_number};
pub use common::{Algo, CommonKeys};
pub use dqn::{DeviceChoice, DqnKeys, Loss, Network, OptimizerKind, Rms, UpdateChoice, WeightInit};
pub use eval::EvalKeys;
pub use exploration::{EpsilonSchedule, ExplorationKeys};
pub use load::{
    ConfigError, Override, last_set, load, load_or, load_run, resolve, resolve_run, sets, toml_value,
};
pub use log::LogKeys;
pub use pixels::PixelKeys;
pub use pqn::PqnKeys;
pub use rainbow::{RainbowKeys, ReplayKind};
pub use tabular::TabularKeys;

use crate::env::discretize::Discretizer;
use crate::envs::EnvId;
use crate::envs::table::Table;

/// The text of `configs/cartpole_ddqn.toml`, the default configuration.
pub const DEFAULT_TOML: &str = include_str!("../../configs/cartpole_ddqn.toml");
/// The text of `configs/mountaincar_qlearning.toml`, the default base of `trainer sweep`.
pub const SWEEP_DEFAULT_TOML: &str = include_str!("../../configs/mountaincar_qlearning.toml");

/// The shipped config `trainer train` starts from when no `--config` is
/// given: the one for that env and kind of learner (table or network), so
/// `--env mountaincar --algo qlearning` gets MountainCar's bins and intervals
/// rather than CartPole's DDQN settings. `--algo` then picks within the kind.
pub fn builtin(env: Option<EnvId>, algo: Option<Algo>) -> &'static str {
    let tabular = algo.is_some_and(Algo::is_tabular);
    let id = env.unwrap_or(EnvId::CartPole);
    if algo == Some(Algo::Pqn) {
        // CleanRL's pqn.py settings for each classic env; a conv net's for
        // pixels; purejaxql's for MinAtar.
        return match id {
            _ if id.is_pixels() => include_str!("../../configs/catch_pixels_pqn.toml"),
            EnvId::MinAtar { .. } => include_str!("../../configs/minatar_pqn.toml"),
            EnvId::Acrobot => include_str!("../../configs/acrobot_pqn.toml"),
            EnvId::MountainCar => include_str!("../../configs/mountaincar_pqn.toml"),
            _ => include_str!("../../configs/cartpole_pqn.toml"),
        };
    }
    match (id, id.row()) {
        (EnvId::MinAtar { .. }, _) if !tabular => include_str!("../../configs/minatar_dqn.toml"),
        (EnvId::Ours { pixels: true, .. }, Some(row)) if !tabular => row.pixels_config,
        (EnvId::Ours { pixels: false, .. }, Some(row)) => match (tabular, row.table) {
            (false, _) => row.network_config,
            (true, Table::Config(text)) => text,
            (true, Table::Refused(_)) => DEFAULT_TOML,
        },
        _ if id.is_external() && !tabular && id.is_pixels() => include_str!("../../configs/atari_dqn.toml"),
        _ if id.is_external() && !tabular => include_str!("../../configs/lunarlander_dqn.toml"),
        // A table on pixels, on Catch or on an external env: `validate` refuses it.
        _ => DEFAULT_TOML,
    }
}

/// Refuses a frame the conv layers do not cover to its edges: a stride that
/// does not divide what is left over drops the last rows and columns (at
/// 40 × 40 the 2013 net never sees Catch's bottom row, the paddle's).
/// Checked for new runs only: a run folder made before the check still
/// evaluates, exports and resumes.
/// `key` names the side (`frame_size`, the height, or `frame_width`), and
/// `unseen` what the strides would skip of it (`rows`, `columns`, or both).
pub(crate) fn conv_sees_whole_frame(
    network: Network,
    (key, unseen): (&str, &str),
    frame_size: usize,
) -> Result<(), Invalid> {
    let covered = |size: usize| {
        let (shapes, _) = network.conv_shapes();
        let mut side = size as i64;
        shapes.iter().all(|&(_, kernel, stride)| {
            let whole = side >= kernel && (side - kernel) % stride == 0;
            side = (side - kernel) / stride + 1;
            whole
        })
    };
    if covered(frame_size) {
        return Ok(());
    }
    let near: Vec<String> = (36..=512)
        .filter(|&s| covered(s))
        .filter(|&s| s.abs_diff(frame_size) <= 16)
        .map(|s| s.to_string())
        .collect();
    Err(Invalid::Rule(format!(
        "{key} = {frame_size}: the {} layers' strides leave its last {unseen} unseen; \
         sizes they cover to the edge near it: {}",
        network.name(),
        near.join(", ")
    )))
}

/// The network keys PQN has no use for: replay, target network and the
/// replay learners' cadence.
const PQN_UNUSED: [&str; 8] = [
    "buffer_size",
    "save_replay",
    "batch_size",
    "tau",
    "target_network_frequency",
    "learning_starts",
    "train_frequency",
    "gradient_steps",
];

/// The first line of every `config.toml` this version writes.
pub const CONFIG_TOML_HEADER: &str = "# every run";

/// Every hyperparameter of a run, by group. The TOML keys are the groups'
/// field names, flat: `gamma`, `batch_size`, `bins`, ...
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Config {
    pub common: CommonKeys,
    pub exploration: ExplorationKeys,
    /// Defaults unless `algo` is dqn, ddqn, rainbow or pqn.
    pub dqn: DqnKeys,
    /// The DQN extensions; defaults unless `algo` is dqn, ddqn or rainbow.
    pub rainbow: RainbowKeys,
    /// Defaults unless `algo` is pqn.
    pub pqn: PqnKeys,
    /// Defaults unless `algo` is qlearning or sarsa.
    pub tabular: TabularKeys,
    /// Defaults unless `env` is a pixel env.
    pub pixels: PixelKeys,
    pub eval: EvalKeys,
    pub log: LogKeys,
}

impl Config {
    /// Every group's checks, then those across groups. Returns the one-line
    /// reason, starting with the key it is about.
    pub fn validate(&self) -> Result<(), Invalid> {
        let common = &self.common;
        common.validate()?;
        self.exploration.validate()?;
        self.eval.validate()?;
        self.log.validate()?;
        if PqnKeys::applies(common).is_ok() {
            self.dqn.validate(common)?;
            self.pqn.validate(self.dqn.num_envs, common.total_timesteps)?;
        } else if DqnKeys::applies(common).is_ok() {
            self.dqn.validate(common)?;
            self.rainbow.validate()?;
            if self.dqn.learning_starts >= common.total_timesteps {
                return Err(Invalid::Rule(format!(
                    "learning_starts = {} is not below total_timesteps = {}: the run would end before its first gradient step",
                    self.dqn.learning_starts, common.total_timesteps
                )));
            }
            let (n, envs) = (self.rainbow.n_step, self.dqn.num_envs);
            if envs > 1 && n > 1 && n * envs >= self.dqn.buffer_size {
                return Err(Invalid::Rule(format!(
                    "n_step = {n} with num_envs = {envs} needs a buffer_size above {} (buffer_size = {}): a return sums n_step steps of one env, every num_envs-th slot",
                    n * envs,
                    self.dqn.buffer_size
                )));
            }
            if self.rainbow.n_step >= self.dqn.buffer_size {
                return Err(Invalid::Rule(format!(
                    "n_step = {} needs a buffer_size above it (buffer_size = {}): a return sums that many stored steps",
                    self.rainbow.n_step, self.dqn.buffer_size
                )));
            }
        }
        if TabularKeys::applies(common).is_ok() {
            if common.learning_rate > 1.0 {
                return Err(Invalid::Rule(format!(
                    "learning_rate = {} is the step size α of {}; it must be in (0, 1]",
                    check::short(common.learning_rate),
                    common.algo
                )));
            }
            self.tabular.validate()?;
            self.discretizer()?;
        }
        if PixelKeys::applies(common).is_ok() {
            self.pixels.validate()?;
            self.pixels.validate_crop(common.env)?;
            let envs = self.dqn.num_envs.max(1);
            if self.dqn.buffer_size / envs <= self.pixels.frame_stack {
                let share = match envs {
                    1 => String::new(),
                    _ => format!(
                        " (each of num_envs = {envs} gets {} frames)",
                        self.dqn.buffer_size / envs
                    ),
                };
                return Err(Invalid::Rule(format!(
                    "buffer_size = {}{share} must exceed frame_stack = {}: a pixel transition needs its stack of frames in the buffer",
                    self.dqn.buffer_size, self.pixels.frame_stack
                )));
            }
        }
        Ok(())
    }

    /// The reward shaping this run asks for (`shaping`, `shaping_scale`, its
    /// env's Φ for it and γ). `validate` refuses a potential the env does
    /// not define; none is Φ = 0.
    pub fn shaper(&self) -> crate::shaping::Shaper {
        let phi = self
            .common
            .env
            .row()
            .and_then(|row| row.potential(self.common.shaping));
        crate::shaping::Shaper {
            phi: phi.unwrap_or(crate::shaping::no_potential),
            potential: self.common.shaping,
            scale: self.common.shaping_scale,
            gamma: self.common.gamma,
        }
    }

    /// Keys a network learner's run does not use, with what would use them
    /// (`priority_alpha` without prioritised replay, `loss` under C51):
    /// refused where a user gave them, left out of the `config.toml` a run writes.
    pub fn unused_keys(&self) -> Vec<(&'static str, String)> {
        if DqnKeys::applies(&self.common).is_err() {
            return Vec::new();
        }
        if PqnKeys::applies(&self.common).is_ok() {
            return PQN_UNUSED
                .iter()
                .map(|&key| {
                    (
                        key,
                        "is unused by pqn, which keeps no replay and no target network".into(),
                    )
                })
                .collect();
        }
        let mut out: Vec<(&'static str, String)> = self
            .rainbow
            .unused()
            .into_iter()
            .map(|(key, needs)| (key, format!("is used only with {needs}")))
            .collect();
        if self.rainbow.distributional {
            out.push((
                "loss",
                "is unused under distributional = true (C51 learns by the cross-entropy to its projected target)".into(),
            ));
        }
        out
    }

    /// The table index map for the tabular algorithms: `bins` over
    /// `intervals` (or the env's default ranges).
    pub fn discretizer(&self) -> Result<Discretizer, Invalid> {
        let env = crate::envs::make(self.common.env, 0, self.pixel_settings())
            .map_err(|e| Invalid::Rule(e.to_string()))?;
        let tabular = &self.tabular;
        let intervals = if tabular.intervals.is_empty() {
            env.observation_bounds()
        } else {
            tabular.intervals.clone()
        };
        if tabular.bins.is_empty() {
            return Err(Invalid::Rule(format!(
                "bins is empty; {} needs one bin count per observation dimension ({} of them)",
                self.common.algo,
                env.observation_dim()
            )));
        }
        Discretizer::new(
            self.common.env.name(),
            env.observation_dim(),
            &tabular.bins,
            &intervals,
        )
        .map_err(Invalid::Bins)
    }

    /// Whether a stopped run of this config resumes exactly: `save_replay`
    /// under a replay learner (DQN, Double DQN, Rainbow; `train::history`).
    pub fn resumes_exactly(&self) -> bool {
        let algo = self.common.algo;
        self.dqn.save_replay && !algo.is_tabular() && algo != Algo::Pqn
    }

    /// The pixel wrapper's settings, as the config gives them.
    pub fn pixel_settings(&self) -> crate::pixels::PixelSettings {
        self.pixels.settings()
    }

    /// The config as TOML, for the run folder's `config.toml`: the keys of
    /// every group that applies to this run, group by group.
    pub fn to_toml(&self) -> String {
        fn group<G: serde::Serialize>(title: &str, keys: &G) -> String {
            match toml::to_string(keys) {
                Ok(text) => format!("# {title}\n{text}\n"),
                Err(e) => format!("# could not serialise the {title} keys: {e}\n"),
            }
        }
        let unused: Vec<&str> = self.unused_keys().iter().map(|(k, _)| *k).collect();
        let used = |mut table: toml::Table| -> toml::Table {
            table.retain(|k, _| !unused.contains(&k));
            table
        };
        let common = &self.common;
        let mut out = group(&CONFIG_TOML_HEADER[2..], common);
        out += &group("exploration", &self.exploration);
        if DqnKeys::applies(common).is_ok() {
            out += &group("network learners", &used(load::group_keys(&self.dqn)));
        }
        if RainbowKeys::applies(common).is_ok() {
            out += &group("dqn extensions (rainbow)", &used(load::group_keys(&self.rainbow)));
        }
        if PqnKeys::applies(common).is_ok() {
            out += &group("pqn", &self.pqn);
        }
        if TabularKeys::applies(common).is_ok() {
            out += &group("qlearning and sarsa", &self.tabular);
        }
        if PixelKeys::applies(common).is_ok() {
            out += &group("pixel envs", &self.pixels);
        }
        out += &group("evaluation", &self.eval);
        out += &group("logging", &self.log);
        out
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    fn with(overrides: &[&str]) -> Result<Config, String> {
        on(DEFAULT_TOML, overrides)
    }

    /// `overrides` on the config text `base`.
    fn on(base: &str, overrides: &[&str]) -> Result<Config, String> {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        load_or(None, base, &o).map_err(|e| e.to_string())
    }

    #[test]
    fn the_builtin_config_matches_the_env_and_kind_of_learner() {
        for env in [EnvId::CartPole, EnvId::MountainCar, EnvId::Acrobot] {
            for algo in [Algo::Dqn, Algo::Ddqn, Algo::Pqn, Algo::Qlearning, Algo::Sarsa] {
                let overrides = [format!("env={env}"), format!("algo={algo}")];
                let cfg = load_or(None, builtin(Some(env), Some(algo)), &overrides).expect("builtin loads");
                let text = builtin(Some(env), Some(algo));
                assert!(text.contains(&format!("env = \"{env}\"")), "{env} {algo}");
                assert_eq!(cfg.common.algo.is_tabular(), algo.is_tabular());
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
        assert_eq!(default.common.algo, Algo::Ddqn);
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
            "mountaincar_pixels_ddqn",
            "acrobot_pixels_ddqn",
            "cartpole_ddqn_fast",
            "minatar_dqn",
            "minatar_dqn_fast",
            "minatar_pqn",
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
        assert_eq!(cfg.common.gamma, 0.25);
        assert_eq!(cfg.dqn.optimizer, OptimizerKind::Rmsprop);
        assert_eq!(cfg.dqn.hidden, vec![8, 8]);
    }

    /// A flag's typed value applies in its place among the `--set`s, and a
    /// bad one is blamed on the flag as the user typed it.
    #[test]
    fn typed_flags_apply_in_order_and_are_blamed_by_name() {
        let flag = |flag, key, value| Override::Flag { flag, key, value };
        let seed = flag("--seed", "seed", toml::Value::Integer(7));
        let mut overrides = vec![seed, Override::Set("seed=9".into())];
        let cfg = resolve(None, DEFAULT_TOML, &overrides).expect("valid");
        assert_eq!(cfg.common.seed, 9, "the later override wins");
        overrides.push(flag(
            "--bins",
            "bins",
            toml::Value::Array(vec![toml::Value::Integer(3)]),
        ));
        let err = resolve(None, DEFAULT_TOML, &overrides)
            .expect_err("bins on ddqn")
            .to_string();
        assert!(
            err.starts_with("--bins 3: bins applies to qlearning and sarsa"),
            "{err}"
        );
        assert_eq!(
            last_set(&overrides, "seed").and_then(Override::value),
            Some(toml::Value::Integer(9))
        );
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
                "weight_init: unknown variant `xavier`, expected one of `pytorch`, `kaiming`, `orthogonal`",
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
            ("adam_eps=0", "--set adam_eps=0: adam_eps = 0 is outside (0, 1]"),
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
            on("", &o)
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

    #[test]
    fn a_key_the_run_does_not_use_is_refused_in_one_line() {
        let cases: [(&str, &[&str], &str); 6] = [
            (
                DEFAULT_TOML,
                &["bins=[20, 20]"],
                "--set bins=[20, 20]: bins applies to qlearning and sarsa, not algo = 'ddqn'; remove it or change that",
            ),
            (
                DEFAULT_TOML,
                &["q_init=1"],
                "--set q_init=1: q_init applies to qlearning and sarsa, not algo = 'ddqn'",
            ),
            (
                DEFAULT_TOML,
                &["algo=qlearning", "bins=[5, 5, 5, 5]"],
                "built-in default config: batch_size applies to dqn, ddqn, rainbow and pqn, not algo = 'qlearning'",
            ),
            (
                SWEEP_DEFAULT_TOML,
                &["buffer_size=1000"],
                "--set buffer_size=1000: buffer_size applies to dqn, ddqn, rainbow and pqn, not algo = 'qlearning'",
            ),
            (
                DEFAULT_TOML,
                &["frame_size=64"],
                "--set frame_size=64: frame_size applies to the pixel envs (cartpole-pixels, mountaincar-pixels, acrobot-pixels, catch-pixels), not env = 'cartpole'",
            ),
            (
                include_str!("../../configs/cartpole_pixels_ddqn.toml"),
                &["network=mlp"],
                "--set network=mlp: network = 'mlp' reads an observation vector, but cartpole-pixels observes frames; allowed there: cnn2013, nature",
            ),
        ];
        for (base, set, want) in cases {
            let err = on(base, set).err().unwrap_or_default();
            assert!(err.starts_with(want), "{set:?}: got '{err}', want '{want}'");
            assert!(!err.contains('\n'), "{set:?}: not one line");
        }
        assert!(on(SWEEP_DEFAULT_TOML, &["eval_frequency=1000", "log_frequency=10"]).is_ok());
    }

    #[test]
    fn config_toml_holds_the_keys_the_run_uses_and_a_run_folder_loads_older_ones() {
        let tabular = on(SWEEP_DEFAULT_TOML, &[]).expect("qlearning");
        let text = tabular.to_toml();
        assert!(
            text.contains("bins = [20, 20]") && text.contains("eval_episodes = 100"),
            "{text}"
        );
        assert!(
            !text.contains("buffer_size") && !text.contains("frame_size"),
            "{text}"
        );
        let pixels = on(include_str!("../../configs/cartpole_pixels_ddqn.toml"), &[]).expect("pixels");
        assert!(pixels.to_toml().contains("frame_stack = 4") && !pixels.to_toml().contains("q_init"));

        // A config.toml written before the groups: every key, the unused ones at their defaults.
        let dir = std::env::temp_dir().join(format!("trainer-config-old-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("config.toml");
        let old = format!("{text}buffer_size = 100000\nframe_size = 84\n");
        std::fs::write(&path, &old).ok();
        assert_eq!(load_run(&path, &[]).ok(), Some(tabular.clone()));
        assert!(
            load(Some(&path), &[]).is_err(),
            "a file the user wrote is held to every key"
        );
        std::fs::write(&path, format!("{text}buffer_size = 5\n")).ok();
        let err = load_run(&path, &[])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("buffer_size applies to dqn, ddqn, rainbow and pqn"),
            "{err}"
        );
        std::fs::write(&path, &text).ok();
        let set = load_run(&path, &["frame_size=84".to_string()])
            .err()
            .map(|e| e.to_string());
        assert!(
            set.unwrap_or_default()
                .starts_with("--set frame_size=84: frame_size applies to the pixel envs")
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn set_values_are_one_value_and_blamed_on_their_set() {
        let cases = [
            (
                "gamma=0.5\nbatch_size=0",
                "--set gamma=0.5\\nbatch_size=0: the value of gamma spans lines; give one key=value per --set",
            ),
            (
                "seed=99999999999999999999",
                "--set seed=99999999999999999999: seed = 99999999999999999999 is not a number TOML can hold",
            ),
            (
                "hidden=[1.5]",
                "--set hidden=[1.5]: hidden[0]: invalid type: floating point `1.5`, expected i64",
            ),
            (
                "learning_rate=1e400",
                "--set learning_rate=1e400: learning_rate = 1e400 is not a number TOML can hold",
            ),
            (
                "learning_rate=inf",
                "--set learning_rate=inf: learning_rate = inf must be a finite number > 0",
            ),
            (
                "learning_rate=0",
                "--set learning_rate=0: learning_rate = 0 must be a finite number > 0",
            ),
        ];
        for (set, want) in cases {
            let err = with(&[set]).err().unwrap_or_default();
            assert!(err.starts_with(want), "{set}: got '{err}', want '{want}'");
            assert!(!err.contains('\n'), "{set}: not one line");
        }
    }

    #[test]
    fn rainbow_turns_every_extension_on_and_each_key_can_turn_one_off() {
        let cfg = with(&["algo=rainbow"]).expect("rainbow");
        let r = &cfg.rainbow;
        assert!(r.dueling && r.prioritized() && r.noisy && r.distributional);
        assert_eq!((r.n_step, r.priority_alpha), (3, 0.5));
        assert!(cfg.common.algo.is_double());
        // Noisy nets explore: ε 0 unless --set gives it.
        assert_eq!((cfg.exploration.start_e, cfg.exploration.end_e), (0.0, 0.0));
        let cfg = with(&["algo=rainbow", "noisy=false", "n_step=1"]).expect("rainbow minus two");
        assert!(!cfg.rainbow.noisy && cfg.rainbow.n_step == 1 && cfg.rainbow.dueling);
        assert_eq!(
            cfg.exploration.start_e, 1.0,
            "the file's ε is back without noisy nets"
        );
        // Either ε key given: both stay as the config has them.
        let cfg = with(&["noisy=true", "start_e=0.3"]).expect("noisy with ε");
        assert_eq!((cfg.exploration.start_e, cfg.exploration.end_e), (0.3, 0.01));
        // A file of its own with `algo = "rainbow"` and an ε keeps that ε.
        let file = DEFAULT_TOML
            .replace("algo = \"ddqn\"", "algo = \"rainbow\"")
            .replace("start_e = 1.0", "start_e = 0.2");
        assert_eq!(on(&file, &[]).expect("rainbow file").exploration.start_e, 0.2);
        // A run folder's config.toml (noisy and its ε in one file) reads back as written.
        let text = with(&["noisy=true", "start_e=0.3"]).expect("noisy").to_toml();
        let again = on(&text, &[]).expect("config.toml reads back");
        assert_eq!(again.exploration.start_e, 0.3);
    }

    #[test]
    fn c51_support_comes_from_the_env_unless_given() {
        let r = with(&["distributional=true"]).expect("c51").rainbow;
        assert!(
            r.v_min == 0.0 && (r.v_max - 100.0).abs() < 1e-6,
            "CartPole: [0, 100]"
        );
        let acrobot = on(builtin(Some(EnvId::Acrobot), None), &["distributional=true"]).expect("acrobot");
        assert!((acrobot.rainbow.v_min + 100.0).abs() < 1e-6 && acrobot.rainbow.v_max == 0.0);
        // An agent step of a pixel env sums action_repeat env steps' rewards, unless clipped.
        let pixels = builtin(Some(EnvId::MountainCarPixels), None);
        for (set, want) in [
            ("action_repeat=4", -400.0),
            ("action_repeat=2", -200.0),
            ("clip_rewards=true", -100.0),
        ] {
            let r = on(pixels, &["distributional=true", "gamma=0.99", set])
                .expect(set)
                .rainbow;
            assert!(
                (r.v_min - want).abs() < 1e-6 && r.v_max == 0.0,
                "{set}: {}",
                r.v_min
            );
        }
        let given = with(&["distributional=true", "v_min=-5", "v_max=5"])
            .expect("given")
            .rainbow;
        assert_eq!((given.v_min, given.v_max), (-5.0, 5.0));
        let err = with(&["v_min=3", "v_max=1"]).expect_err("an empty support");
        assert!(err.contains("v_min = 3 must be below v_max = 1"), "{err}");
    }

    #[test]
    fn extension_keys_are_checked_and_refused_for_tables() {
        for (set, want) in [
            ("n_step=0", "n_step"),
            ("priority_alpha=1.5", "priority_alpha"),
            ("n_atoms=1", "n_atoms"),
            ("noisy_sigma=0", "noisy_sigma"),
        ] {
            let err = with(&[set]).expect_err(set);
            assert!(err.starts_with(&format!("--set {set}: {want}")), "{err}");
        }
        let err = with(&["n_step=8", "buffer_size=8", "batch_size=8"])
            .expect_err("a window the buffer cannot hold");
        assert!(err.contains("n_step = 8 needs a buffer_size above it"), "{err}");
        let err = with(&["n_step=101"]).expect_err("n_step=101");
        assert!(err.starts_with("--set n_step=101: n_step"), "{err}");
        let err = on(SWEEP_DEFAULT_TOML, &["dueling=true"]).expect_err("a table has no heads");
        assert!(
            err.contains("dueling applies to dqn, ddqn and rainbow, not algo = 'qlearning'"),
            "{err}"
        );
    }

    #[test]
    fn num_envs_is_checked_and_refused_where_its_copies_cannot_step() {
        assert_eq!(with(&["num_envs=10"]).expect("ten envs").dqn.num_envs, 10);
        let err = with(&["num_envs=0"]).expect_err("no env");
        assert!(err.starts_with("--set num_envs=0: num_envs"), "{err}");
        let pixels = ["env=\"cartpole-pixels\"", "network=\"cnn2013\"", "num_envs=4"];
        assert_eq!(with(&pixels).expect("pixel envs in lanes").dqn.num_envs, 4);
        let err = with(&[&pixels[..], &["buffer_size=16", "batch_size=8"]].concat()).expect_err("lanes");
        assert!(
            err.contains("buffer_size = 16 (each of num_envs = 4 gets 4 frames) must exceed frame_stack = 4"),
            "{err}"
        );
        let err = with(&["num_envs=64", "buffer_size=100", "batch_size=32"]).expect_err("a small buffer");
        assert!(
            err.contains("buffer_size = 100 holds less than two vector steps of num_envs = 64"),
            "{err}"
        );
        let err = with(&["num_envs=10", "n_step=3", "buffer_size=30", "batch_size=8"]).expect_err("windows");
        assert!(
            err.contains("n_step = 3 with num_envs = 10 needs a buffer_size above 30"),
            "{err}"
        );
        let err = on(SWEEP_DEFAULT_TOML, &["num_envs=4"]).expect_err("a table steps one env");
        assert!(
            err.contains("num_envs applies to dqn, ddqn, rainbow and pqn"),
            "{err}"
        );
    }

    /// A MinAtar game starts from the paper's DQN, reads its planes with
    /// MinAtar's net or an MLP, and refuses the 84 × 84 frame nets; the
    /// MinAtar net refuses the other envs.
    #[test]
    fn a_minatar_game_takes_its_own_net_or_an_mlp() {
        let game = EnvId::MinAtar {
            game: crate::env::minatar::Game::Seaquest,
            minimal: true,
        };
        let cfg = load_or(
            None,
            builtin(Some(game), None),
            &["env=\"minatar-seaquest\"".into()],
        )
        .expect("loads");
        assert_eq!(
            (cfg.dqn.network, cfg.dqn.optimizer),
            (Network::Minatar, OptimizerKind::Rmsprop)
        );
        assert!(cfg.dqn.rmsprop_centered && cfg.dqn.rmsprop_alpha == 0.95 && cfg.dqn.rmsprop_eps == 0.01);
        let pqn = load_or(
            None,
            builtin(Some(game), Some(Algo::Pqn)),
            &["env=\"minatar-seaquest\"".into()],
        )
        .expect("pqn loads");
        assert_eq!(
            (pqn.common.algo, pqn.dqn.network, pqn.dqn.num_envs),
            (Algo::Pqn, Network::Minatar, 128)
        );
        let mlp = ["env=\"minatar-seaquest\"".to_string(), "network=\"mlp\"".into()];
        assert!(load_or(None, builtin(Some(game), None), &mlp).is_ok());
        let nature = [
            "env=\"minatar-seaquest\"".to_string(),
            "network=\"nature\"".into(),
        ];
        let err = load_or(None, builtin(Some(game), None), &nature)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("network = 'nature' reads 84 × 84 frames; minatar-seaquest observes 10 planes of 10 × 10 cells: use network = 'minatar' or 'mlp'"),
            "{err}"
        );
        let err = with(&["network=\"minatar\""]).expect_err("cartpole");
        assert!(
            err.contains(
                "network = 'minatar' reads a MinAtar game's 0/1 planes (minatar-asterix, minatar-breakout,"
            ) && err.contains("cartpole observes a vector: use network = 'mlp'"),
            "{err}"
        );
    }

    #[test]
    fn a_frame_the_conv_layers_do_not_cover_to_the_edge_is_refused() {
        let at = |size: usize, network: &str| {
            let sets = [format!("frame_size={size}"), format!("network={network}")];
            load_or(None, builtin(Some(EnvId::CatchPixels), None), &sets).map(|_| ())
        };
        let refused = at(40, "cnn2013").err().map(|e| e.to_string()).unwrap_or_default();
        assert_eq!(
            refused,
            "--set frame_size=40: frame_size = 40: the cnn2013 layers' strides leave its last rows and columns unseen; \
             sizes they cover to the edge near it: 36, 44, 52"
        );
        for size in [36, 44, 84] {
            assert!(at(size, "cnn2013").is_ok(), "{size}");
        }
        assert!(at(84, "nature").is_ok() && at(44, "nature").is_ok() && at(40, "nature").is_err());
    }

    #[test]
    fn a_frame_width_is_checked_as_the_height_is_and_reaches_the_env() {
        let at = |width: &str| {
            let sets = [format!("frame_width={width}"), "frame_size=36".to_string()];
            load_or(None, builtin(Some(EnvId::CartPolePixels), None), &sets)
        };
        let wide = at("124").expect("124 = 8 + 4 · 29, then 30 = 4 + 2 · 13: covered");
        let settings = wide.pixel_settings();
        assert_eq!((settings.frame_width, settings.frame_size), (124, 36));
        assert_eq!(at("0").expect("0: square").pixel_settings().frame_width, 36);
        let refused = |width: &str| at(width).err().map(|e| e.to_string()).unwrap_or_default();
        assert_eq!(
            refused("120"),
            "--set frame_width=120: frame_width = 120: the cnn2013 layers' strides leave its last columns unseen; \
             sizes they cover to the edge near it: 108, 116, 124, 132"
        );
        assert!(
            refused("20").starts_with("--set frame_width=20: frame_width = 20 is outside [36, 512]"),
            "{}",
            refused("20")
        );
        let err = load_or(
            None,
            builtin(Some(EnvId::CartPolePixels), None),
            &[
                "frame_size=60".to_string(),
                "frame_width=44".to_string(),
                "augment_shift=12".to_string(),
            ],
        )
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
        assert!(
            err.contains("augment_shift = 12 is outside [0, 11] (a quarter of frame_width = 44)"),
            "the narrower side bounds the shift: {err}"
        );
    }

    #[test]
    fn a_crop_outside_the_scene_or_empty_is_refused_and_a_good_one_reaches_the_env() {
        let at = |crop: &str| {
            let sets = [format!("frame_crop={crop}")];
            load_or(None, builtin(Some(EnvId::CartPolePixels), None), &sets)
        };
        let cfg = at("[0, 160, 600, 320]").expect("inside the 600 × 400 scene");
        assert_eq!(cfg.pixel_settings().crop, Some([0, 160, 600, 320]));
        assert_eq!(at("[]").expect("the whole scene").pixel_settings().crop, None);
        for bad in [
            "[0, 160, 601, 320]",
            "[10, 10, 10, 20]",
            "[0, 0, 600]",
            "[5, 300, 50, 200]",
        ] {
            let err = at(bad).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(
                err.starts_with(&format!("--set frame_crop={bad}: frame_crop = "))
                    && err.contains("x0 < x1 ≤ 600 and y0 < y1 ≤ 400"),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn a_shift_wider_than_a_quarter_frame_is_refused_in_one_line() {
        let at = |shift: &str| {
            let sets = [format!("augment_shift={shift}")];
            load_or(None, builtin(Some(EnvId::CartPolePixels), None), &sets)
        };
        assert_eq!(at("3").expect("3 of 36 pixels").pixels.augment_shift, 3);
        let err = at("16").err().map(|e| e.to_string()).unwrap_or_default();
        assert!(
            err.contains("augment_shift = 16 is outside [0, 9] (a quarter of frame_size = 36)")
                && !err.contains('\n'),
            "{err}"
        );
        let cartpole = load_or(
            None,
            builtin(Some(EnvId::CartPole), None),
            &["augment_shift=3".to_string()],
        );
        assert!(cartpole.is_err(), "a vector env has no frames to shift");
    }

    #[test]
    fn an_env_that_registers_no_reward_threshold_is_never_solved() {
        for algo in [Algo::Dqn, Algo::Pqn] {
            let env: EnvId = "minatar-breakout-full".parse().expect("a MinAtar id");
            let overrides = [format!("env={env}"), format!("algo={algo}")];
            let cfg = load_or(None, builtin(Some(env), Some(algo)), &overrides).expect("builtin loads");
            assert_eq!(
                cfg.common.solved_threshold,
                f64::MAX,
                "{algo}: not CartPole's 200"
            );
        }
        let given = on(
            DEFAULT_TOML,
            &["env=minatar-breakout-full", "solved_threshold=30"],
        );
        assert_eq!(
            given.map(|c| c.common.solved_threshold),
            Ok(30.0),
            "a given threshold stays"
        );
    }
}
