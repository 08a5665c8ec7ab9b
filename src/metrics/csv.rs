//! `metrics.csv`: one row per finished episode, written through the `csv`
//! crate from a serde row and flushed as it is written, so an interrupted run
//! keeps every episode it finished; read back (for `--resume`) by column
//! name, not position. Also the fixed-precision number formats both our CSV
//! files (`metrics.csv`, a sweep's `sweep.csv`) use.

use std::fs::File;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize, Serializer};

use crate::error::{Error, Result};

pub const HEADER: &str = "episode,step,return,length,epsilon,rolling_mean,wall_seconds";

/// One finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRow {
    pub episode: u64,
    /// Global environment step at the episode's end.
    pub step: u64,
    #[serde(rename = "return", serialize_with = "shortest")]
    pub episodic_return: f64,
    pub length: u64,
    #[serde(serialize_with = "places6")]
    pub epsilon: f64,
    /// Mean return over the solved window (fewer episodes at the start).
    #[serde(serialize_with = "places4")]
    pub rolling_mean: f64,
    #[serde(serialize_with = "places3")]
    pub wall_seconds: f64,
}

/// A number as Rust's `{}` writes it: `23`, `-131.5` (no trailing `.0`).
pub fn shortest<S: Serializer>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.collect_str(v)
}

/// A number with `N` decimals.
fn places<S: Serializer, const N: usize>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{v:.N$}"))
}

pub fn places2<S: Serializer>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    places::<S, 2>(v, s)
}
pub fn places3<S: Serializer>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    places::<S, 3>(v, s)
}
fn places4<S: Serializer>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    places::<S, 4>(v, s)
}
fn places6<S: Serializer>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    places::<S, 6>(v, s)
}

/// A CSV error on `path` as one line.
pub fn csv_error(path: &Path, e: csv::Error) -> Error {
    if e.is_io_error() {
        if let csv::ErrorKind::Io(io) = e.into_kind() {
            return Error::io(path, io);
        }
        return Error::Input(format!("{}: cannot be read or written", path.display()));
    }
    let message = e.to_string().replace('\n', " ");
    Error::Input(format!("{}: {}", path.display(), message.trim()))
}

/// Appends episode rows to a CSV file.
pub struct MetricsCsv {
    path: PathBuf,
    out: csv::Writer<File>,
}

impl MetricsCsv {
    /// Creates (or truncates) `path` and writes the header.
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        let mut out = csv::WriterBuilder::new().has_headers(false).from_writer(file);
        out.write_record(HEADER.split(','))
            .and_then(|_| out.flush().map_err(csv::Error::from))
            .map_err(|e| csv_error(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            out,
        })
    }

    /// Reopens `path` for a resumed run: keeps the header and the first
    /// `episodes` rows (rows a killed run wrote after its last checkpoint are
    /// dropped, since the resumed run numbers those episodes again), then
    /// appends.
    pub fn rewrite(path: &Path, episodes: u64) -> Result<Self> {
        let kept = Self::rows(path, episodes)?;
        let mut text = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(Vec::new());
        text.write_record(HEADER.split(','))
            .map_err(|e| csv_error(path, e))?;
        for row in &kept {
            text.serialize(row).map_err(|e| csv_error(path, e))?;
        }
        let bytes = text.into_inner().map_err(|e| Error::io(path, e.into_error()))?;
        crate::files::write_whole(path, &bytes)?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            out: csv::WriterBuilder::new().has_headers(false).from_writer(file),
        })
    }

    /// The text of `path` up to its last whole line: a row a kill cut
    /// short (no newline after it) is not a row, as the event file's torn
    /// record is not a record.
    fn whole_lines(path: &Path) -> Result<String> {
        let mut text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        if !text.ends_with('\n') {
            text.truncate(text.rfind('\n').map_or(0, |i| i + 1));
        }
        Ok(text)
    }

    /// The first `episodes` rows of `path`; an error when there are fewer.
    pub fn rows(path: &Path, episodes: u64) -> Result<Vec<EpisodeRow>> {
        let text = Self::whole_lines(path)?;
        let mut reader = csv::Reader::from_reader(text.as_bytes());
        let header = reader.headers().map_err(|e| csv_error(path, e))?;
        if header.iter().collect::<Vec<_>>().join(",") != HEADER {
            return Err(Error::Input(format!(
                "{}: the header is not '{HEADER}'",
                path.display()
            )));
        }
        let rows: Vec<EpisodeRow> = reader
            .deserialize()
            .take(episodes as usize)
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| csv_error(path, e))?;
        if (rows.len() as u64) < episodes {
            return Err(Error::Input(format!(
                "{}: {} episode rows, but the checkpoint counts {episodes} episodes",
                path.display(),
                rows.len()
            )));
        }
        Ok(rows)
    }

    /// Every whole row of `path`.
    pub fn all_rows(path: &Path) -> Result<Vec<EpisodeRow>> {
        let text = Self::whole_lines(path)?;
        let mut reader = csv::Reader::from_reader(text.as_bytes());
        reader
            .deserialize()
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| csv_error(path, e))
    }

    /// The `return` column of the first `episodes` rows of `path`.
    pub fn returns(path: &Path, episodes: u64) -> Result<Vec<f64>> {
        Ok(Self::rows(path, episodes)?
            .iter()
            .map(|r| r.episodic_return)
            .collect())
    }

    /// The `step` of the last whole row, if any.
    pub fn last_step(path: &Path) -> Option<u64> {
        let mut reader = csv::Reader::from_path(path).ok()?;
        reader
            .deserialize::<EpisodeRow>()
            .map_while(|r| r.ok())
            .last()
            .map(|r| r.step)
    }

    pub fn write(&mut self, r: &EpisodeRow) -> Result<()> {
        self.out
            .serialize(r)
            .and_then(|_| self.out.flush().map_err(csv::Error::from))
            .map_err(|e| csv_error(&self.path, e))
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
    fn rows_are_written_as_before_the_csv_crate() {
        let dir = std::env::temp_dir().join(format!("trainer-csv-fmt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("metrics.csv");
        let mut csv = MetricsCsv::create(&path).expect("create");
        let mut r = row(1);
        r.episodic_return = -131.5;
        csv.write(&r).ok();
        csv.write(&row(2)).ok();
        drop(csv);
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        assert_eq!(
            text,
            format!("{HEADER}\n1,10,-131.5,10,0.500000,1.0000,0.100\n2,20,4,10,0.500000,1.0000,0.100\n")
        );
        std::fs::remove_dir_all(&dir).ok();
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
        assert_eq!(MetricsCsv::last_step(&path), Some(50));
        let mut csv = MetricsCsv::rewrite(&path, 3).expect("rewrite");
        csv.write(&row(4)).ok();
        drop(csv);
        let rows = MetricsCsv::rows(&path, 4).unwrap_or_default();
        let episodes: Vec<u64> = rows.iter().map(|r| r.episode).collect();
        assert_eq!(episodes, vec![1, 2, 3, 4]);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_cut_row_is_a_one_line_error_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("trainer-csv-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("metrics.csv");
        // A last row a kill cut short is dropped: the whole ones are read.
        std::fs::write(&path, format!("{HEADER}\n1,10,2,10,0.5,1,0.1\n2,20,x")).ok();
        assert_eq!(MetricsCsv::returns(&path, 1).ok(), Some(vec![2.0]));
        assert_eq!(MetricsCsv::all_rows(&path).map(|r| r.len()).ok(), Some(1));
        let resumed = MetricsCsv::rewrite(&path, 1);
        assert!(resumed.is_ok());
        drop(resumed);
        let kept = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            kept.starts_with(HEADER) && kept.lines().count() == 2 && !kept.contains("x"),
            "cut back to the last whole row: {kept}"
        );
        // A bad row in the middle is an error that names the file.
        std::fs::write(&path, format!("{HEADER}\n1,10,2,10,0.5,1,0.1\n2,20,x\n")).ok();
        let err = MetricsCsv::returns(&path, 2)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains(&path.display().to_string()) && !err.contains('\n'),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
