//! What `eval.json` holds. Its top level scores the **final** weights (or
//! table) on fresh start states: the headline, as Agarwal et al. (2021)
//! and Machado et al. (2018) ask, since the best checkpoint of several
//! evaluations is a maximum over noisy scores and sits above its true mean.
//! Beside it: the best checkpoint scored on the same fresh start states
//! (labelled, with the score that selected it), and what training used
//! and earned (env steps, frames, the mean of the last 100 training
//! episodes). The top-level field names (`checkpoint`, `seed`, `episodes`,
//! `returns`, `mean`, `std`) are those of one scored set, so a reader of
//! the mean finds it where it always was.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::stats;

/// Training episodes the learning summary averages (Machado et al. 2018).
pub const LAST_EPISODES: usize = 100;

/// Which weights a set of scores is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scored {
    /// The weights (or table) at the end of training: the headline.
    Final,
    /// The best checkpoint of the evaluations during training.
    Best,
}

impl Scored {
    pub fn label(self) -> &'static str {
        match self {
            Scored::Final => "final weights",
            Scored::Best => "best checkpoint",
        }
    }
}

/// One policy's greedy returns on fresh start states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// The weights evaluated.
    pub checkpoint: PathBuf,
    /// Seed of the evaluation episodes' resets.
    pub seed: u64,
    pub episodes: usize,
    pub returns: Vec<f64>,
    pub mean: f64,
    /// Population standard deviation of the returns.
    pub std: f64,
    /// 95 % percentile-bootstrap interval of the mean over the episodes.
    #[serde(default)]
    pub mean_interval: Option<(f64, f64)>,
}

impl Scores {
    pub fn new(checkpoint: PathBuf, seed: u64, returns: Vec<f64>) -> Self {
        let (mean, std) = mean_std(&returns);
        let e = stats::bootstrap(&returns, stats::mean);
        Self {
            checkpoint,
            seed,
            episodes: returns.len(),
            mean_interval: (returns.len() >= 2).then_some((e.low, e.high)),
            returns,
            mean,
            std,
        }
    }

    /// `mean ± std (95 % CI [low, high])`, for the printed report.
    pub fn line(&self) -> String {
        let interval = self
            .mean_interval
            .map_or(String::new(), |(lo, hi)| format!(" (95 % CI [{lo:.1}, {hi:.1}])"));
        format!("mean {:.1} ± {:.1}{interval}", self.mean, self.std)
    }
}

/// The greedy evaluation during training that kept the best checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// The env step of that evaluation.
    pub step: Option<u64>,
    /// Its mean: the statistic the checkpoint was chosen on, not a score.
    pub mean: f64,
    pub episodes: usize,
}

/// The best checkpoint, scored as the final weights are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestScores {
    #[serde(flatten)]
    pub scores: Scores,
    /// The evaluation during training that chose it (None: none did).
    pub selected_by: Option<Selection>,
}

/// What training used and earned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Training {
    pub env_steps: u64,
    /// Env frames: a pixel env's steps times its action repeat (None for
    /// envs observed as vectors).
    pub frames: Option<u64>,
    pub episodes: u64,
    /// Mean return of the last [`LAST_EPISODES`] training episodes (fewer
    /// when the run had fewer), exploration included.
    pub last_episodes_mean: Option<f64>,
    pub last_episodes: usize,
    pub solved_at_episode: Option<u64>,
}

impl Training {
    /// The summary of training `returns` over `env_steps` steps.
    pub fn new(env_steps: u64, frames: Option<u64>, returns: &[f64], solved_at_episode: Option<u64>) -> Self {
        let last = &returns[returns.len().saturating_sub(LAST_EPISODES)..];
        Self {
            env_steps,
            frames,
            episodes: returns.len() as u64,
            last_episodes_mean: (!last.is_empty()).then(|| stats::mean(last)),
            last_episodes: last.len(),
            solved_at_episode,
        }
    }
}

/// `eval.json`, whoever wrote it (the end of training or `trainer eval`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// What the top-level scores are of: `final` (the headline) unless only
    /// the best checkpoint was ever scored.
    #[serde(default = "headline")]
    pub scored: Scored,
    #[serde(flatten)]
    pub scores: Scores,
    /// The best checkpoint on the same fresh start states (`selected_by`
    /// null when no evaluation during training chose one: it is then the
    /// final weights, scored as they are). None in an eval.json of an older
    /// version or of `trainer eval` alone.
    #[serde(default)]
    pub best: Option<BestScores>,
    #[serde(default)]
    pub training: Option<Training>,
    /// The update path that trained the weights (`direct`, `autograd (why)`);
    /// absent for tables.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub update: Option<String>,
}

fn headline() -> Scored {
    Scored::Final
}

impl EvalSummary {
    /// A summary of the final weights' `scores` alone.
    pub fn of_final(scores: Scores) -> Self {
        Self {
            scored: Scored::Final,
            scores,
            best: None,
            training: None,
            update: None,
        }
    }

    /// The scores recorded of `which` weights, if any.
    pub fn scores_of(&self, which: Scored) -> Option<&Scores> {
        match (which, self.scored) {
            (Scored::Final, Scored::Final) | (Scored::Best, Scored::Best) => Some(&self.scores),
            (Scored::Best, Scored::Final) => self.best.as_ref().map(|b| &b.scores),
            (Scored::Final, Scored::Best) => None,
        }
    }

    /// The summary in `path` with `scores` of `which` weights recorded (a
    /// later `trainer eval`): the final weights' replace the top level; the
    /// best checkpoint's replace the `best` scores, keeping what selected
    /// it. A missing or unreadable `path` starts afresh.
    pub fn updated(path: &Path, which: Scored, scores: Scores) -> Self {
        let old = Self::read(path).ok();
        match (which, old) {
            (Scored::Final, Some(old)) if old.scored == Scored::Final => Self { scores, ..old },
            (Scored::Final, Some(old)) => Self {
                best: Some(BestScores {
                    scores: old.scores,
                    selected_by: None,
                }),
                training: old.training,
                ..Self::of_final(scores)
            },
            (Scored::Final, None) => Self::of_final(scores),
            (Scored::Best, Some(mut old)) if old.scored == Scored::Final => {
                let selected_by = old.best.and_then(|b| b.selected_by);
                old.best = Some(BestScores { scores, selected_by });
                old
            }
            (Scored::Best, old) => Self {
                scored: Scored::Best,
                scores,
                best: None,
                training: old.and_then(|o| o.training),
                update: None,
            },
        }
    }

    /// Reads a run folder's `eval.json`.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::Input(format!("{}: not an eval.json: {e}", path.display())))
    }

    /// Writes the summary as pretty JSON to `path` (a run folder's `eval.json`);
    /// a summary of no episodes (an evaluation cut short) is refused.
    pub fn write(&self, path: &Path) -> Result<()> {
        if self.scores.returns.is_empty() {
            return Err(Error::Input(format!(
                "{}: no finished evaluation episode to record",
                path.display()
            )));
        }
        let json = serde_json::to_string_pretty(self).map_err(|e| Error::Input(e.to_string()))?;
        crate::files::write_whole(path, (json + "\n").as_bytes())
    }
}

/// Mean and (population) standard deviation.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_of_known_values() {
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
    }

    #[test]
    fn the_last_episodes_mean_is_over_the_last_hundred() {
        let returns: Vec<f64> = (0..150).map(f64::from).collect();
        let t = Training::new(9_000, None, &returns, Some(120));
        assert_eq!((t.episodes, t.last_episodes), (150, 100));
        assert_eq!(t.last_episodes_mean, Some(99.5)); // mean of 50..=149
        let short = Training::new(10, Some(40), &[3.0, 5.0], None);
        assert_eq!((short.last_episodes, short.last_episodes_mean), (2, Some(4.0)));
    }

    /// A later `trainer eval` of one checkpoint replaces that checkpoint's
    /// scores and keeps the rest; the file reads back as written.
    #[test]
    fn eval_json_keeps_the_other_checkpoint_when_one_is_rescored() {
        let dir = std::env::temp_dir().join(format!("trainer-summary-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("eval.json");
        let mut summary = EvalSummary::of_final(Scores::new("latest".into(), 7, vec![10.0, 20.0]));
        summary.best = Some(BestScores {
            scores: Scores::new("best".into(), 7, vec![30.0, 30.0]),
            selected_by: Some(Selection {
                step: Some(500),
                mean: 44.0,
                episodes: 5,
            }),
        });
        summary.training = Some(Training::new(1_000, None, &[1.0, 2.0, 3.0], None));
        summary.write(&path).expect("writes");
        assert_eq!(EvalSummary::read(&path).expect("reads"), summary);
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).expect("text")).expect("json");
        assert_eq!(
            (json["scored"].as_str(), json["mean"].as_f64()),
            (Some("final"), Some(15.0))
        );

        let again = EvalSummary::updated(&path, Scored::Best, Scores::new("best".into(), 9, vec![1.0]));
        assert_eq!(again.scores, summary.scores, "the headline kept");
        let best = again.best.expect("best");
        assert_eq!(
            (best.scores.seed, best.selected_by),
            (9, summary.best.as_ref().unwrap().selected_by)
        );
        let fresh = EvalSummary::updated(
            &dir.join("none.json"),
            Scored::Best,
            Scores::new("b".into(), 1, vec![2.0]),
        );
        assert_eq!(fresh.scored, Scored::Best, "labelled: only the best was scored");
        std::fs::remove_dir_all(&dir).ok();
    }
}
