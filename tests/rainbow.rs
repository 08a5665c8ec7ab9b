//! The DQN extensions end to end on CartPole-v1: each one alone, and all of
//! them as `algo = "rainbow"`, learns within a CI-sized budget far beyond
//! a random policy (about 22); a Rainbow run checkpoints, resumes,
//! evaluates, draws a GIF and logs its extra TensorBoard tags.

mod common;

use trainer::config;
use trainer::metrics::progress::Verbosity;
use trainer::run_dir::RunDir;
use trainer::train;

/// The greedy mean of the kept weights after training with `overrides`.
fn greedy_after(overrides: &[&str]) -> f64 {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let cfg = config::load(None, &overrides).expect("config");
    let dir = common::temp_dir(&format!(
        "rainbow-{}",
        overrides.join("-").replace(['=', '"'], "")
    ));
    let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
    let outcome = train::train(&cfg, &run, Verbosity::Quiet, false).expect("training runs");
    std::fs::remove_dir_all(&dir).ok();
    outcome.eval_returns.iter().sum::<f64>() / outcome.eval_returns.len() as f64
}

/// Each component alone on the default DDQN config, 20 000 steps, seed 0.
fn learns(component: &str) {
    let mean = greedy_after(&[component, "total_timesteps=20000", "seed=0"]);
    println!("{component}: greedy {mean}");
    assert!(
        mean >= 100.0,
        "{component}: greedy mean {mean}, a random policy gets about 22"
    );
}

#[test]
fn dueling_heads_learn() {
    learns("dueling=true");
}

#[test]
fn prioritized_replay_learns() {
    learns("replay=prioritized");
}

#[test]
fn three_step_returns_learn() {
    learns("n_step=3");
}

#[test]
fn noisy_nets_learn_without_epsilon() {
    learns("noisy=true");
}

#[test]
fn c51_learns() {
    learns("distributional=true");
}

#[test]
fn rainbow_learns() {
    learns("algo=rainbow");
}

#[test]
fn a_rainbow_run_resumes_evaluates_draws_and_logs_its_extras() {
    let dir = common::temp_dir("rainbow-run");
    let run = |args: &[&str]| {
        let out = common::trainer().args(args).output().expect("trainer runs");
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "{args:?}: {stderr}");
        String::from_utf8_lossy(&out.stdout).to_string() + &stderr
    };
    let d = dir.to_str().expect("utf-8 path");
    run(&[
        "train",
        "--quiet",
        "--force",
        "--algo",
        "rainbow",
        "--run-dir",
        d,
        "--set",
        "total_timesteps=1500",
        "--set",
        "learning_starts=200",
        "--set",
        "checkpoint_frequency=500",
        "--set",
        "log_frequency=100",
    ]);
    let config = std::fs::read_to_string(dir.join("config.toml")).expect("config.toml");
    for key in [
        "dueling = true",
        "replay = \"prioritized\"",
        "n_step = 3",
        "noisy = true",
        "distributional = true",
        "start_e = 0.0",
    ] {
        assert!(config.contains(key), "config.toml lacks {key}");
    }
    // Resume to a longer budget: the resume state must load whole (every
    // online and target variable, σ and the C51 head included, by name and
    // shape, and the optimiser), or the command fails.
    run(&["train", "--quiet", "--resume", d, "--set", "total_timesteps=2500"]);
    let rows = common::metrics_rows(&dir);
    assert!(
        rows.last().is_some_and(|r| r.1 <= 2500 && r.1 > 1500),
        "episodes after the resume"
    );
    let gif = dir.join("agent.gif");
    let out = run(&[
        "eval",
        "--run",
        d,
        "--episodes",
        "2",
        "--gif",
        gif.to_str().expect("utf-8"),
    ]);
    assert!(gif.is_file(), "{out}");
    let tb = common::read_tensorboard(&dir);
    for tag in [
        "losses/td_loss",
        "losses/importance_weight",
        "charts/priority_beta",
        "charts/noisy_sigma",
    ] {
        let points = common::points(&tb, tag);
        assert!(points.len() >= 10, "{tag}: {} points", points.len());
        assert!(points.iter().all(|p| p.1.is_finite()), "{tag}");
    }
    // β from 0.4 towards 1 over the first run's 1 500 steps (the resumed run
    // anneals over its own, longer budget).
    let beta: Vec<(u64, f64)> = common::points(&tb, "charts/priority_beta")
        .into_iter()
        .filter(|p| p.0 <= 1500)
        .collect();
    assert!(
        beta.windows(2).all(|w| w[1].1 > w[0].1),
        "β anneals upwards: {beta:?}"
    );
    assert!(
        beta[0].1 >= 0.4 && beta.last().is_some_and(|p| p.1 > 0.9),
        "{beta:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
