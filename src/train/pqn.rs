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

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use super::Outcome;
use super::book::{self, Book, Start, resumed_seed};
use crate::agent::pqn::{Minibatch, PqnAgent, gather, q_lambda_returns};
use crate::config::Config;
use crate::env::{Step, VectorEnv};
use crate::error::Result;
use crate::interrupt;
use crate::metrics::progress::Verbosity;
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
    envs: VectorEnv,
    agent: PqnAgent,
    rollout: Rollout,
    /// Exploration and minibatch shuffling.
    rng: StdRng,
    /// Counters, episode log, progress, clock, best weights (`train::book`).
    book: Book<'a>,
    /// This step's observations as rows, its actions and greedy actions.
    rows: Vec<f32>,
    actions: Vec<usize>,
    greedy: Vec<usize>,
    /// This vector step's env steps.
    steps: Vec<Step>,
    /// A minibatch's rows, actions and returns, gathered from the rollout.
    batch: (Vec<f32>, Vec<i64>, Vec<f32>),
    shaper: Shaper,
}

impl<'a> PqnRun<'a> {
    /// A fresh run (`resume`: the one saved in `run`, its weights, optimiser and counters).
    pub fn start(cfg: &'a Config, run: &'a RunDir, verbosity: Verbosity, resume: bool) -> Result<Self> {
        let Start {
            started,
            device,
            saved,
            counters,
            envs,
            ..
        } = book::start(cfg, run, resume)?;
        let (obs_dim, n_actions) = (envs.observation_dim(), envs.n_actions());
        let mut init = InitRng::new(cfg.common.seed);
        let mut agent = PqnAgent::new(cfg, obs_dim, n_actions, device, &mut init)?;
        let best = QNetwork::from_config(cfg, obs_dim, n_actions, device, &mut init)?;
        let mut rng = StdRng::seed_from_u64(cfg.common.seed);
        let network = crate::model::describe(cfg, obs_dim, n_actions);
        if let Some((path, state, _)) = &saved {
            agent.load_training_state(state, path, &network)?;
            rng = StdRng::seed_from_u64(resumed_seed(cfg, counters.global_step));
        }
        let book = Book::open(cfg, run, verbosity, (started, counters, resume), best, &network)?;
        Ok(Self {
            cfg,
            envs,
            agent,
            rollout: Rollout::default(),
            rng,
            book,
            rows: Vec::new(),
            actions: Vec::new(),
            greedy: Vec::new(),
            steps: Vec::new(),
            batch: Default::default(),
            shaper: cfg.shaper(),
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
        self.book.last_step
            || self.book.counters.global_step + self.rollout_steps() > self.cfg.common.total_timesteps
            || (max_episodes > 0 && self.book.log.episodes() >= max_episodes)
    }

    /// The training loop: a rollout and its updates at a time until the
    /// run is finished or Ctrl-C asks it to stop; then the final evaluation.
    pub fn run(mut self, observe: &mut dyn FnMut(&super::RunStatus)) -> Result<Outcome> {
        let mut interrupted = false;
        while !self.finished() {
            if let Err(e) = self.collect(observe) {
                let state = self.agent.training_state();
                return Err(self.book.stopped_by(e, &self.agent.online, state));
            }
            if interrupt::requested() {
                interrupted = true;
                break;
            }
            self.learn()?;
            self.evaluate_if_due()?;
            self.checkpoint_if_due()?;
        }
        let state = self.agent.training_state();
        let update = self.agent.path_name().to_string();
        self.book.finish(&self.agent.online, state, interrupted, update)
    }

    /// One rollout: `num_steps` vector steps, their transitions kept, the
    /// learning rate annealed for the updates that follow.
    pub fn collect(&mut self, observe: &mut dyn FnMut(&super::RunStatus)) -> Result<()> {
        let cfg = self.cfg;
        let done = self.book.counters.global_step / self.rollout_steps();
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
            self.book.show_progress();
            observe(&self.book.status());
        }
        Ok(())
    }

    /// Every env acts ε-greedily (ε drawn env by env, the greedy actions
    /// from one forward), steps, and its transition joins the rollout.
    fn vector_step(&mut self) -> Result<()> {
        let (n, n_actions) = (self.envs.len(), self.envs.n_actions());
        let book = &mut self.book;
        book.counters.global_step += n as u64;
        book.epsilon = schedule::epsilon(self.cfg, book.counters.global_step, book.log.episodes());
        self.envs.observations_into(&mut self.rows);
        self.actions.clear();
        let mut exploit = false;
        for _ in 0..n {
            if self.rng.random::<f64>() < self.book.epsilon {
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
        self.rollout.obs.extend_from_slice(&self.rows);
        let shaping = self.shaper.potential != Potential::None;
        let before: Vec<Vec<f64>> = match shaping {
            true => (0..n).map(|i| self.envs.state(i)).collect(),
            false => Vec::new(),
        };
        let mut steps = std::mem::take(&mut self.steps);
        self.envs.step(&self.actions, &mut steps)?;
        for (i, step) in steps.drain(..).enumerate() {
            let action = self.actions[i];
            let bonus = match before.get(i) {
                Some(before) => self.shaper.bonus(before, &self.envs.state(i), step.terminated),
                None => 0.0,
            };
            let r = &mut self.rollout;
            r.actions.push(action as i64);
            r.rewards
                .push(learnt_reward(step.reward, self.cfg.pixels.clip_rewards, bonus) as f32);
            r.terminated.push(step.terminated);
            r.ended.push(step.done());
            r.next_obs.extend_from_slice(&step.obs);
            if let Some(episode) = self.envs.advance(i, step)? {
                self.book.record(episode)?;
            }
        }
        self.steps = steps;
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
        let step = self.book.counters.global_step;
        self.book.td_loss(td_loss)?;
        if self.book.log.events.is_some() {
            let (sps, epsilon) = (self.book.sps(), self.book.epsilon);
            let log = &mut self.book.log;
            log.scalar("losses/td_loss", td_loss, step)?;
            log.scalar("losses/q_values", q_mean, step)?;
            log.scalar("charts/SPS", sps, step)?;
            log.scalar("charts/epsilon", epsilon, step)?;
        }
        self.book.last_step = cfg.common.early_stop && self.book.log.solved_at.is_some();
        Ok(())
    }

    /// After a rollout in which an `eval_frequency` multiple fell, and
    /// after the last: greedy episodes on start states of their own; the
    /// best weights so far are kept.
    pub fn evaluate_if_due(&mut self) -> Result<()> {
        let (cfg, step) = (self.cfg, self.book.counters.global_step);
        let due = cfg.eval.eval_frequency > 0
            && (schedule::passed(step, self.rollout_steps(), cfg.eval.eval_frequency) > 0 || self.finished());
        if due {
            self.book.evaluate(&self.agent.online)?;
        }
        Ok(())
    }

    /// After a rollout in which a `checkpoint_frequency` multiple fell.
    pub fn checkpoint_if_due(&mut self) -> Result<()> {
        let every = self.cfg.log.checkpoint_frequency;
        if schedule::passed(self.book.counters.global_step, self.rollout_steps(), every) > 0 {
            let state = self.agent.training_state();
            self.book.save(&self.agent.online, state)?;
        }
        Ok(())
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
        assert_eq!(pqn.book.counters.global_step, 64);
        assert_eq!(pqn.rollout.actions.len(), 64);
        assert_eq!(pqn.rollout.obs.len(), 64 * 4);
        assert_eq!(pqn.rollout.next_obs.len(), 64 * 4);
        pqn.learn().expect("learn");
        assert!(pqn.book.last_td_loss.is_some_and(f64::is_finite));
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
