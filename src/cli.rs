//! The command line: `trainer train`, `trainer eval` and `trainer rollout`, parsed by clap
//! and dispatched to the library. Nothing here computes; it only turns flags
//! into calls and results into printed lines.

use std::io::Read;
use std::path::{Path, PathBuf};

use clap::{Parser, Subcommand, ValueEnum};

use crate::config::{self, Algo, DeviceChoice};
use crate::error::{Error, Result};
use crate::evaluate::{self, EvalOptions, Which};
use crate::interrupt;
use crate::metrics::progress::Verbosity;
use crate::rollout::{self, Actions};
use crate::run_dir::RunDir;
use crate::sweep;
use crate::train;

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
}

#[derive(Debug, clap::Args)]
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
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub gif_episodes: Option<u64>,
    /// Keep every K-th frame in the GIF (each shown K times as long).
    #[arg(long, value_name = "K", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub gif_every: u64,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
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
    /// Environment; overrides the config's `env` (cartpole, mountaincar,
    /// acrobot, or a pixel view: cartpole-pixels, mountaincar-pixels, acrobot-pixels).
    #[arg(long)]
    pub env: Option<String>,
    /// Where the networks train; overrides the config's `device`.
    #[arg(long, value_enum)]
    pub device: Option<DeviceChoice>,
    /// Tabular bins per observation dimension, e.g. 20,20; overrides `bins`.
    #[arg(long, value_name = "N,N,...")]
    pub bins: Option<String>,
    /// Run folder (default: runs/<env>__<algo>__<seed>__<unix time>).
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    pub run_dir: Option<PathBuf>,
    /// Continue the interrupted run in DIR with its config.toml (plus any --set).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "algo", "seed", "env", "bins"])]
    pub resume: Option<PathBuf>,
    /// Allow writing into a run folder that already holds files.
    #[arg(long)]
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
pub struct RolloutArgs {
    /// Environment.
    #[arg(long, default_value = "cartpole")]
    pub env: String,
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

/// Exit code of a run that Ctrl-C stopped (128 + SIGINT), as shells use.
pub const EXIT_INTERRUPTED: u8 = 130;

/// Runs the parsed command and returns the process's exit code.
pub fn run(cli: Cli) -> Result<u8> {
    match cli.command {
        Command::Train(args) => run_train(args),
        Command::Eval(args) => run_eval(args).map(|()| 0),
        Command::Rollout(args) => run_rollout(args).map(|()| 0),
        Command::Sweep(args) => run_sweep(args).map(|()| 0),
    }
}

fn run_train(args: TrainArgs) -> Result<u8> {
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
            (config::load(Some(&run.config()), &overrides)?, run)
        }
        None => {
            let builtin = config::builtin(args.env.as_deref(), args.algo);
            let cfg = config::load_or(args.config.as_deref(), builtin, &overrides)?;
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
            cfg.algo,
            cfg.env,
            cfg.seed,
            cfg.total_timesteps,
            run.root.display()
        );
    }
    let outcome = train::train(&cfg, &run, verbosity, args.resume.is_some())?;
    if outcome.interrupted {
        eprintln!(
            "interrupted at step {} (episode {}); saved {}, {} and {}; continue with: trainer train --resume {}",
            outcome.steps,
            outcome.episodes,
            run.latest().display(),
            run.resume_state().display(),
            run.rewards_png().display(),
            run.root.display()
        );
        return Ok(EXIT_INTERRUPTED);
    }
    let (mean, std) = crate::eval::mean_std(&outcome.eval_returns);
    let eval = serde_json::json!({
        "checkpoint": outcome.evaluated,
        "episodes": outcome.eval_returns.len(),
        "returns": outcome.eval_returns,
        "mean": mean,
        "std": std,
    });
    std::fs::write(run.eval_json(), format!("{eval:#}\n")).map_err(|e| Error::io(run.eval_json(), e))?;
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
        "greedy evaluation ({} weights, {} episodes): mean {mean:.1} ± {std:.1}",
        outcome.evaluated,
        outcome.eval_returns.len()
    );
    println!("run folder: {}", run.root.display());
    Ok(0)
}

fn run_eval(args: EvalArgs) -> Result<()> {
    let run = match args.run {
        Some(dir) => dir,
        None => {
            let newest = evaluate::newest_run(Path::new("runs"))?;
            eprintln!(
                "eval: no --run given; using the newest run folder, {}",
                newest.display()
            );
            newest
        }
    };
    let opts = EvalOptions {
        run,
        checkpoint: args.checkpoint,
        episodes: args.episodes as usize,
        max_steps: args.max_steps as usize,
        seed: args.seed,
        gif: args.gif,
        gif_episodes: args.gif_episodes.map(|n| n as usize),
        gif_every: args.gif_every as usize,
    };
    let report = evaluate::evaluate(&opts)?;
    if args.json {
        let json = serde_json::to_string(&report).map_err(|e| Error::Input(e.to_string()))?;
        println!("{json}");
        return Ok(());
    }
    println!(
        "{} ({} episodes, seed {})",
        report.checkpoint.display(),
        report.returns.len(),
        report.seed
    );
    for (i, r) in report.returns.iter().enumerate() {
        println!("episode {:>3}: return {r}", i + 1);
    }
    println!("mean {:.1} ± {:.1}", report.mean, report.std);
    if let Some(gif) = &report.gif {
        println!(
            "gif: {} ({} frames, {}×{}, {:.1} MB; {:.0} µs to draw and {:.0} µs to encode a frame); copy in {}",
            gif.path.display(),
            gif.frames,
            gif.width,
            gif.height,
            gif.bytes as f64 / 1e6,
            gif.draw_us_per_frame,
            gif.encode_us_per_frame,
            gif.copy.display()
        );
    }
    Ok(())
}

fn run_sweep(args: SweepArgs) -> Result<()> {
    let mut overrides = args.overrides.clone();
    if let Some(n) = args.episodes {
        overrides.push(format!("max_episodes={n}"));
    }
    let base = config::load_or(args.config.as_deref(), config::SWEEP_DEFAULT_TOML, &overrides)?;
    if !base.algo.is_tabular() {
        return Err(Error::Input(format!(
            "sweep trains tabular learners; the config's algo = '{}' (allowed: qlearning, sarsa)",
            base.algo
        )));
    }
    let jobs = args
        .jobs
        .map(|j| j as usize)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let grid = sweep::Grid {
        bins: sweep::parse_bins(&args.bins)?,
        shapings: sweep::parse_shapings(&args.shaping)?,
        seeds: sweep::parse_seeds(&args.seeds)?,
        eval_episodes: args.eval_episodes as usize,
        jobs,
        base: base.clone(),
    };
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            PathBuf::from("runs").join(format!("sweep__{}__{}__{secs}", base.env, base.algo))
        }
    };
    let dir = RunDir::create(Some(&out), &base, args.force)?;
    // A sweep keeps no weights: drop the run folder's empty checkpoints/.
    std::fs::remove_dir(dir.checkpoints()).ok();
    let threshold = crate::env::make(&base.env, 0)?.reward_threshold();
    let started = std::time::Instant::now();
    let quiet = args.quiet;
    let report = move |done: usize, total: usize| {
        if !quiet && (done == total || done.is_multiple_of(10)) {
            eprintln!(
                "sweep: {done}/{total} runs ({:.1} s)",
                started.elapsed().as_secs_f64()
            );
        }
    };
    let cells = sweep::run(&grid, &report)?;
    let wall = started.elapsed().as_secs_f64();
    let groups = sweep::ranked(sweep::summarise(&cells));
    let labels = sweep::TableLabels {
        threshold,
        max_episodes: base.max_episodes,
        eval_episodes: grid.eval_episodes,
    };
    let table = sweep::markdown(&groups, &labels);
    let csv = dir.root.join("sweep.csv");
    let md = dir.root.join("sweep.md");
    let png = dir.root.join("heatmap.png");
    sweep::write_csv(&csv, &cells)?;
    std::fs::write(&md, &table).map_err(|e| Error::io(&md, e))?;
    let title = format!(
        "{} {}: median episodes to {threshold} (seeds reaching)",
        base.env, base.algo
    );
    sweep::write_heatmap(&png, &title, &sweep::summarise(&cells), base.max_episodes)?;
    let steps: u64 = cells.iter().map(|c| c.steps).sum();
    print!("{table}");
    println!(
        "{} runs, {steps} steps in {wall:.1} s on {jobs} threads; wrote {}, {} and {}",
        cells.len(),
        csv.display(),
        md.display(),
        png.display()
    );
    Ok(())
}

fn run_rollout(args: RolloutArgs) -> Result<()> {
    let state = args.state.as_deref().map(rollout::parse_state).transpose()?;
    let actions = match args.actions.as_deref() {
        None => match args.policy {
            Policy::Random => Actions::Random,
        },
        Some(source) => {
            let text = read_source(source)?;
            let n_actions = crate::env::make(&args.env, args.seed)?.n_actions();
            Actions::Scripted(rollout::parse_actions(source, &text, n_actions)?)
        }
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    rollout::run(
        &args.env,
        state.as_deref(),
        actions,
        args.seed,
        args.max_steps,
        &mut out,
    )?;
    Ok(())
}

/// The text of a file, or of stdin for `-`.
fn read_source(source: &str) -> Result<String> {
    let mut text = String::new();
    if source == "-" {
        std::io::stdin()
            .read_to_string(&mut text)
            .map_err(|e| Error::io("stdin", e))?;
    } else {
        text = std::fs::read_to_string(source).map_err(|e| Error::io(source, e))?;
    }
    Ok(text)
}
