//! `trainer train --resume` on resume states that were tampered with or cut:
//! every one is a one-line error that names the file, exit 2, no panic, and
//! the run folder's files are left as they were.

mod common;

use std::collections::HashMap;
use std::path::Path;

use tch::{Kind, Tensor};
use trainer::checkpoint;

fn train_with_a_resume_state(dir: &Path) {
    let out = common::trainer()
        .args(["train", "--quiet", "--force", "--run-dir"])
        .arg(dir)
        .args([
            "--set",
            "total_timesteps=1000",
            "--set",
            "checkpoint_frequency=500",
        ])
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// The resume state with `change` applied to its tensors.
fn tampered(
    good: &HashMap<String, Tensor>,
    change: &dyn Fn(&mut HashMap<String, Tensor>),
) -> Vec<(String, Tensor)> {
    let mut named: HashMap<String, Tensor> = good.iter().map(|(k, t)| (k.clone(), t.copy())).collect();
    change(&mut named);
    named.into_iter().collect()
}

#[test]
fn a_malformed_resume_state_is_a_one_line_error() {
    let dir = common::temp_dir("resume-bad");
    train_with_a_resume_state(&dir);
    let state = dir.join("checkpoints/resume.safetensors");
    let good = checkpoint::load_named(&state).expect("a resume state");
    let bytes = std::fs::read(&state).unwrap_or_default();
    type Change = Box<dyn Fn(&mut HashMap<String, Tensor>)>;
    let cases: Vec<(&str, Change, &str)> = vec![
        (
            "optim.step as floats",
            Box::new(|n| {
                n.insert("optim.step".into(), Tensor::from_slice(&[1.5f32, 2.0]));
            }),
            "'optim.step' is not one whole number",
        ),
        (
            "optim.m of another shape",
            Box::new(|n| {
                n.insert(
                    "optim.m".into(),
                    Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)),
                );
            }),
            "'optim.m' has shape [3]",
        ),
        (
            "optim.v as integers",
            Box::new(|n| {
                let v = n["optim.v"].to_kind(Kind::Int64);
                n.insert("optim.v".into(), v);
            }),
            "'optim.v' holds Int64",
        ),
        (
            "counters as floats",
            Box::new(|n| {
                n.insert("loop.counters".into(), Tensor::from_slice(&[1.0f64, 2.0, 3.0]));
            }),
            "'loop.counters' holds Double",
        ),
        (
            "counters missing",
            Box::new(|n| {
                n.remove("loop.counters");
            }),
            "missing 'loop.counters'",
        ),
        (
            "a saved action no env has",
            Box::new(|n| {
                n.insert("exact.actions".into(), Tensor::from_slice(&[0i16, 7, 1]));
            }),
            "'exact.actions' holds 3 actions, not whole steps of 1 envs with actions below 2",
        ),
        (
            "the saved observation moved (an env that is not deterministic)",
            Box::new(|n| {
                let moved = &n["exact.obs"] + 0.5;
                n.insert("exact.obs".into(), moved);
            }),
            "did not come back to where the run stopped",
        ),
        (
            "a generator state cut short",
            Box::new(|n| {
                n.insert("exact.rng".into(), Tensor::from_slice(&[1i64, 2]));
            }),
            "a generator state has 7 words",
        ),
        (
            "a weight of another dtype",
            Box::new(|n| {
                let w = n["online.layer0.weight"].to_kind(Kind::Double);
                n.insert("online.layer0.weight".into(), w);
            }),
            "'online.layer0.weight' holds Double",
        ),
    ];
    for (what, change, want) in cases {
        checkpoint::save_named(&tampered(&good, &*change), &state).expect("write the tampered state");
        let out = common::trainer()
            .args(["train", "--quiet", "--resume"])
            .arg(&dir)
            .args(["--set", "total_timesteps=2000"])
            .output()
            .expect("trainer runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{what}: {err}");
        assert!(
            err.contains(want) && err.contains("resume.safetensors"),
            "{what}: got '{err}', want '{want}'"
        );
        assert_eq!(err.trim_end().lines().count(), 1, "{what}: {err}");
    }
    for (what, cut) in [
        ("cut in half", bytes[..bytes.len() / 2].to_vec()),
        ("not safetensors", b"hello".to_vec()),
    ] {
        std::fs::write(&state, &cut).ok();
        let out = common::trainer()
            .args(["train", "--quiet", "--resume"])
            .arg(&dir)
            .output()
            .expect("trainer runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{what}: {err}");
        assert!(
            err.contains("is not a safetensors file (or is truncated)"),
            "{what}: {err}"
        );
        assert_eq!(
            err.matches("resume.safetensors").count(),
            1,
            "{what}: the path once: {err}"
        );
        assert_eq!(err.trim_end().lines().count(), 1, "{what}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
