//! `trainer compare`'s statistics against the `rliable` package (Agarwal
//! et al. 2021) on the same scores: the IQM, the mean, the probability of
//! improvement and the performance profile equal rliable's point estimates,
//! and their 95 % bootstrap intervals agree within the resampling noise of
//! two different random streams (stated below). scripts/test installs
//! rliable into the venv.

mod common;

use std::io::Write;
use std::process::{Command, Stdio};

use trainer::stats::{self, Estimate};

/// rliable's estimates, as tests/rliable_check.py prints them.
fn rliable(x: &[f64], y: &[f64], thresholds: &[f64]) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/rliable_check.py");
    let py = common::python();
    let mut child = Command::new(&py)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} ({e}); run scripts/test, which installs rliable",
                py.display()
            )
        });
    let input = serde_json::json!({"x": x, "y": y, "thresholds": thresholds});
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.to_string().as_bytes())
        .expect("writes the scores");
    let out = child.wait_with_output().expect("rliable_check runs");
    assert!(
        out.status.success(),
        "{} {script} failed (is rliable installed? scripts/test installs it): {}",
        py.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the check prints JSON")
}

/// `[value, low, high]` of rliable's output.
fn triple(v: &serde_json::Value) -> [f64; 3] {
    let a: Vec<f64> = v
        .as_array()
        .expect("a triple")
        .iter()
        .filter_map(|x| x.as_f64())
        .collect();
    [a[0], a[1], a[2]]
}

/// Our estimate equals rliable's point exactly and its interval's ends to
/// within `tolerance`.
fn agrees(name: &str, ours: Estimate, theirs: [f64; 3], tolerance: f64) {
    assert!(
        (ours.value - theirs[0]).abs() < 1e-9,
        "{name}: ours {ours:?}, rliable {theirs:?}"
    );
    assert!(
        (ours.low - theirs[1]).abs() <= tolerance && (ours.high - theirs[2]).abs() <= tolerance,
        "{name}: interval ours [{}, {}], rliable [{}, {}], tolerance {tolerance}",
        ours.low,
        ours.high,
        theirs[1],
        theirs[2]
    );
}

#[test]
fn compare_statistics_match_rliable_on_the_same_scores() {
    // Ten runs of two algorithms on one task (CartPole-like final scores,
    // no ties within x so every statistic moves with the resample).
    let x = [
        500.0, 480.5, 12.0, 300.0, 250.0, 499.0, 470.0, 131.0, 222.0, 350.0,
    ];
    let y = [100.0, 200.0, 300.0, 400.0, 500.0, 250.0, 90.0, 60.0, 410.0, 330.0];
    let thresholds = [0.0, 100.0, 250.0, 400.0, 490.0];
    let theirs = rliable(&x, &y, &thresholds);

    // Two random streams with 5 000 (theirs) and 10 000 (ours) resamples:
    // the ends of a 95 % interval of the IQM or mean of ten scores spread
    // over 488 points move by a few points; 2 % of the range bounds that.
    let range = 500.0 - 12.0;
    agrees(
        "IQM",
        stats::bootstrap(&x, stats::iqm),
        triple(&theirs["iqm"]),
        0.02 * range,
    );
    agrees(
        "mean",
        stats::bootstrap(&x, stats::mean),
        triple(&theirs["mean"]),
        0.02 * range,
    );
    // The probability of improvement moves in steps of 1/200 here.
    agrees(
        "probability of improvement",
        stats::bootstrap_pair(&x, &y, stats::probability_of_improvement),
        triple(&theirs["poi"]),
        0.03,
    );
    // A profile of ten runs moves in steps of 0.1: the ends agree to one step.
    let profile = stats::profile_with_bands(&x, &thresholds);
    let theirs_profile = theirs["profile"].as_array().expect("profile");
    assert_eq!(profile.len(), theirs_profile.len());
    for (i, (ours, t)) in profile.iter().zip(theirs_profile).enumerate() {
        agrees(
            &format!("profile at {}", thresholds[i]),
            *ours,
            triple(t),
            0.1 + 1e-9,
        );
    }
}
