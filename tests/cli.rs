//! The `trainer` binary as a user meets it: rollout output, and one-line
//! errors with exit code 2 for bad input, never a panic.

use std::io::Write;
use std::process::{Command, Output, Stdio};

fn trainer(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("trainer runs");
    if let Some(text) = stdin {
        child.stdin.take().map(|mut s| s.write_all(text.as_bytes()));
    }
    drop(child.stdin.take());
    child.wait_with_output().expect("trainer exits")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn rollout_from_a_state_with_actions_on_stdin_prints_json_per_step() {
    let out = trainer(
        &[
            "rollout",
            "--env",
            "cartpole",
            "--state",
            "-0.01,0,0.02,0",
            "--actions",
            "-",
        ],
        Some("1 0 1\n1"),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0]["t"], 1);
    assert_eq!(lines[3]["action"], 1);
    for key in ["obs", "reward", "terminated", "truncated"] {
        assert!(lines[0].get(key).is_some(), "missing {key}");
    }
    // x after one Euler step is unchanged (x_dot was 0); x_dot moved right.
    assert_eq!(lines[0]["obs"][0].as_f64().map(|v| v as f32), Some(-0.01f32));
    assert!(lines[0]["obs"][1].as_f64().unwrap_or(0.0) > 0.0);
}

#[test]
fn rollout_random_policy_stops_at_max_steps() {
    let out = trainer(
        &["rollout", "--policy", "random", "--seed", "5", "--max-steps", "3"],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 3);
}

#[test]
fn bad_input_is_one_line_exit_two_and_no_panic() {
    let dir = std::env::temp_dir().join(format!("trainer-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).ok();
    let bad_config = dir.join("bad.toml");
    std::fs::write(&bad_config, "gamma = 1.5\n").ok();
    let actions = dir.join("actions.txt");
    std::fs::write(&actions, "0 1 7\n").ok();
    let bad_config = bad_config.to_string_lossy().into_owned();
    let actions = actions.to_string_lossy().into_owned();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["rollout", "--state", "0,0,zero,0"], "'zero' is not a number"),
        (vec!["rollout", "--state", "0,0,0"], "needs 4 values"),
        (
            vec!["rollout", "--actions", &actions],
            "action '7' (number 3) is not one of 0..=1",
        ),
        (
            vec!["rollout", "--env", "pong"],
            "unknown env 'pong'; allowed: cartpole",
        ),
        (
            vec!["train", "--config", &bad_config],
            "gamma = 1.5 is outside [0, 1]",
        ),
        (vec!["train", "--set", "tau=2"], "tau = 2 is outside (0, 1]"),
        (vec!["train", "--set", "nope=1"], "unknown key 'nope'"),
        (
            vec!["train", "--algo", "a2c"],
            "invalid value 'a2c' for '--algo <ALGO>'",
        ),
        (vec!["train", "--bogus"], "unexpected argument '--bogus'"),
        (
            vec!["train", "--set", "network=nature"],
            "network = 'nature' reads stacked frames; use it with a pixel env",
        ),
        (
            vec!["train", "--env", "cartpole-pixels", "--algo", "qlearning"],
            "cartpole-pixels observes pixels, use dqn, ddqn or rainbow",
        ),
        (
            vec!["train", "--env", "cartpole-pixels", "--set", "frame_size=20"],
            "frame_size = 20 is outside [36, 512]",
        ),
        // Issue 12's classes, one case each (more in the unit tests beside the code).
        (
            vec!["train", "--env", "mountaincar-pixels", "--set", "network=mlp"],
            "network = 'mlp' reads an observation vector, but mountaincar-pixels observes frames",
        ),
        (
            vec!["train", "--set", "buffer_size=100000000000000"],
            "buffer_size = 100000000000000 needs about 4.9 PB for the replay buffer, more than the",
        ),
        (
            vec!["sweep", "--seeds", "0-100000000000"],
            "--seeds '0-100000000000' is 100000000001 seeds; at most 100000",
        ),
        (
            vec!["sweep", "--jobs", "100000000"],
            "--jobs 100000000: at most 1024 runs at once",
        ),
        (
            vec!["train", "--seeds", "0,3,0"],
            "--seeds '0,3,0' names seed 0 twice",
        ),
        (
            vec!["train", "--seeds", "0-3", "--set", "seed=5"],
            "--set seed=5: the seeds come from --seeds",
        ),
        (
            vec!["train", "--jobs", "2"],
            "--jobs applies to a group of seeds (--seeds, or --resume GROUP)",
        ),
        (
            vec!["train", "--set", "bins=20,20"],
            "bins = 20,20 is not a TOML value; write a list in brackets, each number within 64 bits, as [20, 20]",
        ),
        (
            vec!["sweep", "--episodes", "0"],
            "--episodes 0: a sweep run needs at least 1 episode",
        ),
        (
            vec!["train", "--set", "gamma=0.5\nbatch_size=0"],
            "the value of gamma spans lines; give one key=value per --set",
        ),
        (
            vec!["train", "--set", "bins=[20, 20]"],
            "bins applies to qlearning and sarsa, not algo = 'ddqn'; remove it or change that",
        ),
        (
            vec![
                "train",
                "--algo",
                "qlearning",
                "--env",
                "mountaincar",
                "--set",
                "buffer_size=10",
            ],
            "buffer_size applies to dqn, ddqn, rainbow and pqn, not algo = 'qlearning'",
        ),
        (
            vec!["train", "--set", "learning_rate=1e309"],
            "learning_rate = 1e309 is not a number TOML can hold",
        ),
        (
            vec!["train", "--set", "gamma=1e300"],
            "gamma = 1e300 is outside [0, 1]",
        ),
        (
            vec!["train", "--set", "seed=18446744073709551616"],
            "seed = 18446744073709551616 is not a number TOML can hold",
        ),
        (
            vec!["train", "--set", "hidden=[1.5]"],
            "--set hidden=[1.5]: hidden[0]: invalid type",
        ),
        (
            vec!["train", "--seed", "-1"],
            "invalid value '-1' for '--seed <SEED>'",
        ),
        (
            vec!["eval", "--episodes", "-3"],
            "invalid value '-3' for '--episodes <EPISODES>'",
        ),
    ];
    for (args, want) in cases {
        let out = trainer(&args, None);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: got '{err}', want '{want}'");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: not one line: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn train_refuses_a_run_folder_that_holds_files() {
    let dir = std::env::temp_dir().join(format!("trainer-cli-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).ok();
    std::fs::write(dir.join("keep.txt"), "earlier work").ok();
    let out = trainer(&["train", "--run-dir", &dir.to_string_lossy(), "--quiet"], None);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("already holds files"), "{}", stderr(&out));
    assert_eq!(
        std::fs::read_to_string(dir.join("keep.txt")).ok().as_deref(),
        Some("earlier work")
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn device_cuda_trains_on_a_gpu_and_is_a_one_line_error_without_one() {
    if tch::Cuda::is_available() {
        // A GPU machine: a short run on it must train and evaluate.
        let dir = std::env::temp_dir().join(format!("trainer-cli-cuda-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let run_dir = dir.to_string_lossy().to_string();
        let args = [
            "train",
            "--device",
            "cuda",
            "--quiet",
            "--run-dir",
            &run_dir,
            "--set",
            "total_timesteps=1500",
        ];
        let out = trainer(&args, None);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(dir.join("checkpoints/best.safetensors").is_file());
        std::fs::remove_dir_all(&dir).ok();
        return;
    }
    let out = trainer(&["train", "--device", "cuda"], None);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("device = 'cuda' but libtorch sees no CUDA device"),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
}

/// A learning rate that blows the weights up stops the run with one line
/// (exit 1), and the checkpoint on disk is the last finite one.
#[test]
fn a_diverging_run_stops_and_keeps_its_last_finite_checkpoint() {
    let dir = std::env::temp_dir().join(format!("trainer-cli-nan-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let dir_s = dir.to_string_lossy().into_owned();
    let out = trainer(
        &[
            "train",
            "--quiet",
            "--run-dir",
            &dir_s,
            "--set",
            "learning_rate=1e300",
            "--set",
            "checkpoint_frequency=50",
        ],
        None,
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with(
            "error: training diverged at step 100: the TD loss is NaN (is learning_rate = 1e300 too large?); "
        ),
        "{err}"
    );
    assert!(
        err.contains("latest.safetensors holds the weights of step 50"),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    let latest =
        trainer::checkpoint::load_named(&dir.join("checkpoints/latest.safetensors")).expect("latest");
    for (name, t) in &latest {
        assert!(t.isfinite().all().int64_value(&[]) != 0, "{name} is not finite");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Inputs that used to hang: an Acrobot angle of 1e30 (the wrap looped for
/// ever) finishes at once; a velocity of 1e8, beyond what Acrobot-v1 can
/// reach, is a one-line error.
#[test]
fn absurd_acrobot_states_do_not_hang() {
    let out = trainer(&["rollout", "--env", "acrobot", "--state", "0,0,1e8,0"], None);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("theta1_dot = 1e8 is outside [-12.5664, 12.5664]"),
        "{}",
        stderr(&out)
    );
    for state in ["1e30,0,0,0", "-1e300,1e300,0,0"] {
        let out = trainer(
            &[
                "rollout",
                "--env",
                "acrobot",
                "--state",
                state,
                "--max-steps",
                "1",
            ],
            None,
        );
        assert!(out.status.success(), "{state}: {}", stderr(&out));
        assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1, "{state}");
    }
}
