//! One DQN or Double DQN training run as an object: its loop
//! ([`DqnRun::run`]), the step that loop takes, and what a checkpoint saves.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Outcome, open_log, status_line, write_plot};
use crate::agent::DqnAgent;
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
use crate::replay::{Batch, Replay, Transition};
use crate::run_dir::RunDir;
use crate::schedule;
use crate::shaping::{Potential, Shaper, learnt_reward};

/// Everything one run needs between two environment steps.
pub struct DqnRun<'a> {
    cfg: &'a Config,
    run: &'a RunDir,
    /// The `num_envs` copies of the env, each with its episode under way.
    envs: VectorEnv,
    agent: DqnAgent,
    /// The weights of the best greedy evaluation so far.
    best: QNetwork,
    buffer: Replay,
    /// Exploration and replay sampling.
    rng: StdRng,
    counters: Counters,
    log: EpisodeLog,
    progress: Progress,
    /// When this process started training, and the steps and wall seconds
    /// done before it (by the run it resumed).
    started: Instant,
    start_step: u64,
    wall_before: f64,
    /// This step's action per env, whether it explored, and (several envs)
    /// their observations as rows of one forward and its greedy actions.
    actions: Vec<usize>,
    exploring: Vec<bool>,
    rows: Vec<f32>,
    greedy: Vec<usize>,
    /// Transitions in the buffer since this process started.
    collected: u64,
    epsilon: f64,
    /// The step that ended training has been taken (step budget, early stop, eval_stop_at).
    last_step: bool,
    last_td_loss: Option<f64>,
    /// The first step at which the next TD loss point is due.
    next_log_step: u64,
    /// The shaping term added to the stored reward (`shaping = "none"`: nothing).
    shaper: Shaper,
    /// The step of the last checkpoint written, if any.
    saved_at: Option<u64>,
    /// The env the evaluations during training step, built at the first.
    eval_env: Option<EvalEnv>,
}

/// A run folder's resume state: its path, its tensors and the loop's counters.
pub(super) fn saved_state(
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

impl<'a> DqnRun<'a> {
    /// A fresh run: networks drawn from `cfg.common.seed`, an empty replay buffer,
    /// a new `metrics.csv`.
    pub fn new(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity) -> Result<Self> {
        Self::start(cfg, run, verbosity, false)
    }

    /// Continues the run saved in `run` (weights, optimiser, counters; the
    /// replay buffer starts empty and a new episode begins).
    pub fn resume(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity) -> Result<Self> {
        Self::start(cfg, run, verbosity, true)
    }

    fn start(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity, resume: bool) -> Result<Self> {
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
        // Env i is seeded seed + i (CleanRL's), a resumed run's from its step on.
        let env_seed = cfg.common.seed.wrapping_add(counters.global_step);
        let copies = (0..cfg.dqn.num_envs as u64)
            .map(|i| envs::make(cfg.common.env, env_seed.wrapping_add(i), cfg.pixel_settings()))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let envs = VectorEnv::new(copies)?;
        let (obs_dim, n_actions) = (envs.first().observation_dim(), envs.first().n_actions());
        let mut init = InitRng::new(cfg.common.seed);
        let mut agent = DqnAgent::new(cfg, obs_dim, n_actions, device, &mut init)?;
        let best = QNetwork::from_config(cfg, obs_dim, n_actions, device, &mut init)?;
        let buffer = Replay::for_config(cfg, obs_dim);
        let mut returns = Vec::new();
        let mut rng = StdRng::seed_from_u64(cfg.common.seed);
        let metrics = if let Some((path, state, _)) = &saved {
            let network = crate::model::describe(cfg, obs_dim, n_actions);
            agent.load_training_state(state, path, &network)?;
            if counters.best_score.is_some() {
                checkpoint::load(&best.vs, &run.best(), &network)?;
            }
            returns = MetricsCsv::returns(&run.metrics_csv(), counters.episodes)?;
            // A new stream of randomness: the interrupted run's generator state is not saved.
            let resumed_seed = cfg.common.seed ^ counters.global_step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
            rng = StdRng::seed_from_u64(resumed_seed);
            agent.reseed_noise(resumed_seed);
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
            buffer,
            rng,
            progress: Progress::new(verbosity, cfg.common.total_timesteps, start_step),
            wall_before: counters.wall_seconds,
            counters,
            log,
            started,
            start_step,
            actions: Vec::new(),
            exploring: Vec::new(),
            rows: Vec::new(),
            greedy: Vec::new(),
            collected: 0,
            epsilon: cfg.exploration.start_e,
            last_step: false,
            last_td_loss: None,
            next_log_step: schedule::next_multiple(start_step, cfg.log.log_frequency),
            shaper: cfg.shaper(),
            saved_at: resume.then_some(start_step),
            eval_env: None,
        })
    }

    /// The step budget or `max_episodes` is spent, or a stopping rule fired.
    pub fn finished(&self) -> bool {
        let max_episodes = self.cfg.common.max_episodes;
        self.last_step
            || self.counters.global_step >= self.cfg.common.total_timesteps
            || (max_episodes > 0 && self.log.episodes() >= max_episodes)
    }

    fn wall(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    fn sps(&self) -> f64 {
        (self.counters.global_step - self.start_step) as f64 / self.started.elapsed().as_secs_f64()
    }

    /// The training loop: a step at a time until the run is finished or
    /// Ctrl-C asks it to stop, evaluating, checkpointing and redrawing the
    /// progress bar when due, `observe` told of each step; then the final
    /// evaluation.
    pub fn run(mut self, observe: &mut dyn FnMut(&super::RunStatus)) -> Result<Outcome> {
        let mut interrupted = false;
        while !self.finished() {
            if interrupt::requested() {
                interrupted = true;
                break;
            }
            if let Err(e) = self.step().and_then(|()| self.evaluate_if_due()) {
                return Err(self.stopped_by(e));
            }
            self.checkpoint_if_due()?;
            self.show_progress();
            observe(&self.status());
        }
        self.finish(interrupted)
    }

    /// One vector step (one env step with `num_envs = 1`): act ε-greedily
    /// in every env (noisy nets: on fresh noise), step them, store their
    /// transitions; learn `gradient_steps` for every multiple of
    /// `train_frequency` env steps this step passed, sync the target for
    /// every multiple of `target_network_frequency`.
    pub fn step(&mut self) -> Result<()> {
        self.agent.resample_acting_noise();
        self.act()?;
        let rounds = self.due(self.cfg.dqn.train_frequency);
        'learning: for _ in 0..rounds * self.cfg.dqn.gradient_steps {
            let batch = self.sample();
            let stats = self.agent.update(&batch)?;
            if self.cfg.rainbow.prioritized() {
                self.buffer.update_priorities(&batch.slots, &stats.errors()?);
            }
            self.record_update(&stats)?;
            if interrupt::requested() {
                break 'learning;
            }
        }
        for _ in 0..self.due(self.cfg.dqn.target_network_frequency) {
            self.agent.sync_target(self.cfg.dqn.tau);
        }
        self.end_step();
        Ok(())
    }

    /// The first half of a step: the env steps counted, ε, every env's
    /// action, then each env's step, its transition stored and its
    /// episode's end logged.
    fn act(&mut self) -> Result<()> {
        let n = self.envs.len();
        self.counters.global_step += n as u64;
        self.epsilon = schedule::epsilon(self.cfg, self.counters.global_step, self.log.episodes());
        self.choose_actions()?;
        for i in 0..n {
            self.step_env(i, self.actions[i])?;
        }
        Ok(())
    }

    /// Each env's ε-greedy action into `actions`: ε drawn env by env (a
    /// random action where it explores); the others' greedy actions from
    /// the online net (one forward over every env's observation when there
    /// are several; the noisy net's own choice, env by env, for noisy nets).
    fn choose_actions(&mut self) -> Result<()> {
        let (n, n_actions) = (self.envs.len(), self.envs.first().n_actions());
        self.exploring.clear();
        self.actions.clear();
        for _ in 0..n {
            let explore = self.rng.random::<f64>() < self.epsilon;
            self.exploring.push(explore);
            self.actions.push(if explore {
                self.rng.random_range(0..n_actions)
            } else {
                0
            });
        }
        if self.exploring.iter().all(|&e| e) {
            return Ok(());
        }
        if self.cfg.rainbow.noisy {
            for i in (0..n).filter(|&i| !self.exploring[i]) {
                self.actions[i] = self.agent.online.noisy_action(self.envs.observation(i));
            }
        } else if n == 1 {
            self.actions[0] = self.agent.greedy_action(self.envs.observation(0))?;
        } else {
            self.envs.observations_into(&mut self.rows);
            self.agent.greedy_actions(&self.rows, n, &mut self.greedy)?;
            for i in (0..n).filter(|&i| !self.exploring[i]) {
                self.actions[i] = self.greedy[i];
            }
        }
        Ok(())
    }

    /// Env `i`'s step with `action`: the transition stored (its reward
    /// clipped or shaped where the config says), the env moved on, and an
    /// episode that ended logged.
    fn step_env(&mut self, i: usize, action: usize) -> Result<()> {
        let cfg = self.cfg;
        let shaping = self.shaper.potential != Potential::None;
        let state = if shaping { self.envs.state(i) } else { Vec::new() };
        let step = self.envs.step(i, action)?;
        let bonus = if shaping {
            self.shaper.bonus(&state, &self.envs.state(i), step.terminated)
        } else {
            0.0
        };
        self.buffer.push(&Transition {
            obs: self.envs.observation(i),
            action,
            reward: learnt_reward(step.reward, cfg.pixels.clip_rewards, bonus),
            next_obs: &step.obs,
            terminated: step.terminated,
            episode_over: step.done(),
        });
        self.collected += 1;
        if let Some(episode) = self.envs.advance(i, step)? {
            let wall = self.wall();
            let (step, epsilon) = (self.counters.global_step, self.epsilon);
            if let Some(message) =
                self.log
                    .record(step, episode.episode_return, episode.length, epsilon, wall)?
            {
                self.progress.note(&message);
            }
        }
        Ok(())
    }

    /// How many multiples of `every` env steps the last vector step passed
    /// (with one env: 1 on a multiple, else 0), once learning has started.
    fn due(&self, every: u64) -> u64 {
        if self.collected <= self.cfg.dqn.learning_starts {
            return 0;
        }
        schedule::passed(self.counters.global_step, self.envs.len() as u64, every)
    }

    /// A minibatch from this run's replay, with this run's generator (the
    /// frame replay shifts its states where `augment_shift` asks).
    pub fn sample(&mut self) -> Batch {
        let beta = self.priority_beta();
        self.buffer.sample(self.cfg.dqn.batch_size, beta, &mut self.rng)
    }

    fn priority_beta(&self) -> f64 {
        schedule::priority_beta(self.cfg, self.counters.global_step)
    }

    /// The step's end: whether it was the last one.
    fn end_step(&mut self) {
        let cfg = self.cfg;
        self.last_step = self.counters.global_step >= cfg.common.total_timesteps
            || (cfg.common.early_stop && self.log.solved_at.is_some());
    }

    /// Whether the next [`DqnRun::record_update`] logs (and so reads its stats).
    pub fn log_due(&self) -> bool {
        self.counters.global_step >= self.next_log_step
    }

    /// After a gradient step: its TD loss, Q and SPS logged once every
    /// `log_frequency` steps (the first gradient step from each multiple
    /// on, whatever `train_frequency` is); a non-finite loss stops the run.
    pub fn record_update(&mut self, stats: &crate::agent::dqn::UpdateStats) -> Result<()> {
        let global_step = self.counters.global_step;
        if self.log_due() {
            self.next_log_step = schedule::next_multiple(global_step, self.cfg.log.log_frequency);
            let td_loss = stats.td_loss();
            if !td_loss.is_finite() {
                return Err(self.diverged(&format!("the TD loss is {td_loss}")));
            }
            self.last_td_loss = Some(td_loss);
            if self.log.events.is_some() {
                self.log.scalar("losses/td_loss", td_loss, global_step)?;
                self.log.scalar("losses/q_values", stats.q_mean(), global_step)?;
                let sps = self.sps();
                self.log.scalar("charts/SPS", sps, global_step)?;
                if let Some(w) = stats.mean_weight() {
                    self.log.scalar("losses/importance_weight", w, global_step)?;
                    let beta = self.priority_beta();
                    self.log.scalar("charts/priority_beta", beta, global_step)?;
                }
                if let Some(sigma) = self.agent.online.mean_sigma() {
                    self.log.scalar("charts/noisy_sigma", sigma, global_step)?;
                }
            }
        }
        Ok(())
    }

    /// The agent's update path, as the run's first line names it.
    pub fn update_path(&self) -> &str {
        self.agent.update_path()
    }

    /// The error that stops a run whose numbers stopped being finite; the
    /// checkpoints on disk are the last finite ones.
    fn diverged(&self, what: &str) -> Error {
        let kept = match self.saved_at {
            Some(step) => format!("{} holds the weights of step {step}", self.run.latest().display()),
            None => "no checkpoint was written".to_string(),
        };
        let short = crate::config::short_number;
        let suspects = if self.cfg.rainbow.noisy && self.cfg.rainbow.noisy_sigma > 1.0 {
            format!(
                "is noisy_sigma = {} too large (NoisyNet's is 0.5), or learning_rate = {}?",
                short(self.cfg.rainbow.noisy_sigma),
                short(self.cfg.common.learning_rate)
            )
        } else {
            format!(
                "is learning_rate = {} too large?",
                short(self.cfg.common.learning_rate)
            )
        };
        Error::Failed(format!(
            "training diverged at step {}: {what} ({suspects}); {kept}",
            self.counters.global_step
        ))
    }

    /// Every `eval_frequency` steps and at the last: greedy episodes on
    /// start states of their own; the best weights so far are kept.
    pub fn evaluate_if_due(&mut self) -> Result<()> {
        let (cfg, step) = (self.cfg, self.counters.global_step);
        let n = self.envs.len() as u64;
        if cfg.eval.eval_frequency == 0
            || !(schedule::passed(step, n, cfg.eval.eval_frequency) > 0 || self.last_step)
        {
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
            return Ok(()); // cut short: not a score to keep weights by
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

    /// Every `checkpoint_frequency` steps: latest weights, resume state, rewards.png.
    pub fn checkpoint_if_due(&mut self) -> Result<()> {
        let n = self.envs.len() as u64;
        if schedule::passed(self.counters.global_step, n, self.cfg.log.checkpoint_frequency) > 0 {
            self.save_state()?;
        }
        Ok(())
    }

    /// Where the run is.
    pub fn status(&self) -> super::RunStatus {
        super::RunStatus {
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
    /// Gymnasium bridge's child died, hung or sent garbage) the state is saved
    /// first, so `--resume` continues from here with what was learnt.
    pub fn stopped_by(&mut self, error: Error) -> Error {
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

    /// Writes `latest.safetensors`, `resume.safetensors` and `rewards.png`,
    /// with the counters as they are now.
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
            // No evaluation during training kept one: the best are the final weights.
            checkpoint::save(&final_net.vs, &self.run.best())?;
        }
        let scores = match interrupted {
            true => None,
            false => super::final_evaluation(
                cfg,
                &|obs: &[f32]| final_net.greedy_action(obs),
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
            self.log.scalar(
                "eval/episodic_return",
                mean_std(returns).0,
                self.counters.global_step,
            )?;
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
            update: Some(self.agent.update_path().to_string()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::progress::Verbosity;

    /// The default config with `set` (no evaluations, no event files) and a
    /// run folder path of its own for test `name`.
    fn config_and_folder(set: &[&str], name: &str) -> (Config, std::path::PathBuf) {
        let mut overrides: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        overrides.extend(["eval_frequency=0".to_string(), "tensorboard=false".to_string()]);
        let cfg = crate::config::load(None, &overrides).expect("config");
        let dir = std::env::temp_dir().join(format!("trainer-dqnrun-{name}-{}", std::process::id()));
        (cfg, dir)
    }

    /// Four envs: a vector step counts four env steps, stores four
    /// transitions, and the budget ends on the first vector step that
    /// reaches it; every env's episodes are logged.
    #[test]
    fn a_vector_step_counts_and_stores_every_env() {
        let (cfg, dir) = config_and_folder(
            &["num_envs=4", "total_timesteps=402", "learning_starts=100"],
            "vector",
        );
        let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
        let mut dqn = DqnRun::new(&cfg, &run, Verbosity::Quiet).expect("run");
        dqn.step().expect("step");
        assert_eq!((dqn.counters.global_step, dqn.collected), (4, 4));
        while !dqn.finished() {
            dqn.step().expect("step");
        }
        assert_eq!(dqn.counters.global_step, 404, "101 vector steps reach 402");
        let Replay::Vectors(buffer) = &dqn.buffer else {
            panic!("vector replay")
        };
        assert_eq!(buffer.len(), 404);
        // CartPole pays 1 a step: the episodes' returns are their lengths.
        let steps: f64 = dqn.log.returns.iter().sum();
        assert!(
            dqn.log.episodes() >= 4 && steps <= 404.0,
            "{} episodes, {steps} steps",
            dqn.log.episodes()
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn shaping_reaches_the_stored_reward_and_max_episodes_ends_the_run() {
        let (cfg, dir) =
            config_and_folder(&["shaping=angle", "shaping_scale=2", "max_episodes=3"], "shaping");
        let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
        let mut dqn = DqnRun::new(&cfg, &run, Verbosity::Quiet).expect("run");
        let before = dqn.envs.state(0);
        dqn.step().expect("step");
        let after = dqn.envs.state(0);
        let bonus = dqn.shaper.bonus(&before, &after, false);
        assert!(bonus.abs() > 1e-6, "the angle potential moved");
        let stored = dqn.buffer.sample(1, 1.0, &mut dqn.rng).rewards.double_value(&[0]);
        assert!(
            (stored - (1.0 + bonus)).abs() < 1e-5,
            "stored {stored}, want 1 + {bonus}"
        );
        while !dqn.finished() {
            dqn.step().expect("step");
        }
        assert_eq!(dqn.log.episodes(), 3);
        assert!(
            dqn.log.returns.iter().all(|r| r.fract() == 0.0),
            "reported returns are unshaped"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// With `augment_shift`, the run's batches are its replay's states
    /// shifted: the same draw without it gives other frames of the same
    /// shape and the same rewards.
    #[test]
    fn augment_shift_shifts_the_sampled_frames() {
        let batch_of = |shift: usize| {
            let augment = format!("augment_shift={shift}");
            let set = [
                "env=cartpole-pixels",
                "network=cnn2013",
                "frame_size=36",
                "frame_width=44",
                "learning_starts=1000",
                "total_timesteps=2000",
                &augment,
            ];
            let (cfg, dir) = config_and_folder(&set, &format!("shift-{shift}"));
            let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
            let mut dqn = DqnRun::new(&cfg, &run, Verbosity::Quiet).expect("run");
            for _ in 0..200 {
                dqn.step().expect("step");
            }
            let batch = dqn.sample();
            std::fs::remove_dir_all(&dir).ok();
            batch
        };
        let (plain, shifted) = (batch_of(0), batch_of(6));
        assert_eq!(plain.obs.size(), shifted.obs.size());
        assert_eq!(plain.obs.size()[1], 4 * 36 * 44, "four 44 × 36 frames a state");
        assert!(
            plain.rewards.equal(&shifted.rewards),
            "the same transitions drawn"
        );
        assert!(!plain.obs.equal(&shifted.obs), "the states are shifted");
        assert!(!plain.next_obs.equal(&shifted.next_obs), "the next states too");
    }
}
