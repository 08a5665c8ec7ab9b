//! `trainer train --seeds`: a group folder with one ordinary run folder per
//! seed, each seed's returns exactly those of the seed trained alone (one
//! machine, one update path), seeds that eval loads, the report
//! (summary.json, summary.md, curves.png), Ctrl-C and --resume of the whole
//! group, and `trainer compare`.

mod common;

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

fn returns(run: &Path) -> Vec<(u64, u64, f64, u64)> {
    common::metrics_rows(run)
}

fn seed_dir(group: &Path, seed: u64) -> std::path::PathBuf {
    std::fs::read_dir(group)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().contains(&format!("__{seed}__")))
        })
        .unwrap_or_else(|| panic!("no folder for seed {seed} in {}", group.display()))
}

#[test]
fn a_group_trains_every_seed_as_alone_and_reports_over_them() {
    let dir = common::temp_dir("group");
    let group = dir.join("g");
    let set = [
        "--set",
        "total_timesteps=3000",
        "--set",
        "eval_frequency=1000",
        "--set",
        "eval_during_episodes=2",
    ];
    let out = common::trainer()
        .args(["train", "--quiet", "--seeds", "0-2", "--jobs", "2", "--run-dir"])
        .arg(&group)
        .args(set)
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("| final greedy score | ") && stdout.contains("cartpole ddqn, 3 seeds (3 finished)"),
        "{stdout}"
    );

    // Seed 1 alone gives the same episodes, step for step and return for return.
    let alone = dir.join("alone");
    let out = common::trainer()
        .args(["train", "--quiet", "--seed", "1", "--run-dir"])
        .arg(&alone)
        .args(set)
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let in_group = seed_dir(&group, 1);
    assert_eq!(
        returns(&in_group),
        returns(&alone),
        "seed 1 in a group of 3 and alone"
    );
    assert!(!returns(&alone).is_empty());

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(group.join("summary.json")).unwrap_or_default())
            .expect("summary.json");
    let seeds = summary["seeds"].as_array().cloned().unwrap_or_default();
    assert_eq!(seeds.len(), 3);
    let greedy: Vec<f64> = seeds.iter().filter_map(|s| s["final_greedy"].as_f64()).collect();
    let mean = summary["metrics"][0]["mean"]["value"]
        .as_f64()
        .unwrap_or(f64::NAN);
    assert!(
        (mean - greedy.iter().sum::<f64>() / 3.0).abs() < 1e-9,
        "the mean of the seeds' eval.json means"
    );
    assert!(
        image::open(group.join("curves.png")).is_ok(),
        "curves.png decodes"
    );
    // Each seed folder is an ordinary run folder: eval loads it.
    let out = common::trainer()
        .args(["eval", "--episodes", "1", "--run"])
        .arg(seed_dir(&group, 2))
        .output()
        .expect("eval runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // The default jobs (the CPU's cores): the run says how it trains and with which update.
    let threaded = dir.join("b");
    let out = common::trainer()
        .args(["train", "--seeds", "0-2", "--run-dir"])
        .arg(&threaded)
        .args(set)
        .output()
        .expect("trainer runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("each on its own thread as `trainer train --seed S` alone")
            && stderr.contains("; update: direct"),
        "{stderr}"
    );
    for seed in 0..3 {
        let run = seed_dir(&threaded, seed);
        assert!(run.join("eval.json").is_file() && run.join("checkpoints/latest.safetensors").is_file());
        assert_eq!(returns(&run), returns(&seed_dir(&group, seed)), "seed {seed}");
    }

    // Two groups side by side: a group against itself is no improvement
    // (ties count half), whatever the resample.
    let plot = dir.join("compare.png");
    let profile = dir.join("profile.png");
    let out = common::trainer()
        .arg("compare")
        .args([&group, &group])
        .arg("--out")
        .arg(&plot)
        .arg("--profile")
        .arg(&profile)
        .output()
        .expect("compare runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.starts_with("| | g | g |")
            && table.contains("| final greedy score, IQM |")
            // Three seeds: values, and no interval (fewer than 5 seeds).
            && table.contains("| P(run beats a run of g) [95 % CI] | - | 0.50 (no interval: 3 seeds) |")
            && table.contains("(no interval: 3 seeds) |"),
        "{table}"
    );
    assert!(image::open(&plot).is_ok());
    assert!(
        image::open(&profile).is_ok_and(|i| i.width() == 960),
        "profile.png decodes"
    );
    let out = common::trainer()
        .args(["compare"])
        .arg(&alone)
        .output()
        .expect("compare runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("is not a group folder"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn ctrl_c_saves_every_seed_and_resume_finishes_the_group() {
    let dir = common::temp_dir("group-interrupt");
    let child = common::trainer()
        .args(["train", "--quiet", "--seeds", "0-3", "--jobs", "4", "--run-dir"])
        .arg(&dir)
        .args([
            "--set",
            "total_timesteps=500000",
            "--set",
            "checkpoint_frequency=400000",
            "--set",
            "eval_frequency=0",
        ])
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("trainer starts");
    let start = Instant::now();
    while !std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .any(|e| common::metrics_rows(&e.path()).len() >= 20)
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no episodes within a minute"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let sent = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    assert!(sent.is_ok_and(|s| s.success()));
    let out = child.wait_with_output().expect("trainer exits");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("continue with: trainer train --resume"),
        "{stderr}"
    );
    let saved = (0..4)
        .filter(|&s| seed_dir(&dir, s).join("checkpoints/resume.safetensors").is_file())
        .count();
    assert_eq!(
        saved, 4,
        "with --jobs 4, every seed is under way and saves its state"
    );

    let out = common::trainer()
        .args(["train", "--quiet", "--resume"])
        .arg(&dir)
        .args(["--set", "total_timesteps=3000"])
        .output()
        .expect("resume runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("4 seeds (4 finished)"));
    for s in 0..4 {
        assert!(seed_dir(&dir, s).join("eval.json").is_file(), "seed {s} finished");
    }
    // Resuming a finished group trains nothing and reports it again.
    let out = common::trainer()
        .args(["train", "--quiet", "--resume"])
        .arg(&dir)
        .output()
        .expect("resume runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("4 seeds (4 finished)"));
    std::fs::remove_dir_all(&dir).ok();
}

/// A table group whose seed was stopped (it keeps a latest table but no
/// resume state, as tables never write one) resumes by training that seed
/// again in its own folder.
#[test]
fn a_table_group_resumes_a_stopped_seed_from_the_start() {
    let dir = common::temp_dir("group-tables");
    let train = |extra: &[&str]| {
        common::trainer()
            .args(["train", "--quiet"])
            .args(extra)
            .args(["--set", "max_episodes=200", "--set", "eval_frequency=0"])
            .output()
            .expect("trainer runs")
    };
    let group = dir.to_string_lossy().into_owned();
    let out = train(&[
        "--env",
        "mountaincar",
        "--algo",
        "qlearning",
        "--seeds",
        "0-1",
        "--run-dir",
        &group,
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stopped = seed_dir(&dir, 1);
    let before = returns(&stopped);
    std::fs::remove_file(stopped.join("eval.json")).ok();
    let out = train(&["--resume", &group]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stopped.join("eval.json").is_file());
    assert_eq!(
        returns(&stopped),
        before,
        "trained again from the start, the same seed gives the same episodes"
    );
    std::fs::remove_dir_all(&dir).ok();
}
