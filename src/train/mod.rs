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
//! [`DqnRun`] holds everything one run needs, runs that loop
//! (`DqnRun::run`) and does one of those steps per `DqnRun::step`; the
//! maths lives in `agent`. PQN trains through [`PqnRun`] (rollouts, no
//! replay), in `pqn.rs`; both keep their counters, episode log, best
//! weights and saved state in `book.rs`. Tabular learners train
//! through `tabular`, with the same run folder and episode log.
//!
//! Seeding: the env's resets use `seed`, exploration and replay sampling
//! share one generator seeded from `seed`, and the networks are drawn from
//! their own generator seeded from `seed` (`model::InitRng`, never
//! libtorch's process-wide one), so a seed and config give the same returns
//! on the same machine, whatever else runs beside it.
//!
//! Interruption: Ctrl-C (or SIGTERM) stops the loop at the next step; the
//! weights, the optimiser state and the counters go to
//! `checkpoints/resume.safetensors` (also every `checkpoint_frequency`
//! steps), and `--resume` continues from there. With `save_replay` (the
//! default) a DQN-family run continues exactly, as if never stopped: the
//! state also holds the actions its envs were given, from which the resumed
//! run rebuilds its envs and replay buffer step for step (`history.rs`).
//! Without it (and for PQN) it continues with an empty replay buffer, a
//! fresh episode and a new random stream.

mod book;
mod dqn;
mod history;
mod pqn;
pub mod tabular;

pub use dqn::DqnRun;
pub use pqn::PqnRun;

use crate::config::Config;
use crate::error::{Error, Result};
use crate::eval::greedy::{self, FINAL_EVAL_SEED_OFFSET};
use crate::eval::summary::{BestScores, EvalSummary, Scores, Selection, Training};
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
    /// Returns of the final weights (or table) on `eval_episodes` fresh
    /// start states: the headline (empty when interrupted).
    pub eval_returns: Vec<f64>,
    /// The best checkpoint's returns on the same start states, with the
    /// evaluation during training that selected it (None when none kept one).
    pub best: Option<(Vec<f64>, Selection)>,
    /// Seed of the final evaluation's resets.
    pub eval_seed: u64,
    /// What was kept and evaluated: `weights` (a network) or `table`.
    pub kept: &'static str,
    /// Env frames, for a pixel view (steps times its action repeat).
    pub frames: Option<u64>,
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
    /// The final evaluation as `eval.json` holds it: the final weights on
    /// top (the headline), the best checkpoint beside them, and training's
    /// steps, frames and last episodes.
    pub fn eval_summary(&self, run: &RunDir) -> EvalSummary {
        let mut summary = EvalSummary::of_final(Scores::new(
            run.latest(),
            self.eval_seed,
            self.eval_returns.clone(),
        ));
        // No evaluation during training kept one: the best checkpoint is a
        // copy of the final weights, and scores as they do.
        let (returns, selected_by) = match &self.best {
            Some((returns, selection)) => (returns, Some(*selection)),
            None => (&self.eval_returns, None),
        };
        summary.best = Some(BestScores {
            scores: Scores::new(run.best(), self.eval_seed, returns.clone()),
            selected_by,
        });
        summary.training = Some(Training::new(
            self.steps,
            self.frames,
            &self.episode_returns,
            self.solved_at_episode,
        ));
        summary.update = self.update.clone();
        summary
    }
}

/// The scores of the final evaluation: the final policy's returns, and the
/// best checkpoint's with what selected it.
type FinalScores = (Vec<f64>, Option<(Vec<f64>, Selection)>);

/// A greedy policy: observation in, action out.
type GreedyPolicy<'p> = &'p dyn Fn(&[f32]) -> usize;

/// The final evaluation: `final_policy`, then the best checkpoint (when an
/// evaluation during training kept one), each on the same `eval_episodes`
/// fresh start states (seed + `FINAL_EVAL_SEED_OFFSET`), so the two are
/// compared on equal terms. A best that is the final weights (selected at
/// the last step) is not played twice. None when a signal cut it short.
fn final_evaluation(
    cfg: &Config,
    final_policy: GreedyPolicy,
    best: Option<(GreedyPolicy, Selection)>,
    last_step: u64,
) -> Result<Option<FinalScores>> {
    let play = |policy: &dyn Fn(&[f32]) -> usize| {
        greedy::returns_on_fresh_env(cfg, policy, FINAL_EVAL_SEED_OFFSET, cfg.eval.eval_episodes)
    };
    let final_returns = play(final_policy)?;
    if interrupt::requested() {
        return Ok(None);
    }
    let best = match best {
        Some((_, selection)) if selection.step == Some(last_step) => Some((final_returns.clone(), selection)),
        Some((policy, selection)) => Some((play(policy)?, selection)),
        None => None,
    };
    Ok((!interrupt::requested()).then_some((final_returns, best)))
}

/// Env frames of `steps` agent steps: a pixel view repeats each action
/// `action_repeat` times; None for envs observed as vectors.
fn frames(cfg: &Config, steps: u64) -> Option<u64> {
    match cfg.common.env {
        crate::envs::EnvId::Ours { pixels: true, .. } => Some(steps * cfg.pixels.action_repeat as u64),
        _ => None,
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
                "--resume continues dqn, ddqn, rainbow and pqn runs; {} runs train in seconds and restart instead",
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
    if cfg.common.algo == crate::config::Algo::Pqn {
        return PqnRun::start(cfg, run, verbosity, resume)?.run(observe);
    }
    let dqn = if resume {
        DqnRun::resume(cfg, run, verbosity)?
    } else {
        DqnRun::new(cfg, run, verbosity)?
    };
    dqn.run(observe)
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
