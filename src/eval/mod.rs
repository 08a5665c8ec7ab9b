//! Evaluation, as library code: greedy episodes of a saved policy on fresh
//! start states (`greedy`, which training uses too), the `eval.json` they
//! write, and the GIF of them (`gif`). `trainer eval` is its command.

pub mod gif;
pub mod greedy;
pub mod summary;

use std::path::{Path, PathBuf};

use serde::Serialize;

pub use greedy::{FINAL_EVAL_SEED_OFFSET, Moment};
pub use summary::{EvalSummary, Scored, Scores};

use crate::agent::tabular::QTable;
use crate::checkpoint::load_network;
use crate::config::Config;
use crate::envs;
use crate::error::{Error, Result};
use crate::interrupt;
use crate::metrics::{EventWriter, MetricsCsv};
use crate::run_dir::{RunDir, Which, open_run};

/// How a GIF's scene draws its edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Edges {
    /// No anti-aliasing: the scene's own colours, about a third of the file
    /// (10 CartPole episodes at 600 × 400: 1.3 MB against 4.2 MB).
    Crisp,
    /// Anti-aliased, as the pixel observations are drawn.
    Smooth,
}

/// What to evaluate and record.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub run: PathBuf,
    pub checkpoint: Which,
    pub episodes: usize,
    /// The step cap per episode (default: the run's `eval_max_steps`, the
    /// cap its own evaluations had).
    pub max_steps: Option<usize>,
    /// Seed of the evaluation env (default: the run's final-evaluation seed).
    pub seed: Option<u64>,
    pub gif: Option<PathBuf>,
    /// Episodes recorded into the GIF (default: all).
    pub gif_episodes: Option<usize>,
    /// Keep every k-th frame.
    pub gif_every: usize,
    /// The scene drawn at this fraction of its full size (0.25 to 1).
    pub gif_scale: f64,
    /// The scene's edges: crisp (the default) or anti-aliased.
    pub gif_edges: Edges,
}

/// A written GIF.
#[derive(Debug, Clone, Serialize)]
pub struct GifReport {
    pub path: PathBuf,
    /// The copy in the run folder.
    pub copy: PathBuf,
    pub frames: usize,
    pub bytes: u64,
    pub width: usize,
    pub height: usize,
    /// Mean microseconds to draw one frame (scene only).
    pub draw_us_per_frame: f64,
    /// Mean microseconds to palette-map and encode one frame.
    pub encode_us_per_frame: f64,
}

/// What an evaluation found: which weights, their scores, the run and the GIF.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub run: PathBuf,
    /// `final` (the weights at the end of training) or `best`.
    pub scored: Scored,
    #[serde(flatten)]
    pub scores: Scores,
    pub gif: Option<GifReport>,
}

/// A greedy policy: observation in, action out.
pub type Policy = Box<dyn Fn(&[f32]) -> usize>;

/// The greedy policy of a saved network or table.
pub fn load_policy(cfg: &Config, weights: &Path, n_actions: usize) -> Result<Policy> {
    if cfg.common.algo.is_tabular() {
        let disc = cfg.discretizer()?;
        let table = QTable::load(weights, disc.n_states(), n_actions)?;
        Ok(Box::new(move |obs: &[f32]| table.greedy(disc.index(obs))))
    } else {
        let net = load_network(cfg, weights)?;
        Ok(Box::new(move |obs: &[f32]| net.greedy_action(obs)))
    }
}

/// Runs the evaluation `opts` describes.
pub fn evaluate(opts: &EvalOptions) -> Result<EvalReport> {
    let (cfg, weights) = open_run(&opts.run, opts.checkpoint)?;
    let run = RunDir {
        root: opts.run.clone(),
    };
    let seed = opts
        .seed
        .unwrap_or(cfg.common.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET));
    let mut env = envs::make(cfg.common.env, seed, cfg.pixel_settings())?;
    let policy = load_policy(&cfg, &weights, env.n_actions())?;
    let max_steps = opts.max_steps.unwrap_or(cfg.eval.eval_max_steps);

    let mut recorder = match &opts.gif {
        Some(path) => {
            let repeat = if cfg.common.env.is_pixels() {
                cfg.pixels.action_repeat
            } else {
                1
            };
            let pixels = cfg.common.env.is_pixels().then(|| cfg.pixel_settings());
            Some(gif::Recorder::new(path, cfg.common.env, repeat, pixels, opts)?)
        }
        None => None,
    };
    let mut observe = |m: Moment| match recorder.as_mut() {
        Some(r) => r.observe(&m),
        None => Ok(()),
    };
    let returns =
        greedy::episode_returns_with(env.as_mut(), &policy, opts.episodes, max_steps, &mut observe)?;
    if interrupt::requested() {
        // Cut short: the GIF under way is dropped (its temporary removed).
        return Err(Error::Input("the evaluation was interrupted".to_string()));
    }
    let gif = match recorder {
        Some(r) => Some(r.finish(&run)?),
        None => None,
    };
    Ok(EvalReport {
        run: opts.run.clone(),
        scored: match opts.checkpoint {
            Which::Latest => Scored::Final,
            Which::Best => Scored::Best,
        },
        scores: Scores::new(weights, seed, returns),
        gif,
    })
}

/// What [`record`] did with a report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recorded {
    Written,
    /// `eval.json` already held a score of the same weights over this many
    /// episodes, more than the report's: a shorter evaluation is a noisier
    /// estimate, so it does not replace the one a group report reads.
    Kept {
        episodes: usize,
    },
}

/// Records the report in its run folder's `eval.json` (replacing the
/// scores of the weights it scored, keeping the rest), and its mean as an
/// `eval/episodic_return` point at the run's last step; unless the folder
/// already holds a score of the same weights over more episodes.
pub fn record(report: &EvalReport) -> Result<Recorded> {
    let run = RunDir {
        root: report.run.clone(),
    };
    let recorded = EvalSummary::read(&run.eval_json())
        .ok()
        .and_then(|old| old.scores_of(report.scored).map(|s| s.episodes));
    if let Some(episodes) = recorded.filter(|&n| n > report.scores.episodes) {
        return Ok(Recorded::Kept { episodes });
    }
    EvalSummary::updated(&run.eval_json(), report.scored, report.scores.clone()).write(&run.eval_json())?;
    let step = MetricsCsv::last_step(&run.metrics_csv()).unwrap_or(0);
    let mut events = EventWriter::create(&run.root)?;
    events.scalar("eval/episodic_return", report.scores.mean, step)?;
    events.flush()?;
    Ok(Recorded::Written)
}
