//! The bookkeeping of finished episodes that every training loop shares:
//! the rolling window and solved check, `metrics.csv`, and the per-episode
//! TensorBoard scalars.

use super::window::RollingWindow;
use super::{EpisodeRow, EventWriter, MetricsCsv};
use crate::error::Result;

/// Finished episodes of one run.
pub struct EpisodeLog {
    threshold: f64,
    window: RollingWindow,
    /// Every episode's (unshaped) return, in order.
    pub returns: Vec<f64>,
    /// The episode at which the rolling mean first reached the threshold.
    pub solved_at: Option<u64>,
    metrics: MetricsCsv,
    /// The run's event file, if TensorBoard logging is on.
    pub events: Option<EventWriter>,
}

impl EpisodeLog {
    /// A log over `window_len` episodes against `threshold`, continuing from
    /// `returns` (the newest `window` of them in the window) when resuming.
    pub fn new(
        window_len: usize,
        threshold: f64,
        metrics: MetricsCsv,
        events: Option<EventWriter>,
        returns: Vec<f64>,
        solved_at: Option<u64>,
    ) -> Self {
        let mut window = RollingWindow::new(window_len);
        returns.iter().for_each(|&r| window.push(r));
        Self {
            threshold,
            window,
            returns,
            solved_at,
            metrics,
            events,
        }
    }

    pub fn episodes(&self) -> u64 {
        self.returns.len() as u64
    }

    /// Mean of the returns in the window (0 before the first episode).
    pub fn rolling_mean(&self) -> f64 {
        self.window.mean()
    }

    /// Episodes in the window so far.
    pub fn window_filled(&self) -> usize {
        self.window.filled()
    }

    /// Records one finished episode. Returns the solved message the first
    /// time the full window's mean reaches the threshold.
    pub fn record(
        &mut self,
        step: u64,
        ret: f64,
        length: u64,
        epsilon: f64,
        wall: f64,
    ) -> Result<Option<String>> {
        self.window.push(ret);
        self.returns.push(ret);
        let rolling_mean = self.rolling_mean();
        let episode = self.episodes();
        self.metrics.write(&EpisodeRow {
            episode,
            step,
            episodic_return: ret,
            length,
            epsilon,
            rolling_mean,
            wall_seconds: wall,
        })?;
        if let Some(tb) = self.events.as_mut() {
            tb.scalar("charts/episodic_return", ret, step)?;
            tb.scalar("charts/episodic_length", length as f64, step)?;
            tb.scalar("charts/epsilon", epsilon, step)?;
            tb.flush()?;
        }
        if self.solved_at.is_none() && self.window.is_full() && rolling_mean >= self.threshold {
            self.solved_at = Some(episode);
            return Ok(Some(format!(
                "solved: mean return {rolling_mean:.1} over the last {} episodes ≥ {} at episode {episode} (step {step})",
                self.window.filled(),
                self.threshold
            )));
        }
        Ok(None)
    }

    /// A scalar on the run's event file, if there is one.
    pub fn scalar(&mut self, tag: &str, value: f64, step: u64) -> Result<()> {
        match self.events.as_mut() {
            Some(tb) => tb.scalar(tag, value, step),
            None => Ok(()),
        }
    }

    /// Puts every event written so far on disk.
    pub fn flush(&mut self) -> Result<()> {
        match self.events.as_mut() {
            Some(tb) => tb.flush(),
            None => Ok(()),
        }
    }
}
