//! `trainer train`: the config from a file (or the shipped one for the env
//! and learner), flags and `--set` overrides, a run folder, the training run
//! itself (`train::train`), and the report: `eval.json` and three lines.

use crate::cli::TrainArgs;
use crate::config::{self, Config};
use crate::env;
use crate::error::{Error, Result};
use crate::memory;
use anyhow::Context as _;

use crate::greedy::EvalSummary;
use crate::interrupt;
use crate::metrics::progress::Verbosity;
use crate::run_dir::RunDir;
use crate::train;

/// `trainer train`: resolves the config, trains, writes `eval.json` and
/// prints the report; the exit code is 130 when Ctrl-C stopped the run,
/// 143 when SIGTERM did.
pub fn run(args: TrainArgs) -> anyhow::Result<u8> {
    let mut overrides = Vec::new();
    if let Some(algo) = args.algo {
        overrides.push(format!("algo={algo}"));
    }
    if let Some(seed) = args.seed {
        overrides.push(format!("seed={seed}"));
    }
    if let Some(env) = &args.env {
        overrides.push(format!("env={env}"));
    }
    if let Some(bins) = &args.bins {
        overrides.push(format!("bins=[{bins}]"));
    }
    if let Some(device) = args.device {
        overrides.push(format!("device={device}"));
    }
    overrides.extend(args.overrides);
    let (cfg, run) = match &args.resume {
        Some(dir) => {
            let run = RunDir::open(dir)?;
            let cfg = config::load_run(&run.config(), &overrides)?;
            preflight(&cfg)?;
            (cfg, run)
        }
        None => {
            let builtin = config::builtin(args.env, args.algo);
            let cfg = config::load_or(args.config.as_deref(), builtin, &overrides)?;
            preflight(&cfg)?;
            let run = RunDir::create(args.run_dir.as_deref(), &cfg, args.force)?;
            (cfg, run)
        }
    };
    interrupt::install();
    let verbosity = if args.quiet {
        Verbosity::Quiet
    } else {
        Verbosity::Progress
    };
    if !args.quiet {
        eprintln!(
            "{} {} on {} (seed {}) for up to {} steps in {}",
            if args.resume.is_some() {
                "resuming"
            } else {
                "training"
            },
            cfg.common.algo,
            cfg.common.env,
            cfg.common.seed,
            cfg.common.total_timesteps,
            run.root.display()
        );
    }
    let outcome = train::train(&cfg, &run, verbosity, args.resume.is_some())?;
    if outcome.interrupted {
        eprintln!(
            "interrupted ({}) at step {} (episode {}); saved {}, {} and {}; continue with: trainer train --resume {}",
            interrupt::signal_name(),
            outcome.steps,
            outcome.episodes,
            run.latest().display(),
            run.resume_state().display(),
            run.rewards_png().display(),
            run.root.display()
        );
        return Ok(interrupt::exit_code());
    }
    let weights = if outcome.evaluated == "best" {
        run.best()
    } else {
        run.latest()
    };
    let summary = EvalSummary::new(weights, outcome.eval_seed, outcome.eval_returns.clone());
    let (mean, std) = (summary.mean, summary.std);
    println!(
        "trained {} steps, {} episodes in {:.1} s{}",
        outcome.steps,
        outcome.episodes,
        outcome.wall_seconds,
        match outcome.solved_at_episode {
            Some(ep) => format!("; solved at episode {ep}"),
            None => String::new(),
        }
    );
    println!(
        "greedy evaluation ({} {}, {} episodes): mean {mean:.1} ± {std:.1}",
        outcome.evaluated,
        outcome.kept,
        outcome.eval_returns.len()
    );
    println!("run folder: {}", run.root.display());
    summary
        .write(&run.eval_json())
        .context("trained and evaluated as printed above, but eval.json was not written")?;
    Ok(0)
}

/// What can still be wrong once the config reads well, checked before the
/// run folder is touched: the device, and whether what the run allocates
/// fits in the memory free here.
fn preflight(cfg: &Config) -> Result<()> {
    let env = env::make(cfg.common.env, cfg.common.seed, cfg.pixel_settings());
    let needs = if cfg.common.algo.is_tabular() {
        memory::table_needs(&cfg.tabular.bins, env.n_actions(), 1)
    } else {
        cfg.dqn.device.resolve().map_err(Error::Input)?;
        memory::dqn_needs(cfg, env.observation_dim(), env.n_actions())
    };
    memory::check(&needs, memory::available_bytes()).map_err(Error::Input)
}
