//! Tabular learning end to end through the binary: Q-learning on
//! MountainCar with the sweep's best bins and shaping reaches the flag, its
//! run folder evaluates (table loaded, GIF drawn), and the DQN configs for
//! MountainCar and Acrobot train without error.

mod common;

#[test]
fn qlearning_on_mountaincar_reaches_the_flag_and_evaluates() {
    let dir = common::temp_dir("tabular");
    let run = dir.join("run");
    let out = common::trainer()
        .args([
            "train",
            "--quiet",
            "--algo",
            "qlearning",
            "--env",
            "mountaincar",
            "--bins",
            "12,12",
        ])
        .args([
            "--config",
            concat!(env!("CARGO_MANIFEST_DIR"), "/configs/mountaincar_qlearning.toml"),
        ])
        .args([
            "--set",
            "shaping=energy",
            "--set",
            "shaping_scale=100",
            "--set",
            "max_episodes=2000",
        ])
        .arg("--run-dir")
        .arg(&run)
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(common::metrics_rows(&run).len(), 2000);
    // The shipped config evaluates during training: the best evaluated
    // table is kept apart from the final one, and both are scored on the
    // same 100 fresh episodes, the final one first (the headline).
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("greedy evaluation (final table, 100 fresh episodes)")
            && stdout.contains("greedy evaluation (best table, kept at step"),
        "{stdout}"
    );
    let (best, latest) = (
        run.join("checkpoints/best.safetensors"),
        run.join("checkpoints/latest.safetensors"),
    );
    assert!(best.is_file() && latest.is_file());
    let eval_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).unwrap_or_default())
            .expect("eval.json");
    let ends = |v: &serde_json::Value, name: &str| v.as_str().is_some_and(|c| c.ends_with(name));
    assert!(
        ends(&eval_json["checkpoint"], "latest.safetensors"),
        "{eval_json}"
    );
    assert_eq!(eval_json["scored"], "final");
    assert!(
        ends(&eval_json["best"]["checkpoint"], "best.safetensors"),
        "{eval_json}"
    );
    assert_eq!(eval_json["best"]["returns"].as_array().map(Vec::len), Some(100));
    assert_eq!(eval_json["training"]["episodes"], 2000);

    let gif = dir.join("mc.gif");
    let out = common::trainer()
        .args([
            "eval",
            "--json",
            "--episodes",
            "20",
            "--gif-episodes",
            "1",
            "--run",
        ])
        .arg(&run)
        .arg("--gif")
        .arg(&gif)
        .output()
        .expect("eval runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let returns: Vec<f64> = report["returns"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
        .unwrap_or_default();
    // −200 is a timeout; anything above reached the flag. A random policy almost never does.
    let reached = returns.iter().filter(|&&r| r > -200.0).count();
    assert!(
        reached >= 18,
        "greedy episodes that reached the flag: {reached}/20 ({returns:?})"
    );
    let file = std::fs::File::open(&gif).expect("gif written");
    let decoder = gif::DecodeOptions::new().read_info(file).expect("gif decodes");
    assert_eq!((decoder.width(), decoder.height()), (600, 400));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn dqn_configs_for_mountaincar_and_acrobot_train() {
    for (name, config) in [("mc", "mountaincar_dqn.toml"), ("acro", "acrobot_ddqn.toml")] {
        let dir = common::temp_dir(&format!("dqn-{name}"));
        let out = common::trainer()
            .args(["train", "--quiet", "--force", "--run-dir"])
            .arg(&dir)
            .args([
                "--config",
                &format!("{}/configs/{config}", env!("CARGO_MANIFEST_DIR")),
            ])
            .args([
                "--set",
                "total_timesteps=2000",
                "--set",
                "learning_starts=500",
                "--set",
                "eval_episodes=2",
            ])
            .output()
            .expect("trainer runs");
        assert!(
            out.status.success(),
            "{config}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(dir.join("checkpoints/best.safetensors").is_file());
        std::fs::remove_dir_all(&dir).ok();
    }
}
