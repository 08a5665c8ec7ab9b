//! The command line: the top-level clap struct, the subcommand enum and
//! the dispatch to `commands/`, one file per subcommand, which owns its
//! flags, its orchestration and its printed report.

use clap::{Parser, Subcommand};

use crate::commands::{
    self, compare::CompareArgs, eval::EvalArgs, export::ExportArgs, rollout::RolloutArgs, sweep::SweepArgs,
    train::TrainArgs,
};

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
