//! `trainer eval`: its flags, and the report it prints; the evaluation
//! itself (greedy episodes, `eval.json`, TensorBoard, the GIF) is `crate::eval`.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::{Path, PathBuf};

use anyhow::Context as _;

use crate::error::{Error, Result};
use crate::eval::{Edges, EvalOptions, EvalReport, Recorded, evaluate, record};
use crate::interrupt;
use crate::run_dir::{RunDir, Which, newest_run};

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct EvalArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// Which weights: the last (`latest`, also `final`: the headline
    /// training reports), or the best greedy evaluation during training
    /// (default: latest, or best in a folder that holds only that).
    #[arg(long, value_enum)]
    pub checkpoint: Option<Which>,
    /// Greedy episodes to play.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: u64,
    /// Step cap per episode (default: the run's eval_max_steps, the cap its own evaluations had).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_steps: Option<u64>,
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

/// A `--gif-scale` value: a number from 0.25 to 1. A clap value parser,
/// whose error clap prints after the flag's name (hence `String`).
fn gif_scale(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if (0.25..=1.0).contains(&s) => Ok(s),
        _ => Err("expected a number from 0.25 to 1 (the scene's full size)".to_string()),
    }
}

/// `trainer eval`: evaluates a run folder, prints the report (text or
/// JSON), then records it in the run folder (`eval.json`, a TensorBoard
/// point). A folder it cannot write still gets its returns printed.
/// Ctrl-C (or SIGTERM) stops it between episodes: nothing is recorded, a
/// GIF under way is removed, and the exit code is 130 (143).
pub fn run(args: EvalArgs) -> anyhow::Result<u8> {
    interrupt::install();
    let run = match args.run {
        Some(dir) => dir,
        None => {
            let newest = newest_run(Path::new("runs"))?;
            eprintln!(
                "eval: no --run given; using the newest run folder, {}",
                newest.display()
            );
            newest
        }
    };
    // The report's first line names the weights scored.
    let checkpoint = args.checkpoint.unwrap_or_else(|| {
        let dir = RunDir { root: run.clone() };
        match !dir.latest().is_file() && dir.best().is_file() {
            true => Which::Best,
            false => Which::Latest,
        }
    });
    let opts = EvalOptions {
        run,
        checkpoint,
        episodes: args.episodes as usize,
        max_steps: args.max_steps.map(|n| n as usize),
        seed: args.seed,
        gif: args.gif,
        gif_episodes: args.gif_episodes.map(|n| n as usize),
        gif_every: args.gif_every as usize,
        gif_scale: args.gif_scale,
        gif_edges: args.gif_edges,
    };
    // eval.json and the GIF's copy go into the run folder: one writer at a
    // time. A folder this process may not write is still evaluated.
    let _lock = match opts
        .run
        .is_dir()
        .then(|| crate::group::lock_run_folder(&opts.run))
    {
        Some(Ok(lock)) => Some(lock),
        Some(Err(e @ Error::Input(_))) => return Err(e.into()),
        _ => None,
    };
    let report = evaluate(&opts);
    if interrupt::requested() {
        eprintln!("interrupted ({}); nothing recorded", interrupt::signal_name());
        return Ok(interrupt::exit_code());
    }
    let report = report?;
    print_report(&report, args.json)?;
    let recorded =
        record(&report).context("the evaluation above was printed but not recorded in the run folder")?;
    if let Recorded::Kept { episodes } = recorded {
        eprintln!(
            "eval: not recorded: eval.json keeps its {episodes}-episode score of the {} (this evaluation had {}; pass --episodes {episodes} or more to replace it)",
            report.scored.label(),
            report.scores.episodes
        );
    }
    Ok(0)
}

/// The report on stdout: JSON on one line, or a line per episode.
fn print_report(report: &EvalReport, json: bool) -> Result<()> {
    if json {
        let json = serde_json::to_string(report).map_err(|e| Error::Input(e.to_string()))?;
        println!("{json}");
        return Ok(());
    }
    println!(
        "{}: the {} ({} episodes, seed {})",
        report.scores.checkpoint.display(),
        report.scored.label(),
        report.scores.episodes,
        report.scores.seed
    );
    for (i, r) in report.scores.returns.iter().enumerate() {
        println!("episode {:>3}: return {r}", i + 1);
    }
    println!("{}", report.scores.line());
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
