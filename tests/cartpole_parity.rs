//! CartPole-v1 against Gymnasium: replays the trajectories that
//! `tests/fixtures/record_gymnasium.py` recorded from Gymnasium 1.x and
//! checks every step: observations within 1e-6, reward and flags exact.

use serde::Deserialize;
use trainer::env::{CartPole, Env};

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

fn fixture() -> Fixture {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/cartpole_v1.json");
    let text = std::fs::read_to_string(path).expect("fixture present");
    serde_json::from_str(&text).expect("fixture parses")
}

#[test]
fn cartpole_matches_recorded_gymnasium_trajectories() {
    let fx = fixture();
    assert!(
        fx.gymnasium.starts_with("1."),
        "recorded with Gymnasium {}",
        fx.gymnasium
    );
    for ending in ["angle", "position", "truncated"] {
        assert!(
            fx.endings.iter().any(|e| e == ending),
            "no episode ends by {ending}"
        );
    }
    let mut worst_obs: f64 = 0.0;
    let mut worst_state: f64 = 0.0;
    for ep in &fx.episodes {
        let mut env = CartPole::new(0);
        env.set_state(&ep.start_state).expect("start state");
        for (t, want) in ep.steps.iter().enumerate() {
            let got = env.step(want.action);
            let at = format!("{} step {}", ep.name, t + 1);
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
    // The f64 state should agree to rounding, not just to the f32 tolerance.
    assert!(worst_state < 1e-12, "worst f64 state difference {worst_state:e}");
    eprintln!("worst obs difference {worst_obs:e}, worst state difference {worst_state:e}");
}
