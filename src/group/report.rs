//! What a group of seeds reports: per seed, the final greedy score and the
//! episodes and steps until the rolling mean first reached the solved
//! threshold (read back from each run folder, so a resumed or re-read group
//! reports the same); over seeds, their IQM and mean with 95 % bootstrap
//! intervals, in `summary.json` and `summary.md`, and the learning curves'
//! IQM with its band in `curves.png`.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde::Serialize;

use crate::config::Config;
use crate::error::{Error, Result};
use crate::eval::summary::{EvalSummary, LAST_EPISODES, Scored};
use crate::metrics::window::RollingWindow;
use crate::metrics::{MetricsCsv, plot};
use crate::run_dir::RunDir;
use crate::stats::{self, Estimate};

/// One seed's run, as its folder tells it.
#[derive(Debug, Clone, Serialize)]
pub struct SeedResult {
    pub seed: u64,
    pub run: PathBuf,
    /// The final weights' greedy mean on fresh start states (None: the run
    /// did not finish).
    pub final_greedy: Option<f64>,
    /// The best checkpoint's greedy mean on the same start states.
    pub best_greedy: Option<f64>,
    /// Mean return of the last 100 training episodes (fewer if it ran fewer).
    pub last_episodes_mean: Option<f64>,
    /// The first episode (and its last step) at which the full window's
    /// mean reached the threshold.
    pub episodes_to_solved: Option<u64>,
    pub steps_to_solved: Option<u64>,
    pub steps: u64,
    pub episodes: u64,
    /// (step, rolling mean) after each episode, for the curves.
    #[serde(skip)]
    pub curve: Vec<(u64, f64)>,
}

impl SeedResult {
    /// Reads `run`'s metrics.csv and eval.json under `cfg`'s solved check.
    pub fn read(seed: u64, run: &RunDir, cfg: &Config) -> Result<Self> {
        // A seed that has not started yet has no metrics.csv: no episodes.
        let rows = if run.metrics_csv().is_file() {
            MetricsCsv::all_rows(&run.metrics_csv())?
        } else {
            Vec::new()
        };
        let (window, threshold) = (cfg.common.solved_window, cfg.common.solved_threshold);
        let mut rolling = RollingWindow::new(window);
        let mut solved = None;
        let mut curve = Vec::with_capacity(rows.len());
        for row in &rows {
            rolling.push(row.episodic_return);
            curve.push((row.step, rolling.mean()));
            if solved.is_none() && rolling.is_full() && rolling.mean() >= threshold {
                solved = Some((row.episode, row.step));
            }
        }
        let eval = match run.eval_json().is_file() {
            true => Some(EvalSummary::read(&run.eval_json())?),
            false => None,
        };
        let last: Vec<f64> = rows[rows.len().saturating_sub(LAST_EPISODES)..]
            .iter()
            .map(|r| r.episodic_return)
            .collect();
        Ok(Self {
            seed,
            run: run.root.clone(),
            // Only the best checkpoint ever scored: no final score.
            final_greedy: eval
                .as_ref()
                .and_then(|e| (e.scored == Scored::Final).then_some(e.scores.mean)),
            best_greedy: eval.as_ref().and_then(|e| match e.scored {
                Scored::Final => e.best.as_ref().map(|b| b.scores.mean),
                Scored::Best => Some(e.scores.mean),
            }),
            last_episodes_mean: (!last.is_empty()).then(|| stats::mean(&last)),
            episodes_to_solved: solved.map(|s| s.0),
            steps_to_solved: solved.map(|s| s.1),
            steps: rows.last().map_or(0, |r| r.step),
            episodes: rows.len() as u64,
            curve,
        })
    }
}

/// One aggregated metric.
#[derive(Debug, Clone, Serialize)]
pub struct Metric {
    pub name: String,
    /// Seeds it was computed over.
    pub seeds: usize,
    pub iqm: Estimate,
    pub mean: Estimate,
}

impl Metric {
    fn of(name: &str, values: &[f64]) -> Self {
        Self {
            name: name.to_string(),
            seeds: values.len(),
            iqm: stats::bootstrap(values, stats::iqm),
            mean: stats::bootstrap(values, stats::mean),
        }
    }
}

/// What `summary.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub env: String,
    pub algo: String,
    pub solved_threshold: f64,
    pub solved_window: usize,
    /// Seeds that finished and whose rolling mean reached the threshold.
    pub solved: usize,
    /// 95 % Wilson interval of `solved` over all the group's seeds (a seed
    /// that failed, diverged or was interrupted counts as not solved);
    /// `None` below `MIN_SEEDS_FOR_AN_INTERVAL` seeds.
    pub solved_interval: Option<(f64, f64)>,
    /// Seeds with no final evaluation (failed, diverged or interrupted).
    pub not_finished: Vec<u64>,
    /// The final score those seeds count at: the env's lowest return, or
    /// (an env trainer does not know) the lowest finished seed's score.
    pub not_finished_score: Option<f64>,
    pub metrics: Vec<Metric>,
    pub seeds: Vec<SeedResult>,
}

impl Summary {
    /// Aggregates `seeds`. A seed that did not finish counts as not solved
    /// and enters the final score at `not_finished_score`, so a group cannot
    /// look better by losing its broken seeds.
    pub fn new(cfg: &Config, seeds: Vec<SeedResult>) -> Self {
        let finished: Vec<&SeedResult> = seeds.iter().filter(|s| s.final_greedy.is_some()).collect();
        let lowest_finished = finished
            .iter()
            .filter_map(|s| s.final_greedy)
            .min_by(f64::total_cmp);
        let not_finished_score = cfg.common.env.worst_return().or(lowest_finished);
        let greedy: Vec<f64> = seeds
            .iter()
            .filter_map(|s| s.final_greedy.or(not_finished_score))
            .collect();
        let best: Vec<f64> = seeds.iter().filter_map(|s| s.best_greedy).collect();
        let last: Vec<f64> = seeds.iter().filter_map(|s| s.last_episodes_mean).collect();
        // Over the seeds that solved only (their count stands beside): a
        // seed that never solved has no time to solved, and counting it at
        // the episodes it ran would make a seed stuck in long episodes fast.
        let episodes: Vec<f64> = finished
            .iter()
            .filter_map(|s| s.episodes_to_solved.map(|e| e as f64))
            .collect();
        let steps: Vec<f64> = finished
            .iter()
            .filter_map(|s| s.steps_to_solved.map(|e| e as f64))
            .collect();
        let solved = finished.iter().filter(|s| s.episodes_to_solved.is_some()).count();
        Self {
            env: cfg.common.env.to_string(),
            algo: cfg.common.algo.to_string(),
            solved_threshold: cfg.common.solved_threshold,
            solved_window: cfg.common.solved_window,
            solved,
            solved_interval: (seeds.len() >= stats::MIN_SEEDS_FOR_AN_INTERVAL)
                .then(|| stats::wilson(solved, seeds.len())),
            not_finished: seeds
                .iter()
                .filter(|s| s.final_greedy.is_none())
                .map(|s| s.seed)
                .collect(),
            not_finished_score,
            metrics: vec![
                Metric::of("final greedy score", &greedy),
                Metric::of("best checkpoint, same episodes", &best),
                Metric::of(&format!("last {LAST_EPISODES} training episodes"), &last),
                Metric::of("episodes to solved", &episodes),
                Metric::of("steps to solved", &steps),
            ],
            seeds,
        }
    }

    /// The final greedy scores the aggregate is over, one a seed (a seed
    /// that did not finish at `not_finished_score`), for `trainer compare`.
    pub fn final_scores(&self) -> Vec<f64> {
        self.seeds
            .iter()
            .filter_map(|s| s.final_greedy.or(self.not_finished_score))
            .collect()
    }

    /// The Markdown table: one row per metric, then the seeds.
    pub fn markdown(&self) -> String {
        let finished = self.seeds.iter().filter(|s| s.final_greedy.is_some()).count();
        let solved_interval = match self.solved_interval {
            Some((lo, hi)) => format!(" (95 % interval of the fraction [{lo:.2}, {hi:.2}])"),
            None => format!(
                " (fewer than {} seeds: no interval)",
                stats::MIN_SEEDS_FOR_AN_INTERVAL
            ),
        };
        let solved = match plot::drawn_threshold(self.solved_threshold) {
            Some(threshold) => format!(
                "solved (mean of {} episodes ≥ {threshold}) on {}/{}{solved_interval}",
                self.solved_window,
                self.solved,
                self.seeds.len()
            ),
            None => "no solved threshold (the env registers none)".to_string(),
        };
        let mut out = format!(
            "{} {}, {} seeds ({} finished), {solved}\n\n",
            self.env,
            self.algo,
            self.seeds.len(),
            finished,
        );
        if !self.not_finished.is_empty() {
            let names: Vec<String> = self.not_finished.iter().map(u64::to_string).collect();
            let at = self.not_finished_score.map_or(String::new(), |v| {
                format!(" and at a final score of {v:.1}, the lowest an episode can get")
            });
            out += &format!(
                "Not finished (failed, diverged or interrupted; counted as not solved{at}): seed {}\n\n",
                names.join(", ")
            );
        }
        out += "| metric | IQM [95 % CI] | mean [95 % CI] |\n|---|---|---|\n";
        for m in &self.metrics {
            let (iqm, mean) = (shown(&m.iqm, m.seeds), shown(&m.mean, m.seeds));
            out += &format!("| {} | {} | {} |\n", m.name, iqm, mean);
        }
        out += &format!(
            "\n(episodes and steps to solved are over the {} seeds that solved only)\n\n",
            self.solved
        );
        out += "The final greedy score is the weights at the end of training on fresh start states (the headline); the best checkpoint, picked by the evaluations during training, is scored on the same start states.\n\n";
        out += "| seed | final greedy | best checkpoint | last training episodes | episodes to solved | steps to solved | run |\n|---|---|---|---|---|---|---|\n";
        for s in &self.seeds {
            let or_dash = |v: Option<u64>| v.map_or("-".to_string(), |v| v.to_string());
            let score = |v: Option<f64>| v.map_or("-".to_string(), |g| format!("{g:.1}"));
            out += &format!(
                "| {} | {} | {} | {} | {} | {} | {} |\n",
                s.seed,
                score(s.final_greedy),
                score(s.best_greedy),
                score(s.last_episodes_mean),
                or_dash(s.episodes_to_solved),
                or_dash(s.steps_to_solved),
                s.run
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            );
        }
        out
    }

    /// Writes `summary.json` and `summary.md` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let json = serde_json::to_string_pretty(self).map_err(|e| Error::Input(e.to_string()))?;
        crate::files::write_whole(&dir.join("summary.json"), (json + "\n").as_bytes())?;
        crate::files::write_whole(&dir.join("summary.md"), self.markdown().as_bytes())
    }
}

/// `500.0 [480.2, 500.0]` (`-` for a metric over no seed).
/// An estimate over `seeds` seeds as a table shows it: with its interval
/// from `MIN_SEEDS_FOR_AN_INTERVAL` seeds on, else the value alone and why.
pub fn shown(e: &Estimate, seeds: usize) -> String {
    match seeds >= stats::MIN_SEEDS_FOR_AN_INTERVAL {
        true => interval(e),
        false if seeds == 0 => "- (no seed)".to_string(),
        false => format!("{:.1} (no interval: {seeds} seeds)", e.value),
    }
}

pub fn interval(e: &Estimate) -> String {
    if e.value.is_nan() {
        return "-".to_string();
    }
    let digits = if e.value.abs() >= 1000.0 { 0 } else { 1 };
    format!("{:.digits$} [{:.digits$}, {:.digits$}]", e.value, e.low, e.high)
}

/// Points on the step axis where the curves are compared.
const CURVE_POINTS: usize = 100;

/// The IQM of the seeds' rolling means at `CURVE_POINTS` steps up to the
/// longest run, with its 95 % interval: (step, estimate). A seed counts at
/// a step once it has finished an episode there; its value is the rolling
/// mean after its last episode up to that step.
pub fn iqm_curve(seeds: &[SeedResult]) -> Vec<(f64, Estimate)> {
    let last = seeds.iter().map(|s| s.steps).max().unwrap_or(0);
    (1..=CURVE_POINTS)
        .filter_map(|i| {
            let step = (last as f64 * i as f64 / CURVE_POINTS as f64) as u64;
            let values: Vec<f64> = seeds
                .iter()
                .filter_map(|s| s.curve.iter().take_while(|p| p.0 <= step).last().map(|p| p.1))
                .collect();
            (!values.is_empty()).then(|| (step as f64, stats::bootstrap(&values, stats::iqm)))
        })
        .collect()
}

/// Draws each group's IQM curve with its band into `path`: `groups` are
/// (label, curve) pairs; `threshold` gets the red dashed line.
pub fn write_curves(
    path: &Path,
    title: &str,
    groups: &[(String, Vec<(f64, Estimate)>)],
    threshold: f64,
) -> Result<()> {
    let labels = plot::Labels {
        title,
        x: "environment steps",
        y: "rolling mean return (IQM over seeds)",
    };
    let values: Vec<f64> = groups
        .iter()
        .flat_map(|g| g.1.iter())
        .flat_map(|p| [p.1.low, p.1.high])
        .collect();
    let y = plot::y_range(&values, threshold);
    write_bands(path, &labels, groups, (Some(0.0), y), threshold)
}

/// Draws each group's performance profile with its band into `path`: the
/// fraction of its runs whose final greedy score is above each score
/// (rliable's run-score distribution). `solved_threshold` is the score a
/// run has to reach, marked by the profiles' title.
pub fn write_profiles(
    path: &Path,
    groups: &[(String, Vec<(f64, Estimate)>)],
    solved_threshold: f64,
) -> Result<()> {
    let title = match plot::drawn_threshold(solved_threshold) {
        Some(t) => format!("Performance profiles, 95 % bands (solved at {t})"),
        None => "Performance profiles, 95 % bands".to_string(),
    };
    let labels = plot::Labels {
        title: &title,
        x: "final greedy score τ",
        y: "fraction of runs with score > τ",
    };
    write_bands(path, &labels, groups, (None, (-0.02, 1.02)), f64::NAN)
}

/// Lines with 95 % bands, one colour a group, into `path`: the x axis
/// from `x_from` (None: the lowest point) to the highest point, the y axis
/// over `(y0, y1)`.
fn write_bands(
    path: &Path,
    labels: &plot::Labels,
    groups: &[(String, Vec<(f64, Estimate)>)],
    (x_from, (y0, y1)): (Option<f64>, (f64, f64)),
    threshold: f64,
) -> Result<()> {
    // Eight colours apart from each other and from the threshold's red,
    // so that a comparison of up to eight groups names each line once.
    let palette = [
        RGBColor(0, 0, 140),
        RGBColor(230, 120, 0),
        RGBColor(0, 140, 60),
        RGBColor(150, 0, 150),
        RGBColor(100, 100, 100),
        RGBColor(0, 170, 200),
        RGBColor(130, 80, 20),
        RGBColor(230, 0, 140),
    ];
    let xs = || groups.iter().flat_map(|g| g.1.iter()).map(|p| p.0);
    let x0 = x_from.unwrap_or_else(|| xs().fold(f64::INFINITY, f64::min));
    let x0 = if x0.is_finite() { x0 } else { 0.0 };
    let x1 = xs().fold(x0 + 1.0, f64::max);
    plot::write_png(path, (plot::WIDTH, plot::HEIGHT), "the curves", |root| {
        let mut chart = plot::line_chart(root, labels, x0..x1, y0..y1)?;
        for (i, (label, curve)) in groups.iter().enumerate() {
            let color = palette[i % palette.len()];
            let mut band: Vec<(f64, f64)> = curve.iter().map(|p| (p.0, p.1.high)).collect();
            band.extend(curve.iter().rev().map(|p| (p.0, p.1.low)));
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))?;
            let line = curve.iter().map(|p| (p.0, p.1.value));
            plot::labelled_line(&mut chart, line, color.stroke_width(2), label)?;
        }
        plot::finish_chart(&mut chart, x0..x1, threshold)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seed(seed: u64, greedy: f64, solved: Option<(u64, u64)>, curve: Vec<(u64, f64)>) -> SeedResult {
        SeedResult {
            seed,
            run: PathBuf::from(format!("runs/x__{seed}")),
            final_greedy: Some(greedy),
            best_greedy: Some(greedy),
            last_episodes_mean: curve.last().map(|p| p.1),
            episodes_to_solved: solved.map(|s| s.0),
            steps_to_solved: solved.map(|s| s.1),
            steps: curve.last().map_or(0, |p| p.0),
            episodes: curve.len() as u64,
            curve,
        }
    }

    #[test]
    fn the_summary_aggregates_known_numbers() {
        let cfg = crate::config::load(None, &[]).expect("config");
        let seeds = vec![
            seed(0, 500.0, Some((100, 9000)), vec![(100, 10.0), (10000, 400.0)]),
            seed(1, 500.0, Some((120, 11000)), vec![(100, 20.0), (10000, 300.0)]),
            seed(2, 136.0, None, vec![(100, 5.0), (10000, 100.0)]),
            seed(3, 500.0, Some((80, 7000)), vec![(100, 30.0), (10000, 450.0)]),
        ];
        let summary = Summary::new(&cfg, seeds);
        assert_eq!(summary.solved, 3);
        let greedy = &summary.metrics[0];
        assert_eq!((greedy.iqm.value, greedy.mean.value), (500.0, 409.0)); // IQM: the middle two, 500 and 500
        // Over the three seeds that solved only: the unsolved one (2 short
        // episodes) is not a fast one.
        let metric = |name: &str| summary.metrics.iter().find(|m| m.name == name).expect(name);
        assert_eq!(
            metric("episodes to solved").mean.value,
            (100.0 + 120.0 + 80.0) / 3.0
        );
        assert_eq!(
            metric("steps to solved").mean.value,
            (9000.0 + 11000.0 + 7000.0) / 3.0
        );
        assert_eq!(
            metric("last 100 training episodes").mean.value,
            (400.0 + 300.0 + 100.0 + 450.0) / 4.0
        );
        let md = summary.markdown();
        assert!(
            md.contains("| final greedy score | 500.0 (no interval: 4 seeds) |")
                && md.contains("solved (mean of 40 episodes ≥ 200) on 3/4 (fewer than 5 seeds: no interval)")
                && md.contains("over the 3 seeds that solved only"),
            "{md}"
        );
        let curve = iqm_curve(&summary.seeds);
        assert_eq!(curve.len(), CURVE_POINTS);
        assert_eq!(
            curve[0].1.value,
            stats::iqm(&[10.0, 20.0, 5.0, 30.0]),
            "at step 100"
        );
        assert_eq!(
            curve[CURVE_POINTS - 1].1.value,
            stats::iqm(&[400.0, 300.0, 100.0, 450.0])
        );
    }

    #[test]
    fn an_env_without_a_threshold_reports_no_solved_fraction() {
        let mut cfg = crate::config::load(None, &[]).expect("config");
        cfg.common.solved_threshold = f64::MAX;
        let md = Summary::new(&cfg, vec![seed(0, 17.0, None, vec![(100, 3.0)])]).markdown();
        assert!(
            md.contains(", no solved threshold (the env registers none)\n"),
            "{md}"
        );
        assert!(!md.contains("≥"), "{md}");
    }

    /// Six seeds: three solve, two do not, one diverged (no final
    /// evaluation). The diverged one counts as not solved, by name.
    #[test]
    fn seeds_that_did_not_solve_or_finish_count_against_the_solved_fraction() {
        let cfg = crate::config::load(None, &[]).expect("config");
        let mut diverged = seed(5, 0.0, Some((90, 8000)), vec![(100, 50.0)]);
        diverged.final_greedy = None;
        let seeds = vec![
            seed(0, 500.0, Some((100, 9000)), vec![(100, 10.0)]),
            seed(1, 500.0, Some((120, 11000)), vec![(100, 20.0)]),
            seed(2, 136.0, None, vec![(100, 5.0)]),
            seed(3, 500.0, Some((80, 7000)), vec![(100, 30.0)]),
            seed(4, 95.0, None, vec![(100, 7.0)]),
            diverged,
        ];
        let summary = Summary::new(&cfg, seeds);
        assert_eq!(summary.solved, 3);
        assert_eq!(summary.not_finished, vec![5]);
        assert_eq!(summary.solved_interval, Some(stats::wilson(3, 6)));
        // The diverged seed's final score is CartPole's lowest return, 0.
        assert_eq!(summary.not_finished_score, Some(0.0));
        assert_eq!(
            summary.final_scores(),
            vec![500.0, 500.0, 136.0, 500.0, 95.0, 0.0]
        );
        assert_eq!(
            summary.metrics[0].seeds, 6,
            "every seed counts in the final score"
        );
        assert_eq!(summary.metrics[0].mean.value, 1731.0 / 6.0);
        let md = summary.markdown();
        assert!(md.contains("6 seeds (5 finished)"), "{md}");
        assert!(
            md.contains("on 3/6 (95 % interval of the fraction [0.19, 0.81])"),
            "{md}"
        );
        assert!(
            md.contains("Not finished (failed, diverged or interrupted; counted as not solved and at a final score of 0.0, the lowest an episode can get): seed 5"),
            "{md}"
        );
        // Six seeds: intervals are printed.
        assert!(
            md.contains("| final greedy score | ") && md.contains(" ["),
            "{md}"
        );
    }
}
