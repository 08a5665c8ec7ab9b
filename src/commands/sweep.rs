//! `trainer sweep`: a grid of tabular runs (bins × shaping × seeds) from one
//! base config, in parallel, summarised in `sweep.csv`, `sweep.md` and
//! `heatmap.png` in one folder. The grid, the cells and the summaries are
//! `crate::sweep`'s; this file runs them and prints the report.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::PathBuf;

use crate::config::{self, Config};
use crate::envs;
use crate::error::{Error, Result};
use crate::memory;
use crate::run_dir::RunDir;
use crate::sweep;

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

/// `trainer sweep`: trains every cell of the grid and writes the CSV, the
/// Markdown table and the heatmap, then prints the table.
pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    let base = base_config(&args)?;
    let jobs = jobs_of(&args)?;
    let env = envs::make(base.common.env, 0, base.pixel_settings())?;
    let (n_actions, threshold) = (env.n_actions(), env.reward_threshold());
    drop(env);
    let grid = sweep::Grid {
        bins: sweep::parse_bins(&args.bins)?,
        shapings: sweep::parse_shapings(&args.shaping)?,
        seeds: sweep::parse_seeds(&args.seeds)?,
        eval_episodes: args.eval_episodes as usize,
        jobs,
        base: base.clone(),
    };
    for bins in &grid.bins {
        let needs = memory::table_needs(bins, n_actions, jobs);
        memory::check(&needs, memory::available_bytes())?;
    }
    let out = out_folder(&args, &base)?;
    let _lock = crate::lock::FolderLock::acquire(&out)?;
    let dir = RunDir::create(Some(&out), &base, args.force)?;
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
    let written = write_outputs(&dir, &base, &grid, &cells, threshold)?;
    let steps: u64 = cells.iter().map(|c| c.steps).sum();
    println!(
        "{} runs, {steps} steps in {wall:.1} s on {jobs} threads; wrote {written}",
        cells.len(),
    );
    Ok(())
}

/// The sweep's base config: `--config` (else MountainCar's Q-learning) with
/// `--episodes` and `--set`; a network learner is refused.
fn base_config(args: &SweepArgs) -> Result<Config> {
    let mut overrides = config::sets(&args.overrides);
    if let Some(n) = args.episodes {
        let Ok(n @ 1..) = i64::try_from(n) else {
            return Err(Error::Input(format!(
                "--episodes {n}: a sweep run needs at least 1 episode, and at most {}",
                i64::MAX
            )));
        };
        overrides.push(config::Override::Flag {
            flag: "--episodes",
            key: "max_episodes",
            value: toml::Value::Integer(n),
        });
    }
    let base = config::resolve(args.config.as_deref(), config::SWEEP_DEFAULT_TOML, &overrides)?;
    if !base.common.algo.is_tabular() {
        return Err(Error::Input(format!(
            "sweep trains tabular learners; the config's algo = '{}' (allowed: qlearning, sarsa)",
            base.common.algo
        )));
    }
    Ok(base)
}

/// `--jobs`, else one run a core, at most `sweep::MAX_JOBS`.
fn jobs_of(args: &SweepArgs) -> Result<usize> {
    let jobs = args
        .jobs
        .map(|j| j as usize)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs > sweep::MAX_JOBS {
        return Err(Error::Input(format!(
            "--jobs {jobs}: at most {} runs at once",
            sweep::MAX_JOBS
        )));
    }
    Ok(jobs)
}

/// `--out`, else `runs/sweep__<env>__<algo>__<unix time>`; refused when it
/// exists and is not a folder.
fn out_folder(args: &SweepArgs, base: &Config) -> Result<PathBuf> {
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            PathBuf::from("runs").join(format!(
                "sweep__{}__{}__{secs}",
                base.common.env.file_name(),
                base.common.algo
            ))
        }
    };
    if out.exists() && !out.is_dir() {
        return Err(Error::Input(format!(
            "sweep folder {} exists and is not a folder",
            out.display()
        )));
    }
    Ok(out)
}

/// sweep.csv, sweep.md (printed too) and heatmap.png in the sweep folder;
/// says what it wrote.
fn write_outputs(
    dir: &RunDir,
    base: &Config,
    grid: &sweep::Grid,
    cells: &[sweep::Cell],
    threshold: f64,
) -> Result<String> {
    let summaries = sweep::summarise(cells);
    let labels = sweep::TableLabels {
        threshold,
        max_episodes: base.common.max_episodes,
        eval_episodes: grid.eval_episodes,
    };
    let table = sweep::markdown(&sweep::ranked(summaries.clone()), &labels);
    let csv = dir.root.join("sweep.csv");
    let md = dir.root.join("sweep.md");
    let png = dir.root.join("heatmap.png");
    sweep::write_csv(&csv, cells)?;
    crate::files::write_whole(&md, table.as_bytes())?;
    let title = format!(
        "{} {}: median episodes to {threshold} (seeds reaching)",
        base.common.env, base.common.algo
    );
    sweep::write_heatmap(&png, &title, &summaries, base.common.max_episodes)?;
    print!("{table}");
    Ok(format!(
        "{}, {} and {}",
        csv.display(),
        md.display(),
        png.display()
    ))
}
