//! What a network run keeps besides its learner, for both loops (DQN's
//! `DqnRun`, PQN's `PqnRun`): the counters, the episode log and the
//! progress bar, the clock, the best weights and the evaluation env; and
//! what it does with them: an evaluation during training, the state saved
//! to disk, the error of a run that diverged or whose env failed, the
//! final evaluation and the report. In one place, so the two loops differ
//! only in how they act and learn.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use tch::Tensor;

use super::history::Saved;
use super::{Outcome, RunStatus, open_log, status_line, write_plot};
use crate::checkpoint::{self, Counters};
use crate::config::Config;
use crate::env::VectorEnv;
use crate::env::gym::GymVector;
use crate::env::vector::Episode;
use crate::envs::{self, EnvId};
use crate::error::{Error, Result};
use crate::eval::greedy::{EvalEnv, FINAL_EVAL_SEED_OFFSET};
use crate::eval::summary::{Selection, mean_std};
use crate::interrupt;
use crate::metrics::MetricsCsv;
use crate::metrics::episodes::EpisodeLog;
use crate::metrics::progress::{Progress, Verbosity};
use crate::model::QNetwork;
use crate::run_dir::RunDir;

/// What both runs set up before their learner: the clock, the process's
/// float mode and threads, the device, a resumed run's saved state and
/// counters (default for a fresh run), and its envs, continuing from the
/// saved step's seed.
pub(super) struct Start {
    pub started: Instant,
    pub device: tch::Device,
    pub saved: Option<(PathBuf, HashMap<String, Tensor>, Counters)>,
    pub counters: Counters,
    pub envs: VectorEnv,
    /// The step the envs' seeds were drawn for: 0, a resumed run's step,
    /// or (an exact resume) that of the envs it makes again.
    pub env_step: u64,
    /// The saved state is an exact resume's and `save_replay` is on.
    pub exact: bool,
}

/// [`Start`] for `cfg` in `run` (`resume`: from its saved state).
pub(super) fn start(cfg: &Config, run: &RunDir, resume: bool) -> Result<Start> {
    let started = Instant::now();
    crate::float_mode::flush_denormals();
    tch::set_num_threads(cfg.dqn.torch_threads);
    let device = cfg.dqn.device.resolve()?;
    // A resumed run's counters first: its env continues from its step's seed.
    let saved = match resume {
        true => Some(saved_state(run)?),
        false => None,
    };
    let counters = saved
        .as_ref()
        .map_or_else(Counters::default, |(_, _, c)| c.clone());
    let exact = saved
        .as_ref()
        .is_some_and(|(_, named, _)| cfg.resumes_exactly() && Saved { named }.is_exact());
    let env_step = match &saved {
        Some((path, named, _)) if exact => Saved { named }
            .int("exact.env_step")
            .map_err(|m| Error::Input(format!("checkpoint {}: {m}", path.display())))?
            as u64,
        _ => counters.global_step,
    };
    let envs = vector_env(cfg, env_step)?;
    Ok(Start {
        started,
        device,
        saved,
        counters,
        envs,
        env_step,
        exact,
    })
}

/// A run folder's resume state: its path, its tensors and the loop's counters.
fn saved_state(
    run: &RunDir,
) -> Result<(
    std::path::PathBuf,
    std::collections::HashMap<String, tch::Tensor>,
    Counters,
)> {
    let path = run.resume_state();
    let state = checkpoint::load_named(&path)?;
    let counters = Counters::from_named(&state)
        .map_err(|m| Error::Input(format!("checkpoint {}: {m}", path.display())))?;
    Ok((path, state, counters))
}

/// The generator seed of a run resumed at `step` without its generator's
/// state (`save_replay = false`): a new stream of randomness.
pub(super) fn resumed_seed(cfg: &Config, step: u64) -> u64 {
    cfg.common.seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The `num_envs` copies of the env, copy i seeded seed + i (CleanRL's),
/// a resumed run's from its step on; a Gymnasium env's copies in one child.
fn vector_env(cfg: &Config, step: u64) -> Result<VectorEnv> {
    let env_seed = cfg.common.seed.wrapping_add(step);
    if let (EnvId::Gym(name), n @ 2..) = (cfg.common.env, cfg.dqn.num_envs) {
        return Ok(VectorEnv::gym(GymVector::new(name, env_seed, n)?)?);
    }
    let copies = (0..cfg.dqn.num_envs as u64)
        .map(|i| envs::make(cfg.common.env, env_seed.wrapping_add(i), cfg.pixel_settings()))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    Ok(VectorEnv::new(copies)?)
}

/// A run's books.
pub(super) struct Book<'a> {
    pub cfg: &'a Config,
    pub run: &'a RunDir,
    /// The weights of the best greedy evaluation so far.
    pub best: QNetwork,
    pub counters: Counters,
    pub log: EpisodeLog,
    pub progress: Progress,
    /// When this process started training, and the steps and wall seconds
    /// done before it (by the run it resumed).
    started: Instant,
    pub start_step: u64,
    wall_before: f64,
    /// ε of the last step, for the log and the progress line.
    pub epsilon: f64,
    /// The step that ended training has been taken (step budget, early stop, eval_stop_at).
    pub last_step: bool,
    pub last_td_loss: Option<f64>,
    /// The step of the last checkpoint written, if any.
    saved_at: Option<u64>,
    /// The env the evaluations during training step, built at the first,
    /// seeded for `eval_step`.
    eval_env: Option<EvalEnv>,
    eval_step: u64,
    /// An evaluation was cut short by Ctrl-C; an exact resume runs it again.
    eval_cut: bool,
}

impl<'a> Book<'a> {
    /// The books of a run starting at `counters` (default for a fresh
    /// run): a new `metrics.csv`, or a resumed run's cut back to its saved
    /// episodes, its best weights loaded into `best` (`network` names the
    /// net for a load error).
    pub fn open(
        cfg: &'a Config,
        run: &'a RunDir,
        verbosity: Verbosity,
        (started, counters, resumed): (Instant, Counters, bool),
        best: QNetwork,
        network: &str,
    ) -> Result<Self> {
        let mut returns = Vec::new();
        let metrics = if resumed {
            if counters.best_score.is_some() {
                checkpoint::load(&best.vs, &run.best(), network)?;
            }
            returns = MetricsCsv::returns(&run.metrics_csv(), counters.episodes)?;
            MetricsCsv::rewrite(&run.metrics_csv(), counters.episodes)?
        } else {
            MetricsCsv::create(&run.metrics_csv())?
        };
        let log = open_log(
            cfg,
            run,
            metrics,
            returns,
            counters.solved_at_episode,
            counters.global_step,
        )?;
        let start_step = counters.global_step;
        Ok(Self {
            cfg,
            run,
            best,
            progress: Progress::new(verbosity, cfg.common.total_timesteps, start_step),
            wall_before: counters.wall_seconds,
            counters,
            log,
            started,
            start_step,
            epsilon: cfg.exploration.start_e,
            last_step: false,
            last_td_loss: None,
            saved_at: resumed.then_some(start_step),
            eval_env: None,
            eval_step: start_step,
            eval_cut: false,
        })
    }

    /// An exact resume's evaluation env: made for the saved step and given
    /// its saved resets and actions again; an evaluation the stop cut short
    /// is run again here, from its start, at the step it was due.
    pub fn replay_evaluations(&mut self, saved: &Saved, online: &QNetwork) -> Result<()> {
        let bad = |m: super::history::BadState| Error::Input(m.0);
        self.eval_step = saved.int("exact.eval_step").map_err(bad)? as u64;
        let events = saved.events("exact.eval_events").map_err(bad)?;
        if !events.is_empty() {
            self.eval_env = Some(EvalEnv::replayed(self.cfg, self.eval_step, &events)?);
        }
        if saved.int("exact.eval_cut").map_err(bad)? != 0 {
            self.evaluate(online)?;
        }
        Ok(())
    }

    /// What an exact resume needs of the evaluations: the eval env's seed
    /// step, its resets and actions, and whether the last one was cut short.
    fn evaluation_state(&self) -> Vec<(String, Tensor)> {
        let events = self.eval_env.as_ref().and_then(EvalEnv::history).unwrap_or(&[]);
        vec![
            ("exact.eval_step".into(), super::history::int(self.eval_step)),
            ("exact.eval_events".into(), super::history::events(events)),
            (
                "exact.eval_cut".into(),
                super::history::int(u64::from(self.eval_cut)),
            ),
        ]
    }

    /// Wall seconds of training, across resumes.
    pub fn wall(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// Env steps a second in this process.
    pub fn sps(&self) -> f64 {
        (self.counters.global_step - self.start_step) as f64 / self.started.elapsed().as_secs_f64()
    }

    /// An episode that ended at this step, logged.
    pub fn record(&mut self, episode: Episode) -> Result<()> {
        let (step, epsilon, wall) = (self.counters.global_step, self.epsilon, self.wall());
        if let Some(message) = self
            .log
            .record(step, episode.episode_return, episode.length, epsilon, wall)?
        {
            self.progress.note(&message);
        }
        Ok(())
    }

    /// The TD loss of a logged update: kept, or the error that stops a run
    /// whose loss stopped being finite.
    pub fn td_loss(&mut self, td_loss: f64) -> Result<()> {
        if !td_loss.is_finite() {
            return Err(self.diverged(&format!("the TD loss is {td_loss}")));
        }
        self.last_td_loss = Some(td_loss);
        Ok(())
    }

    /// The error that stops a run whose numbers stopped being finite; the
    /// checkpoints on disk are the last finite ones.
    pub fn diverged(&self, what: &str) -> Error {
        let kept = match self.saved_at {
            Some(step) => format!("{} holds the weights of step {step}", self.run.latest().display()),
            None => "no checkpoint was written".to_string(),
        };
        let short = crate::config::short_number;
        let cfg = self.cfg;
        let suspects = if cfg.rainbow.noisy && cfg.rainbow.noisy_sigma > 1.0 {
            format!(
                "is noisy_sigma = {} too large (NoisyNet's is 0.5), or learning_rate = {}?",
                short(cfg.rainbow.noisy_sigma),
                short(cfg.common.learning_rate)
            )
        } else {
            format!(
                "is learning_rate = {} too large?",
                short(cfg.common.learning_rate)
            )
        };
        Error::Failed(format!(
            "training diverged at step {}: {what} ({suspects}); {kept}",
            self.counters.global_step
        ))
    }

    /// Greedy episodes of `online` on start states of their own (one
    /// evaluation env a run); the best weights so far are kept, and a score
    /// of `eval_stop_at` or more ends the run.
    pub fn evaluate(&mut self, online: &QNetwork) -> Result<()> {
        let (cfg, step) = (self.cfg, self.counters.global_step);
        if !online.is_finite() {
            return Err(self.diverged("the weights hold NaN or infinite values"));
        }
        let eval_env = EvalEnv::in_slot(&mut self.eval_env, cfg, self.eval_step)?;
        let before = eval_env.history().map(<[_]>::len);
        let returns = eval_env.returns(
            &|obs: &[f32]| online.greedy_action(obs),
            cfg.eval.eval_during_episodes,
        )?;
        if interrupt::requested() {
            // Cut short: not a score to keep weights by. An exact resume
            // forgets its steps and evaluates again from its start.
            if let Some(len) = before {
                eval_env.truncate_history(len);
                self.eval_cut = true;
            }
            return Ok(());
        }
        let score = mean_std(&returns).0;
        self.log.scalar("eval/episodic_return", score, step)?;
        if self.counters.best_score.is_none_or(|b| score > b) {
            self.progress.note(&format!(
                "eval at step {step}: greedy mean {score:.1} (new best, kept)"
            ));
            self.counters.best_score = Some(score);
            self.counters.best_step = Some(step);
            self.best.vs.copy(&online.vs)?;
            checkpoint::save(&self.best.vs, &self.run.best())?;
        }
        if score >= cfg.eval.eval_stop_at {
            self.progress.note(&format!(
                "eval at step {step}: greedy mean {score:.1} ≥ eval_stop_at {}, stopping",
                cfg.eval.eval_stop_at
            ));
            self.last_step = true;
        }
        Ok(())
    }

    /// Writes `latest.safetensors` (the weights of `online`),
    /// `resume.safetensors` (the learner's `state` and the counters as they
    /// are now) and `rewards.png`.
    pub fn save(&mut self, online: &QNetwork, state: Vec<(String, Tensor)>) -> Result<()> {
        if !online.is_finite() {
            return Err(self.diverged("the weights hold NaN or infinite values"));
        }
        self.counters.episodes = self.log.episodes();
        self.counters.solved_at_episode = self.log.solved_at;
        self.counters.wall_seconds = self.wall();
        checkpoint::save(&online.vs, &self.run.latest())?;
        self.saved_at = Some(self.counters.global_step);
        let mut state = state;
        state.extend(self.counters.to_named());
        if state.iter().any(|(name, _)| name == "exact.actions") {
            state.extend(self.evaluation_state());
        }
        checkpoint::save_named(&state, &self.run.resume_state())?;
        write_plot(self.cfg, self.run, &self.log.returns)
    }

    /// Where the run is.
    pub fn status(&self) -> RunStatus {
        RunStatus {
            step: self.counters.global_step,
            episodes: self.log.episodes(),
            rolling_mean: self.log.rolling_mean(),
        }
    }

    /// The progress bar, redrawn when due.
    pub fn show_progress(&mut self) {
        let (log, counters, epsilon) = (&self.log, &self.counters, self.epsilon);
        let (start_step, started) = (self.start_step, self.started);
        // The line is formatted only when the bar redraws, not every step.
        self.progress.update(counters.global_step, || {
            let sps = (counters.global_step - start_step) as f64 / started.elapsed().as_secs_f64();
            let best = counters.best_score.map_or("-".to_string(), |b| format!("{b:.1}"));
            status_line(log, epsilon, sps, &format!("  best greedy {best}"))
        });
    }

    /// The error a failed step ends the run with. When the env failed (the
    /// Gymnasium bridge's child died, hung or sent garbage) the state is
    /// saved first (`online`, the learner's `state`), so `--resume`
    /// continues from here with what was learnt.
    pub fn stopped_by(&mut self, error: Error, online: &QNetwork, state: Vec<(String, Tensor)>) -> Error {
        if !matches!(error, Error::Env(_)) {
            return error;
        }
        self.progress.finish();
        match self.save(online, state) {
            Ok(()) => Error::Failed(format!(
                "{error}; training stopped at step {}, state saved in {} (continue with --resume)",
                self.counters.global_step,
                self.run.root.display()
            )),
            Err(save) => Error::Failed(format!("{error}; and saving the state failed too: {save}")),
        }
    }

    /// Saves the state, scores the final weights `online` and the best
    /// checkpoint on fresh start states unless `interrupted`, and reports
    /// (`update`: the learner's path).
    pub fn finish(
        mut self,
        online: &QNetwork,
        state: Vec<(String, Tensor)>,
        interrupted: bool,
        update: String,
    ) -> Result<Outcome> {
        self.progress.finish();
        self.save(online, state)?;
        let cfg = self.cfg;
        let best_net = &self.best;
        let best_policy = |obs: &[f32]| best_net.greedy_action(obs);
        let best = self.counters.best_score.map(|mean| {
            let selection = Selection {
                step: self.counters.best_step,
                mean,
                episodes: cfg.eval.eval_during_episodes,
            };
            (&best_policy as &dyn Fn(&[f32]) -> usize, selection)
        });
        if best.is_none() {
            // No evaluation during training kept one: the best are the final weights.
            checkpoint::save(&online.vs, &self.run.best())?;
        }
        let scores = match interrupted {
            true => None,
            false => super::final_evaluation(
                cfg,
                &|obs: &[f32]| online.greedy_action(obs),
                best,
                self.counters.global_step,
            )
            .map_err(|e| {
                Error::Failed(format!(
                    "{e}; the final evaluation failed after training, whose state is saved in {} (trainer eval --run evaluates it)",
                    self.run.root.display()
                ))
            })?,
        };
        if let Some((returns, _)) = &scores {
            let step = self.counters.global_step;
            self.log
                .scalar("eval/episodic_return", mean_std(returns).0, step)?;
        }
        self.log.flush()?;
        let interrupted = scores.is_none();
        let (eval_returns, best) = scores.unwrap_or_default();
        Ok(Outcome {
            steps: self.counters.global_step,
            episodes: self.log.episodes(),
            wall_seconds: self.counters.wall_seconds,
            solved_at_episode: self.log.solved_at,
            eval_returns,
            best,
            eval_seed: cfg.common.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET),
            kept: "weights",
            frames: super::frames(cfg, self.counters.global_step),
            episode_returns: self.log.returns,
            interrupted,
            last_td_loss: self.last_td_loss,
            update: Some(update),
        })
    }
}
