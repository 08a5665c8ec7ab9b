//! The run folder: where one training run keeps everything a later `eval`
//! or a person needs: `config.toml`, `metrics.csv`, `checkpoints/`,
//! `eval.json`.
//!
//! `runs/<env>__<algo>__<seed>__<unix time>/` by default. A folder that
//! already holds files is never reused without `--force`, so no earlier run
//! is overwritten by accident.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::config::Config;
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
    pub fn create(dir: Option<&Path>, cfg: &Config, force: bool) -> Result<Self> {
        let root = match dir {
            Some(d) => d.to_path_buf(),
            None => {
                let secs = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                PathBuf::from("runs").join(format!(
                    "{}__{}__{}__{}",
                    cfg.common.env, cfg.common.algo, cfg.common.seed, secs
                ))
            }
        };
        if root.exists() && !root.is_dir() {
            return Err(Error::Input(format!(
                "run folder {} exists and is not a folder",
                root.display()
            )));
        }
        let has_files = std::fs::read_dir(&root)
            .map(|mut d| d.next().is_some())
            .unwrap_or(false);
        if has_files && !force {
            return Err(Error::Input(format!(
                "run folder {} already holds files; choose another --run-dir or pass --force to overwrite",
                root.display()
            )));
        }
        let run = Self { root };
        std::fs::create_dir_all(&run.root).map_err(|e| Error::io(&run.root, e))?;
        let config = run.config();
        std::fs::write(&config, cfg.to_toml()).map_err(|e| Error::io(config, e))?;
        Ok(run)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_a_folder_with_files_unless_forced() {
        let dir = std::env::temp_dir().join(format!("trainer-rundir-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let cfg = Config::default();
        let run = RunDir::create(Some(&dir), &cfg, false).expect("fresh folder");
        assert!(
            run.config().is_file() && !run.checkpoints().exists(),
            "checkpoints/ comes with the first checkpoint"
        );
        let err = RunDir::create(Some(&dir), &cfg, false)
            .err()
            .map(|e| e.to_string());
        assert!(err.unwrap_or_default().contains("already holds files"));
        assert!(RunDir::create(Some(&dir), &cfg, true).is_ok());
        std::fs::remove_dir_all(&dir).ok();
    }
}
