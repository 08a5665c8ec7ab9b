//! The command line: the clap structs of `trainer train`, `eval`, `rollout`
//! and `sweep`, and the dispatch to `commands/`, one file per subcommand,
//! which owns its orchestration and its printed report.
//!
//! The `///` lines here are clap's `--help` text, written for a terminal
//! (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and link
//! checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

use crate::commands::{
    self,
    eval::{Edges, Which},
};
use crate::config::{Algo, DeviceChoice};
use crate::env::EnvId;

/// Deep Q-learning on Gymnasium-faithful environments, on libtorch.
#[derive(Debug, Parser)]
#[command(name = "trainer", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train an agent; writes a run folder under runs/.
    Train(TrainArgs),
    /// Play greedy episodes with a trained run's weights; optionally record a GIF.
    Eval(EvalArgs),
    /// Step an environment and print one JSON object per step.
    Rollout(RolloutArgs),
    /// Train a tabular learner over a grid of bins × shaping × seeds, in parallel.
    Sweep(SweepArgs),
    /// Compare groups of seeds (trainer train --seeds): a table and their curves on one plot.
    Compare(CompareArgs),
    /// Write a run's network for another framework (PyTorch: a module and its weights).
    Export(ExportArgs),
}

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Run folder.
    #[arg(long, value_name = "DIR")]
    pub run: PathBuf,
    /// Which weights: the best greedy evaluation during training, or the last.
    #[arg(long, value_enum, default_value = "best")]
    pub checkpoint: Which,
    /// What to write.
    #[arg(long, value_enum, default_value = "torch")]
    pub format: commands::export::Format,
    /// Output folder (default: RUN/export-torch).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Group folders written by `trainer train --seeds`.
    #[arg(required = true, value_name = "GROUP")]
    pub groups: Vec<PathBuf>,
    /// Where the curves go (default: compare.png in the current folder).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct SweepArgs {
    /// Base config (default: the built-in configs/mountaincar_qlearning.toml).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one base config key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Bin counts per dimension to try, e.g. 10x10,20x20,40x20.
    #[arg(long, default_value = "20x20")]
    pub bins: String,
    /// Shapings to try: NAME[:SCALE],... with NAME none, height, energy or angle.
    #[arg(long, default_value = "none")]
    pub shaping: String,
    /// Seeds: a range 0-9 or a list 0,3,5.
    #[arg(long, default_value = "0-9")]
    pub seeds: String,
    /// Episodes per run (the base config's max_episodes otherwise).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Greedy evaluation episodes at the end of each run.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    pub eval_episodes: u64,
    /// Runs at a time (default: every core).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: Option<u64>,
    /// Output folder (default: runs/sweep__<env>__<algo>__<unix time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Allow writing into an output folder that already holds files.
    #[arg(long)]
    pub force: bool,
    /// No progress on stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct EvalArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// Which weights: the best greedy evaluation during training, or the last.
    #[arg(long, value_enum, default_value = "best")]
    pub checkpoint: Which,
    /// Greedy episodes to play.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: u64,
    /// Step cap per episode.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_steps: u64,
    /// Seed of the evaluation episodes (default: the run's final-evaluation seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Record the episodes as an animated GIF here (a copy goes into the run folder).
    #[arg(long, value_name = "FILE")]
    pub gif: Option<PathBuf>,
    /// Record only the first N episodes into the GIF.
    #[arg(long, value_name = "N", requires = "gif", value_parser = clap::value_parser!(u64).range(1..))]
    pub gif_episodes: Option<u64>,
    /// Keep every K-th frame in the GIF (each shown K times as long).
    #[arg(long, value_name = "K", default_value_t = 1, requires = "gif", value_parser = clap::value_parser!(u64).range(1..))]
    pub gif_every: u64,
    /// Draw the GIF's scene at this fraction of its full size (0.25 to 1;
    /// 0.5 halves each side, for a smaller file).
    #[arg(long, value_name = "S", default_value_t = 1.0, requires = "gif", value_parser = gif_scale)]
    pub gif_scale: f64,
    /// The GIF scene's edges: crisp (no anti-aliasing, the scene's own
    /// colours: a file about a third the size) or smooth (anti-aliased).
    #[arg(long, value_enum, default_value = "crisp", requires = "gif")]
    pub gif_edges: Edges,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct TrainArgs {
    /// TOML config file (default: the shipped config for --env and --algo, configs/cartpole_ddqn.toml without them).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Algorithm; overrides the config's `algo`.
    #[arg(long, value_enum)]
    pub algo: Option<Algo>,
    /// Override one config key, e.g. `--set learning_rate=1e-3` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Seed; overrides the config's `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Train one run per seed (a range like 0-9 or a list like 0,3,5) in a
    /// group folder, with the group's report (IQM and mean with 95 %
    /// intervals, curves.png). --run-dir names the group folder.
    #[arg(long, value_name = "SEEDS", conflicts_with_all = ["seed", "resume"])]
    pub seeds: Option<String>,
    /// With --seeds, on threads: runs trained at once (default: the CPU's cores).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub jobs: Option<u64>,
    /// Environment; overrides the config's `env` (cartpole, mountaincar,
    /// acrobot, or a pixel view: cartpole-pixels, mountaincar-pixels, acrobot-pixels).
    #[arg(long)]
    pub env: Option<EnvId>,
    /// Where the networks train; overrides the config's `device`.
    #[arg(long, value_enum)]
    pub device: Option<DeviceChoice>,
    /// Tabular bins per observation dimension, e.g. 20,20; overrides `bins`.
    #[arg(long, value_name = "N,N,...")]
    pub bins: Option<String>,
    /// Run folder (default: runs/<env>__<algo>__<seed>__<unix time>).
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    pub run_dir: Option<PathBuf>,
    /// Continue the interrupted run in DIR with its config.toml (plus any
    /// --set); a group folder continues every seed that has not finished.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "algo", "seed", "env", "bins"])]
    pub resume: Option<PathBuf>,
    /// Replace the run in a run folder that already holds one (its other files are kept).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// No progress lines on stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Policy {
    /// Uniformly random actions, seeded by --seed.
    Random,
}

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct RolloutArgs {
    /// Environment (cartpole, mountaincar, acrobot, or Gymnasium's ids).
    #[arg(long, default_value = "cartpole")]
    pub env: EnvId,
    /// Start state instead of a seeded reset, comma-separated (cartpole: x,x_dot,theta,theta_dot; mountaincar: position,velocity; acrobot: theta1,theta2,theta1_dot,theta2_dot).
    #[arg(long, allow_hyphen_values = true, value_name = "X,X_DOT,...")]
    pub state: Option<String>,
    /// File of whitespace-separated action indices, or - for stdin; the rollout stops when they run out.
    #[arg(long, value_name = "FILE|-")]
    pub actions: Option<String>,
    /// Policy for the actions when --actions is not given.
    #[arg(long, value_enum, default_value = "random")]
    pub policy: Policy,
    /// Seed for the reset and the random policy.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stop after this many steps even if the episode goes on.
    #[arg(long)]
    pub max_steps: Option<usize>,
}

/// Runs the parsed command and returns the process's exit code.
/// The commands add context with `anyhow`; the library's `Error` inside
/// decides the exit code (see [`exit_code`]).
pub fn run(cli: Cli) -> anyhow::Result<u8> {
    match cli.command {
        Command::Train(args) => commands::train::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::Rollout(args) => commands::rollout::run(args).map(|()| 0),
        Command::Sweep(args) => commands::sweep::run(args).map(|()| 0),
        Command::Compare(args) => commands::compare::run(args).map(|()| 0),
        Command::Export(args) => commands::export::run(args),
    }
}

/// 2 when the error (under any context) is bad input, else 1.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    use crate::{config::ConfigError, env::EnvError, error::Error};
    match e.downcast_ref::<Error>() {
        Some(e) => e.exit_code(),
        None if e.is::<ConfigError>() || e.is::<EnvError>() => 2,
        None => 1,
    }
}

/// A `--gif-scale` value: a number from 0.25 to 1.
fn gif_scale(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if (0.25..=1.0).contains(&s) => Ok(s),
        _ => Err("expected a number from 0.25 to 1 (the scene's full size)".to_string()),
    }
}
