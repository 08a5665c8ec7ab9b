//! Q-learning or SARSA over a table, with the same run folder as DQN: the
//! final table goes to `checkpoints/latest.safetensors`, the table of the
//! best greedy evaluation during training (every `eval_frequency` steps) to
//! `best.safetensors` (the final one when there were none), episodes to
//! metrics.csv and TensorBoard, rewards.png at the end.

use std::time::Instant;

use super::{Outcome, open_log, status_line, write_plot};
use crate::agent::tabular::{self, EpisodeEnd, Flow, QTable};
use crate::config::Config;
use crate::env;
use crate::env::discretize::Discretizer;
use crate::error::{Error, Result};
use crate::greedy::{self, EVAL_SEED_OFFSET, FINAL_EVAL_SEED_OFFSET};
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
    let by_episodes = cfg.common.max_episodes > 0;
    let total = if by_episodes {
        cfg.common.max_episodes
    } else {
        cfg.common.total_timesteps
    };
    let mut progress = Progress::new(verbosity, total, 0);
    let mut interrupted = false;
    let mut best: Option<(f64, QTable)> = None;
    let mut on_episode = |end: &EpisodeEnd, table: &QTable| -> Result<Flow> {
        let wall = started.elapsed().as_secs_f64();
        if let Some(message) = log.record(end.step, end.episodic_return, end.length, end.epsilon, wall)? {
            progress.note(&message);
        }
        // Episodes end between steps: a cadence of n steps is due at the
        // end of the episode that crossed a multiple of n.
        let due = |every: u64| every > 0 && end.step / every != (end.step - end.length) / every;
        if due(cfg.log.log_frequency) {
            log.scalar("charts/SPS", end.step as f64 / wall.max(1e-9), end.step)?;
        }
        if due(cfg.log.checkpoint_frequency) {
            table.save(&run.latest())?;
            write_plot(cfg, run, &log.returns)?;
        }
        let mut reached_stop = false;
        if due(cfg.eval.eval_frequency) {
            let returns = greedy_returns(cfg, table, &disc, EVAL_SEED_OFFSET, cfg.eval.eval_during_episodes)?;
            if !interrupt::requested() {
                let score = greedy::mean_std(&returns).0;
                log.scalar("eval/episodic_return", score, end.step)?;
                if best.as_ref().is_none_or(|(b, _)| score > *b) {
                    progress.note(&format!(
                        "eval at step {}: greedy mean {score:.1} (new best, kept)",
                        end.step
                    ));
                    table.save(&run.best())?;
                    best = Some((score, table.clone()));
                }
                reached_stop = score >= cfg.eval.eval_stop_at;
            }
        }
        progress.update(if by_episodes { end.episode } else { end.step }, || {
            status_line(&log, end.epsilon, end.step as f64 / wall.max(1e-9), "")
        });
        if interrupt::requested() {
            interrupted = true;
            return Ok(Flow::Stop);
        }
        Ok(
            if reached_stop || (cfg.common.early_stop && log.solved_at.is_some()) {
                Flow::Stop
            } else {
                Flow::Continue
            },
        )
    };
    let result = tabular::train(cfg, &mut on_episode)?;
    progress.finish();
    result.table.save(&run.latest())?;
    let (kept, evaluated) = match &best {
        Some((_, table)) => (table, "best"),
        None => {
            result.table.save(&run.best())?;
            (&result.table, "latest")
        }
    };
    write_plot(cfg, run, &log.returns)?;
    let mut eval_returns = Vec::new();
    if !interrupted {
        let returns = greedy_returns(cfg, kept, &disc, FINAL_EVAL_SEED_OFFSET, cfg.eval.eval_episodes)?;
        // A signal during the evaluation cuts it short: no score, an interrupted run.
        interrupted = interrupt::requested();
        if !interrupted {
            log.scalar("eval/episodic_return", greedy::mean_std(&returns).0, result.steps)?;
            eval_returns = returns;
        }
    }
    log.flush()?;
    Ok(Outcome {
        steps: result.steps,
        episodes: log.episodes(),
        wall_seconds: started.elapsed().as_secs_f64(),
        solved_at_episode: log.solved_at,
        eval_returns,
        eval_seed: cfg.common.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET),
        evaluated,
        kept: "table",
        episode_returns: log.returns,
        interrupted,
        last_td_loss: None,
        update: None,
    })
}

/// Greedy returns of `table` on a fresh env seeded `seed + seed_offset`.
fn greedy_returns(
    cfg: &Config,
    table: &QTable,
    disc: &Discretizer,
    seed_offset: u64,
    episodes: usize,
) -> Result<Vec<f64>> {
    let seed = cfg.common.seed.wrapping_add(seed_offset);
    let mut env = env::make(cfg.common.env, seed, cfg.pixel_settings())?;
    Ok(tabular::greedy_returns(
        table,
        disc,
        env.as_mut(),
        episodes,
        cfg.eval.eval_max_steps,
    ))
}
