//! Training, the loop a reader follows first. For DQN and Double DQN it
//! reads as CleanRL's `dqn.py` does:
//!
//! ```text
//! for each step: act ε-greedily → step the env → store the transition
//!                → learn every train_frequency steps → sync the target
//!                → evaluate greedily now and then (keeping the best weights)
//!                → checkpoint now and then
//! ```
//!
//! [`DqnRun`] holds everything one run needs and does one of those steps
//! per call; the maths lives in `agent::dqn`. Tabular learners train
//! through `tabular`, with the same run folder and episode log.
//!
//! Seeding: the env's resets use `seed`, exploration and replay sampling
//! share one generator seeded from `seed`, and the networks are drawn from
//! their own generator seeded from `seed` (`model::InitRng`, never
//! libtorch's process-wide one), so a seed and config give the same returns
//! on the same machine, whatever else runs beside it.
//!
//! Interruption: Ctrl-C stops the loop at the next step; the weights, the
//! optimiser state and the counters go to `checkpoints/resume.safetensors`
//! (also every `checkpoint_frequency` steps), and `--resume` continues from
//! there with an empty replay buffer and a fresh episode.

mod dqn;
pub mod tabular;

pub use dqn::DqnRun;

use crate::config::Config;
use crate::error::{Error, Result};
use crate::eval::greedy::EvalSummary;
use crate::interrupt;
use crate::metrics::episodes::EpisodeLog;
use crate::metrics::plot;
use crate::metrics::progress::Verbosity;
use crate::metrics::{EventWriter, MetricsCsv};
use crate::run_dir::RunDir;

/// What a finished (or interrupted) run reports.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Global environment steps done, across resumes.
    pub steps: u64,
    pub episodes: u64,
    /// Wall seconds of training, across resumes.
    pub wall_seconds: f64,
    /// The episode at which the rolling mean first reached the threshold.
    pub solved_at_episode: Option<u64>,
    /// Returns of the final greedy evaluation of the kept weights (empty when interrupted).
    pub eval_returns: Vec<f64>,
    /// Seed of the final evaluation's resets.
    pub eval_seed: u64,
    /// Which weights were evaluated: `best` or `latest`.
    pub evaluated: &'static str,
    /// What was kept and evaluated: `weights` (a network) or `table`.
    pub kept: &'static str,
    /// Training episode returns, in order, across resumes.
    pub episode_returns: Vec<f64>,
    /// Ctrl-C stopped the run before `total_timesteps`.
    pub interrupted: bool,
    /// The TD loss at the last `log_frequency` step with a gradient step
    /// (None for tabular runs and runs that never learnt).
    pub last_td_loss: Option<f64>,
    /// The network learner's update path (`direct`, `autograd (why)`); None for a table.
    pub update: Option<String>,
}

impl Outcome {
    /// The final evaluation as `eval.json` holds it: the kept weights' path,
    /// the seed of the resets and the returns.
    pub fn eval_summary(&self, run: &RunDir) -> EvalSummary {
        let weights = if self.evaluated == "best" {
            run.best()
        } else {
            run.latest()
        };
        let mut summary = EvalSummary::new(weights, self.eval_seed, self.eval_returns.clone());
        summary.update = self.update.clone();
        summary
    }
}

/// Where a run is, for a caller that shows several at once (a group's
/// progress line).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunStatus {
    pub step: u64,
    pub episodes: u64,
    /// Mean return over the solved window (fewer episodes at the start).
    pub rolling_mean: f64,
}

/// Trains an agent as `cfg` says, writing into `run`. With `resume`, the
/// run folder's saved state is loaded first and training continues from it.
pub fn train(cfg: &Config, run: &RunDir, verbosity: Verbosity, resume: bool) -> Result<Outcome> {
    train_observed(cfg, run, verbosity, resume, &mut |_| {})
}

/// As [`train`], calling `observe` after every step of a network learner
/// (and once at the end of a table learner).
pub fn train_observed(
    cfg: &Config,
    run: &RunDir,
    verbosity: Verbosity,
    resume: bool,
    observe: &mut dyn FnMut(&RunStatus),
) -> Result<Outcome> {
    if cfg.common.algo.is_tabular() {
        if resume {
            return Err(Error::Input(format!(
                "--resume continues dqn, ddqn and rainbow runs; {} runs train in seconds and restart instead",
                cfg.common.algo
            )));
        }
        let outcome = tabular::train(cfg, run, verbosity)?;
        observe(&RunStatus {
            step: outcome.steps,
            episodes: outcome.episodes,
            rolling_mean: crate::metrics::window::RollingWindow::means(
                &outcome.episode_returns,
                cfg.common.solved_window,
            )
            .last()
            .copied()
            .unwrap_or(0.0),
        });
        return Ok(outcome);
    }
    let mut dqn = if resume {
        DqnRun::resume(cfg, run, verbosity)?
    } else {
        DqnRun::new(cfg, run, verbosity)?
    };
    let mut interrupted = false;
    while !dqn.finished() {
        if interrupt::requested() {
            interrupted = true;
            break;
        }
        if let Err(e) = dqn.step() {
            return Err(dqn.stopped_by(e));
        }
        if let Err(e) = dqn.evaluate_if_due() {
            return Err(dqn.stopped_by(e));
        }
        dqn.checkpoint_if_due()?;
        dqn.show_progress();
        observe(&dqn.status());
    }
    dqn.finish(interrupted)
}

/// The episode log of a run, its event file opened (and the
/// hyperparameters written) when TensorBoard logging is on.
fn open_log(
    cfg: &Config,
    run: &RunDir,
    metrics: MetricsCsv,
    returns: Vec<f64>,
    solved_at: Option<u64>,
    step: u64,
) -> Result<EpisodeLog> {
    let mut events = if cfg.log.tensorboard {
        Some(EventWriter::create(&run.root)?)
    } else {
        None
    };
    if let Some(tb) = events.as_mut() {
        tb.text("hyperparameters", &hyperparameter_table(cfg)?, step)?;
        tb.flush()?;
    }
    Ok(EpisodeLog::new(
        cfg.common.solved_window,
        cfg.common.solved_threshold,
        metrics,
        events,
        returns,
        solved_at,
    ))
}

/// The progress bar's message.
fn status_line(log: &EpisodeLog, epsilon: f64, sps: f64, extra: &str) -> String {
    format!(
        "episode {}  ε {epsilon:.3}  mean({}) {:.1}{extra}  {sps:.0} SPS",
        log.episodes(),
        log.window_filled(),
        log.rolling_mean()
    )
}

/// `rewards.png`: the returns so far, titled with env, algo and seed.
fn write_plot(cfg: &Config, run: &RunDir, returns: &[f64]) -> Result<()> {
    let title = format!("{} {} seed {}", cfg.common.env, cfg.common.algo, cfg.common.seed);
    plot::write_rewards_png(
        &run.rewards_png(),
        &title,
        returns,
        cfg.common.solved_window,
        cfg.common.solved_threshold,
    )
}

/// The resolved config as a Markdown table, for TensorBoard's Text tab
/// (CleanRL logs its hyperparameters the same way).
fn hyperparameter_table(cfg: &Config) -> Result<String> {
    let table = cfg
        .to_toml()
        .parse::<toml::Table>()
        .map_err(|e| Error::Failed(format!("the resolved config does not read back as TOML: {e}")))?;
    let mut out = String::from("|param|value|\n|-|-|\n");
    for (key, value) in table {
        out.push_str(&format!("|{key}|{value}|\n"));
    }
    Ok(out)
}
