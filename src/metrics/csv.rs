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

    /// Reopens `path` for a resumed run: keeps the header and the first
    /// `episodes` rows (rows a killed run wrote after its last checkpoint are
    /// dropped, since the resumed run numbers those episodes again), then
    /// appends.
    pub fn rewrite(path: &Path, episodes: u64) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let kept: Vec<&str> = text.lines().take(1 + episodes as usize).collect();
        let tmp = path.with_file_name(".metrics.tmp.csv");
        std::fs::write(&tmp, kept.join("\n") + "\n").map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
        })
    }

    /// The `return` column of the first `episodes` rows of `path`.
    pub fn returns(path: &Path, episodes: u64) -> Result<Vec<f64>> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut lines = text.lines();
        if lines.next() != Some(HEADER) {
            return Err(Error::Input(format!(
                "{}: the header is not '{HEADER}'",
                path.display()
            )));
        }
        let returns: Vec<f64> = lines
            .take(episodes as usize)
            .enumerate()
            .map(|(i, line)| {
                line.split(',')
                    .nth(2)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| {
                        Error::Input(format!(
                            "{}: row {} has no number in its return column",
                            path.display(),
                            i + 1
                        ))
                    })
            })
            .collect::<Result<_>>()?;
        if (returns.len() as u64) < episodes {
            return Err(Error::Input(format!(
                "{}: {} episode rows, but the checkpoint counts {episodes} episodes",
                path.display(),
                returns.len()
            )));
        }
        Ok(returns)
    }

    /// The `step` of the last row, if any.
    pub fn last_step(path: &Path) -> Option<u64> {
        let text = std::fs::read_to_string(path).ok()?;
        text.lines().skip(1).last()?.split(',').nth(1)?.parse().ok()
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

#[cfg(test)]
mod tests {
    use super::*;

    fn row(episode: u64) -> EpisodeRow {
        EpisodeRow {
            episode,
            step: episode * 10,
            episodic_return: episode as f64 * 2.0,
            length: 10,
            epsilon: 0.5,
            rolling_mean: 1.0,
            wall_seconds: 0.1,
        }
    }

    #[test]
    fn rewrite_keeps_the_checkpointed_rows_and_appends() {
        let dir = std::env::temp_dir().join(format!("trainer-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("metrics.csv");
        let mut csv = MetricsCsv::create(&path).expect("create");
        for e in 1..=5 {
            csv.write(&row(e)).ok();
        }
        drop(csv);
        assert_eq!(MetricsCsv::returns(&path, 3).ok(), Some(vec![2.0, 4.0, 6.0]));
        assert!(MetricsCsv::returns(&path, 9).is_err());
        let mut csv = MetricsCsv::rewrite(&path, 3).expect("rewrite");
        csv.write(&row(4)).ok();
        drop(csv);
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let episodes: Vec<&str> = text.lines().skip(1).filter_map(|l| l.split(',').next()).collect();
        assert_eq!(episodes, vec!["1", "2", "3", "4"]);
        std::fs::remove_dir_all(&dir).ok();
    }
}
