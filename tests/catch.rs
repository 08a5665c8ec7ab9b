//! bsuite's Catch end to end: the shipped vector config and the shipped
//! pixel config (the 2013 conv net on 44 × 44 frames) learn to catch nearly
//! every ball within a CI-sized budget.

mod common;

use trainer::config;
use trainer::metrics::progress::Verbosity;
use trainer::run_dir::RunDir;
use trainer::train;

/// The greedy mean over the config's 100 final episodes.
fn greedy_after(base: &str, overrides: &[&str], name: &str) -> f64 {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let cfg = config::load_or(None, base, &overrides).expect("config");
    let dir = common::temp_dir(name);
    let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
    let outcome = train::train(&cfg, &run, Verbosity::Quiet, false).expect("training runs");
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(outcome.eval_returns.len(), 100);
    outcome.eval_returns.iter().sum::<f64>() / 100.0
}

#[test]
fn the_vector_config_catches_nearly_every_ball() {
    // Random play scores about −0.6; staying put catches one ball in five (−0.6 too).
    let mean = greedy_after(include_str!("../configs/catch_ddqn.toml"), &["seed=0"], "catch");
    assert!(mean >= 0.9, "greedy mean {mean}");
}

#[test]
fn the_pixel_config_learns_from_frames_within_a_ci_budget() {
    // At most 4 000 steps (the config stops at the first perfect greedy
    // evaluation; seeds 0–4 stop at 1 000–2 000 steps). A random or constant
    // policy scores −0.6, so 0.5 needs most balls caught.
    let mean = greedy_after(
        include_str!("../configs/catch_pixels_ddqn.toml"),
        &["seed=0", "total_timesteps=4000"],
        "catch-pixels",
    );
    assert!(mean >= 0.5, "greedy mean {mean}");
}

#[test]
fn the_pixel_config_learns_in_four_envs_whose_frames_share_one_replay() {
    // Four copies seeded 0–3, one frame lane each in the replay; the same
    // updates per env step as one env, so about the same env steps.
    let mean = greedy_after(
        include_str!("../configs/catch_pixels_ddqn.toml"),
        &["seed=0", "num_envs=4", "total_timesteps=8000"],
        "catch-pixels-4",
    );
    assert!(mean >= 0.5, "greedy mean {mean}");
}
