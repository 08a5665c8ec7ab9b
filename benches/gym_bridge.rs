//! The Gymnasium bridge's cost per step: CartPole-v1 stepped in Python
//! directly (Gymnasium's own loop, the floor), through the bridge from Rust
//! (`--env gym:CartPole-v1`), and our own `cartpole` for scale. The same
//! random actions, resets when an episode ends, best of 5 rounds. Then
//! `COPIES` copies: Gymnasium's `SyncVectorEnv` stepped in Python, the
//! same in one bridge child (`num_envs` with a `gym:` id), and as many
//! single-env children stepped one after the other, per env step.
//! `cargo bench --bench gym_bridge` (needs Gymnasium in the venv:
//! `scripts/python-extras`).

use std::process::Command;
use std::time::Instant;

use trainer::env::gym::{self, GymEnv, GymVector};
use trainer::env::{Env, VectorEnv};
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
    python_prints(&code)
}

/// The number `code`, run by the bridge's Python, prints.
fn python_prints(code: &str) -> f64 {
    let out = Command::new(gym::python())
        .arg("-c")
        .arg(code)
        .output()
        .expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().parse().expect("µs")
}

/// Copies in the vector comparisons.
const COPIES: usize = 8;

/// Python stepping Gymnasium's vector env of `COPIES` itself, µs an env step (best round).
fn python_vector() -> f64 {
    let vector_steps = STEPS / COPIES;
    let code = format!(
        r#"
import time, gymnasium as gym, numpy as np
envs = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1") for _ in range({COPIES})],
                                autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
actions = np.random.default_rng(0).integers(0, 2, ({vector_steps}, {COPIES}))
best = 1e9
for _ in range({ROUNDS}):
    envs.reset(seed=0)
    t = time.perf_counter()
    for a in actions:
        envs.step(a)
    best = min(best, (time.perf_counter() - t) / {STEPS} * 1e6)
print(best)
"#
    );
    python_prints(&code)
}

/// µs an env step of `vector`, best of the rounds.
fn vector_stepped(vector: &mut VectorEnv) -> f64 {
    let n = vector.len();
    let mut steps = Vec::new();
    let mut best = f64::INFINITY;
    for _ in 0..ROUNDS {
        let start = Instant::now();
        for t in 0..STEPS / n {
            let actions: Vec<usize> = (0..n).map(|i| (t * 7919 + i * 31 + t / 3) % 2).collect();
            vector.step(&actions, &mut steps).expect("step");
            for (i, step) in steps.drain(..).enumerate() {
                vector.advance(i, step).expect("advance");
            }
        }
        best = best.min(start.elapsed().as_secs_f64() * 1e6 / STEPS as f64);
    }
    best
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
    gym::spec(name).expect("gymnasium installed (scripts/python-extras)");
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

    let direct = python_vector();
    let mut one_child = VectorEnv::gym(GymVector::new(name, 0, COPIES).expect("child")).expect("reset");
    let vector = vector_stepped(&mut one_child);
    let singles = (0..COPIES as u64)
        .map(|i| GymEnv::new(name, i).map(|e| Box::new(e) as Box<dyn Env>))
        .collect::<Result<Vec<_>, _>>()
        .expect("children");
    let mut children = VectorEnv::new(singles).expect("reset");
    let apart = vector_stepped(&mut children);
    println!("{COPIES} copies of CartPole-v1 (µs per env step):");
    println!("  Gymnasium's SyncVectorEnv in Python          {direct:8.2}");
    println!("  num_envs = {COPIES}: one child, one request a step {vector:8.2}");
    println!("  {COPIES} single-env children, one after another  {apart:8.2}");
}
