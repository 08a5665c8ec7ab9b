//! The training loop for DQN and Double DQN, top to bottom as in CleanRL's
//! `dqn.py`: act ε-greedily, store the transition, learn every
//! `train_frequency` steps, sync the target every `target_network_frequency`
//! steps, evaluate greedily now and then keeping the best weights, and log
//! every episode to `metrics.csv` and TensorBoard.
//!
//! Seeding: the env's resets use `seed`, exploration and replay sampling
//! share one generator seeded from `seed`, and the network's initialisation
//! draws from its own generator seeded from `seed` (`model::InitRng`, never
//! libtorch's process-wide one), so a seed and config give the same returns
//! on the same machine, whatever else runs beside it.
//!
//! Interruption: Ctrl-C stops the loop at the next step; the weights, the
//! optimiser state and the counters go to `checkpoints/resume.safetensors`
//! (also every `checkpoint_frequency` steps), and `--resume` continues from
//! there with an empty replay buffer and a fresh episode.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tch::Tensor;

use crate::agent::DqnAgent;
use crate::agent::tabular::{self, EpisodeEnd, Flow, QTable};
use crate::checkpoint;
use crate::config::Config;
use crate::env::{self, Env};
use crate::error::{Error, Result};
use crate::eval;
use crate::interrupt;
use crate::metrics::episodes::EpisodeLog;
use crate::metrics::plot;
use crate::metrics::progress::{Progress, Verbosity};
use crate::metrics::{EventWriter, MetricsCsv};
use crate::model::{Architecture, InitRng, QNetwork};
use crate::replay::{FrameReplay, Replay, ReplayBuffer};
use crate::run_dir::RunDir;
use crate::schedule;

/// Seed offsets so that training, evaluation during training and the final
/// evaluation each see their own start states.
const EVAL_SEED_OFFSET: u64 = 1_000_003;
pub const FINAL_EVAL_SEED_OFFSET: u64 = 2_000_003;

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
    /// Which weights were evaluated: `best` or `latest`.
    pub evaluated: &'static str,
    /// Training episode returns, in order, across resumes.
    pub episode_returns: Vec<f64>,
    /// Ctrl-C stopped the run before `total_timesteps`.
    pub interrupted: bool,
    /// The TD loss at the last `log_frequency` step with a gradient step
    /// (None for tabular runs and runs that never learnt).
    pub last_td_loss: Option<f64>,
}

/// The loop's counters, saved with the weights so that a resumed run
/// continues the same step and episode numbering.
#[derive(Debug, Clone, Default, PartialEq)]
struct Counters {
    global_step: u64,
    episodes: u64,
    solved_at_episode: Option<u64>,
    best_score: Option<f64>,
    wall_seconds: f64,
    /// Returns of the episodes in the solved window, oldest first.
    window: Vec<f64>,
}

impl Counters {
    /// Takes the episode counts, window and solved episode from the log.
    fn sync(&mut self, log: &EpisodeLog, wall_seconds: f64) {
        self.episodes = log.episodes();
        self.solved_at_episode = log.solved_at;
        self.wall_seconds = wall_seconds;
        let n = log.window_filled();
        self.window = log.returns[log.returns.len() - n..].to_vec();
    }

    fn to_named(&self) -> Vec<(String, Tensor)> {
        let ints = [
            self.global_step as i64,
            self.episodes as i64,
            self.solved_at_episode.map_or(-1, |e| e as i64),
        ];
        let floats = [self.best_score.unwrap_or(f64::NAN), self.wall_seconds];
        vec![
            ("loop.counters".into(), Tensor::from_slice(&ints)),
            ("loop.floats".into(), Tensor::from_slice(&floats)),
            ("loop.window".into(), Tensor::from_slice(&self.window)),
        ]
    }

    fn from_named(named: &std::collections::HashMap<String, Tensor>) -> std::result::Result<Self, String> {
        let get = |k: &str| named.get(k).ok_or_else(|| format!("missing '{k}'"));
        let ints = Vec::<i64>::try_from(get("loop.counters")?).map_err(|e| e.to_string())?;
        let floats = Vec::<f64>::try_from(get("loop.floats")?).map_err(|e| e.to_string())?;
        let window = Vec::<f64>::try_from(get("loop.window")?).map_err(|e| e.to_string())?;
        if ints.len() != 3 || floats.len() != 2 || ints.iter().take(2).any(|&v| v < 0) {
            return Err("'loop.counters' or 'loop.floats' has the wrong length or a negative count".into());
        }
        Ok(Self {
            global_step: ints[0] as u64,
            episodes: ints[1] as u64,
            solved_at_episode: (ints[2] >= 0).then_some(ints[2] as u64),
            best_score: (!floats[0].is_nan()).then_some(floats[0]),
            wall_seconds: floats[1],
            window,
        })
    }
}

/// Trains an agent as `cfg` says, writing into `run`. With `resume`, the
/// run folder's saved state is loaded first and training continues from it.
pub fn train(cfg: &Config, run: &RunDir, verbosity: Verbosity, resume: bool) -> Result<Outcome> {
    if cfg.algo.is_tabular() {
        if resume {
            return Err(Error::Input(format!(
                "--resume continues dqn and ddqn runs; {} runs train in seconds and restart instead",
                cfg.algo
            )));
        }
        return train_tabular(cfg, run, verbosity);
    }
    let started = Instant::now();
    crate::float_mode::flush_denormals();
    tch::set_num_threads(cfg.torch_threads);
    let device = cfg
        .device
        .resolve()
        .map_err(|m| Error::Input(format!("config: {m}")))?;
    let mut env = env::from_config(cfg, cfg.seed)?;
    let (obs_dim, n_actions) = (env.observation_dim(), env.n_actions());
    let mut init = InitRng::new(cfg.seed);
    let mut agent = DqnAgent::new(cfg, obs_dim, n_actions, device, &mut init)?;
    let mut best = QNetwork::build(
        &Architecture::from_config(cfg, obs_dim),
        n_actions,
        device,
        &mut init,
    )?;
    let mut buffer = if env::pixels::is_pixel_env(&cfg.env) {
        let frame = cfg.frame_size * cfg.frame_size;
        Replay::Frames(FrameReplay::new(cfg.buffer_size, cfg.frame_stack, frame))
    } else {
        Replay::Vectors(ReplayBuffer::new(cfg.buffer_size, obs_dim))
    };

    let mut counters = Counters::default();
    let mut episode_returns = Vec::new();
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let metrics;
    if resume {
        let state = checkpoint::load_named(&run.resume_state())?;
        let bad = |m: String| Error::Input(format!("checkpoint {}: {m}", run.resume_state().display()));
        agent.load_training_state(&state).map_err(bad)?;
        counters = Counters::from_named(&state).map_err(bad)?;
        if counters.best_score.is_some() {
            checkpoint::load(&mut best.vs, &run.best())?;
        }
        episode_returns = MetricsCsv::returns(&run.metrics_csv(), counters.episodes)?;
        metrics = MetricsCsv::rewrite(&run.metrics_csv(), counters.episodes)?;
        // A new stream of randomness: the interrupted run's generator state is not saved.
        rng = StdRng::seed_from_u64(cfg.seed ^ counters.global_step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        env = env::from_config(cfg, cfg.seed.wrapping_add(counters.global_step))?;
    } else {
        metrics = MetricsCsv::create(&run.metrics_csv())?;
    }
    let mut log = open_log(
        cfg,
        run,
        metrics,
        episode_returns,
        counters.solved_at_episode,
        counters.global_step,
    )?;
    let wall_before = counters.wall_seconds;
    let wall = |started: &Instant| wall_before + started.elapsed().as_secs_f64();
    let start_step = counters.global_step;
    let mut progress = Progress::new(verbosity, cfg.total_timesteps, start_step);
    let (mut episode_return, mut episode_length) = (0.0, 0u64);
    let mut collected = 0u64; // transitions in the buffer since this process started
    let mut obs = env.reset();
    let mut interrupted = false;
    let mut last_td_loss = None;

    while counters.global_step < cfg.total_timesteps {
        if interrupt::requested() {
            interrupted = true;
            break;
        }
        counters.global_step += 1;
        let global_step = counters.global_step;
        let epsilon = schedule::epsilon(cfg, global_step, log.episodes());
        let action = if rng.random::<f64>() < epsilon {
            rng.random_range(0..n_actions)
        } else {
            agent.online.greedy_action(&obs)
        };

        let step = env.step(action);
        buffer.push(&obs, action, step.reward, &step.obs, step.terminated, step.done());
        collected += 1;
        episode_return += step.reward;
        episode_length += 1;

        if step.done() {
            let wall_now = wall(&started);
            if let Some(message) =
                log.record(global_step, episode_return, episode_length, epsilon, wall_now)?
            {
                progress.note(&message);
            }
            episode_return = 0.0;
            episode_length = 0;
            obs = env.reset();
        } else {
            obs = step.obs;
        }

        if collected > cfg.learning_starts {
            if global_step % cfg.train_frequency == 0 {
                for _ in 0..cfg.gradient_steps {
                    let batch = buffer.sample(cfg.batch_size, &mut rng);
                    let stats = agent.update(&batch);
                    if global_step % cfg.log_frequency == 0 {
                        let td_loss = stats.td_loss();
                        last_td_loss = Some(td_loss);
                        if log.events.is_some() {
                            log.scalar("losses/td_loss", td_loss, global_step)?;
                            log.scalar("losses/q_values", stats.q_mean(), global_step)?;
                            let sps = (global_step - start_step) as f64 / started.elapsed().as_secs_f64();
                            log.scalar("charts/SPS", sps, global_step)?;
                        }
                    }
                }
            }
            if global_step % cfg.target_network_frequency == 0 {
                agent.sync_target(cfg.tau);
            }
        }

        let mut last_step = global_step == cfg.total_timesteps || (cfg.early_stop && log.solved_at.is_some());
        if cfg.eval_frequency > 0 && (global_step % cfg.eval_frequency == 0 || last_step) {
            let score = eval::mean_std(&greedy_returns(
                cfg,
                &agent.online,
                EVAL_SEED_OFFSET,
                cfg.eval_during_episodes,
            )?)
            .0;
            log.scalar("eval/episodic_return", score, global_step)?;
            if counters.best_score.is_none_or(|b| score > b) {
                progress.note(&format!(
                    "eval at step {global_step}: greedy mean {score:.1} (new best, kept)"
                ));
                counters.best_score = Some(score);
                best.vs.copy(&agent.online.vs)?;
                checkpoint::save(&best.vs, &run.best())?;
            }
            if score >= cfg.eval_stop_at {
                progress.note(&format!(
                    "eval at step {global_step}: greedy mean {score:.1} ≥ eval_stop_at {}, stopping",
                    cfg.eval_stop_at
                ));
                last_step = true;
            }
        }
        if global_step % cfg.checkpoint_frequency == 0 {
            counters.sync(&log, wall(&started));
            save_state(cfg, run, &agent, &counters, &log.returns)?;
        }

        progress.update(global_step, || {
            let sps = (global_step - start_step) as f64 / started.elapsed().as_secs_f64();
            let best = counters.best_score.map_or("-".to_string(), |b| format!("{b:.1}"));
            status_line(&log, epsilon, sps, &format!("  best greedy {best}"))
        });
        if last_step {
            break;
        }
    }
    progress.finish();

    counters.sync(&log, wall(&started));
    save_state(cfg, run, &agent, &counters, &log.returns)?;
    let (kept, evaluated) = if counters.best_score.is_some() {
        (&best, "best")
    } else {
        checkpoint::save(&agent.online.vs, &run.best())?;
        (&agent.online, "latest")
    };
    let eval_returns = if interrupted {
        Vec::new()
    } else {
        let returns = greedy_returns(cfg, kept, FINAL_EVAL_SEED_OFFSET, cfg.eval_episodes)?;
        log.scalar(
            "eval/episodic_return",
            eval::mean_std(&returns).0,
            counters.global_step,
        )?;
        returns
    };
    log.flush()?;
    Ok(Outcome {
        steps: counters.global_step,
        episodes: log.episodes(),
        wall_seconds: counters.wall_seconds,
        solved_at_episode: log.solved_at,
        eval_returns,
        evaluated,
        episode_returns: log.returns,
        interrupted,
        last_td_loss,
    })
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
    let mut events = if cfg.tensorboard {
        Some(EventWriter::create(&run.root)?)
    } else {
        None
    };
    if let Some(tb) = events.as_mut() {
        tb.text("hyperparameters", &hyperparameter_table(cfg), step)?;
        tb.flush()?;
    }
    Ok(EpisodeLog::new(
        cfg.solved_window,
        cfg.solved_threshold,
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

/// Q-learning or SARSA over a table, with the same run folder as DQN: the
/// table goes to `checkpoints/{latest,best}.safetensors` (best = the final
/// table), episodes to metrics.csv and TensorBoard, rewards.png at the end.
fn train_tabular(cfg: &Config, run: &RunDir, verbosity: Verbosity) -> Result<Outcome> {
    let started = Instant::now();
    let disc = cfg
        .discretizer()
        .map_err(|m| Error::Input(format!("config: {m}")))?;
    let mut log = open_log(
        cfg,
        run,
        MetricsCsv::create(&run.metrics_csv())?,
        Vec::new(),
        None,
        0,
    )?;
    let by_episodes = cfg.max_episodes > 0;
    let total = if by_episodes {
        cfg.max_episodes
    } else {
        cfg.total_timesteps
    };
    let mut progress = Progress::new(verbosity, total, 0);
    let mut interrupted = false;
    let mut on_episode = |end: &EpisodeEnd, table: &QTable| -> Result<Flow> {
        let wall = started.elapsed().as_secs_f64();
        if let Some(message) = log.record(end.step, end.episodic_return, end.length, end.epsilon, wall)? {
            progress.note(&message);
        }
        if end.episode.is_multiple_of(100) {
            log.scalar("charts/SPS", end.step as f64 / wall.max(1e-9), end.step)?;
        }
        if end.step / cfg.checkpoint_frequency != (end.step - end.length) / cfg.checkpoint_frequency {
            table.save(&run.latest())?;
            write_plot(cfg, run, &log.returns)?;
        }
        progress.update(if by_episodes { end.episode } else { end.step }, || {
            status_line(&log, end.epsilon, end.step as f64 / wall.max(1e-9), "")
        });
        if interrupt::requested() {
            interrupted = true;
            return Ok(Flow::Stop);
        }
        Ok(if cfg.early_stop && log.solved_at.is_some() {
            Flow::Stop
        } else {
            Flow::Continue
        })
    };
    let result = tabular::train(cfg, &mut on_episode)?;
    progress.finish();
    result.table.save(&run.latest())?;
    result.table.save(&run.best())?;
    write_plot(cfg, run, &log.returns)?;
    let eval_returns = if interrupted {
        Vec::new()
    } else {
        let mut env = env::make(&cfg.env, cfg.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET))?;
        let returns = tabular::greedy_returns(
            &result.table,
            &disc,
            env.as_mut(),
            cfg.eval_episodes,
            cfg.eval_max_steps,
        );
        log.scalar("eval/episodic_return", eval::mean_std(&returns).0, result.steps)?;
        returns
    };
    log.flush()?;
    Ok(Outcome {
        steps: result.steps,
        episodes: log.episodes(),
        wall_seconds: started.elapsed().as_secs_f64(),
        solved_at_episode: log.solved_at,
        eval_returns,
        evaluated: "best",
        episode_returns: log.returns,
        interrupted,
        last_td_loss: None,
    })
}

/// Writes `latest.safetensors`, `resume.safetensors` and `rewards.png`.
fn save_state(
    cfg: &Config,
    run: &RunDir,
    agent: &DqnAgent,
    counters: &Counters,
    returns: &[f64],
) -> Result<()> {
    checkpoint::save(&agent.online.vs, &run.latest())?;
    let mut state = agent.training_state();
    state.extend(counters.to_named());
    checkpoint::save_named(&state, &run.resume_state())?;
    write_plot(cfg, run, returns)
}

/// `rewards.png`: the returns so far, titled with env, algo and seed.
fn write_plot(cfg: &Config, run: &RunDir, returns: &[f64]) -> Result<()> {
    let title = format!("{} {} seed {}", cfg.env, cfg.algo, cfg.seed);
    plot::write_rewards_png(
        &run.rewards_png(),
        &title,
        returns,
        cfg.solved_window,
        cfg.solved_threshold,
    )
}

fn greedy_returns(cfg: &Config, net: &QNetwork, seed_offset: u64, episodes: usize) -> Result<Vec<f64>> {
    let mut env: Box<dyn Env> = env::from_config(cfg, cfg.seed.wrapping_add(seed_offset))?;
    let policy = |obs: &[f32]| net.greedy_action(obs);
    Ok(eval::episode_returns(
        env.as_mut(),
        &policy,
        episodes,
        cfg.eval_max_steps,
    ))
}

/// The resolved config as a Markdown table, for TensorBoard's Text tab
/// (CleanRL logs its hyperparameters the same way).
fn hyperparameter_table(cfg: &Config) -> String {
    let mut out = String::from("|param|value|\n|-|-|\n");
    if let Ok(table) = toml::Table::try_from(cfg) {
        for (key, value) in table {
            out.push_str(&format!("|{key}|{value}|\n"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_round_trip_through_named_tensors() {
        let c = Counters {
            global_step: 1234,
            episodes: 56,
            solved_at_episode: Some(40),
            best_score: Some(321.5),
            wall_seconds: 9.25,
            window: vec![10.0, 20.0],
        };
        let named = c.to_named().into_iter().collect();
        assert_eq!(Counters::from_named(&named), Ok(c));
        let none = Counters::default();
        let named = none.to_named().into_iter().collect();
        assert_eq!(Counters::from_named(&named), Ok(none));
    }
}
