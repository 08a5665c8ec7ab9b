//! Beyond one machine, for real on this one: a group's seeds as tasks of a
//! local Ray instance (a task killed mid-run and resumed, then the same
//! report as the threads path, row for row), an Optuna study shared by two workers on one
//! journal file (`scripts/tune`), and the SLURM array script that
//! `--emit slurm` writes, checked by shellcheck. Ray, Optuna and
//! shellcheck come from scripts/python-extras (scripts/test calls it).

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Each seed's folder in a group, by seed.
fn seed_dirs(group: &Path) -> Vec<(u64, PathBuf)> {
    let Ok(text) = std::fs::read_to_string(group.join("group.json")) else {
        return Vec::new(); // not written yet
    };
    let members: serde_json::Value = serde_json::from_str(&text).expect("json");
    members["seeds"]
        .as_array()
        .expect("seeds")
        .iter()
        .map(|m| {
            (
                m["seed"].as_u64().expect("seed"),
                group.join(m["dir"].as_str().expect("dir")),
            )
        })
        .collect()
}

/// summary.json's rows by seed, without the folder names (they differ by group).
fn seed_rows(group: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(group.join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("json");
    let mut rows = summary["seeds"].as_array().expect("seeds").clone();
    for row in &mut rows {
        row.as_object_mut().expect("row").remove("run");
    }
    rows
}

/// The venv's Python has `module`, else this test cannot run here.
fn require(module: &str) {
    let py = common::python();
    let ok = std::process::Command::new(&py)
        .args(["-c", &format!("import {module}")])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} cannot import {module}; scripts/test (or scripts/python-extras {module}) installs it",
        py.display()
    );
}

const SMALL: [&str; 8] = [
    "--set",
    "total_timesteps=8000",
    "--set",
    "eval_frequency=2000",
    "--set",
    "eval_during_episodes=2",
    "--set",
    "eval_episodes=10",
];

#[test]
fn a_group_on_local_ray_reports_as_the_threads_path_and_resumes_a_killed_task() {
    require("ray");
    let dir = common::temp_dir("ray");
    let (threads, ray) = (dir.join("threads"), dir.join("ray"));
    let out = common::trainer()
        .args(["train", "--quiet", "--seeds", "0-3", "--jobs", "2", "--run-dir"])
        .arg(&threads)
        .args(SMALL)
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // The same seeds as 4 Ray tasks, 2 at a time; seed 0's trainer is
    // stopped by SIGTERM (as a preemption would) once it is under way.
    let group = common::trainer()
        .args([
            "train",
            "--seeds",
            "0-3",
            "--jobs",
            "2",
            "--ray",
            "local",
            "--run-dir",
        ])
        .arg(&ray)
        .args(SMALL)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("trainer starts");
    let start = Instant::now();
    let killed = loop {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "seed 0 never got under way"
        );
        let seed0 = seed_dirs(&ray).into_iter().find(|(s, _)| *s == 0).map(|(_, d)| d);
        let under_way = seed0.as_ref().and_then(|d| {
            let rows = std::fs::read_to_string(d.join("metrics.csv"))
                .ok()?
                .lines()
                .count();
            let pid: i32 = std::fs::read_to_string(d.join(".trainer.lock"))
                .ok()?
                .trim()
                .parse()
                .ok()?;
            (rows > 20).then_some(pid)
        });
        if let Some(pid) = under_way {
            // SAFETY: a signal to the seed's own trainer process.
            unsafe { libc::kill(pid, libc::SIGTERM) };
            break seed0.expect("seed 0's folder");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = group.wait_with_output().expect("trainer ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a seed did not finish, so the group says so: {stderr}"
    );
    assert!(
        stderr.contains("error: seed 0: stopped by a signal; its state is saved")
            && stderr.contains("--ray local"),
        "{stderr}"
    );
    assert!(killed.join("checkpoints/resume.safetensors").is_file());
    assert!(!killed.join("eval.json").is_file());
    let finished = seed_rows(&ray);
    assert_eq!(finished.len(), 4, "the report lists every seed, finished or not");

    // The rest on Ray again: only seed 0 trains, from its saved state.
    let out = common::trainer()
        .args(["train", "--quiet", "--ray", "local", "--resume"])
        .arg(&ray)
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(killed.join("eval.json").is_file());
    // Every seed's report row is the threads path's, the killed one's too:
    // its resume was exact (save_replay).
    let (by_threads, by_ray) = (seed_rows(&threads), seed_rows(&ray));
    assert_eq!(by_ray.len(), 4);
    for (t, r) in by_threads.iter().zip(&by_ray) {
        assert_eq!(t, r, "the same report row on Ray as on threads");
    }
    let rows = common::metrics_rows(&killed);
    assert!(
        rows.last().is_some_and(|r| r.1 >= 7000),
        "seed 0 trained to its budget: {:?}",
        rows.last()
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_slurm_array_script_is_shellcheck_clean_and_a_task_requeues_itself_until_its_seed_finishes() {
    let dir = common::temp_dir("slurm");
    let group = dir.join("g");
    let out = common::trainer()
        .args(["train", "--seeds", "0-2", "--emit", "slurm", "--run-dir"])
        .arg(&group)
        .args(SMALL)
        .args(["--set", "total_timesteps=20000", "--set", "early_stop=false"])
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("3 array tasks") && stdout.contains("sbatch --dependency=afterany:"),
        "{stdout}"
    );
    let script = group.join("slurm.sh");
    let text = std::fs::read_to_string(&script).expect("slurm.sh");
    assert!(
        text.contains("#SBATCH --array=0-2\n") && text.contains("#SBATCH --requeue\n"),
        "{text}"
    );
    assert!(
        seed_dirs(&group)
            .iter()
            .all(|(_, d)| d.join("config.toml").is_file())
    );

    let shellcheck = common::python().with_file_name("shellcheck");
    let out = std::process::Command::new(&shellcheck)
        .arg(&script)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "{} ({e}); scripts/python-extras shellcheck installs it",
                shellcheck.display()
            )
        });
    assert!(
        out.status.success(),
        "shellcheck: {}",
        String::from_utf8_lossy(&out.stdout)
    );

    // Array task 1 as SLURM runs it, with an scontrol that notes requeues:
    // SIGTERM to the script mid-run, then the requeued task, then one more.
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).expect("bin");
    let log = dir.join("requeued");
    let fake = format!("#!/bin/sh\necho \"$@\" >> '{}'\n", log.display());
    std::fs::write(bin.join("scontrol"), fake).expect("scontrol");
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(bin.join("scontrol"), std::fs::Permissions::from_mode(0o755)).expect("chmod");
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let task = || {
        let mut c = std::process::Command::new("bash");
        c.arg(&script)
            .env("PATH", &path)
            .env("SLURM_ARRAY_TASK_ID", "1")
            .env("SLURM_JOB_ID", "77_1")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        c
    };
    let seed1 = seed_dirs(&group)
        .into_iter()
        .find(|(s, _)| *s == 1)
        .expect("seed 1")
        .1;
    let mut first = task().spawn().expect("bash runs");
    let start = Instant::now();
    while std::fs::read_to_string(seed1.join("metrics.csv")).map_or(0, |t| t.lines().count()) < 20 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "seed 1 never got under way"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: a signal to the script this test started (the batch shell).
    unsafe { libc::kill(first.id() as i32, libc::SIGTERM) };
    let status = first.wait().expect("the task ends");
    assert!(
        status.success(),
        "a task that saved and requeued itself ends well"
    );
    assert_eq!(
        std::fs::read_to_string(&log).unwrap_or_default(),
        "requeue 77_1\n"
    );
    assert!(seed1.join("checkpoints/resume.safetensors").is_file() && !seed1.join("eval.json").is_file());

    let out = task().output().expect("the requeued task runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        seed1.join("eval.json").is_file(),
        "the requeued task finished its seed"
    );
    assert_eq!(
        std::fs::read_to_string(&log).unwrap_or_default().lines().count(),
        1
    );
    let out = task().output().expect("once more");
    assert!(String::from_utf8_lossy(&out.stdout).contains("has finished; nothing to train"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn two_optuna_workers_share_one_journal_and_the_best_trial_is_a_config_that_trains() {
    require("optuna");
    let dir = common::temp_dir("tune");
    let space = dir.join("space.toml");
    std::fs::write(
        &space,
        "[learning_rate]\nlow = 1e-3\nhigh = 1e-2\nlog = true\n[hidden]\nchoices = [[32, 32], [64, 64]]\n",
    )
    .expect("space");
    let journal = dir.join("study.log");
    let worker = |trials: &str, seed: &str| {
        let mut c = std::process::Command::new(common::python());
        c.arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/tune.py"))
            .args(["--trainer", env!("CARGO_BIN_EXE_trainer")])
            .args([
                "--base",
                concat!(env!("CARGO_MANIFEST_DIR"), "/configs/cartpole_ddqn.toml"),
            ])
            .arg("--space")
            .arg(&space)
            .args([
                "--study",
                "tiny",
                "--seeds",
                "0-1",
                "--trials",
                trials,
                "--sampler-seed",
                seed,
            ])
            .arg("--storage")
            .arg(format!("journal:{}", journal.display()))
            .arg("--runs")
            .arg(dir.join("runs"))
            .args(["--set", "total_timesteps=1200", "--set", "learning_starts=200"])
            .args(["--set", "eval_frequency=0", "--set", "eval_episodes=5"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        c
    };
    let (a, b) = (
        worker("2", "1").spawn().expect("worker a"),
        worker("2", "2").spawn().expect("worker b"),
    );
    for w in [a, b] {
        let out = w.wait_with_output().expect("worker ends");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    // A trial whose rolling mean is below the threshold is stopped early
    // and recorded as pruned; its group saved its state.
    let out = worker("1", "4")
        .args(["--pruner", "threshold:1000", "--report-every", "0.5"])
        .args(["--set", "total_timesteps=200000", "--set", "early_stop=false"])
        .output()
        .expect("a pruned trial");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let pruned = dir.join("runs/tiny/trial-4");
    assert!(
        seed_dirs(&pruned)
            .iter()
            .all(|(_, d)| !d.join("eval.json").is_file()),
        "stopped before its budget"
    );
    let best = dir.join("best.toml");
    let out = worker("0", "3")
        .arg("--out")
        .arg(&best)
        .output()
        .expect("the best");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // The study as Optuna reads it back: 5 trials, numbered once each.
    let check = format!(
        "import optuna\nfrom optuna.storages.journal import JournalFileBackend, JournalStorage\n\
         s = optuna.load_study(study_name='tiny', storage=JournalStorage(JournalFileBackend({:?})))\n\
         print(sorted(t.number for t in s.trials), [t.state.name for t in sorted(s.trials, key=lambda t: t.number)], s.best_trial.number)",
        journal.display().to_string()
    );
    let out = std::process::Command::new(common::python())
        .args(["-c", &check])
        .output()
        .expect("python");
    let read = String::from_utf8_lossy(&out.stdout);
    let states = "['COMPLETE', 'COMPLETE', 'COMPLETE', 'COMPLETE', 'PRUNED']";
    assert!(
        read.starts_with(&format!("[0, 1, 2, 3, 4] {states} ")),
        "{read}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let best_number: u32 = read
        .split_whitespace()
        .last()
        .and_then(|n| n.parse().ok())
        .expect("best trial");
    for n in 0..4 {
        assert!(
            dir.join(format!("runs/tiny/trial-{n}/summary.json")).is_file(),
            "trial {n} trained its group"
        );
    }
    let text = std::fs::read_to_string(&best).expect("best.toml");
    assert!(
        text.starts_with(&format!(
            "# Found by scripts/tune, study tiny: trial {best_number} of 5"
        )),
        "{text}"
    );
    let out = common::trainer()
        .args(["train", "--quiet", "--set", "total_timesteps=300", "--config"])
        .arg(&best)
        .arg("--run-dir")
        .arg(dir.join("best-run"))
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_dir_all(&dir).ok();
}
