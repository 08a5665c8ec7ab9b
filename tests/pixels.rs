//! Learning from pixels end to end: the shipped `cartpole-pixels` config
//! (Double DQN with C51 and the 2013 conv net) trains for a few thousand
//! steps on the CPU without error, its loss stays finite, its reported
//! returns are the env's own (unclipped), and `trainer eval` plays the result.

mod common;

use trainer::config;
use trainer::metrics::progress::Verbosity;
use trainer::run_dir::RunDir;
use trainer::train;

#[test]
fn the_shipped_cartpole_pixels_config_trains_with_a_finite_loss() {
    let overrides: Vec<String> = [
        "total_timesteps=2000",
        "learning_starts=500",
        "buffer_size=2000",
        "log_frequency=100",
        "eval_frequency=0",
        "eval_stop_at=inf",
        "eval_episodes=2",
        "device=cpu",
        "clip_rewards=true",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let cfg = config::load_or(
        Some(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/configs/cartpole_pixels_ddqn.toml"
        ))),
        config::DEFAULT_TOML,
        &overrides,
    )
    .expect("config");
    let dir = common::temp_dir("pixels");
    let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
    let outcome = train::train(&cfg, &run, Verbosity::Quiet, false).expect("training runs");
    assert_eq!(outcome.steps, 2000);
    let loss = outcome.last_td_loss.expect("a TD loss was logged");
    assert!(loss.is_finite(), "TD loss {loss}");
    assert_eq!(outcome.eval_returns.len(), 2);
    assert!(outcome.eval_returns.iter().all(|r| (1.0..=500.0).contains(r)));
    // clip_rewards clips what the learner stores, not what is reported: an
    // agent step of 4 env steps reports its 4 (clipped, it would be 1).
    let rows = common::metrics_rows(&dir);
    assert!(!rows.is_empty());
    for (episode, _, ret, length) in rows.iter().filter(|r| r.3 >= 2) {
        assert!(
            *ret > *length as f64,
            "episode {episode}: return {ret} over {length} agent steps"
        );
    }

    let out = common::trainer()
        .args(["eval", "--json", "--episodes", "1", "--run"])
        .arg(&dir)
        .output()
        .expect("eval runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_dir_all(&dir).ok();
}

/// Every pixel env has a built-in config that trains (MountainCar and
/// Acrobot seen as frames used to crash on an MLP fed bytes).
#[test]
fn every_pixel_env_trains_from_its_built_in_config() {
    for env in ["mountaincar-pixels", "acrobot-pixels"] {
        let dir = common::temp_dir(env);
        let out = common::trainer()
            .args(["train", "--quiet", "--force", "--env", env, "--run-dir"])
            .arg(&dir)
            .args([
                "--set",
                "total_timesteps=300",
                "--set",
                "learning_starts=100",
                "--set",
                "buffer_size=500",
            ])
            .args([
                "--set",
                "eval_frequency=0",
                "--set",
                "eval_episodes=1",
                "--set",
                "device=cpu",
            ])
            .output()
            .expect("trainer runs");
        assert!(
            out.status.success(),
            "{env}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let config = std::fs::read_to_string(dir.join("config.toml")).unwrap_or_default();
        assert!(config.contains("network = \"cnn2013\""), "{env}: {config}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
