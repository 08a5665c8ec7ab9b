//! One DQN or Double DQN training run as an object: its loop
//! ([`DqnRun::run`]), the step that loop takes, and what a checkpoint saves.

use rand::Rng;
use rand_chacha::ChaCha12Rng;
use tch::Tensor;

use super::Outcome;
use super::book::{self, Book, Start, resumed_seed};
use super::history::{self, Saved};
use crate::agent::DqnAgent;
use crate::config::Config;
use crate::env::history::Event;
use crate::env::{Step, VectorEnv};
use crate::error::Error;
use crate::error::Result;
use crate::interrupt;
use crate::metrics::progress::Verbosity;
use crate::model::{InitRng, QNetwork};
use crate::replay::{Batch, Replay, Transition};
use crate::run_dir::RunDir;
use crate::schedule;
use crate::shaping::{Potential, Shaper, learnt_reward};

/// Everything one run needs between two environment steps.
pub struct DqnRun<'a> {
    cfg: &'a Config,
    /// The `num_envs` copies of the env, each with its episode under way.
    envs: VectorEnv,
    agent: DqnAgent,
    buffer: Replay,
    /// Exploration and replay sampling.
    rng: ChaCha12Rng,
    /// Every env's action at every vector step since the envs were made
    /// (at step `env_step`), kept for an exact resume (`save_replay`).
    history: Option<Vec<Event>>,
    env_step: u64,
    /// Counters, episode log, progress, clock, best weights (`train::book`).
    book: Book<'a>,
    /// This step's action per env, whether it explored, and (several envs)
    /// their observations as rows of one forward and its greedy actions.
    actions: Vec<usize>,
    exploring: Vec<bool>,
    rows: Vec<f32>,
    greedy: Vec<usize>,
    /// This step's env steps, and (under shaping) each env's state before it.
    steps: Vec<Step>,
    before: Vec<Vec<f64>>,
    /// Transitions in the buffer since this process started.
    collected: u64,
    /// The first step at which the next TD loss point is due.
    next_log_step: u64,
    /// The shaping term added to the stored reward (`shaping = "none"`: nothing).
    shaper: Shaper,
}

impl<'a> DqnRun<'a> {
    /// A fresh run: networks drawn from `cfg.common.seed`, an empty replay buffer,
    /// a new `metrics.csv`.
    pub fn new(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity) -> Result<Self> {
        Self::start(cfg, run, verbosity, false)
    }

    /// Continues the run saved in `run`: exactly where its state was saved
    /// for it (`save_replay`), else from its weights, optimiser and
    /// counters with an empty replay buffer and a new episode.
    pub fn resume(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity) -> Result<Self> {
        Self::start(cfg, run, verbosity, true)
    }

    fn start(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity, resume: bool) -> Result<Self> {
        let Start {
            started,
            device,
            saved,
            counters,
            envs,
            env_step,
            exact,
        } = book::start(cfg, run, resume)?;
        let (obs_dim, n_actions) = (envs.observation_dim(), envs.n_actions());
        let mut init = InitRng::new(cfg.common.seed);
        let mut agent = DqnAgent::new(cfg, obs_dim, n_actions, device, &mut init)?;
        let best = QNetwork::from_config(cfg, obs_dim, n_actions, device, &mut init)?;
        let buffer = Replay::for_config(cfg, obs_dim);
        let mut rng = history::generator(cfg.common.seed);
        let network = crate::model::describe(cfg, obs_dim, n_actions);
        if let Some((path, state, _)) = saved.as_ref().filter(|_| !exact) {
            agent.load_training_state(state, path, &network)?;
            let seed = resumed_seed(cfg, counters.global_step);
            rng = history::generator(seed);
            agent.reseed_noise(seed);
        }
        let start_step = counters.global_step;
        let book = Book::open(cfg, run, verbosity, (started, counters, resume), best, &network)?;
        let keep = cfg.resumes_exactly() && n_actions <= crate::env::history::MAX_ACTIONS;
        let mut dqn = Self {
            cfg,
            envs,
            agent,
            buffer,
            rng,
            history: keep.then(Vec::new),
            env_step,
            book,
            actions: Vec::new(),
            exploring: Vec::new(),
            rows: Vec::new(),
            greedy: Vec::new(),
            steps: Vec::new(),
            before: Vec::new(),
            collected: 0,
            next_log_step: schedule::next_multiple(start_step, cfg.log.log_frequency),
            shaper: cfg.shaper(),
        };
        if let Some((path, state, _)) = saved.as_ref().filter(|_| exact) {
            dqn.agent.load_training_state(state, path, &network)?;
            let bad = |m: String| Error::Input(format!("checkpoint {}: {m}", path.display()));
            dqn.replay(&Saved { named: state }).map_err(|e| match e {
                NotBack::Bad(m) => bad(m),
                NotBack::Failed(e) => e,
            })?;
        }
        Ok(dqn)
    }

    /// An exact resume's way back to where the run stopped: its envs (made
    /// again from the same seeds) given every saved action again through
    /// the code that first took them, which stores the same transitions in
    /// the same slots; then the generators, priorities and counters the
    /// steps do not redo, and the evaluation env.
    fn replay(&mut self, saved: &Saved) -> std::result::Result<(), NotBack> {
        let n = self.envs.len();
        let n_actions = self.envs.n_actions();
        let actions = saved.events("exact.actions")?;
        if actions.len() % n != 0 || actions.iter().any(|&a| a < 0 || a as usize >= n_actions) {
            return Err(NotBack::Bad(format!(
                "'exact.actions' holds {} actions, not whole steps of {n} envs with actions below {n_actions}",
                actions.len()
            )));
        }
        for step in actions.chunks(n) {
            self.actions.clear();
            self.actions.extend(step.iter().map(|&a| a as usize));
            self.take_actions(false).map_err(NotBack::Failed)?;
        }
        self.history = Some(actions);
        let mut now = Vec::new();
        self.envs.observations_into(&mut now);
        let was = saved.floats("exact.obs")?;
        let same = was.len() == now.len()
            && was
                .iter()
                .zip(&now)
                .all(|(&w, &o)| (w as f32).to_bits() == o.to_bits());
        if !same {
            return Err(NotBack::Bad(format!(
                "{} did not come back to where the run stopped when given its {} saved actions again (it is not deterministic from its seed); resume with --set save_replay=false (an empty replay buffer and a fresh episode)",
                self.cfg.common.env,
                self.history.as_ref().map_or(0, Vec::len)
            )));
        }
        self.rng = history::generator_from(saved.tensor("exact.rng")?)?;
        let noise = history::generator_from(saved.tensor("exact.noise")?)?;
        self.agent
            .set_noise(crate::model::noisy::NoiseRng::from_generator(noise));
        self.collected = saved.int("exact.collected")? as u64;
        self.next_log_step = saved.int("exact.next_log_step")? as u64;
        if let Some(p) = self.buffer.priorities_mut() {
            let nodes = saved.floats("exact.priorities")?;
            let max = saved.floats("exact.max_priority")?;
            if !p.restore(&nodes, max.first().copied().unwrap_or(1.0)) {
                return Err(NotBack::Bad(
                    "'exact.priorities' is not of this buffer's size".into(),
                ));
            }
        }
        self.book
            .replay_evaluations(saved, &self.agent.online)
            .map_err(|e| match e {
                Error::Input(m) => NotBack::Bad(m),
                e => NotBack::Failed(e),
            })
    }

    /// What a checkpoint saves: the agent's training state and, for an
    /// exact resume, what [`DqnRun::replay`] reads back.
    fn saved_state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.agent.training_state();
        let Some(actions) = &self.history else {
            return state;
        };
        let mut obs = Vec::new();
        self.envs.observations_into(&mut obs);
        state.extend([
            ("exact.actions".to_string(), history::events(actions)),
            ("exact.env_step".to_string(), history::int(self.env_step)),
            ("exact.obs".to_string(), Tensor::from_slice(&obs)),
            ("exact.rng".to_string(), history::generator_state(&self.rng)),
            (
                "exact.noise".to_string(),
                history::generator_state(self.agent.noise().generator()),
            ),
            ("exact.collected".to_string(), history::int(self.collected)),
            (
                "exact.next_log_step".to_string(),
                history::int(self.next_log_step),
            ),
        ]);
        if let Some(p) = self.buffer.priorities() {
            let (nodes, max) = p.state();
            state.push(("exact.priorities".to_string(), Tensor::from_slice(nodes)));
            state.push(("exact.max_priority".to_string(), Tensor::from_slice(&[max])));
        }
        state
    }

    /// The step budget or `max_episodes` is spent, or a stopping rule fired.
    pub fn finished(&self) -> bool {
        let max_episodes = self.cfg.common.max_episodes;
        self.book.last_step
            || self.book.counters.global_step >= self.cfg.common.total_timesteps
            || (max_episodes > 0 && self.book.log.episodes() >= max_episodes)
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
                let state = self.saved_state();
                return Err(self.book.stopped_by(e, &self.agent.online, state));
            }
            self.checkpoint_if_due()?;
            self.book.show_progress();
            observe(&self.book.status());
        }
        let state = self.saved_state();
        let update = self.agent.update_path().to_string();
        self.book.finish(&self.agent.online, state, interrupted, update)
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
            if self.buffer.priorities().is_some() {
                self.buffer.update_priorities(&batch.slots, &stats.errors()?);
            }
            self.record_update(&stats)?;
            // An exact resume continues from whole steps only.
            if interrupt::requested() && self.history.is_none() {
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
        self.book.counters.global_step += n as u64;
        self.book.epsilon =
            schedule::epsilon(self.cfg, self.book.counters.global_step, self.book.log.episodes());
        self.choose_actions()?;
        if let Some(h) = &mut self.history {
            // Kept only where every action fits (n_actions <= MAX_ACTIONS).
            h.extend(self.actions.iter().map(|&a| a as Event));
        }
        self.take_actions(true)
    }

    /// Every env's step on its action in `actions`, each transition stored
    /// and (`log`) each episode that ended logged.
    fn take_actions(&mut self, log: bool) -> Result<()> {
        let n = self.envs.len();
        let shaping = self.shaper.potential != Potential::None;
        self.before.clear();
        if shaping {
            self.before.extend((0..n).map(|i| self.envs.state(i)));
        }
        let mut steps = std::mem::take(&mut self.steps);
        self.envs.step(&self.actions, &mut steps)?;
        for (i, step) in steps.drain(..).enumerate() {
            self.store(i, step, log)?;
        }
        self.steps = steps;
        Ok(())
    }

    /// Each env's ε-greedy action into `actions`: ε drawn env by env (a
    /// random action where it explores); the others' greedy actions from
    /// the online net (one forward over every env's observation when there
    /// are several; the noisy net's own choice, env by env, for noisy nets).
    fn choose_actions(&mut self) -> Result<()> {
        let (n, n_actions) = (self.envs.len(), self.envs.n_actions());
        self.exploring.clear();
        self.actions.clear();
        for _ in 0..n {
            let explore = self.rng.random::<f64>() < self.book.epsilon;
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

    /// Env `i`'s `step`: the transition stored (its reward clipped or
    /// shaped where the config says), the env moved on, and an episode that
    /// ended logged (`log`).
    fn store(&mut self, i: usize, step: Step, log: bool) -> Result<()> {
        let cfg = self.cfg;
        let bonus = match self.before.get(i) {
            Some(before) => self.shaper.bonus(before, &self.envs.state(i), step.terminated),
            None => 0.0,
        };
        self.buffer.push(&Transition {
            obs: self.envs.observation(i),
            action: self.actions[i],
            reward: learnt_reward(step.reward, cfg.pixels.clip_rewards, bonus),
            next_obs: &step.obs,
            terminated: step.terminated,
            episode_over: step.done(),
        });
        self.collected += 1;
        if let Some(episode) = self.envs.advance(i, step)?.filter(|_| log) {
            self.book.record(episode)?;
        }
        Ok(())
    }

    /// How many multiples of `every` env steps the last vector step passed
    /// (with one env: 1 on a multiple, else 0), once learning has started.
    fn due(&self, every: u64) -> u64 {
        if self.collected <= self.cfg.dqn.learning_starts {
            return 0;
        }
        schedule::passed(self.book.counters.global_step, self.envs.len() as u64, every)
    }

    /// A minibatch from this run's replay, with this run's generator (the
    /// frame replay shifts its states where `augment_shift` asks).
    pub fn sample(&mut self) -> Batch {
        let beta = self.priority_beta();
        self.buffer.sample(self.cfg.dqn.batch_size, beta, &mut self.rng)
    }

    fn priority_beta(&self) -> f64 {
        schedule::priority_beta(self.cfg, self.book.counters.global_step)
    }

    /// The step's end: whether it was the last one.
    fn end_step(&mut self) {
        let cfg = self.cfg;
        self.book.last_step = self.book.counters.global_step >= cfg.common.total_timesteps
            || (cfg.common.early_stop && self.book.log.solved_at.is_some());
    }

    /// Whether the next [`DqnRun::record_update`] logs (and so reads its stats).
    pub fn log_due(&self) -> bool {
        self.book.counters.global_step >= self.next_log_step
    }

    /// After a gradient step: its TD loss, Q and SPS logged once every
    /// `log_frequency` steps (the first gradient step from each multiple
    /// on, whatever `train_frequency` is); a non-finite loss stops the run.
    pub fn record_update(&mut self, stats: &crate::agent::dqn::UpdateStats) -> Result<()> {
        let global_step = self.book.counters.global_step;
        if !self.log_due() {
            return Ok(());
        }
        self.next_log_step = schedule::next_multiple(global_step, self.cfg.log.log_frequency);
        let td_loss = stats.td_loss();
        self.book.td_loss(td_loss)?;
        if self.book.log.events.is_some() {
            let sps = self.book.sps();
            let log = &mut self.book.log;
            log.scalar("losses/td_loss", td_loss, global_step)?;
            log.scalar("losses/q_values", stats.q_mean(), global_step)?;
            log.scalar("charts/SPS", sps, global_step)?;
            if let Some(w) = stats.mean_weight() {
                log.scalar("losses/importance_weight", w, global_step)?;
                let beta = schedule::priority_beta(self.cfg, global_step);
                log.scalar("charts/priority_beta", beta, global_step)?;
            }
            if let Some(sigma) = self.agent.online.mean_sigma() {
                log.scalar("charts/noisy_sigma", sigma, global_step)?;
            }
        }
        Ok(())
    }

    /// The agent's update path, as the run's first line names it.
    pub fn update_path(&self) -> &str {
        self.agent.update_path()
    }

    /// Every `eval_frequency` steps and at the last: greedy episodes on
    /// start states of their own; the best weights so far are kept.
    pub fn evaluate_if_due(&mut self) -> Result<()> {
        let (cfg, step) = (self.cfg, self.book.counters.global_step);
        let n = self.envs.len() as u64;
        if cfg.eval.eval_frequency == 0
            || !(schedule::passed(step, n, cfg.eval.eval_frequency) > 0 || self.book.last_step)
        {
            return Ok(());
        }
        self.book.evaluate(&self.agent.online)
    }

    /// Every `checkpoint_frequency` steps: latest weights, resume state, rewards.png.
    pub fn checkpoint_if_due(&mut self) -> Result<()> {
        let n = self.envs.len() as u64;
        if schedule::passed(
            self.book.counters.global_step,
            n,
            self.cfg.log.checkpoint_frequency,
        ) > 0
        {
            let state = self.saved_state();
            self.book.save(&self.agent.online, state)?;
        }
        Ok(())
    }
}

/// Why an exact resume could not get back: the saved state (a message
/// the caller puts the file's name to), or the env failing as it stepped.
enum NotBack {
    Bad(String),
    Failed(Error),
}

impl From<history::BadState> for NotBack {
    fn from(e: history::BadState) -> Self {
        NotBack::Bad(e.0)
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
        assert_eq!((dqn.book.counters.global_step, dqn.collected), (4, 4));
        while !dqn.finished() {
            dqn.step().expect("step");
        }
        assert_eq!(dqn.book.counters.global_step, 404, "101 vector steps reach 402");
        let Replay::Vectors(buffer) = &dqn.buffer else {
            panic!("vector replay")
        };
        assert_eq!(buffer.len(), 404);
        // CartPole pays 1 a step: the episodes' returns are their lengths.
        let steps: f64 = dqn.book.log.returns.iter().sum();
        assert!(
            dqn.book.log.episodes() >= 4 && steps <= 404.0,
            "{} episodes, {steps} steps",
            dqn.book.log.episodes()
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Pixel envs and MinAtar's planes keep their frame replay with several
    /// envs (a lane each): every env's transitions stored, as bytes.
    #[test]
    fn frame_envs_store_their_copies_frames_in_lanes() {
        for (set, name) in [
            (
                vec!["env=catch-pixels", "network=cnn2013", "frame_size=44"],
                "lanes-pixels",
            ),
            (vec!["env=minatar-breakout", "network=minatar"], "lanes-minatar"),
        ] {
            let mut set = set;
            set.extend([
                "num_envs=3",
                "total_timesteps=300",
                "learning_starts=60",
                "batch_size=8",
            ]);
            let (cfg, dir) = config_and_folder(&set, name);
            let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
            let mut dqn = DqnRun::new(&cfg, &run, Verbosity::Quiet).expect("run");
            while !dqn.finished() {
                dqn.step().expect("step");
            }
            let Replay::Frames(buffer) = &dqn.buffer else {
                panic!("{name}: frame replay")
            };
            assert_eq!((buffer.len() as u64, dqn.collected), (300, 300), "{name}");
            let batch = dqn.buffer.sample(8, 1.0, &mut dqn.rng);
            assert_eq!(batch.obs.kind(), tch::Kind::Uint8, "{name}");
            std::fs::remove_dir_all(&dir).ok();
        }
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
        assert_eq!(dqn.book.log.episodes(), 3);
        assert!(
            dqn.book.log.returns.iter().all(|r| r.fract() == 0.0),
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
