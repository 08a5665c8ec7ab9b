//! Q-learning or SARSA over a table, with the same run folder as DQN: the
//! table goes to `checkpoints/{latest,best}.safetensors` (best = the final
//! table), episodes to metrics.csv and TensorBoard, rewards.png at the end.

use std::time::Instant;

use super::{Outcome, open_log, status_line, write_plot};
use crate::agent::tabular::{self, EpisodeEnd, Flow, QTable};
use crate::config::Config;
use crate::env;
use crate::error::{Error, Result};
use crate::greedy::{self, FINAL_EVAL_SEED_OFFSET};
use crate::interrupt;
use crate::metrics::MetricsCsv;
use crate::metrics::progress::{Progress, Verbosity};
use crate::run_dir::RunDir;

/// Trains the table `cfg` describes into `run`.
pub fn train(cfg: &Config, run: &RunDir, verbosity: Verbosity) -> Result<Outcome> {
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
        let mut env = env::make(
            cfg.env,
            cfg.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET),
            cfg.pixel_settings(),
        );
        let returns = tabular::greedy_returns(
            &result.table,
            &disc,
            env.as_mut(),
            cfg.eval_episodes,
            cfg.eval_max_steps,
        );
        log.scalar("eval/episodic_return", greedy::mean_std(&returns).0, result.steps)?;
        returns
    };
    log.flush()?;
    Ok(Outcome {
        steps: result.steps,
        episodes: log.episodes(),
        wall_seconds: started.elapsed().as_secs_f64(),
        solved_at_episode: log.solved_at,
        eval_returns,
        eval_seed: cfg.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET),
        evaluated: "best",
        episode_returns: log.returns,
        interrupted,
        last_td_loss: None,
    })
}
