//! `trainer train`: the config from a file (or the shipped one for the env
//! and learner), flags and `--set` overrides, a run folder, the training run
//! itself (`train::train`), and the report: `eval.json` and three lines.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::{Path, PathBuf};

use anyhow::Context as _;

use crate::config::{self, Algo, Config, DeviceChoice, Override};
use crate::envs::{self, EnvId};
use crate::error::{Error, Result};
use crate::group::{self, Group, Job};
use crate::metrics::progress::Verbosity;
use crate::run_dir::RunDir;
use crate::{interrupt, lock, memory, sweep, train};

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
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// Train one run per seed (a range like 0-9 or a list like 0,3,5) in a
    /// group folder, with the group's report (IQM and mean with 95 %
    /// intervals, curves.png). --run-dir names the group folder.
    #[arg(long, value_name = "SEEDS", conflicts_with_all = ["seed", "resume"])]
    pub seeds: Option<String>,
    /// With --seeds, on threads: runs trained at once (default: the CPU's cores).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub jobs: Option<u64>,
    /// With --seeds or --resume GROUP: each seed as a Ray task at ADDRESS
    /// instead of a thread (`local` starts a Ray instance here, `auto` joins
    /// this node's cluster, or ray://HOST:PORT); a task is `trainer train
    /// --resume GROUP/<seed folder>` with this binary.
    #[arg(long, value_name = "ADDRESS", conflicts_with = "emit")]
    pub ray: Option<String>,
    /// With --seeds or --resume GROUP: write a job script for a scheduler
    /// instead of training (slurm: GROUP/slurm.sh, one array task per seed).
    #[arg(long, value_enum, value_name = "SCHEDULER")]
    pub emit: Option<Emit>,
    /// Environment; overrides the config's `env` (cartpole, mountaincar,
    /// acrobot, catch, a pixel view such as cartpole-pixels, a MinAtar game
    /// such as minatar-breakout, or gym:<Gymnasium id>).
    #[arg(long)]
    pub env: Option<EnvId>,
    /// Where the networks train; overrides the config's `device`.
    #[arg(long, value_enum)]
    pub device: Option<DeviceChoice>,
    /// Tabular bins per observation dimension, e.g. 20,20; overrides `bins`.
    #[arg(long, value_name = "N,N,...", value_delimiter = ',', num_args = 1)]
    pub bins: Option<Vec<u32>>,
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

/// The schedulers `--emit` writes a job script for.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Emit {
    Slurm,
}

/// Who trains a group's seeds: threads of this process, or Ray tasks.
enum Runner<'a> {
    Threads(usize),
    Ray { address: &'a str, local_cpus: usize },
}

/// `trainer train`: resolves the config, trains, writes `eval.json` and
/// prints the report; the exit code is 130 when Ctrl-C stopped the run,
/// 143 when SIGTERM did.
pub fn run(args: TrainArgs) -> anyhow::Result<u8> {
    let overrides = overrides_of(&args)?;
    if let Some(dir) = args.resume.as_deref().filter(|d| Group::is_group(d)) {
        return resume_group(dir, &overrides, &args);
    }
    if let Some(seeds) = &args.seeds {
        return train_group(seeds, &overrides, &args);
    }
    let Opened {
        cfg,
        run,
        resume,
        _lock,
    } = open_run_folder(&args, &overrides)?;
    interrupt::install();
    if !args.quiet {
        eprintln!(
            "{} {} on {} (seed {}) for up to {} steps in {}{}",
            if resume { "resuming" } else { "training" },
            cfg.common.algo,
            cfg.common.env,
            cfg.common.seed,
            cfg.common.total_timesteps,
            run.root.display(),
            update_note(&cfg)?
        );
    }
    let outcome = train::train(&cfg, &run, verbosity(&args), resume)?;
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
    report(&outcome, &run)?;
    Ok(0)
}

/// The flags that stand for config keys, their values as clap typed them,
/// then `--set`'s in order; flags that do not go together refused.
fn overrides_of(args: &TrainArgs) -> Result<Vec<Override>> {
    let text = |s: String| toml::Value::String(s);
    let flag = |flag, key, value| Override::Flag { flag, key, value };
    let mut overrides = Vec::new();
    if let Some(algo) = args.algo {
        overrides.push(flag("--algo", "algo", text(algo.to_string())));
    }
    if let Some(seed) = args.seed {
        // clap holds a seed to i64's range, TOML's integers.
        overrides.push(flag("--seed", "seed", toml::Value::Integer(seed as i64)));
    }
    if let Some(env) = &args.env {
        overrides.push(flag("--env", "env", text(env.to_string())));
    }
    if let Some(bins) = &args.bins {
        let bins = bins.iter().map(|&b| toml::Value::Integer(i64::from(b))).collect();
        overrides.push(flag("--bins", "bins", toml::Value::Array(bins)));
    }
    if let Some(device) = args.device {
        overrides.push(flag("--device", "device", text(device.to_string())));
    }
    overrides.extend(config::sets(&args.overrides));
    if let (Some(_), Some(set)) = (&args.seeds, config::last_set(&overrides, "seed")) {
        return Err(Error::Input(format!(
            "{}: the seeds come from --seeds",
            set.source_name()
        )));
    }
    let group_resume = args.resume.as_deref().is_some_and(Group::is_group);
    let group_flag = [
        ("--jobs", args.jobs.is_some()),
        ("--ray", args.ray.is_some()),
        ("--emit", args.emit.is_some()),
    ]
    .into_iter()
    .find(|&(_, given)| given);
    if let (Some((flag, _)), None, false) = (group_flag, &args.seeds, group_resume) {
        return Err(Error::Input(format!(
            "{flag} applies to a group of seeds (--seeds, or --resume GROUP)"
        )));
    }
    if let Some(address) = &args.ray {
        group::ray::check_address(address)?;
    }
    Ok(overrides)
}

/// A single run's folder, locked, with its config: resumed, started again
/// (killed before its first checkpoint), or new.
struct Opened {
    cfg: Config,
    run: RunDir,
    resume: bool,
    _lock: crate::group::RunLocks,
}

fn open_run_folder(args: &TrainArgs, overrides: &[Override]) -> Result<Opened> {
    let (cfg, run, resume, lock) = match &args.resume {
        Some(dir) if RunDir::never_saved(dir) => {
            // Killed before its first checkpoint: nothing to continue, so
            // the run starts again in its folder, from its own config.
            let cfg = load_resumed(&RunDir { root: dir.clone() }.config(), overrides)?;
            preflight(&cfg, 1, (dir, 1))?;
            let lock = crate::group::lock_run_folder(dir)?;
            let run = RunDir::create(Some(dir), &cfg, true)?;
            if !args.quiet {
                eprintln!(
                    "{} holds no saved state (its run stopped before its first checkpoint); training it again from step 0",
                    dir.display()
                );
            }
            (cfg, run, false, lock)
        }
        Some(dir) => {
            let run = RunDir::open(dir)?;
            let cfg = load_resumed(&run.config(), overrides)?;
            preflight(&cfg, 1, (&run.root, 1))?;
            let lock = crate::group::lock_run_folder(&run.root)?;
            run.write_config(&cfg)?;
            (cfg, run, true, lock)
        }
        None => {
            let cfg = config::resolve(args.config.as_deref(), builtin(overrides), overrides)?;
            let root = args
                .run_dir
                .clone()
                .unwrap_or_else(|| crate::run_dir::default_root(&cfg));
            preflight(&cfg, 1, (&root, 1))?;
            if root.exists() && !root.is_dir() {
                return Err(Error::Input(format!(
                    "run folder {} exists and is not a folder",
                    root.display()
                )));
            }
            let lock = crate::group::lock_run_folder(&root)?;
            let run = RunDir::create(Some(&root), &cfg, args.force)?;
            (cfg, run, false, lock)
        }
    };
    Ok(Opened {
        cfg,
        run,
        resume,
        _lock: lock,
    })
}

/// The lines of a finished run (training, the final weights' score: the
/// headline, the best checkpoint's beside it), then its `eval.json`.
fn report(outcome: &train::Outcome, run: &RunDir) -> anyhow::Result<()> {
    let summary = outcome.eval_summary(run);
    let last = summary.training.as_ref().and_then(|t| {
        t.last_episodes_mean
            .map(|m| format!("; mean of the last {} training episodes {m:.1}", t.last_episodes))
    });
    println!(
        "trained {} steps, {} episodes in {:.1} s{}{}",
        outcome.steps,
        outcome.episodes,
        outcome.wall_seconds,
        match outcome.solved_at_episode {
            Some(ep) => format!("; solved at episode {ep}"),
            None => String::new(),
        },
        last.unwrap_or_default()
    );
    println!(
        "greedy evaluation (final {}, {} fresh episodes): {}",
        outcome.kept,
        summary.scores.episodes,
        summary.scores.line()
    );
    // A best checkpoint no evaluation selected is the final weights again.
    if let Some((best, s)) = summary.best.as_ref().and_then(|b| Some((b, b.selected_by?))) {
        let at = s.step.map_or(String::new(), |step| format!(" at step {step}"));
        let selected = format!(", kept{at} for its {:.1} on {} episodes", s.mean, s.episodes);
        println!(
            "greedy evaluation (best {}{selected}; the same {} episodes): {}",
            outcome.kept,
            best.scores.episodes,
            best.scores.line()
        );
    }
    println!("run folder: {}", run.root.display());
    summary
        .write(&run.eval_json())
        .context("trained and evaluated as printed above, but eval.json was not written")?;
    Ok(())
}

/// Keys a resumed run keeps from its own config.toml: they shape the
/// networks, optimiser and replay its saved state holds, or what it learns on.
const KEPT_ON_RESUME: &[&str] = &[
    "env",
    "algo",
    "network",
    "hidden",
    "weight_init",
    "optimizer",
    "dueling",
    "noisy",
    "distributional",
    "n_atoms",
    "v_min",
    "v_max",
    "replay",
    "n_step",
    "bins",
    "frame_size",
    "frame_width",
    "frame_stack",
    "frame_crop",
    "action_repeat",
];

/// A run folder's config.toml with `overrides`, refusing one that changes
/// what the run is ([`KEPT_ON_RESUME`]) in one line that names the key.
fn load_resumed(path: &Path, overrides: &[Override]) -> Result<Config> {
    let own: toml::Table = config::load_run(path, &[])?
        .to_toml()
        .parse()
        .map_err(|e| Error::Input(format!("{}: {e}", path.display())))?;
    for key in KEPT_ON_RESUME {
        let Some(given) = config::last_set(overrides, key).and_then(Override::value) else {
            continue;
        };
        let kept = own.get(*key);
        if kept != Some(&given) {
            let was = kept.map_or_else(|| "unset".to_string(), ToString::to_string);
            return Err(Error::Input(format!(
                "--resume: {key} is {was} in {}, and a resumed run keeps it (its saved state was trained with it); start a new run for {key} = {given}",
                path.display()
            )));
        }
    }
    Ok(config::resolve_run(path, overrides)?)
}

/// `; update: direct` (the update path a network learner takes), or nothing for a table.
fn update_note(cfg: &Config) -> Result<String> {
    if cfg.common.algo.is_tabular() {
        return Ok(String::new());
    }
    let device = cfg.dqn.device.resolve()?;
    Ok(format!("; update: {}", crate::agent::dqn::plan(cfg, device)?))
}

/// What can still be wrong once the config reads well, checked before the
/// run folder is touched: the device, whether what the run allocates fits
/// in the memory free here, and whether the resume states of the `runs`
/// runs written in `dir` fit on its disk.
fn preflight(cfg: &Config, at_once: usize, (dir, runs): (&Path, usize)) -> Result<()> {
    let env = envs::make(cfg.common.env, cfg.common.seed, cfg.pixel_settings())?;
    let mut needs = if cfg.common.algo.is_tabular() {
        memory::table_needs(&cfg.tabular.bins, env.n_actions(), 1)
    } else {
        let device = cfg.dqn.device.resolve()?;
        crate::agent::dqn::plan(cfg, device)?;
        let resume = memory::resume_state_bytes(cfg, env.observation_dim(), env.n_actions());
        memory::check_disk(cfg, resume, runs, dir, memory::free_disk_bytes(dir))?;
        memory::dqn_needs(cfg, env.observation_dim(), env.n_actions())
    };
    if at_once > 1 {
        for need in needs.iter_mut() {
            need.bytes *= at_once as f64;
            need.setting = format!("{} in {at_once} runs at once (--jobs)", need.setting);
        }
    }
    memory::check(&needs, memory::available_bytes())
}

/// `--seeds`: one run per seed in a new group folder, then the report.
fn train_group(spec: &str, overrides: &[Override], args: &TrainArgs) -> anyhow::Result<u8> {
    let seeds = sweep::parse_seeds(spec)?;
    let cfg = config::resolve(args.config.as_deref(), builtin(overrides), overrides)?;
    let threads = threads(args.jobs, seeds.len());
    let root = args
        .run_dir
        .clone()
        .unwrap_or_else(|| Group::default_root(&cfg, &seeds));
    preflight(&cfg, threads, (&root, seeds.len()))?;
    if root.exists() && !root.is_dir() {
        return Err(Error::Input(format!(
            "group folder {} exists and is not a folder",
            root.display()
        ))
        .into());
    }
    let mut lock = lock::FolderLock::acquire(&root)?;
    let group = Group::create(Some(&root), &cfg, &seeds, args.force)?;
    if let Some(Emit::Slurm) = args.emit {
        return emit_slurm(&group, &cfg);
    }
    let jobs = group
        .runs()
        .into_iter()
        .map(|(seed, run)| Job {
            cfg: group::with_seed(&cfg, seed),
            run,
            resume: false,
        })
        .collect();
    run_jobs(
        &group,
        &mut lock,
        &cfg,
        jobs,
        runner(args, threads),
        args,
        "training",
    )
}

/// `--resume GROUP`: every seed that has not finished continues (from its
/// resume state, or from the start when it never saved one).
fn resume_group(dir: &Path, overrides: &[Override], args: &TrainArgs) -> anyhow::Result<u8> {
    let group = Group::open(dir)?;
    let mut lock = lock::FolderLock::acquire(dir)?;
    let mut configs = Vec::new();
    for (_, run) in group.runs() {
        configs.push((load_resumed(&run.config(), overrides)?, run));
    }
    let Some(cfg) = configs.first().map(|c| c.0.clone()) else {
        return Err(Error::Input(format!("group folder {} lists no seeds", dir.display())).into());
    };
    let pending = configs
        .iter()
        .filter(|(_, run)| !run.eval_json().is_file())
        .count();
    let threads = threads(args.jobs, pending);
    preflight(&cfg, threads, (dir, pending))?;
    if let Some(Emit::Slurm) = args.emit {
        return emit_slurm(&group, &cfg);
    }
    let mut jobs = Vec::new();
    for (cfg, run) in configs {
        if run.eval_json().is_file() {
            continue; // finished
        }
        let resume = run.resume_state().is_file() && !cfg.common.algo.is_tabular();
        if resume {
            run.write_config(&cfg)?;
        } else {
            // Never saved a state (a table, or a seed that failed before its
            // first checkpoint): its folder in this group starts again.
            RunDir::create(Some(&run.root), &cfg, true)?;
        }
        jobs.push(Job { cfg, run, resume });
    }
    run_jobs(
        &group,
        &mut lock,
        &cfg,
        jobs,
        runner(args, threads),
        args,
        "resuming",
    )
}

/// `--ray ADDRESS` (a local instance gets `threads` cores), else `threads` threads.
fn runner(args: &TrainArgs, threads: usize) -> Runner<'_> {
    match &args.ray {
        Some(address) => Runner::Ray {
            address,
            local_cpus: threads,
        },
        None => Runner::Threads(threads),
    }
}

/// The cores a seed's process asks a scheduler for: its libtorch threads.
fn cores_per_seed(cfg: &Config) -> usize {
    cfg.dqn.torch_threads.max(1) as usize
}

/// `--emit slurm`: the group's array script, and how to submit it.
fn emit_slurm(group: &Group, cfg: &Config) -> anyhow::Result<u8> {
    let trainer = std::env::current_exe().context("--emit slurm: cannot find this program's own path")?;
    let path = group::slurm::write(group, &trainer, cores_per_seed(cfg))?;
    println!(
        "wrote {} ({} array tasks, one per seed); submit it, then the report after it:",
        path.display(),
        group.members.seeds.len()
    );
    println!("  jid=$(sbatch --parsable {})", path.display());
    println!(
        "  sbatch --dependency=afterany:\"$jid\" --wrap \"{} train --resume {} --quiet\"",
        trainer.display(),
        std::path::absolute(&group.root)
            .unwrap_or_else(|_| group.root.clone())
            .display()
    );
    Ok(0)
}

/// The shipped config for the env and algo asked for, by flag or by
/// `--set env=` / `--set algo=` (the last override of each counts).
fn builtin(overrides: &[Override]) -> &'static str {
    let set = |key: &str| {
        config::last_set(overrides, key)
            .and_then(Override::value)
            .and_then(|v| v.as_str().map(str::to_string))
    };
    let env = set("env").and_then(|v| v.parse().ok());
    let algo = set("algo").and_then(|v| <config::Algo as clap::ValueEnum>::from_str(&v, true).ok());
    config::builtin(env, algo)
}

/// Progress on stderr, unless `--quiet`.
fn verbosity(args: &TrainArgs) -> Verbosity {
    if args.quiet {
        Verbosity::Quiet
    } else {
        Verbosity::Progress
    }
}

/// `--jobs`, else the CPU's cores, at most one per seed.
fn threads(jobs: Option<u64>, seeds: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (jobs.map_or(cores, |j| j as usize)).clamp(1, seeds.max(1))
}

/// Trains the group's `jobs`, writes its report and prints it.
fn run_jobs(
    group: &Group,
    lock: &mut lock::FolderLock,
    cfg: &Config,
    jobs: Vec<Job>,
    runner: Runner,
    args: &TrainArgs,
    verb: &str,
) -> anyhow::Result<u8> {
    interrupt::install();
    let verbosity = verbosity(args);
    let how = match runner {
        Runner::Threads(threads) => {
            format!("{threads} at a time, each on its own thread as `trainer train --seed S` alone")
        }
        Runner::Ray { address, .. } => {
            format!("each a Ray task at {address} (`trainer train --resume GROUP/<seed folder>`)")
        }
    };
    if !args.quiet && jobs.is_empty() {
        eprintln!(
            "every seed in {} has finished; nothing to train",
            group.root.display()
        );
    } else if !args.quiet {
        eprintln!(
            "{verb} {} on {}: {} seeds, {how}, up to {} steps each, in {}{}",
            cfg.common.algo,
            cfg.common.env,
            jobs.len(),
            cfg.common.total_timesteps,
            group.root.display(),
            update_note(cfg)?
        );
    }
    let (outcome, again) = match runner {
        Runner::Threads(threads) => (group::train_all(jobs, threads, verbosity), String::new()),
        Runner::Ray { address, local_cpus } => {
            let cpus = (cores_per_seed(cfg), local_cpus);
            let outcome = group::ray::train_all(lock, &jobs, address, cpus)
                .map(|results| group::ray::outcome(&results))
                .unwrap_or_else(|e| group::ray::failed_all(&jobs, &e));
            (outcome, format!(" --ray {address}"))
        }
    };
    for (seed, message) in &outcome.failed {
        eprintln!("error: seed {seed}: {message}");
    }
    let summary = group::report(group, cfg)?;
    if outcome.interrupted {
        eprintln!(
            "interrupted ({}); every seed under way saved its state; continue with: trainer train --resume {}{again}",
            interrupt::signal_name(),
            group.root.display()
        );
        return Ok(interrupt::exit_code());
    }
    print!("{}", summary.markdown());
    println!("group folder: {}", group.root.display());
    if !outcome.failed.is_empty() {
        return Err(Error::Failed(format!(
            "{} of {} seeds did not finish (above); the report covers the others; continue with: trainer train --resume {}{again}",
            outcome.failed.len(),
            group.members.seeds.len(),
            group.root.display()
        ))
        .into());
    }
    Ok(0)
}
