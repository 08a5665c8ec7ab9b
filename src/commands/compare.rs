//! `trainer compare GROUP_A GROUP_B ...`: several groups of seeds side by
//! side, so that "does this change help?" is one command, with the
//! statistics of rliable (Agarwal et al. 2021): a table of each group's
//! seeds solved, IQM and mean of the final greedy scores (95 % stratified
//! bootstrap intervals) and the probability that a run of each group beats
//! a run of the first (with its interval); the IQM learning curves with
//! bands on one plot, and the performance profiles (the fraction of runs
//! scoring above each score) on another.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::PathBuf;

use crate::error::Error;
use crate::group::{self, Group, report};
use crate::metrics::plot;
use crate::stats::{self, Estimate};

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Group folders written by `trainer train --seeds`.
    #[arg(required = true, value_name = "GROUP")]
    pub groups: Vec<PathBuf>,
    /// Where the curves go (default: compare.png in the current folder).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Where the performance profiles go (default: profile.png in the
    /// current folder).
    #[arg(long, value_name = "FILE")]
    pub profile: Option<PathBuf>,
}

/// `trainer compare`: reads the groups (writing nothing into them), prints
/// the table and writes the plot.
pub fn run(args: CompareArgs) -> anyhow::Result<()> {
    let mut columns = Vec::new();
    let mut curves = Vec::new();
    let mut threshold = 0.0;
    for dir in &args.groups {
        if !Group::is_group(dir) {
            return Err(Error::Input(format!(
                "{} is not a group folder (no group.json); make one with trainer train --seeds",
                dir.display()
            ))
            .into());
        }
        let group = Group::open(dir)?;
        let cfg = group::config_of(&group)?;
        let summary = group::summarize(&group, &cfg)?;
        threshold = cfg.common.solved_threshold;
        let label = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string());
        curves.push((label.clone(), report::iqm_curve(&summary.seeds)));
        columns.push((label, summary));
    }
    print!("{}", table(&columns));
    let out = args.out.unwrap_or_else(|| PathBuf::from("compare.png"));
    report::write_curves(
        &out,
        "IQM of the rolling mean over seeds, 95 % bands",
        &curves,
        threshold,
    )?;
    println!("curves: {}", out.display());
    let profile = args.profile.unwrap_or_else(|| PathBuf::from("profile.png"));
    report::write_profiles(&profile, &profiles(&columns), threshold)?;
    println!("performance profiles: {}", profile.display());
    Ok(())
}

/// Points on the score axis of the performance profiles.
const PROFILE_POINTS: usize = 101;

/// Each group's performance profile over the final greedy scores, at
/// `PROFILE_POINTS` thresholds from the lowest score to the highest.
fn profiles(columns: &[(String, report::Summary)]) -> Vec<(String, Vec<(f64, Estimate)>)> {
    let all: Vec<f64> = columns.iter().flat_map(|(_, s)| s.final_scores()).collect();
    let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
    let thresholds: Vec<f64> = (0..PROFILE_POINTS)
        .map(|i| lo + (hi - lo) * i as f64 / (PROFILE_POINTS - 1) as f64)
        .collect();
    columns
        .iter()
        .map(|(label, s)| {
            let bands = stats::profile_with_bands(&s.final_scores(), &thresholds);
            (label.clone(), thresholds.iter().copied().zip(bands).collect())
        })
        .collect()
}

/// One column per group: seeds solved, the probability of improvement
/// over the first group, then each metric's IQM and mean.
fn table(columns: &[(String, report::Summary)]) -> String {
    let mut out = String::from("| |");
    for (label, _) in columns {
        out += &format!(" {label} |");
    }
    out += "\n|---|";
    out += &"---|".repeat(columns.len());
    out += "\n| seeds solved |";
    for (_, s) in columns {
        out += &match plot::drawn_threshold(s.solved_threshold) {
            Some(_) => format!(" {}/{} |", s.solved, s.seeds.len()),
            None => " - (no threshold) |".to_string(),
        };
    }
    if let Some((first, base)) = columns.first() {
        out += &format!("\n| P(run beats a run of {first}) [95 % CI] |");
        let base = base.final_scores();
        for (i, (_, s)) in columns.iter().enumerate() {
            out += &match i {
                0 => " - |".to_string(),
                _ => {
                    let p =
                        stats::bootstrap_pair(&s.final_scores(), &base, stats::probability_of_improvement);
                    let seeds = s.seeds.len().min(base.len());
                    match seeds >= stats::MIN_SEEDS_FOR_AN_INTERVAL {
                        true => format!(" {:.2} [{:.2}, {:.2}] |", p.value, p.low, p.high),
                        false => format!(" {:.2} (no interval: {seeds} seeds) |", p.value),
                    }
                }
            };
        }
    }
    out += "\n";
    let names: Vec<String> = columns
        .first()
        .map(|(_, s)| s.metrics.iter().map(|m| m.name.clone()).collect())
        .unwrap_or_default();
    for (i, name) in names.iter().enumerate() {
        for (which, pick) in [("IQM", 0), ("mean", 1)] {
            out += &format!("| {name}, {which} |");
            for (_, s) in columns {
                let m = &s.metrics[i];
                out += &format!(
                    " {} |",
                    report::shown(if pick == 0 { &m.iqm } else { &m.mean }, m.seeds)
                );
            }
            out += "\n";
        }
    }
    out
}
