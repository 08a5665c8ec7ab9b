//! Our environments against Gymnasium: replays the trajectories that
//! `tests/fixtures/record_gymnasium.py` recorded from Gymnasium 1.x and
//! checks every step: observations within 1e-6, reward and flags exact,
//! and the f64 internal state to rounding.

use serde::Deserialize;
use trainer::env::Env;
use trainer::envs;
use trainer::pixels;

#[derive(Deserialize)]
struct Fixture {
    gymnasium: String,
    endings: Vec<String>,
    episodes: Vec<Episode>,
}

#[derive(Deserialize)]
struct Episode {
    name: String,
    start_state: Vec<f64>,
    steps: Vec<Recorded>,
}

#[derive(Deserialize)]
struct Recorded {
    action: usize,
    obs: Vec<f64>,
    state: Vec<f64>,
    reward: f64,
    terminated: bool,
    truncated: bool,
}

/// Replays one fixture file; returns the worst observation and state differences.
fn replay(env_name: &str, file: &str, endings: &[&str], state_tolerance: f64) -> (f64, f64) {
    let path = format!("{}/tests/fixtures/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("fixture present");
    let fx: Fixture = serde_json::from_str(&text).expect("fixture parses");
    assert!(
        fx.gymnasium.starts_with("1."),
        "recorded with Gymnasium {}",
        fx.gymnasium
    );
    for ending in endings {
        assert!(
            fx.endings.iter().any(|e| e == ending),
            "{file}: no episode with {ending}"
        );
    }
    let (mut worst_obs, mut worst_state): (f64, f64) = (0.0, 0.0);
    for ep in &fx.episodes {
        let id: envs::EnvId = env_name.parse().expect("env id");
        let mut env: Box<dyn Env> = envs::make(id, 0, pixels::PixelSettings::default()).expect("builds");
        env.set_state(&ep.start_state).expect("start state");
        for (t, want) in ep.steps.iter().enumerate() {
            let got = env.step(want.action).expect("step");
            let at = format!("{file} {} step {}", ep.name, t + 1);
            for (g, w) in got.obs.iter().zip(&want.obs) {
                let d = (*g as f64 - w).abs();
                worst_obs = worst_obs.max(d);
                assert!(d <= 1e-6, "{at}: obs {:?} vs gymnasium {:?}", got.obs, want.obs);
            }
            for (g, w) in env.state().iter().zip(&want.state) {
                worst_state = worst_state.max((g - w).abs());
            }
            assert_eq!(got.reward, want.reward, "{at}: reward");
            assert_eq!(got.terminated, want.terminated, "{at}: terminated");
            assert_eq!(got.truncated, want.truncated, "{at}: truncated");
        }
    }
    assert!(
        worst_state < state_tolerance,
        "{file}: worst f64 state difference {worst_state:e}"
    );
    eprintln!("{file}: worst obs difference {worst_obs:e}, worst state difference {worst_state:e}");
    (worst_obs, worst_state)
}

#[test]
fn cartpole_matches_gymnasium() {
    replay(
        "cartpole",
        "cartpole_v1.json",
        &["angle", "position", "truncated"],
        1e-12,
    );
}

#[test]
fn mountaincar_matches_gymnasium() {
    replay(
        "mountaincar",
        "mountaincar_v0.json",
        &["left_wall", "flag", "truncated"],
        1e-12,
    );
}

#[test]
fn acrobot_matches_gymnasium() {
    replay("acrobot", "acrobot_v1.json", &["terminated", "truncated"], 1e-9);
}
