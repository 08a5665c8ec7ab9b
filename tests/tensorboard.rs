//! The event files a run writes, read back by TensorBoard's own reader:
//! every tag is there, and `charts/episodic_return` has exactly one point
//! per row of metrics.csv, at the same step and with the same value.

mod common;

#[test]
fn tensorboard_reads_every_tag_and_one_return_per_episode() {
    let dir = common::temp_dir("tb");
    let out = common::trainer()
        .args(["train", "--quiet", "--force", "--run-dir"])
        .arg(&dir)
        .args([
            "--set",
            "total_timesteps=3000",
            "--set",
            "eval_frequency=1000",
            "--set",
            "eval_during_episodes=2",
        ])
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let tb = common::read_tensorboard(&dir);
    for tag in [
        "charts/episodic_return",
        "charts/episodic_length",
        "charts/epsilon",
        "charts/SPS",
        "losses/td_loss",
        "losses/q_values",
        "eval/episodic_return",
    ] {
        assert!(!common::points(&tb, tag).is_empty(), "no points for {tag}");
    }
    let text = tb["texts"]["hyperparameters"][0].as_str().unwrap_or_default();
    assert!(
        text.contains("|gamma|0.99|") && text.contains("|algo|\"ddqn\"|"),
        "{text}"
    );

    let rows = common::metrics_rows(&dir);
    let returns = common::points(&tb, "charts/episodic_return");
    let lengths = common::points(&tb, "charts/episodic_length");
    assert!(rows.len() > 20);
    assert_eq!(returns.len(), rows.len(), "one point per episode");
    for ((row, ret), len) in rows.iter().zip(&returns).zip(&lengths) {
        assert_eq!((ret.0, ret.1), (row.1, row.2), "episode {}", row.0);
        assert_eq!((len.0, len.1), (row.1, row.3 as f64), "episode {}", row.0);
    }
    // Steps between TD-loss points follow log_frequency (100 by default).
    let losses = common::points(&tb, "losses/td_loss");
    assert!(
        losses.windows(2).all(|w| w[1].0 - w[0].0 == 100),
        "{:?}",
        &losses[..3.min(losses.len())]
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// TD-loss points come once per `log_frequency` steps even when gradient
/// steps fall on other steps (`train_frequency` 4, `log_frequency` 10: at
/// 12, 20, 32, 40, ..., the first gradient step from each multiple of 10 on).
#[test]
fn td_loss_is_logged_once_per_log_frequency_whatever_the_train_frequency() {
    let dir = common::temp_dir("tb-freq");
    let out = common::trainer()
        .args(["train", "--quiet", "--force", "--run-dir"])
        .arg(&dir)
        .args([
            "--set",
            "total_timesteps=1056",
            "--set",
            "train_frequency=4",
            "--set",
            "log_frequency=10",
        ])
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let tb = common::read_tensorboard(&dir);
    let steps: Vec<u64> = common::points(&tb, "losses/td_loss")
        .iter()
        .map(|p| p.0)
        .collect();
    // Learning starts after 64 steps: the first point is at 68, then one per ten steps.
    assert_eq!(steps.len(), 100, "{steps:?}");
    assert_eq!(&steps[..4], &[68, 72, 80, 92]);
    assert!(steps.windows(2).all(|w| w[1] / 10 == w[0] / 10 + 1), "{steps:?}");
    std::fs::remove_dir_all(&dir).ok();
}
