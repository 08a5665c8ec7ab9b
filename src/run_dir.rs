//! The run folder: where one training run keeps everything a later `eval`
//! or a person needs: `config.toml`, `metrics.csv`, `checkpoints/`,
//! `eval.json`.
//!
//! `runs/<env>__<algo>__<seed>__<unix time>/` by default. A folder is
//! reused without `--force` only when it holds nothing but what a start that
//! failed or was killed before its first checkpoint leaves (the config.toml
//! we wrote, metrics.csv, event files, temporaries); anything else (a
//! checkpoint, a plot, GIFs, a sweep's tables, files of one's own) needs
//! `--force`, which replaces the run's files and keeps the others.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::config::{self, Config};
use crate::error::{Error, Result};

/// Paths inside one run folder.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub root: PathBuf,
}

impl RunDir {
    /// Creates the run folder (`dir`, or a fresh name under `runs/`) and
    /// writes the resolved config into it; `checkpoints/` comes with the
    /// first checkpoint (a sweep's folder never has one).
    ///
    /// A folder that holds a run is refused unless `force`, which first
    /// removes what a run writes (config, metrics, event files, plots,
    /// checkpoints, eval.json, GIFs, a sweep's tables) and leaves other
    /// files alone. A folder holding only what a failed or killed start
    /// left (no checkpoint) is reused without `force`.
    pub fn create(dir: Option<&Path>, cfg: &Config, force: bool) -> Result<Self> {
        let root = match dir {
            Some(d) => d.to_path_buf(),
            None => default_root(cfg),
        };
        if root.exists() && !root.is_dir() {
            return Err(Error::Input(format!(
                "run folder {} exists and is not a folder",
                root.display()
            )));
        }
        let run = Self { root };
        let entries = run.entries()?;
        if !entries.is_empty() {
            let others: Vec<&String> = entries.iter().filter(|n| !is_run_output(n)).collect();
            // A start killed before its first checkpoint can be neither
            // resumed nor lost: nothing it did was saved.
            let reusable = entries.iter().all(|n| run.left_by_a_failed_start(n));
            if !force && !reusable {
                let what = match others.first() {
                    Some(name) => format!("files of its own ({name})"),
                    None => "a run".to_string(),
                };
                return Err(Error::Input(format!(
                    "run folder {} already holds {what}; pass --force to replace the run's files, or choose another --run-dir",
                    run.root.display()
                )));
            }
            run.remove_outputs(&entries)?;
        }
        std::fs::create_dir_all(&run.root).map_err(|e| Error::io(&run.root, e))?;
        run.write_config(cfg)?;
        Ok(run)
    }

    /// Rewrites `config.toml` (a resume with `--set` changes it).
    pub fn write_config(&self, cfg: &Config) -> Result<()> {
        crate::files::write_whole(&self.config(), cfg.to_toml().as_bytes())
    }

    /// The names in the folder (none when it does not exist yet).
    fn entries(&self) -> Result<Vec<String>> {
        match std::fs::read_dir(&self.root) {
            Ok(dir) => Ok(dir
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n != crate::lock::LOCK_FILE)
                .collect()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
            Err(e) => Err(Error::io(&self.root, e)),
        }
    }

    /// Whether `name` is what a start that failed before its first episode
    /// leaves: the config.toml we wrote, metrics.csv, event files, temporaries.
    fn left_by_a_failed_start(&self, name: &str) -> bool {
        match name {
            "config.toml" => std::fs::read_to_string(self.config())
                .is_ok_and(|t| t.starts_with(crate::config::CONFIG_TOML_HEADER)),
            "metrics.csv" => true,
            _ => name.starts_with("events.out.tfevents.") || is_temporary(name),
        }
    }

    /// Removes what a run writes in this folder (and its lock file),
    /// leaving every other file; for a group's `--force`, under the group's lock.
    pub fn remove_run_files(&self) -> Result<()> {
        self.remove_outputs(&self.entries()?)?;
        let _ = std::fs::remove_file(self.root.join(crate::lock::LOCK_FILE));
        Ok(())
    }

    /// Removes what an earlier run wrote among `entries` (a link among
    /// them is removed, never followed).
    fn remove_outputs(&self, entries: &[String]) -> Result<()> {
        for name in entries.iter().filter(|n| is_run_output(n)) {
            let path = self.root.join(name);
            let is_dir = std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_dir());
            let removed = if is_dir {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            removed.map_err(|e| Error::io(&path, e))?;
        }
        Ok(())
    }

    /// Whether the folder holds a saved state to resume from.
    pub fn has_resume_state(&self) -> bool {
        self.resume_state().is_file()
    }

    /// A run folder whose start was killed before its first checkpoint:
    /// its config.toml, no saved state, nothing but what such a start leaves.
    pub fn never_saved(dir: &Path) -> bool {
        let run = Self {
            root: dir.to_path_buf(),
        };
        run.config().is_file()
            && !run.has_resume_state()
            && run
                .entries()
                .is_ok_and(|names| names.iter().all(|n| run.left_by_a_failed_start(n)))
    }

    /// An existing run folder to resume: it must hold `config.toml` and
    /// `checkpoints/resume.safetensors`.
    pub fn open(dir: &Path) -> Result<Self> {
        let run = Self {
            root: dir.to_path_buf(),
        };
        if !dir.is_dir() {
            return Err(Error::Input(format!(
                "run folder {} does not exist",
                dir.display()
            )));
        }
        for needed in [run.config(), run.resume_state()] {
            if !needed.is_file() {
                return Err(Error::Input(format!(
                    "run folder {} cannot be resumed: {} is missing",
                    dir.display(),
                    needed.display()
                )));
            }
        }
        Ok(run)
    }

    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    pub fn metrics_csv(&self) -> PathBuf {
        self.root.join("metrics.csv")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    pub fn latest(&self) -> PathBuf {
        self.checkpoints().join("latest.safetensors")
    }
    pub fn best(&self) -> PathBuf {
        self.checkpoints().join("best.safetensors")
    }
    pub fn eval_json(&self) -> PathBuf {
        self.root.join("eval.json")
    }
    pub fn rewards_png(&self) -> PathBuf {
        self.root.join("rewards.png")
    }
    /// Everything `--resume` needs beyond the config: both networks, the
    /// optimiser's state and the loop's counters.
    pub fn resume_state(&self) -> PathBuf {
        self.checkpoints().join("resume.safetensors")
    }
}

/// `runs/<env>__<algo>__<seed>__<unix time>`, with `__2`, `__3`, ... when
/// a run of the same second already took the name.
pub fn default_root(cfg: &Config) -> PathBuf {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let name = format!(
        "{}__{}__{}__{}",
        cfg.common.env.file_name(),
        cfg.common.algo,
        cfg.common.seed,
        secs
    );
    let base = PathBuf::from("runs").join(&name);
    if !base.exists() {
        return base;
    }
    (2..1000)
        .map(|n| PathBuf::from("runs").join(format!("{name}__{n}")))
        .find(|p| !p.exists())
        .unwrap_or(base)
}

/// What a training run, `eval` or `sweep` writes at the top of a run folder.
fn is_run_output(name: &str) -> bool {
    matches!(
        name,
        "config.toml"
            | "metrics.csv"
            | "rewards.png"
            | "eval.json"
            | "checkpoints"
            | "sweep.csv"
            | "sweep.md"
            | "heatmap.png"
    ) || name.starts_with("events.out.tfevents.")
        || name.ends_with(".gif")
        || is_temporary(name)
}

/// A temporary of `crate::files` (`.name.tmp`) or of older versions
/// (`.rewards.tmp.png`).
fn is_temporary(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp")
}

/// Which weights to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Which {
    /// The best greedy evaluation during training.
    Best,
    /// The weights at the end of training (`final` names it too).
    #[value(alias = "final")]
    Latest,
}

/// A run folder given on the command line, checked: its config and the
/// path of the chosen weights (which exist).
pub fn open_run(dir: &Path, which: Which) -> Result<(Config, PathBuf)> {
    if dir.is_file() {
        return Err(Error::Input(format!(
            "--run {} is a file; give the run folder that holds its config.toml",
            dir.display()
        )));
    }
    if !dir.is_dir() {
        return Err(Error::Input(format!(
            "run folder {} does not exist",
            dir.display()
        )));
    }
    let run = RunDir {
        root: dir.to_path_buf(),
    };
    if !run.config().is_file() {
        return Err(Error::Input(format!(
            "{} is not a run folder: it has no config.toml",
            dir.display()
        )));
    }
    let cfg = config::load_run(&run.config(), &[])?;
    let weights = match which {
        Which::Best => run.best(),
        Which::Latest => run.latest(),
    };
    if !weights.is_file() {
        return Err(Error::Input(format!(
            "run folder {} has no checkpoint {} (was training stopped before its first checkpoint?)",
            dir.display(),
            weights.display()
        )));
    }
    Ok((cfg, weights))
}

/// The newest run folder (by its config.toml's modification time) under `root`.
pub fn newest_run(root: &Path) -> Result<PathBuf> {
    let entries = std::fs::read_dir(root).map_err(|_| {
        Error::Input(format!(
            "no --run given and no run folders under {}/",
            root.display()
        ))
    })?;
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let modified = e.path().join("config.toml").metadata().ok()?.modified().ok()?;
            Some((modified, e.path()))
        })
        .max()
        .map(|(_, p)| p)
        .ok_or_else(|| {
            Error::Input(format!(
                "no --run given and no run folders under {}/",
                root.display()
            ))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_start_is_reused_a_run_needs_force_and_force_clears_only_the_runs_files() {
        let dir = std::env::temp_dir().join(format!("trainer-rundir-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let cfg = Config::default();
        let run = RunDir::create(Some(&dir), &cfg, false).expect("fresh folder");
        assert!(
            run.config().is_file() && !run.checkpoints().exists(),
            "checkpoints/ comes with the first checkpoint"
        );
        // What a start that failed before its first episode leaves: reused.
        std::fs::write(run.metrics_csv(), format!("{}\n", crate::metrics::csv::HEADER)).ok();
        std::fs::write(dir.join("events.out.tfevents.1.host.1.0"), b"").ok();
        assert!(RunDir::create(Some(&dir), &cfg, false).is_ok());
        assert!(
            !dir.join("events.out.tfevents.1.host.1.0").exists(),
            "the old event file is gone"
        );

        // A sweep's tables, a GIF, or a config.toml we did not write are not
        // what a failed start leaves: refused without --force.
        for (name, text) in [
            ("sweep.csv", "bins,shaping\n"),
            ("demo.gif", "GIF89a"),
            ("config.toml", "gamma = 0.9\n"),
        ] {
            let fresh = RunDir::create(Some(&dir), &cfg, true).expect("replaced");
            std::fs::write(fresh.root.join(name), text).ok();
            let err = RunDir::create(Some(&dir), &cfg, false)
                .err()
                .map(|e| e.to_string());
            assert!(err.unwrap_or_default().contains("already holds a run"), "{name}");
        }
        RunDir::create(Some(&dir), &cfg, true).expect("replaced");

        // A run with a finished episode and a checkpoint: refused, then replaced with --force.
        std::fs::write(
            run.metrics_csv(),
            format!("{}\n1,10,10,10,1.0,10.0,0.1\n", crate::metrics::csv::HEADER),
        )
        .ok();
        std::fs::create_dir_all(run.checkpoints()).ok();
        std::fs::write(run.resume_state(), b"old").ok();
        std::fs::write(dir.join("events.out.tfevents.2.host.1.0"), b"old").ok();
        std::fs::write(dir.join("CARTPOLE.gif"), b"old").ok();
        std::fs::write(dir.join("notes.txt"), b"mine").ok();
        let err = RunDir::create(Some(&dir), &cfg, false)
            .err()
            .map(|e| e.to_string());
        assert!(
            err.unwrap_or_default()
                .contains("already holds files of its own (notes.txt); pass --force"),
            "user files are named"
        );
        std::fs::remove_file(dir.join("notes.txt")).ok();
        let err = RunDir::create(Some(&dir), &cfg, false)
            .err()
            .map(|e| e.to_string());
        assert!(
            err.unwrap_or_default()
                .contains("already holds a run; pass --force to replace the run's files")
        );
        std::fs::write(dir.join("notes.txt"), b"mine").ok();
        assert!(RunDir::create(Some(&dir), &cfg, true).is_ok());
        for gone in ["checkpoints", "events.out.tfevents.2.host.1.0", "CARTPOLE.gif"] {
            assert!(!dir.join(gone).exists(), "{gone} left behind by --force");
        }
        assert!(dir.join("notes.txt").is_file() && run.config().is_file());
        assert_eq!(
            std::fs::read_to_string(run.metrics_csv()).ok(),
            None,
            "the old metrics are gone"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
