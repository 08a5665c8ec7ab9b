//! The Gymnasium bridge's cost per step: CartPole-v1 stepped in Python
//! directly (Gymnasium's own loop, the floor), through the bridge from Rust
//! (`--env gym:CartPole-v1`), and our own `cartpole` for scale. The same
//! random actions, resets when an episode ends, best of 5 rounds.
//! `cargo bench --bench gym_bridge` (needs Gymnasium in the venv:
//! `scripts/gym-packages`).

use std::process::Command;
use std::time::Instant;

use trainer::env::Env;
use trainer::env::gym::{self, GymEnv};
use trainer::envs;
use trainer::envs::EnvId;
use trainer::pixels::PixelSettings;

const STEPS: usize = 50_000;
const ROUNDS: usize = 5;

/// Python stepping Gymnasium itself, µs a step (best round).
fn python_direct() -> f64 {
    let code = format!(
        r#"
import time, gymnasium as gym, numpy as np
env = gym.make("CartPole-v1")
actions = np.random.default_rng(0).integers(0, 2, {STEPS}).tolist()
best = 1e9
for _ in range({ROUNDS}):
    env.reset(seed=0)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    best = min(best, (time.perf_counter() - t) / {STEPS} * 1e6)
print(best)
"#
    );
    let out = Command::new(gym::python())
        .arg("-c")
        .arg(code)
        .output()
        .expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().parse().expect("µs")
}

/// µs a step of `env`, best of the rounds.
fn stepped(env: &mut dyn Env) -> f64 {
    let actions: Vec<usize> = (0..STEPS).map(|i| (i * 7919 + i / 3) % 2).collect();
    let mut best = f64::INFINITY;
    for _ in 0..ROUNDS {
        env.reset().expect("reset");
        let start = Instant::now();
        for &a in &actions {
            if env.step(a).expect("step").done() {
                env.reset().expect("reset");
            }
        }
        best = best.min(start.elapsed().as_secs_f64() * 1e6 / STEPS as f64);
    }
    best
}

fn main() {
    let Ok(EnvId::Gym(name)) = "gym:CartPole-v1".parse::<EnvId>() else {
        panic!("a Gymnasium id");
    };
    gym::spec(name).expect("gymnasium installed (scripts/gym-packages)");
    let direct = python_direct();
    let mut bridged = GymEnv::new(name, 0).expect("bridge");
    let bridge = stepped(&mut bridged);
    let mut ours = envs::make(EnvId::CartPole, 0, PixelSettings::default()).expect("cartpole");
    let native = stepped(ours.as_mut());
    println!("CartPole-v1, {STEPS} random steps, best of {ROUNDS} rounds (µs per step):");
    println!("  Gymnasium in Python, directly      {direct:8.2}");
    println!("  gym:CartPole-v1 through the bridge {bridge:8.2}");
    println!(
        "  bridge overhead                    {:8.2}   (target < 30)",
        bridge - direct
    );
    println!("  trainer's own cartpole             {native:8.3}");
}
