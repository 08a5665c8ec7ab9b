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
