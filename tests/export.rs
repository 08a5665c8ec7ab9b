//! `trainer export --format torch`: the network rebuilt in PyTorch from the
//! project's venv gives trainer's greedy actions on 1 000 observations, for
//! each kind of network (MLP, dueling, Rainbow's noisy C51 head, both conv nets).

mod common;

use std::path::Path;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use trainer::checkpoint::load_network;
use trainer::env::Env;
use trainer::envs;
use trainer::model::QNetwork;
use trainer::run_dir::{Which, open_run};

/// 1 000 observations an agent meets: states along random-action episodes,
/// every other one nudged so that they are not all on-policy.
fn observations(env: &mut dyn Env, n: usize) -> Vec<Vec<f32>> {
    let mut rng = StdRng::seed_from_u64(7);
    let mut out = Vec::with_capacity(n);
    let mut obs = env.reset().expect("reset");
    while out.len() < n {
        let mut seen = obs.clone();
        if out.len() % 2 == 1 {
            for v in seen.iter_mut() {
                *v += rng.random_range(-0.05..0.05) * v.abs().max(1.0);
            }
        }
        out.push(seen);
        let step = env.step(rng.random_range(0..env.n_actions())).expect("step");
        obs = if step.done() {
            env.reset().expect("reset")
        } else {
            step.obs
        };
    }
    out
}

/// Trains a short run with `sets`, exports it, and compares PyTorch's greedy
/// actions and Q-values with trainer's on 1 000 observations.
fn exported_network_acts_as_trainer(name: &str, env_name: &str, sets: &[&str]) {
    let dir = common::temp_dir(&format!("export-{name}"));
    let run = dir.join("run");
    let mut train = common::trainer();
    train
        .args(["train", "--env", env_name, "--quiet", "--run-dir"])
        .arg(&run);
    for set in sets {
        train.args(["--set", set]);
    }
    let out = train.output().expect("trainer runs");
    assert!(
        out.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let export = common::trainer()
        .args(["export", "--format", "torch", "--run"])
        .arg(&run)
        .output()
        .expect("trainer runs");
    assert!(
        export.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&export.stderr)
    );
    let folder = run.join("export-torch");
    for file in ["model.safetensors", "architecture.json", "trainer_qnet.py"] {
        assert!(folder.join(file).is_file(), "{name}: {file}");
    }

    let (cfg, weights) = open_run(&run, Which::Best).expect("run folder");
    let net: QNetwork = load_network(&cfg, &weights).expect("weights");
    let mut env = envs::make(cfg.common.env, 3, cfg.pixel_settings()).expect("env");
    let obs = observations(env.as_mut(), 1000);
    let dim = obs[0].len();
    let mut raw = Vec::with_capacity(obs.len() * dim * 4);
    for v in obs.iter().flatten() {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    let obs_file = dir.join("obs.f32");
    std::fs::write(&obs_file, raw).expect("obs file");
    let ours: Vec<usize> = obs.iter().map(|o| net.greedy_action(o)).collect();
    let flat: Vec<f32> = obs.iter().flatten().copied().collect();
    let batch = tch::Tensor::from_slice(&flat).view([obs.len() as i64, dim as i64]);
    let our_q: Vec<Vec<f32>> = tch::no_grad(|| net.forward_mean(&batch))
        .try_into()
        .expect("q values");

    let py = common::python();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/export_check.py");
    let out = std::process::Command::new(&py)
        .arg(script)
        .arg(&folder)
        .arg(&obs_file)
        .arg(dim.to_string())
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} ({e}); scripts/test installs torch in the venv",
                py.display()
            )
        });
    assert!(
        out.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(
        theirs["keys_match"], true,
        "{name}: state_dict keys are the safetensors names"
    );
    let actions: Vec<usize> = serde_json::from_value(theirs["actions"].clone()).expect("actions");
    let q: Vec<Vec<f32>> = serde_json::from_value(theirs["q"].clone()).expect("q");
    assert_eq!(
        (q.len(), actions.len()),
        (1000, 1000),
        "{name}: one row per observation"
    );
    assert!(
        q.iter()
            .zip(&our_q)
            .all(|(a, b)| a.len() == b.len() && a.len() == env.n_actions()),
        "{name}: one Q-value per action"
    );
    let mut worst = 0f32;
    for (a, b) in our_q.iter().zip(&q) {
        for (x, y) in a.iter().zip(b) {
            worst = worst.max((x - y).abs() / x.abs().max(1.0));
        }
    }
    assert!(worst < 1e-4, "{name}: Q-values differ by up to {worst}");
    // Equal actions wherever the two best Q-values are not a float-rounding tie.
    let mut ties = 0;
    for (i, (&mine, &yours)) in ours.iter().zip(&actions).enumerate() {
        if mine != yours {
            let gap = (q[i][mine] - q[i][yours]).abs();
            assert!(
                gap < 1e-5,
                "{name}: observation {i}: trainer {mine}, PyTorch {yours} (Q gap {gap})"
            );
            ties += 1;
        }
    }
    assert!(ties <= 5, "{name}: {ties} ties of 1 000");
    let distinct: std::collections::HashSet<_> = ours.iter().collect();
    assert!(
        distinct.len() > 1 || name == "nature",
        "{name}: a trained net picks more than one action"
    );
    let _ = std::fs::remove_dir_all(&dir);
    let _ = Path::new(&dir);
}

#[test]
fn mlp_and_dueling_mlp_export() {
    exported_network_acts_as_trainer(
        "mlp",
        "cartpole",
        &["total_timesteps=2000", "eval_frequency=1000"],
    );
    exported_network_acts_as_trainer(
        "dueling",
        "acrobot",
        &[
            "total_timesteps=1500",
            "eval_frequency=500",
            "eval_during_episodes=1",
            "dueling=true",
        ],
    );
}

#[test]
fn rainbow_noisy_c51_exports_on_its_mean_weights() {
    exported_network_acts_as_trainer(
        "rainbow",
        "cartpole",
        &[
            "algo=rainbow",
            "total_timesteps=1500",
            "eval_frequency=500",
            "hidden=[64]",
        ],
    );
}

/// PQN's nets: LayerNorm after each hidden layer of the MLP, and after
/// each conv (over its channels) and the hidden dense layer of a conv net.
#[test]
fn layer_norm_nets_export() {
    let pqn = [
        "algo=pqn",
        "layer_norm=true",
        "weight_init=orthogonal",
        "optimizer=radam",
        "num_envs=4",
        "num_steps=32",
    ];
    let with = |more: &[&'static str]| -> Vec<&'static str> { pqn.iter().chain(more).copied().collect() };
    exported_network_acts_as_trainer(
        "pqn-mlp",
        "cartpole",
        &with(&["hidden=[120, 84]", "total_timesteps=4096", "eval_frequency=2048"]),
    );
    exported_network_acts_as_trainer(
        "pqn-conv",
        "catch-pixels",
        &with(&["total_timesteps=1024", "eval_frequency=512"]),
    );
}

#[test]
fn conv_nets_export() {
    exported_network_acts_as_trainer(
        "cnn2013",
        "catch-pixels",
        &["total_timesteps=600", "learning_starts=200", "eval_frequency=300"],
    );
    exported_network_acts_as_trainer(
        "nature",
        "catch-pixels",
        &[
            "network=nature",
            "dueling=false",
            "replay=uniform",
            "total_timesteps=300",
            "learning_starts=200",
            "eval_frequency=300",
        ],
    );
}
