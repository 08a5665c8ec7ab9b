//! The training loop for DQN and Double DQN, top to bottom as in CleanRL's
//! `dqn.py`: act ε-greedily, store the transition, learn every
//! `train_frequency` steps, sync the target every `target_network_frequency`
//! steps, and evaluate greedily now and then, keeping the best weights.
//!
//! Seeding: the env's resets use `seed`, exploration and replay sampling
//! share one generator seeded from `seed`, and `tch::manual_seed(seed)`
//! fixes the network's initialisation (see `model::seeded`), so a seed and config give the same
//! returns on the same machine.

use std::collections::VecDeque;
use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::agent::DqnAgent;
use crate::checkpoint;
use crate::config::Config;
use crate::env::{self, Env};
use crate::error::Result;
use crate::eval;
use crate::metrics::{EpisodeRow, MetricsCsv};
use crate::model::{self, QNetwork};
use crate::replay::ReplayBuffer;
use crate::run_dir::RunDir;
use crate::schedule;

/// Seed offsets so that training, evaluation during training and the final
/// evaluation each see their own start states.
const EVAL_SEED_OFFSET: u64 = 1_000_003;
const FINAL_EVAL_SEED_OFFSET: u64 = 2_000_003;

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub steps: u64,
    pub episodes: u64,
    pub wall_seconds: f64,
    /// The episode at which the rolling mean first reached the threshold.
    pub solved_at_episode: Option<u64>,
    /// Returns of the final greedy evaluation of the kept weights.
    pub eval_returns: Vec<f64>,
    /// Which weights were evaluated: `best` or `latest`.
    pub evaluated: &'static str,
    /// Training episode returns, in order.
    pub episode_returns: Vec<f64>,
}

/// How chatty the loop is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verbosity {
    Quiet,
    /// A progress line on stderr every few seconds.
    Progress,
}

/// Trains an agent as `cfg` says, writing into `run`.
pub fn train(cfg: &Config, run: &RunDir, verbosity: Verbosity) -> Result<Outcome> {
    let started = Instant::now();
    tch::set_num_threads(cfg.torch_threads);
    let mut env = env::make(&cfg.env, cfg.seed)?;
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let (obs_dim, n_actions) = (env.observation_dim(), env.n_actions());

    let mut agent = model::seeded(cfg.seed, || DqnAgent::new(cfg, obs_dim, n_actions))?;
    let mut best = QNetwork::new(obs_dim, &cfg.hidden, n_actions);
    let mut buffer = ReplayBuffer::new(cfg.buffer_size, obs_dim);
    let mut best_score = f64::NEG_INFINITY;
    let mut metrics = MetricsCsv::create(&run.metrics_csv())?;

    let mut window: VecDeque<f64> = VecDeque::with_capacity(cfg.solved_window);
    let mut episode_returns = Vec::new();
    let mut solved_at_episode = None;
    let (mut episode_return, mut episode_length) = (0.0, 0u64);
    let mut last_progress = Instant::now();
    let mut obs = env.reset();
    let mut global_step = 0;

    while global_step < cfg.total_timesteps {
        global_step += 1;
        let episodes = episode_returns.len() as u64;
        let epsilon = schedule::epsilon(cfg, global_step, episodes);
        let action = if rng.random::<f64>() < epsilon {
            rng.random_range(0..n_actions)
        } else {
            agent.online.greedy_action(&obs)
        };

        let step = env.step(action);
        buffer.push(&obs, action, step.reward, &step.obs, step.terminated);
        episode_return += step.reward;
        episode_length += 1;

        if step.done() {
            if window.len() == cfg.solved_window {
                window.pop_front();
            }
            window.push_back(episode_return);
            let rolling_mean = window.iter().sum::<f64>() / window.len() as f64;
            episode_returns.push(episode_return);
            metrics.write(&EpisodeRow {
                episode: episode_returns.len() as u64,
                step: global_step,
                episodic_return: episode_return,
                length: episode_length,
                epsilon,
                rolling_mean,
                wall_seconds: started.elapsed().as_secs_f64(),
            })?;
            if solved_at_episode.is_none()
                && window.len() == cfg.solved_window
                && rolling_mean >= cfg.solved_threshold
            {
                solved_at_episode = Some(episode_returns.len() as u64);
                if verbosity == Verbosity::Progress {
                    eprintln!(
                        "solved: mean return {rolling_mean:.1} over the last {} episodes ≥ {} at episode {} (step {global_step})",
                        cfg.solved_window,
                        cfg.solved_threshold,
                        episode_returns.len()
                    );
                }
            }
            episode_return = 0.0;
            episode_length = 0;
            obs = env.reset();
        } else {
            obs = step.obs;
        }

        if global_step > cfg.learning_starts {
            if global_step % cfg.train_frequency == 0 {
                for _ in 0..cfg.gradient_steps {
                    let batch = buffer.sample(cfg.batch_size, &mut rng);
                    agent.update(&batch);
                }
            }
            if global_step % cfg.target_network_frequency == 0 {
                agent.sync_target(cfg.tau);
            }
        }

        let last_step = global_step == cfg.total_timesteps || (cfg.early_stop && solved_at_episode.is_some());
        if cfg.eval_frequency > 0 && (global_step % cfg.eval_frequency == 0 || last_step) {
            let score = greedy_mean(cfg, &agent.online, EVAL_SEED_OFFSET, cfg.eval_during_episodes)?;
            if score > best_score {
                if verbosity == Verbosity::Progress {
                    eprintln!("eval at step {global_step}: greedy mean {score:.1} (new best, kept)");
                }
                best_score = score;
                best.vs.copy(&agent.online.vs)?;
                checkpoint::save(&best.vs, &run.best())?;
            }
        }

        if verbosity == Verbosity::Progress && last_progress.elapsed().as_secs_f64() >= 2.0 {
            last_progress = Instant::now();
            let mean = window.iter().sum::<f64>() / window.len().max(1) as f64;
            let sps = global_step as f64 / started.elapsed().as_secs_f64();
            eprintln!(
                "step {global_step}/{}  episode {}  mean return ({}) {mean:.1}  ε {epsilon:.3}  best greedy {}  {sps:.0} SPS",
                cfg.total_timesteps,
                episode_returns.len(),
                window.len(),
                if best_score.is_finite() {
                    format!("{best_score:.1}")
                } else {
                    "-".into()
                },
            );
        }
        if last_step {
            break;
        }
    }

    checkpoint::save(&agent.online.vs, &run.latest())?;
    let (kept, evaluated) = if best_score.is_finite() {
        (&best, "best")
    } else {
        checkpoint::save(&agent.online.vs, &run.best())?;
        (&agent.online, "latest")
    };
    let eval_returns = greedy_returns(cfg, kept, FINAL_EVAL_SEED_OFFSET, cfg.eval_episodes)?;
    Ok(Outcome {
        steps: global_step,
        episodes: episode_returns.len() as u64,
        wall_seconds: started.elapsed().as_secs_f64(),
        solved_at_episode,
        eval_returns,
        evaluated,
        episode_returns,
    })
}

fn greedy_returns(cfg: &Config, net: &QNetwork, seed_offset: u64, episodes: usize) -> Result<Vec<f64>> {
    let mut env: Box<dyn Env> = env::make(&cfg.env, cfg.seed.wrapping_add(seed_offset))?;
    let policy = |obs: &[f32]| net.greedy_action(obs);
    Ok(eval::episode_returns(
        env.as_mut(),
        &policy,
        episodes,
        cfg.eval_max_steps,
    ))
}

fn greedy_mean(cfg: &Config, net: &QNetwork, seed_offset: u64, episodes: usize) -> Result<f64> {
    Ok(eval::mean_std(&greedy_returns(cfg, net, seed_offset, episodes)?).0)
}
