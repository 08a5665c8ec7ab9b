//! `trainer sweep`: the course's "best possible learning, fast and short,
//! by tuning bins and reward only, code and algorithm fixed", as a measured
//! grid. Every (bins, shaping, seed) cell trains the same tabular learner
//! from the same base config, in parallel on all cores, and reports
//! (a) episodes until the 100-episode mean of *unshaped* returns reaches the
//! env's threshold, (b) the greedy mean over 100 evaluation episodes at the
//! end, (c) wall time. Results go to a CSV, a Markdown table and a heatmap.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use plotters::prelude::*;
use serde::Serialize;

use crate::agent::tabular;
use crate::config::Config;
use crate::envs;
use crate::error::{Error, Result};
use crate::eval::greedy::{self, FINAL_EVAL_SEED_OFFSET};
use crate::metrics::csv as csv_format;
use crate::metrics::plot;
use crate::metrics::window::RollingWindow;
use crate::shaping::Potential;
use crate::train::tabular::{EpisodeEnd, Flow};

/// Episodes in the rolling mean that must reach the threshold.
pub const WINDOW: usize = 100;

/// The grid.
#[derive(Debug, Clone)]
pub struct Grid {
    pub base: Config,
    pub bins: Vec<Vec<usize>>,
    pub shapings: Vec<(Potential, f64)>,
    pub seeds: Vec<u64>,
    pub eval_episodes: usize,
    pub jobs: usize,
}

/// One trained cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub bins: Vec<usize>,
    pub potential: Potential,
    pub scale: f64,
    pub seed: u64,
    /// First episode at which the 100-episode mean reached the threshold.
    pub episodes_to_threshold: Option<u64>,
    pub greedy_mean: f64,
    pub wall_seconds: f64,
    pub steps: u64,
    pub episodes: u64,
}

/// Parses `10x10,20x20` (one count per observation dimension, `x` between).
pub fn parse_bins(text: &str) -> Result<Vec<Vec<usize>>> {
    text.split(',')
        .map(|spec| {
            spec.split('x')
                .map(|n| n.trim().parse::<usize>())
                .collect::<std::result::Result<Vec<_>, _>>()
                .map_err(|_| Error::Input(format!("--bins '{text}': '{spec}' is not like 20x20")))
        })
        .collect()
}

/// Parses `none,energy:10,height:100` (a potential and its scale; none needs no scale).
pub fn parse_shapings(text: &str) -> Result<Vec<(Potential, f64)>> {
    text.split(',')
        .map(|item| {
            let (name, scale) = item.split_once(':').unwrap_or((item, "1"));
            let bad = || {
                Error::Input(format!(
                    "--shaping '{text}': '{item}' is not NAME[:SCALE] with NAME one of {}",
                    Potential::NAMES
                ))
            };
            let potential: Potential = toml::Value::String(name.trim().to_string())
                .try_into()
                .map_err(|_| bad())?;
            let scale: f64 = scale.trim().parse().map_err(|_| bad())?;
            Ok((potential, scale))
        })
        .collect()
}

/// Parses `0-9` or `0,3,5`.
/// The most seeds one sweep runs (per bins × shaping cell).
pub const MAX_SEEDS: u64 = 100_000;
/// The most runs a sweep trains at once.
pub const MAX_JOBS: usize = 1024;

pub fn parse_seeds(text: &str) -> Result<Vec<u64>> {
    let bad = || {
        Error::Input(format!(
            "--seeds '{text}': expected a range like 0-9 or a list like 0,3,5"
        ))
    };
    let too_many = |n: u64| Error::Input(format!("--seeds '{text}' is {n} seeds; at most {MAX_SEEDS}"));
    let seeds: Vec<u64> = if let Some((a, b)) = text.split_once('-') {
        let (a, b): (u64, u64) = (
            a.trim().parse().map_err(|_| bad())?,
            b.trim().parse().map_err(|_| bad())?,
        );
        if a > b {
            return Err(bad());
        }
        if b - a >= MAX_SEEDS {
            return Err(too_many((b - a).saturating_add(1)));
        }
        (a..=b).collect()
    } else {
        let parts = text.split(',');
        if parts.clone().count() as u64 > MAX_SEEDS {
            return Err(too_many(parts.count() as u64));
        }
        parts
            .map(|s| s.trim().parse().map_err(|_| bad()))
            .collect::<Result<_>>()?
    };
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(Error::Input(format!(
            "--seeds '{text}' names seed {} twice",
            w[0]
        )));
    }
    Ok(seeds)
}

/// Every cell's config, checked before any work starts.
fn cell_configs(grid: &Grid) -> Result<Vec<Config>> {
    let mut out = Vec::new();
    for bins in &grid.bins {
        for &(potential, scale) in &grid.shapings {
            for &seed in &grid.seeds {
                let mut cfg = grid.base.clone();
                cfg.tabular.bins = bins.clone();
                (cfg.common.shaping, cfg.common.shaping_scale) = (potential, scale);
                (cfg.common.seed, cfg.common.early_stop) = (seed, false);
                cfg.validate().map_err(|m| {
                    Error::Input(format!(
                        "sweep cell bins {bins:?}, shaping {}: {m}",
                        potential.name()
                    ))
                })?;
                out.push(cfg);
            }
        }
    }
    Ok(out)
}

/// Trains one cell.
fn run_cell(cfg: &Config, eval_episodes: usize) -> Result<Cell> {
    let started = Instant::now();
    let threshold = envs::make(cfg.common.env, 0, cfg.pixel_settings())?.reward_threshold();
    let mut window = RollingWindow::new(WINDOW);
    let mut reached = None;
    let mut on_episode = |end: &EpisodeEnd, _: &tabular::QTable| {
        window.push(end.episodic_return);
        if reached.is_none() && window.is_full() && window.mean() >= threshold {
            reached = Some(end.episode);
        }
        Ok(Flow::Continue)
    };
    let run = crate::train::tabular::learn(cfg, &mut on_episode)?;
    let disc = cfg.discretizer()?;
    let table = &run.table;
    let greedy = greedy::returns_on_fresh_env(
        cfg,
        &|obs: &[f32]| table.greedy(disc.index(obs)),
        FINAL_EVAL_SEED_OFFSET,
        eval_episodes,
    )?;
    Ok(Cell {
        bins: cfg.tabular.bins.clone(),
        potential: cfg.common.shaping,
        scale: cfg.common.shaping_scale,
        seed: cfg.common.seed,
        episodes_to_threshold: reached,
        greedy_mean: crate::eval::summary::mean_std(&greedy).0,
        wall_seconds: started.elapsed().as_secs_f64(),
        steps: run.steps,
        episodes: run.returns.len() as u64,
    })
}

/// Trains every cell, `grid.jobs` at a time; `on_done(done, total)` after each.
pub fn run(grid: &Grid, on_done: &(dyn Fn(usize, usize) + Sync)) -> Result<Vec<Cell>> {
    let configs = cell_configs(grid)?;
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Cell>>>> = Mutex::new((0..configs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..grid.jobs.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(cfg) = configs.get(i) else { break };
                    let cell = run_cell(cfg, grid.eval_episodes);
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(cell);
                    }
                    on_done(done.fetch_add(1, Ordering::SeqCst) + 1, configs.len());
                }
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err(Error::Input("a sweep cell did not run".into()))))
        .collect()
}

/// Label of a shaping, e.g. `energy×100` or `none`.
pub fn shaping_label(potential: Potential, scale: f64) -> String {
    match potential {
        Potential::None => "none".into(),
        p => format!("{}×{scale}", p.name()),
    }
}

fn bins_label(bins: &[usize]) -> String {
    bins.iter().map(|b| b.to_string()).collect::<Vec<_>>().join("x")
}

/// Cells grouped by (bins, shaping), in grid order, with their summary.
#[derive(Debug, Clone)]
pub struct Summary {
    pub bins: Vec<usize>,
    pub potential: Potential,
    pub scale: f64,
    pub seeds: usize,
    pub reached: usize,
    /// Median over seeds, counting a seed that never reached as "never":
    /// None when half or more never did.
    pub median_episodes: Option<u64>,
    pub mean_greedy: f64,
    pub mean_wall: f64,
}

pub fn summarise(cells: &[Cell]) -> Vec<Summary> {
    let mut groups: Vec<Summary> = Vec::new();
    for c in cells {
        let found = groups
            .iter()
            .position(|g| g.bins == c.bins && g.potential == c.potential && g.scale == c.scale);
        if found.is_none() {
            groups.push(Summary {
                bins: c.bins.clone(),
                potential: c.potential,
                scale: c.scale,
                seeds: 0,
                reached: 0,
                median_episodes: None,
                mean_greedy: 0.0,
                mean_wall: 0.0,
            });
        }
    }
    for g in &mut groups {
        let members: Vec<&Cell> = cells
            .iter()
            .filter(|c| c.bins == g.bins && c.potential == g.potential && c.scale == g.scale)
            .collect();
        g.seeds = members.len();
        g.reached = members
            .iter()
            .filter(|c| c.episodes_to_threshold.is_some())
            .count();
        let mut eps: Vec<u64> = members
            .iter()
            .map(|c| c.episodes_to_threshold.unwrap_or(u64::MAX))
            .collect();
        eps.sort_unstable();
        g.median_episodes = eps
            .get((eps.len().max(1) - 1) / 2)
            .copied()
            .filter(|&e| e != u64::MAX);
        g.mean_greedy = members.iter().map(|c| c.greedy_mean).sum::<f64>() / g.seeds.max(1) as f64;
        g.mean_wall = members.iter().map(|c| c.wall_seconds).sum::<f64>() / g.seeds.max(1) as f64;
    }
    groups
}

/// Best first: most seeds reaching the threshold, then fewest median
/// episodes, then highest greedy mean.
pub fn ranked(mut groups: Vec<Summary>) -> Vec<Summary> {
    groups.sort_by(|a, b| {
        b.reached
            .cmp(&a.reached)
            .then(
                a.median_episodes
                    .unwrap_or(u64::MAX)
                    .cmp(&b.median_episodes.unwrap_or(u64::MAX)),
            )
            .then(b.mean_greedy.total_cmp(&a.mean_greedy))
    });
    groups
}

/// One row of `sweep.csv`: a cell of the grid (an empty
/// `episodes_to_threshold` when the run never got there).
#[derive(Serialize)]
struct SweepRow<'a> {
    bins: String,
    shaping: &'a str,
    #[serde(serialize_with = "csv_format::shortest")]
    scale: f64,
    seed: u64,
    episodes_to_threshold: Option<u64>,
    #[serde(serialize_with = "csv_format::places2")]
    greedy_mean: f64,
    #[serde(serialize_with = "csv_format::places3")]
    wall_seconds: f64,
    steps: u64,
    episodes: u64,
}

/// Writes `sweep.csv`: one row per cell, with a header.
pub fn write_csv(path: &Path, cells: &[Cell]) -> Result<()> {
    let mut out = ::csv::Writer::from_path(path).map_err(|e| csv_format::csv_error(path, e))?;
    for c in cells {
        let row = SweepRow {
            bins: bins_label(&c.bins),
            shaping: c.potential.name(),
            scale: c.scale,
            seed: c.seed,
            episodes_to_threshold: c.episodes_to_threshold,
            greedy_mean: c.greedy_mean,
            wall_seconds: c.wall_seconds,
            steps: c.steps,
            episodes: c.episodes,
        };
        out.serialize(row).map_err(|e| csv_format::csv_error(path, e))?;
    }
    out.flush().map_err(|e| Error::io(path, e))
}

/// What the Markdown table's headers say: the threshold, the episode budget
/// and the greedy evaluation's length.
pub struct TableLabels {
    pub threshold: f64,
    pub max_episodes: u64,
    pub eval_episodes: usize,
}

pub fn markdown(groups: &[Summary], labels: &TableLabels) -> String {
    let TableLabels {
        threshold,
        max_episodes,
        eval_episodes,
    } = labels;
    let mut out = format!(
        "| bins | shaping | seeds reaching {threshold} | median episodes to {threshold} ({WINDOW}-episode mean) | greedy mean ({eval_episodes} episodes) | wall s per run |\n|---|---|---|---|---|---|\n"
    );
    for g in groups {
        let median = g
            .median_episodes
            .map(|e| e.to_string())
            .unwrap_or_else(|| format!("> {max_episodes}"));
        let _ = writeln!(
            out,
            "| {} | {} | {}/{} | {median} | {:.1} | {:.2} |",
            bins_label(&g.bins),
            shaping_label(g.potential, g.scale),
            g.reached,
            g.seeds,
            g.mean_greedy,
            g.mean_wall
        );
    }
    out
}

/// A heatmap: bins down, shapings across, colour = median episodes to the
/// threshold (green fast, red slow, grey when half the seeds or more never
/// got there), the number and the seeds that reached it in each cell.
pub fn write_heatmap(path: &Path, title: &str, groups: &[Summary], max_episodes: u64) -> Result<()> {
    let mut rows: Vec<Vec<usize>> = Vec::new();
    let mut cols: Vec<(Potential, f64)> = Vec::new();
    for g in groups {
        if !rows.contains(&g.bins) {
            rows.push(g.bins.clone());
        }
        if !cols.contains(&(g.potential, g.scale)) {
            cols.push((g.potential, g.scale));
        }
    }
    let (cell_w, cell_h, left, top) = (110i32, 44i32, 90i32, 60i32);
    let width = (left + cell_w * cols.len() as i32 + 20) as u32;
    let height = (top + cell_h * rows.len() as i32 + 30) as u32;
    plot::write_png(path, (width, height), "the heatmap", |root| {
        let text = plot::register_font();
        root.fill(&WHITE)?;
        let font = |size| ("sans-serif", size).into_font();
        if text {
            root.draw(&Text::new(title.to_string(), (10, 10), font(18)))?;
            root.draw(&Text::new("bins", (10, top - 20), font(13)))?;
        }
        for (ci, &(p, s)) in cols.iter().enumerate() {
            if text {
                root.draw(&Text::new(
                    shaping_label(p, s),
                    (left + ci as i32 * cell_w + 6, top - 20),
                    font(13),
                ))?;
            }
        }
        for (ri, bins) in rows.iter().enumerate() {
            let y = top + ri as i32 * cell_h;
            if text {
                root.draw(&Text::new(bins_label(bins), (10, y + cell_h / 2 - 7), font(13)))?;
            }
            for (ci, &(p, s)) in cols.iter().enumerate() {
                let x = left + ci as i32 * cell_w;
                let g = groups
                    .iter()
                    .find(|g| &g.bins == bins && g.potential == p && g.scale == s);
                let (color, label) = match g.and_then(|g| g.median_episodes.map(|m| (g, m))) {
                    Some((g, m)) => {
                        let t = (m as f64 / max_episodes.max(1) as f64).clamp(0.0, 1.0);
                        let c = RGBColor((60.0 + 195.0 * t) as u8, (200.0 - 150.0 * t) as u8, 80);
                        (c, format!("{m} ({}/{})", g.reached, g.seeds))
                    }
                    None => (
                        RGBColor(200, 200, 200),
                        g.map(|g| format!("> {max_episodes} ({}/{})", g.reached, g.seeds))
                            .unwrap_or_default(),
                    ),
                };
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell_w - 2, y + cell_h - 2)],
                    color.filled(),
                ))?;
                if text {
                    root.draw(&Text::new(label, (x + 6, y + cell_h / 2 - 7), font(13)))?;
                }
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_grid_flags_and_names_bad_parts() {
        assert_eq!(
            parse_bins("10x10, 20x30").ok(),
            Some(vec![vec![10, 10], vec![20, 30]])
        );
        assert!(parse_bins("10xa").is_err());
        assert_eq!(
            parse_shapings("none,energy:100").ok(),
            Some(vec![(Potential::None, 1.0), (Potential::Energy, 100.0)])
        );
        let err = parse_shapings("speed:2")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("'speed:2' is not NAME[:SCALE]"), "{err}");
        assert_eq!(parse_seeds("0-3").ok(), Some(vec![0, 1, 2, 3]));
        assert_eq!(parse_seeds("4,7").ok(), Some(vec![4, 7]));
        assert!(parse_seeds("3-1").is_err());
    }

    #[test]
    fn summary_median_counts_never_as_worst_and_ranks_best_first() {
        let cell = |bins: usize, reached: Option<u64>, seed| Cell {
            bins: vec![bins, bins],
            potential: Potential::None,
            scale: 1.0,
            seed,
            episodes_to_threshold: reached,
            greedy_mean: -120.0,
            wall_seconds: 0.1,
            steps: 1,
            episodes: 1,
        };
        let cells = vec![
            cell(10, Some(900), 0),
            cell(10, None, 1),
            cell(10, Some(700), 2),
            cell(20, None, 0),
            cell(20, None, 1),
            cell(20, Some(100), 2),
        ];
        let groups = ranked(summarise(&cells));
        assert_eq!(groups[0].bins, vec![10, 10]);
        assert_eq!((groups[0].reached, groups[0].median_episodes), (2, Some(900)));
        assert_eq!((groups[1].reached, groups[1].median_episodes), (1, None));
    }
}
