//! `metrics.csv`: one row per finished episode, flushed as it is written so
//! an interrupted run keeps every episode it finished.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

pub const HEADER: &str = "episode,step,return,length,epsilon,rolling_mean,wall_seconds";

/// One finished episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    pub episode: u64,
    /// Global environment step at the episode's end.
    pub step: u64,
    pub episodic_return: f64,
    pub length: u64,
    pub epsilon: f64,
    /// Mean return over the solved window (fewer episodes at the start).
    pub rolling_mean: f64,
    pub wall_seconds: f64,
}

/// Appends episode rows to a CSV file.
pub struct MetricsCsv {
    path: PathBuf,
    out: BufWriter<File>,
}

impl MetricsCsv {
    /// Creates (or truncates) `path` and writes the header.
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        let mut csv = Self {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
        };
        csv.line(HEADER)?;
        Ok(csv)
    }

    pub fn write(&mut self, r: &EpisodeRow) -> Result<()> {
        self.line(&format!(
            "{},{},{},{},{:.6},{:.4},{:.3}",
            r.episode, r.step, r.episodic_return, r.length, r.epsilon, r.rolling_mean, r.wall_seconds
        ))
    }

    fn line(&mut self, text: &str) -> Result<()> {
        writeln!(self.out, "{text}")
            .and_then(|_| self.out.flush())
            .map_err(|e| Error::io(&self.path, e))
    }
}
