//! Helpers the integration tests share: a fresh temporary folder, the
//! `trainer` binary, and TensorBoard's own event reader (Python).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// An empty folder under the system temp dir, unique to this process and name.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("trainer-it-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// The `trainer` binary cargo built for these tests.
pub fn trainer() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
}

/// The Python that has the `tensorboard` package: `TRAINER_PYTHON`, else the
/// libtorch venv's (`TRAINER_VENV`, default ~/.cache/trainer/torch-2.13.0).
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TRAINER_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = std::env::var_os("TRAINER_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let cache = std::env::var_os("XDG_CACHE_HOME")
                .map(PathBuf::from)
                .unwrap_or_else(|| {
                    let home = std::env::var_os("HOME").map(PathBuf::from).unwrap_or_default();
                    home.join(".cache")
                });
            cache.join("trainer/torch-2.13.0")
        });
    venv.join("bin/python")
}

/// Everything TensorBoard's EventAccumulator reads from `run_dir`.
pub fn read_tensorboard(run_dir: &Path) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/read_tensorboard.py");
    let py = python();
    let out = Command::new(&py)
        .arg(script)
        .arg(run_dir)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} ({e}); run scripts/test, which installs tensorboard, or set TRAINER_PYTHON",
                py.display()
            )
        });
    assert!(
        out.status.success(),
        "{} {script} failed (is the tensorboard package installed? scripts/test installs it): {}",
        py.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reader prints JSON")
}

/// `[[step, value], ...]` of one scalar tag.
pub fn points(tb: &serde_json::Value, tag: &str) -> Vec<(u64, f64)> {
    tb["scalars"][tag]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|p| {
                    (
                        p[0].as_u64().unwrap_or(u64::MAX),
                        p[1].as_f64().unwrap_or(f64::NAN),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

/// metrics.csv rows as (episode, step, return, length).
pub fn metrics_rows(run_dir: &Path) -> Vec<(u64, u64, f64, u64)> {
    let text = std::fs::read_to_string(run_dir.join("metrics.csv")).unwrap_or_default();
    // Only whole rows: a run killed mid-write may leave a last line without
    // its newline or its columns.
    text.split_inclusive('\n')
        .skip(1)
        .filter(|l| l.ends_with('\n'))
        .filter_map(|l| {
            let f: Vec<&str> = l.trim_end().split(',').collect();
            if f.len() != 7 {
                return None;
            }
            Some((
                f[0].parse().ok()?,
                f[1].parse().ok()?,
                f[2].parse().ok()?,
                f[3].parse().ok()?,
            ))
        })
        .collect()
}
