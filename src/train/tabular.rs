//! Q-learning or SARSA over a table, with the same run folder as DQN: the
//! final table goes to `checkpoints/latest.safetensors`, the table of the
//! best greedy evaluation during training (every `eval_frequency` steps) to
//! `best.safetensors` (the final one when there were none), episodes to
//! metrics.csv and TensorBoard, rewards.png at the end.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Outcome, open_log, status_line, write_plot};
use crate::agent::tabular::{self, QTable};
use crate::config::{Algo, Config};
use crate::env::Env;
use crate::env::discretize::Discretizer;
use crate::envs;
use crate::error::Result;
use crate::eval::greedy::{EvalEnv, FINAL_EVAL_SEED_OFFSET};
use crate::eval::summary::{Selection, mean_std};
use crate::interrupt;
use crate::metrics::MetricsCsv;
use crate::metrics::episodes::EpisodeLog;
use crate::metrics::progress::{Progress, Verbosity};
use crate::run_dir::RunDir;
use crate::schedule;

/// Trains the table `cfg` describes into `run`.
pub fn train(cfg: &Config, run: &RunDir, verbosity: Verbosity) -> Result<Outcome> {
    let disc = cfg.discretizer()?;
    let total = match cfg.common.max_episodes {
        0 => cfg.common.total_timesteps,
        episodes => episodes,
    };
    let mut watch = Watch {
        cfg,
        run,
        disc: &disc,
        log: open_log(
            cfg,
            run,
            MetricsCsv::create(&run.metrics_csv())?,
            Vec::new(),
            None,
            0,
        )?,
        progress: Progress::new(verbosity, total, 0),
        started: Instant::now(),
        best: None,
        interrupted: false,
        eval_env: None,
    };
    let result = learn(cfg, &mut |end, table| watch.episode_ended(end, table))?;
    watch.finish(result)
}

/// What the run does at each episode's end and after the last: the log,
/// the progress line, the evaluations and the best table so far.
struct Watch<'a> {
    cfg: &'a Config,
    run: &'a RunDir,
    disc: &'a Discretizer,
    log: EpisodeLog,
    progress: Progress,
    started: Instant,
    /// The best table of the evaluations during training, with what selected it.
    best: Option<(Selection, QTable)>,
    interrupted: bool,
    /// The env the evaluations during training step, built at the first.
    eval_env: Option<EvalEnv>,
}

impl Watch<'_> {
    fn episode_ended(&mut self, end: &EpisodeEnd, table: &QTable) -> Result<Flow> {
        let (cfg, run) = (self.cfg, self.run);
        let wall = self.started.elapsed().as_secs_f64();
        if let Some(message) =
            self.log
                .record(end.step, end.episodic_return, end.length, end.epsilon, wall)?
        {
            self.progress.note(&message);
        }
        // Episodes end between steps: a cadence of n steps is due at the
        // end of the episode that crossed a multiple of n.
        let due = |every: u64| every > 0 && end.step / every != (end.step - end.length) / every;
        if due(cfg.log.log_frequency) {
            self.log
                .scalar("charts/SPS", end.step as f64 / wall.max(1e-9), end.step)?;
        }
        if due(cfg.log.checkpoint_frequency) {
            table.save(&run.latest())?;
            write_plot(cfg, run, &self.log.returns)?;
        }
        let reached_stop = due(cfg.eval.eval_frequency) && self.evaluate(end.step, table)?;
        let done = if cfg.common.max_episodes > 0 {
            end.episode
        } else {
            end.step
        };
        let (log, epsilon) = (&self.log, end.epsilon);
        self.progress.update(done, || {
            status_line(log, epsilon, end.step as f64 / wall.max(1e-9), "")
        });
        if interrupt::requested() {
            self.interrupted = true;
            return Ok(Flow::Stop);
        }
        let solved = cfg.common.early_stop && self.log.solved_at.is_some();
        Ok(if reached_stop || solved {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }

    /// A greedy evaluation during training: logged, the table kept as
    /// `best` when it beats every earlier one; true when it reached `eval_stop_at`.
    fn evaluate(&mut self, step: u64, table: &QTable) -> Result<bool> {
        let cfg = self.cfg;
        let eval_env = EvalEnv::in_slot(&mut self.eval_env, cfg, 0)?;
        let disc = self.disc;
        let returns = eval_env.returns(
            &|obs: &[f32]| table.greedy(disc.index(obs)),
            cfg.eval.eval_during_episodes,
        )?;
        if interrupt::requested() {
            return Ok(false);
        }
        let score = mean_std(&returns).0;
        self.log.scalar("eval/episodic_return", score, step)?;
        if self.best.as_ref().is_none_or(|(b, _)| score > b.mean) {
            self.progress.note(&format!(
                "eval at step {step}: greedy mean {score:.1} (new best, kept)"
            ));
            table.save(&self.run.best())?;
            let selection = Selection {
                step: Some(step),
                mean: score,
                episodes: cfg.eval.eval_during_episodes,
            };
            self.best = Some((selection, table.clone()));
        }
        Ok(score >= cfg.eval.eval_stop_at)
    }

    /// Saves the final table (and the best, if no evaluation kept one),
    /// scores the final and the best table on fresh episodes, and says
    /// what the run did.
    fn finish(mut self, result: TabularRun) -> Result<Outcome> {
        let (cfg, run, disc) = (self.cfg, self.run, self.disc);
        self.progress.finish();
        result.table.save(&run.latest())?;
        if self.best.is_none() {
            result.table.save(&run.best())?;
        }
        write_plot(cfg, run, &self.log.returns)?;
        let scores = match self.interrupted {
            true => None,
            false => {
                let final_table = &result.table;
                let best_policy = |obs: &[f32]| match &self.best {
                    Some((_, table)) => table.greedy(disc.index(obs)),
                    None => final_table.greedy(disc.index(obs)),
                };
                let best = self
                    .best
                    .as_ref()
                    .map(|(selection, _)| (&best_policy as &dyn Fn(&[f32]) -> usize, *selection));
                super::final_evaluation(
                    cfg,
                    &|obs: &[f32]| final_table.greedy(disc.index(obs)),
                    best,
                    result.steps,
                )?
            }
        };
        if let Some((returns, _)) = &scores {
            self.log
                .scalar("eval/episodic_return", mean_std(returns).0, result.steps)?;
        }
        self.log.flush()?;
        let interrupted = scores.is_none();
        let (eval_returns, best) = scores.unwrap_or_default();
        Ok(Outcome {
            steps: result.steps,
            episodes: self.log.episodes(),
            wall_seconds: self.started.elapsed().as_secs_f64(),
            solved_at_episode: self.log.solved_at,
            eval_returns,
            best,
            eval_seed: cfg.common.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET),
            kept: "table",
            frames: None,
            episode_returns: self.log.returns,
            interrupted,
            last_td_loss: None,
            update: None,
        })
    }
}

/// One finished episode, as the training loop sees it.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeEnd {
    /// 1-based episode number.
    pub episode: u64,
    pub step: u64,
    /// Unshaped return.
    pub episodic_return: f64,
    pub length: u64,
    pub epsilon: f64,
}

/// What the per-episode callback tells the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// A finished tabular run.
pub struct TabularRun {
    pub table: QTable,
    pub steps: u64,
    /// Unshaped episode returns.
    pub returns: Vec<f64>,
}

/// Learns a table as `cfg` says (`cfg.common.algo` is Q-learning or SARSA), calling
/// `on_episode` after every episode; stops at `total_timesteps`,
/// `max_episodes`, or when `on_episode` says so.
pub fn learn(
    cfg: &Config,
    on_episode: &mut dyn FnMut(&EpisodeEnd, &QTable) -> Result<Flow>,
) -> Result<TabularRun> {
    let mut learner = Learner::new(cfg)?;
    let max_episodes = match cfg.common.max_episodes {
        0 => u64::MAX,
        n => n,
    };
    let mut returns = Vec::new();
    while learner.step < cfg.common.total_timesteps && (returns.len() as u64) < max_episodes {
        let episodes = returns.len() as u64;
        let (total, length) = learner.episode(episodes)?;
        returns.push(total);
        let end = EpisodeEnd {
            episode: returns.len() as u64,
            step: learner.step,
            episodic_return: total,
            length,
            // ε of the episode's last action.
            epsilon: schedule::epsilon(cfg, learner.step, episodes),
        };
        if on_episode(&end, &learner.table)? == Flow::Stop {
            break;
        }
    }
    Ok(TabularRun {
        table: learner.table,
        steps: learner.step,
        returns,
    })
}

/// The table, the env and the exploration stream of one tabular run.
struct Learner<'a> {
    cfg: &'a Config,
    disc: Discretizer,
    env: Box<dyn Env>,
    shaper: crate::shaping::Shaper,
    rng: StdRng,
    table: QTable,
    /// Env steps taken so far.
    step: u64,
}

impl<'a> Learner<'a> {
    fn new(cfg: &'a Config) -> Result<Self> {
        let disc = cfg.discretizer()?;
        let env = envs::make(cfg.common.env, cfg.common.seed, cfg.pixel_settings())?;
        let table = QTable::new(disc.n_states(), env.n_actions(), cfg.tabular.q_init);
        Ok(Self {
            cfg,
            disc,
            env,
            shaper: cfg.shaper(),
            rng: StdRng::seed_from_u64(cfg.common.seed),
            table,
            step: 0,
        })
    }

    /// ε-greedy in state `s` with ε of the step the action is taken at,
    /// `taken` + 1 (the linear schedule moves within an episode, as DQN's does).
    fn act(&mut self, s: usize, taken: u64, episodes: u64) -> usize {
        if self.rng.random::<f64>() < schedule::epsilon(self.cfg, taken + 1, episodes) {
            self.rng.random_range(0..self.table.n_actions)
        } else {
            self.table.greedy(s)
        }
    }

    /// The internal state, which the potential reads (kept only when shaping).
    fn internal(&self) -> Vec<f64> {
        match self.shaper.potential {
            crate::shaping::Potential::None => Vec::new(),
            _ => self.env.state(),
        }
    }

    /// One episode, learning from each step; its unshaped return and length.
    fn episode(&mut self, episodes: u64) -> Result<(f64, u64)> {
        let (alpha, gamma) = (self.cfg.common.learning_rate, self.cfg.common.gamma);
        let sarsa = self.cfg.common.algo == Algo::Sarsa;
        let n_actions = self.table.n_actions;
        let mut s = self.disc.index(&self.env.reset()?);
        let mut obs_state = self.internal();
        let mut a = self.act(s, self.step, episodes);
        let (mut total, mut length) = (0.0, 0u64);
        loop {
            let result = self.env.step(a)?;
            self.step += 1;
            length += 1;
            total += result.reward;
            let s2 = self.disc.index(&result.obs);
            let next_state = self.internal();
            let reward = result.reward + self.shaper.bonus(&obs_state, &next_state, result.terminated);
            // SARSA's target is Q(s′, a′), so it picks a′ before updating;
            // Q-learning picks its next action after the update, from the
            // table as it is then (it matters when s′ is in the same bin as s).
            let sarsa_next = sarsa.then(|| self.act(s2, self.step, episodes));
            let bootstrap = tabular::bootstrap(&self.table, s2, result.terminated, sarsa_next);
            tabular::td_update(
                &mut self.table.values[s * n_actions + a],
                alpha,
                reward,
                gamma,
                bootstrap,
            );
            if result.done() || self.step >= self.cfg.common.total_timesteps {
                return Ok((total, length));
            }
            a = match sarsa_next {
                Some(next) => next,
                None => self.act(s2, self.step, episodes),
            };
            (s, obs_state) = (s2, next_state);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mountaincar(overrides: &[&str]) -> Config {
        let mut o = vec![
            "env=mountaincar",
            "algo=qlearning",
            "bins=[20, 20]",
            "learning_rate=0.1",
            "gamma=0.99",
            "total_timesteps=100000000",
            "epsilon_schedule=linear",
            "start_e=0.1",
            "end_e=0.0",
            "exploration_fraction=0.5",
        ];
        o.extend_from_slice(overrides);
        let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
        // Every other key at its default (an empty file).
        crate::config::load_or(None, "", &o).expect("config")
    }

    #[test]
    fn the_same_seed_learns_the_same_table() {
        let cfg = mountaincar(&["max_episodes=50"]);
        let mut go = |_: &EpisodeEnd, _: &QTable| Ok(Flow::Continue);
        let a = learn(&cfg, &mut go).expect("runs");
        let b = learn(&cfg, &mut go).expect("runs");
        assert_eq!(a.returns, b.returns);
        assert_eq!(a.table, b.table);
        assert_eq!(a.returns.len(), 50);
    }

    #[test]
    fn sarsa_and_shaping_run_and_report_unshaped_returns() {
        let cfg = mountaincar(&[
            "algo=sarsa",
            "max_episodes=20",
            "shaping=energy",
            "shaping_scale=100",
        ]);
        let mut go = |_: &EpisodeEnd, _: &QTable| Ok(Flow::Continue);
        let run = learn(&cfg, &mut go).expect("runs");
        // Every reported return is a whole number of −1 steps in [−200, −1].
        assert!(
            run.returns
                .iter()
                .all(|&r| (-200.0..=-1.0).contains(&r) && r.fract() == 0.0)
        );
    }

    #[test]
    fn q_learning_acts_on_the_row_it_just_updated() {
        // One bin: every state is the same row. Greedy from a zero table,
        // each −1 update makes the action just taken the worst, so the
        // next greedy pick, made after the update, is another action: three
        // steps try all three. (Picking a′ before the update repeats action 0.)
        let cfg = mountaincar(&["bins=[1, 1]", "start_e=0", "end_e=0", "total_timesteps=3"]);
        let mut go = |_: &EpisodeEnd, _: &QTable| Ok(Flow::Continue);
        let run = learn(&cfg, &mut go).expect("runs");
        assert!(
            run.table.values.iter().all(|&q| q < 0.0),
            "{:?}",
            run.table.values
        );
    }

    #[test]
    fn the_linear_epsilon_moves_within_an_episode() {
        // ε from 1 to 0 over 400 steps: MountainCar's first episode (200
        // steps, never at the flag this early) ends with ε at 0.5, not at
        // the 1.0 it started with.
        let cfg = mountaincar(&[
            "total_timesteps=400",
            "exploration_fraction=1",
            "start_e=1",
            "end_e=0",
        ]);
        let mut ends = Vec::new();
        let mut record = |end: &EpisodeEnd, _: &QTable| {
            ends.push((end.length, end.epsilon));
            Ok(Flow::Continue)
        };
        learn(&cfg, &mut record).expect("runs");
        assert_eq!(ends.first().copied(), Some((200, 0.5)), "{ends:?}");
    }
}
