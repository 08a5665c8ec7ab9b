//! Ctrl-C (and SIGTERM) during training: the run stops at a step boundary, exits 130 (143) and
//! leaves a loadable checkpoint, a complete metrics.csv, complete event
//! files and a plot; `--resume` then continues the same step and episode
//! numbering, and (`save_replay`, the default) the run itself, bit for bit.

mod common;

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use trainer::checkpoint;
use trainer::model::{InitRng, QNetwork};

fn wait_for_rows(dir: &Path, rows: usize, limit: Duration) {
    let start = Instant::now();
    while common::metrics_rows(dir).len() < rows {
        assert!(start.elapsed() < limit, "no {rows} episodes within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A 500 000-step run with no periodic checkpoint before 400 000 steps:
/// whatever is saved when it is stopped, the signal handler saved.
fn start_long_run(dir: &Path) -> std::process::Child {
    common::trainer()
        .args(["train", "--quiet", "--force", "--run-dir"])
        .arg(dir)
        .args([
            "--set",
            "total_timesteps=500000",
            "--set",
            "checkpoint_frequency=400000",
        ])
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("trainer starts")
}

/// Sends `signal` (`-INT`, `-TERM`) to `child`.
fn signal(child: &std::process::Child, signal: &str) {
    let sent = std::process::Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status();
    assert!(sent.is_ok_and(|s| s.success()));
}

#[test]
fn sigint_saves_a_resumable_run_and_resume_continues_without_a_gap() {
    let dir = common::temp_dir("interrupt");
    let child = start_long_run(&dir);
    wait_for_rows(&dir, 40, Duration::from_secs(60));
    signal(&child, "-INT");
    let out = child.wait_with_output().expect("trainer exits");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("continue with: trainer train --resume"),
        "{stderr}"
    );
    let stopped_at: u64 = stderr
        .split("interrupted (Ctrl-C) at step ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .expect("the step is reported");

    // What was saved is whole and loadable.
    let net = QNetwork::mlp(4, &[16, 64, 16], 2, &mut InitRng::new(0)).expect("net");
    checkpoint::load(
        &net.vs,
        &dir.join("checkpoints/latest.safetensors"),
        "4 → [16, 64, 16] → 2",
    )
    .expect("latest loads");
    assert!(dir.join("checkpoints/resume.safetensors").is_file());
    assert!(
        image::open(dir.join("rewards.png")).is_ok(),
        "rewards.png decodes"
    );
    let before = common::metrics_rows(&dir);
    let tb = common::read_tensorboard(&dir);
    assert_eq!(
        common::points(&tb, "charts/episodic_return").len(),
        before.len(),
        "events complete"
    );
    let last = before.last().copied().expect("episodes");
    assert!(last.1 <= stopped_at);

    // Resume for 3000 more steps.
    let total = stopped_at + 3000;
    let out = common::trainer()
        .args(["train", "--quiet", "--resume"])
        .arg(&dir)
        .args(["--set", &format!("total_timesteps={total}")])
        .output()
        .expect("resume runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let after = common::metrics_rows(&dir);
    assert!(after.len() > before.len());
    assert_eq!(
        &after[..before.len()],
        &before[..],
        "earlier rows kept as they were"
    );
    for (i, row) in after.iter().enumerate() {
        assert_eq!(row.0, i as u64 + 1, "episodes numbered without a gap");
    }
    // The first resumed episode is the one under way at the stop (an
    // exact resume continues it): it began by then and ended after.
    let first = after[before.len()];
    assert!(
        first.1 > stopped_at && first.1 - first.3 <= stopped_at,
        "the first resumed episode ends at step {} after {} steps; stopped at {stopped_at}",
        first.1,
        first.3
    );
    let tb = common::read_tensorboard(&dir);
    let returns = common::points(&tb, "charts/episodic_return");
    assert_eq!(
        returns.len(),
        after.len(),
        "one point per episode across both event files"
    );
    let losses = common::points(&tb, "losses/td_loss");
    assert!(losses.last().is_some_and(|p| p.0 <= total && p.0 > stopped_at));
    std::fs::remove_dir_all(&dir).ok();
}

/// SIGTERM, as a scheduler or `timeout` sends it, is treated as Ctrl-C:
/// the run saves its resume state and exits 143 (128 + 15).
#[test]
fn sigterm_saves_a_resumable_run_and_exits_143() {
    let dir = common::temp_dir("sigterm");
    let child = start_long_run(&dir);
    wait_for_rows(&dir, 10, Duration::from_secs(60));
    signal(&child, "-TERM");
    let out = child.wait_with_output().expect("trainer exits");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(143), "{stderr}");
    assert!(stderr.contains("interrupted (SIGTERM) at step "), "{stderr}");
    assert!(dir.join("checkpoints/resume.safetensors").is_file());
    std::fs::remove_dir_all(&dir).ok();
}

/// Ctrl-C reaches into the loops that run long: a thousand gradient steps
/// per training round (the most a config allows), a hundred million greedy
/// episodes per evaluation. Each run stops and exits 130 (the bound below only catches a
/// hang: the old code needed hours for either).
#[test]
fn ctrl_c_cuts_long_inner_loops_short() {
    let cases: [(&[&str], usize); 2] = [
        (&["gradient_steps=1000"], 1),
        // Without save_replay: an exact resume's state would keep every
        // action of those 10^8 episodes, and the run is refused for its disk.
        (
            &[
                "eval_frequency=300",
                "eval_during_episodes=100000000",
                "save_replay=false",
            ],
            5,
        ),
    ];
    for (sets, rows) in cases {
        let dir = common::temp_dir("interrupt-long");
        let mut cmd = common::trainer();
        cmd.args(["train", "--quiet", "--force", "--run-dir"]).arg(&dir);
        for set in sets {
            cmd.args(["--set", set]);
        }
        let mut child = cmd
            .stderr(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("trainer starts");
        wait_for_rows(&dir, rows, Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(500));
        signal(&child, "-INT");
        let signalled = Instant::now();
        let status = loop {
            if let Ok(Some(status)) = child.try_wait() {
                break status;
            }
            if signalled.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                panic!("{sets:?}: still running 60 s after Ctrl-C");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        assert_eq!(status.code(), Some(130), "{sets:?}");
        assert!(dir.join("checkpoints/resume.safetensors").is_file(), "{sets:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// The `metrics.csv` rows of a run folder without their wall seconds.
fn rows_without_time(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap_or_default();
    text.lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(rest, _)| rest).to_string())
        .collect()
}

/// `save_replay = true` (the default): a run stopped by SIGTERM mid-run
/// and resumed writes the `metrics.csv` of the same run never stopped, row
/// for row (wall seconds aside), on a vector config and a pixel one
/// (prioritised 3-step replay of frames, two libtorch threads).
#[test]
fn a_run_stopped_and_resumed_exactly_writes_the_uninterrupted_runs_metrics() {
    let cases: [(&str, &[&str], usize); 2] = [
        ("cartpole_ddqn.toml", &["total_timesteps=20000"], 60),
        (
            "catch_pixels_ddqn.toml",
            &["total_timesteps=1500", "eval_stop_at=2"],
            70,
        ),
    ];
    for (config, sets, cut_at_rows) in cases {
        let dir = common::temp_dir(&format!("exact-{config}"));
        let train = |run: &str| {
            let mut cmd = common::trainer();
            cmd.args(["train", "--quiet", "--config"])
                .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs").join(config))
                .arg("--run-dir")
                .arg(dir.join(run));
            for set in sets {
                cmd.args(["--set", set]);
            }
            cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
            cmd
        };
        let out = train("whole").output().expect("trainer runs");
        assert!(
            out.status.success(),
            "{config}: {}",
            String::from_utf8_lossy(&out.stderr)
        );

        let child = train("stopped").spawn().expect("trainer starts");
        wait_for_rows(&dir.join("stopped"), cut_at_rows, Duration::from_secs(120));
        signal(&child, "-TERM");
        let out = child.wait_with_output().expect("trainer exits");
        assert_eq!(
            out.status.code(),
            Some(143),
            "{config}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let cut = common::metrics_rows(&dir.join("stopped")).len();
        let out = common::trainer()
            .args(["train", "--quiet", "--resume"])
            .arg(dir.join("stopped"))
            .output()
            .expect("trainer resumes");
        assert!(
            out.status.success(),
            "{config}: {}",
            String::from_utf8_lossy(&out.stderr)
        );

        let (whole, resumed) = (
            rows_without_time(&dir.join("whole")),
            rows_without_time(&dir.join("stopped")),
        );
        assert!(
            cut + 1 < whole.len(),
            "{config}: stopped after {cut} of {} episodes",
            whole.len() - 1
        );
        assert_eq!(whole.len(), resumed.len(), "{config}: as many episodes");
        for (i, (w, r)) in whole.iter().zip(&resumed).enumerate() {
            assert_eq!(w, r, "{config}: row {i} (stopped after episode {cut})");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
