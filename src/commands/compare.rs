//! `trainer compare GROUP_A GROUP_B ...`: several groups of seeds side by
//! side, so that "does this change help?" is one command: a table of each
//! group's IQM and mean (95 % intervals) and seeds solved, and their IQM
//! learning curves with bands on one plot.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::PathBuf;

use crate::error::Error;
use crate::group::{self, Group, report};

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Group folders written by `trainer train --seeds`.
    #[arg(required = true, value_name = "GROUP")]
    pub groups: Vec<PathBuf>,
    /// Where the curves go (default: compare.png in the current folder).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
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
    Ok(())
}

/// One column per group: seeds solved, then each metric's IQM and mean.
fn table(columns: &[(String, report::Summary)]) -> String {
    let mut out = String::from("| |");
    for (label, _) in columns {
        out += &format!(" {label} |");
    }
    out += "\n|---|";
    out += &"---|".repeat(columns.len());
    out += "\n| seeds solved |";
    for (_, s) in columns {
        let finished = s.seeds.iter().filter(|r| r.final_greedy.is_some()).count();
        out += &format!(" {}/{finished} |", s.solved);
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
                    report::interval(if pick == 0 { &m.iqm } else { &m.mean })
                );
            }
            out += "\n";
        }
    }
    out
}
