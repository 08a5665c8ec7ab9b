//! One PQN run as an object. Its loop reads as CleanRL's `pqn.py` does:
//!
//! ```text
//! for each rollout: anneal the learning rate
//!     num_steps times: act ε-greedily in every env → step them → keep the transitions
//!     Q(λ) returns of the rollout (one forward over its next observations)
//!     update_epochs times: shuffle, then a gradient step per minibatch
//!     evaluate and checkpoint when due
//! ```
//!
//! Steps count env steps (a vector step counts `num_envs`); the run does
//! whole rollouts, `total_timesteps / (num_steps · num_envs)` of them, as
//! CleanRL's `num_iterations`. Evaluations and checkpoints fall at the end
//! of the rollout in which their step came due; a resumed run starts a
//! new rollout.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use super::{Outcome, open_log, status_line, write_plot};
use crate::agent::pqn::{Minibatch, PqnAgent, gather, q_lambda_returns};
use crate::checkpoint::{self, Counters};
use crate::config::Config;
use crate::env::VectorEnv;
use crate::envs;
use crate::error::{Error, Result};
use crate::eval::greedy::{EvalEnv, FINAL_EVAL_SEED_OFFSET};
use crate::eval::summary::{Selection, mean_std};
use crate::interrupt;
use crate::metrics::MetricsCsv;
use crate::metrics::episodes::EpisodeLog;
use crate::metrics::progress::{Progress, Verbosity};
use crate::model::{InitRng, QNetwork};
use crate::run_dir::RunDir;
use crate::schedule;
use crate::shaping::{Potential, Shaper, learnt_reward};

/// One rollout's transitions, time-major (`[t · num_envs + i]`).
#[derive(Default)]
struct Rollout {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<i64>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    ended: Vec<bool>,
}

impl Rollout {
    fn clear(&mut self) {
        self.obs.clear();
        self.next_obs.clear();
        self.actions.clear();
        self.rewards.clear();
        self.terminated.clear();
        self.ended.clear();
    }
}

/// Everything one PQN run needs between two rollouts.
pub struct PqnRun<'a> {
    cfg: &'a Config,
    run: &'a RunDir,
    envs: VectorEnv,
    agent: PqnAgent,
    /// The weights of the best greedy evaluation so far.
    best: QNetwork,
    rollout: Rollout,
    /// Exploration and minibatch shuffling.
    rng: StdRng,
    counters: Counters,
    log: EpisodeLog,
    progress: Progress,
    started: Instant,
    start_step: u64,
    wall_before: f64,
    /// This step's observations as rows, its actions and greedy actions.
    rows: Vec<f32>,
    actions: Vec<usize>,
    greedy: Vec<usize>,
    /// A minibatch's rows, actions and returns, gathered from the rollout.
    batch: (Vec<f32>, Vec<i64>, Vec<f32>),
    epsilon: f64,
    last_step: bool,
    last_td_loss: Option<f64>,
    shaper: Shaper,
    saved_at: Option<u64>,
    eval_env: Option<EvalEnv>,
}

impl<'a> PqnRun<'a> {
    /// A fresh run (`resume`: the one saved in `run`, its weights, optimiser and counters).
    pub fn start(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity, resume: bool) -> Result<Self> {
        let started = Instant::now();
        crate::float_mode::flush_denormals();
        tch::set_num_threads(cfg.dqn.torch_threads);
        let device = cfg.dqn.device.resolve()?;
        let saved = match resume {
            true => Some(super::dqn::saved_state(run)?),
            false => None,
        };
        let counters = saved
            .as_ref()
            .map_or_else(Counters::default, |(_, _, c)| c.clone());
        let env_seed = cfg.common.seed.wrapping_add(counters.global_step);
        let copies = (0..cfg.dqn.num_envs as u64)
            .map(|i| envs::make(cfg.common.env, env_seed.wrapping_add(i), cfg.pixel_settings()))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let envs = VectorEnv::new(copies)?;
        let (obs_dim, n_actions) = (envs.first().observation_dim(), envs.first().n_actions());
        let mut init = InitRng::new(cfg.common.seed);
        let mut agent = PqnAgent::new(cfg, obs_dim, n_actions, device, &mut init)?;
        let best = QNetwork::from_config(cfg, obs_dim, n_actions, device, &mut init)?;
        let mut returns = Vec::new();
        let mut rng = StdRng::seed_from_u64(cfg.common.seed);
        let metrics = if let Some((path, state, _)) = &saved {
            let network = crate::model::describe(cfg, obs_dim, n_actions);
            agent.load_training_state(state, path, &network)?;
            if counters.best_score.is_some() {
                checkpoint::load(&best.vs, &run.best(), &network)?;
            }
            returns = MetricsCsv::returns(&run.metrics_csv(), counters.episodes)?;
            let resumed_seed = cfg.common.seed ^ counters.global_step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
            rng = StdRng::seed_from_u64(resumed_seed);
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
            envs,
            agent,
            best,
            rollout: Rollout::default(),
            rng,
            progress: Progress::new(verbosity, cfg.common.total_timesteps, start_step),
            wall_before: counters.wall_seconds,
            counters,
            log,
            started,
            start_step,
            rows: Vec::new(),
            actions: Vec::new(),
            greedy: Vec::new(),
            batch: Default::default(),
            epsilon: cfg.exploration.start_e,
            last_step: false,
            last_td_loss: None,
            shaper: cfg.shaper(),
            saved_at: resume.then_some(start_step),
            eval_env: None,
        })
    }

    /// Env steps in one rollout.
    fn rollout_steps(&self) -> u64 {
        (self.cfg.pqn.num_steps * self.envs.len()) as u64
    }

    /// Rollouts in the whole budget (CleanRL's `num_iterations`).
    fn rollouts(&self) -> u64 {
        self.cfg.common.total_timesteps / self.rollout_steps()
    }

    /// No whole rollout fits the budget, or a stopping rule fired.
    pub fn finished(&self) -> bool {
        let max_episodes = self.cfg.common.max_episodes;
        self.last_step
            || self.counters.global_step + self.rollout_steps() > self.cfg.common.total_timesteps
            || (max_episodes > 0 && self.log.episodes() >= max_episodes)
    }

    fn wall(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    fn sps(&self) -> f64 {
        (self.counters.global_step - self.start_step) as f64 / self.started.elapsed().as_secs_f64()
    }

    /// The training loop: a rollout and its updates at a time until the
    /// run is finished or Ctrl-C asks it to stop; then the final evaluation.
    pub fn run(mut self, observe: &mut dyn FnMut(&super::RunStatus)) -> Result<Outcome> {
        let mut interrupted = false;
        while !self.finished() {
            if let Err(e) = self.collect(observe) {
                return Err(self.stopped_by(e));
            }
            if interrupt::requested() {
                interrupted = true;
                break;
            }
            self.learn()?;
            self.evaluate_if_due()?;
            self.checkpoint_if_due()?;
        }
        self.finish(interrupted)
    }

    /// One rollout: `num_steps` vector steps, their transitions kept, the
    /// learning rate annealed for the updates that follow.
    pub fn collect(&mut self, observe: &mut dyn FnMut(&super::RunStatus)) -> Result<()> {
        let cfg = self.cfg;
        let done = self.counters.global_step / self.rollout_steps();
        if cfg.pqn.anneal_lr {
            let frac = 1.0 - done as f64 / self.rollouts() as f64;
            self.agent.set_lr(frac * cfg.common.learning_rate);
        }
        self.rollout.clear();
        for _ in 0..cfg.pqn.num_steps {
            if interrupt::requested() {
                return Ok(());
            }
            self.vector_step()?;
            self.show_progress();
            observe(&self.status());
        }
        Ok(())
    }

    /// Every env acts ε-greedily (ε drawn env by env, the greedy actions
    /// from one forward), steps, and its transition joins the rollout.
    fn vector_step(&mut self) -> Result<()> {
        let (n, n_actions) = (self.envs.len(), self.envs.first().n_actions());
        self.counters.global_step += n as u64;
        self.epsilon = schedule::epsilon(self.cfg, self.counters.global_step, self.log.episodes());
        self.envs.observations_into(&mut self.rows);
        self.actions.clear();
        let mut exploit = false;
        for _ in 0..n {
            if self.rng.random::<f64>() < self.epsilon {
                self.actions.push(self.rng.random_range(0..n_actions));
            } else {
                self.actions.push(usize::MAX);
                exploit = true;
            }
        }
        if exploit {
            self.agent.greedy_actions(&self.rows, n, &mut self.greedy)?;
            for (a, &g) in self.actions.iter_mut().zip(&self.greedy) {
                if *a == usize::MAX {
                    *a = g;
                }
            }
        }
        let r = &mut self.rollout;
        r.obs.extend_from_slice(&self.rows);
        for i in 0..n {
            let action = self.actions[i];
            let shaping = self.shaper.potential != Potential::None;
            let state = if shaping { self.envs.state(i) } else { Vec::new() };
            let step = self.envs.step(i, action)?;
            let bonus = if shaping {
                self.shaper.bonus(&state, &self.envs.state(i), step.terminated)
            } else {
                0.0
            };
            let r = &mut self.rollout;
            r.actions.push(action as i64);
            r.rewards
                .push(learnt_reward(step.reward, self.cfg.pixels.clip_rewards, bonus) as f32);
            r.terminated.push(step.terminated);
            r.ended.push(step.done());
            r.next_obs.extend_from_slice(&step.obs);
            if let Some(episode) = self.envs.advance(i, step)? {
                let (step, epsilon, wall) = (self.counters.global_step, self.epsilon, self.wall());
                if let Some(message) =
                    self.log
                        .record(step, episode.episode_return, episode.length, epsilon, wall)?
                {
                    self.progress.note(&message);
                }
            }
        }
        Ok(())
    }

    /// The rollout's Q(λ) returns, then `update_epochs` passes over it in
    /// `num_minibatches` shuffled minibatches; the last minibatch's loss
    /// and Q logged (CleanRL's tags), a non-finite loss stopping the run.
    pub fn learn(&mut self) -> Result<()> {
        let cfg = self.cfg;
        let (n, r) = (self.envs.len(), &self.rollout);
        let len = r.actions.len();
        let obs_dim = r.obs.len() / len.max(1);
        let next_max_q = self.agent.max_q(&r.next_obs, len)?;
        let returns = q_lambda_returns(
            &r.rewards,
            &r.terminated,
            &r.ended,
            &next_max_q,
            n,
            cfg.common.gamma,
            cfg.pqn.q_lambda,
        );
        let size = cfg.pqn.minibatch(n);
        let mut order: Vec<usize> = (0..len).collect();
        let mut last = None;
        let rounds = cfg.pqn.update_epochs * cfg.pqn.num_minibatches;
        let mut round = 0;
        for _ in 0..cfg.pqn.update_epochs {
            order.shuffle(&mut self.rng);
            for picked in order.chunks_exact(size) {
                gather(picked, (&r.obs, obs_dim), &r.actions, &returns, &mut self.batch);
                let (obs, actions, returns) = (&self.batch.0, &self.batch.1, &self.batch.2);
                round += 1;
                let batch = Minibatch {
                    obs,
                    actions,
                    returns,
                };
                last = self.agent.learn(&batch, round == rounds)?.or(last);
            }
        }
        let Some((td_loss, q_mean)) = last else {
            return Ok(());
        };
        let step = self.counters.global_step;
        if !td_loss.is_finite() {
            return Err(self.diverged(&format!("the TD loss is {td_loss}")));
        }
        self.last_td_loss = Some(td_loss);
        if self.log.events.is_some() {
            self.log.scalar("losses/td_loss", td_loss, step)?;
            self.log.scalar("losses/q_values", q_mean, step)?;
            let sps = self.sps();
            self.log.scalar("charts/SPS", sps, step)?;
            self.log.scalar("charts/epsilon", self.epsilon, step)?;
        }
        self.last_step = cfg.common.early_stop && self.log.solved_at.is_some();
        Ok(())
    }

    /// The error that stops a run whose numbers stopped being finite.
    fn diverged(&self, what: &str) -> Error {
        let kept = match self.saved_at {
            Some(step) => format!("{} holds the weights of step {step}", self.run.latest().display()),
            None => "no checkpoint was written".to_string(),
        };
        Error::Failed(format!(
            "training diverged at step {}: {what} (is learning_rate = {} too large?); {kept}",
            self.counters.global_step,
            crate::config::short_number(self.cfg.common.learning_rate)
        ))
    }

    /// After a rollout in which an `eval_frequency` multiple fell, and
    /// after the last: greedy episodes on start states of their own; the
    /// best weights so far are kept.
    pub fn evaluate_if_due(&mut self) -> Result<()> {
        let (cfg, step) = (self.cfg, self.counters.global_step);
        let due = cfg.eval.eval_frequency > 0
            && (schedule::passed(step, self.rollout_steps(), cfg.eval.eval_frequency) > 0 || self.finished());
        if !due {
            return Ok(());
        }
        if !self.agent.online.is_finite() {
            return Err(self.diverged("the weights hold NaN or infinite values"));
        }
        let eval_env = EvalEnv::in_slot(&mut self.eval_env, cfg, self.start_step)?;
        let net = &self.agent.online;
        let returns = eval_env.returns(
            &|obs: &[f32]| net.greedy_action(obs),
            cfg.eval.eval_during_episodes,
        )?;
        if interrupt::requested() {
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
            self.best.vs.copy(&self.agent.online.vs)?;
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

    /// After a rollout in which a `checkpoint_frequency` multiple fell.
    pub fn checkpoint_if_due(&mut self) -> Result<()> {
        let every = self.cfg.log.checkpoint_frequency;
        if schedule::passed(self.counters.global_step, self.rollout_steps(), every) > 0 {
            self.save_state()?;
        }
        Ok(())
    }

    pub fn status(&self) -> super::RunStatus {
        super::RunStatus {
            step: self.counters.global_step,
            episodes: self.log.episodes(),
            rolling_mean: self.log.rolling_mean(),
        }
    }

    fn show_progress(&mut self) {
        let (log, counters, epsilon) = (&self.log, &self.counters, self.epsilon);
        let (start_step, started) = (self.start_step, self.started);
        self.progress.update(counters.global_step, || {
            let sps = (counters.global_step - start_step) as f64 / started.elapsed().as_secs_f64();
            let best = counters.best_score.map_or("-".to_string(), |b| format!("{b:.1}"));
            status_line(log, epsilon, sps, &format!("  best greedy {best}"))
        });
    }

    /// A failed env step saves the state first, so `--resume` keeps what was learnt.
    fn stopped_by(&mut self, error: Error) -> Error {
        if !matches!(error, Error::Env(_)) {
            return error;
        }
        self.progress.finish();
        match self.save_state() {
            Ok(()) => Error::Failed(format!(
                "{error}; training stopped at step {}, state saved in {} (continue with --resume)",
                self.counters.global_step,
                self.run.root.display()
            )),
            Err(save) => Error::Failed(format!("{error}; and saving the state failed too: {save}")),
        }
    }

    /// Writes `latest.safetensors`, `resume.safetensors` and `rewards.png`.
    fn save_state(&mut self) -> Result<()> {
        if !self.agent.online.is_finite() {
            return Err(self.diverged("the weights hold NaN or infinite values"));
        }
        self.counters.episodes = self.log.episodes();
        self.counters.solved_at_episode = self.log.solved_at;
        self.counters.wall_seconds = self.wall();
        checkpoint::save(&self.agent.online.vs, &self.run.latest())?;
        self.saved_at = Some(self.counters.global_step);
        let mut state = self.agent.training_state();
        state.extend(self.counters.to_named());
        checkpoint::save_named(&state, &self.run.resume_state())?;
        write_plot(self.cfg, self.run, &self.log.returns)
    }

    /// Saves the state, scores the final weights and the best checkpoint
    /// on fresh start states unless `interrupted`, and reports.
    pub fn finish(mut self, interrupted: bool) -> Result<Outcome> {
        self.progress.finish();
        self.save_state()?;
        let cfg = self.cfg;
        let final_net = &self.agent.online;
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
            checkpoint::save(&final_net.vs, &self.run.best())?;
        }
        let scores = match interrupted {
            true => None,
            false => super::final_evaluation(
                cfg,
                &|obs: &[f32]| final_net.greedy_action(obs),
                best,
                self.counters.global_step,
            )?,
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
            update: Some(self.agent.path_name().to_string()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// CartPole with 4 envs and rollouts of 16: the budget is spent in
    /// whole rollouts, each counting 64 env steps, and every env's episodes
    /// are logged.
    #[test]
    fn a_run_takes_whole_rollouts_of_every_env() {
        let overrides: Vec<String> = [
            "algo=pqn",
            "num_envs=4",
            "num_steps=16",
            "num_minibatches=2",
            "update_epochs=2",
            "total_timesteps=1000",
            "layer_norm=true",
            "weight_init=orthogonal",
            "optimizer=radam",
            "eval_frequency=0",
            "tensorboard=false",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let cfg = crate::config::load(None, &overrides).expect("config");
        let dir = std::env::temp_dir().join(format!("trainer-pqnrun-{}", std::process::id()));
        let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
        let mut pqn = PqnRun::start(&cfg, &run, Verbosity::Quiet, false).expect("run");
        pqn.collect(&mut |_| {}).expect("rollout");
        assert_eq!(pqn.counters.global_step, 64);
        assert_eq!(pqn.rollout.actions.len(), 64);
        assert_eq!(pqn.rollout.obs.len(), 64 * 4);
        assert_eq!(pqn.rollout.next_obs.len(), 64 * 4);
        pqn.learn().expect("learn");
        assert!(pqn.last_td_loss.is_some_and(f64::is_finite));
        let outcome = pqn.run(&mut |_| {}).expect("run");
        assert_eq!(outcome.steps, 960, "15 rollouts of 64 fit in 1 000 steps");
        let steps: f64 = outcome.episode_returns.iter().sum();
        assert!(
            outcome.episodes >= 4 && steps <= 960.0,
            "{} episodes",
            outcome.episodes
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
