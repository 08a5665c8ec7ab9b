//! What the `cargo bench` targets share: the median timer, and a replay
//! buffer's worth of transitions played under alternating actions.

#![allow(dead_code)]

use std::time::Instant;

use trainer::env::Env;
use trainer::replay::Transition;

/// Median microseconds per call of `f`, `calls` calls a round (the first
/// of six rounds is a warm-up).
pub fn median_us(calls: usize, mut f: impl FnMut()) -> f64 {
    let mut rounds = Vec::new();
    for round in 0..6 {
        let start = Instant::now();
        for _ in 0..calls {
            f();
        }
        if round > 0 {
            rounds.push(start.elapsed().as_secs_f64() * 1e6 / calls as f64);
        }
    }
    rounds.sort_by(f64::total_cmp);
    rounds[rounds.len() / 2]
}

/// Steps `env` `n` times under alternating actions, handing each transition to `store`.
pub fn play(env: &mut dyn Env, n: usize, mut store: impl FnMut(&Transition)) {
    let mut obs = env.reset().expect("reset");
    for i in 0..n {
        let step = env.step(i % 2).expect("step");
        store(&Transition {
            obs: &obs,
            action: i % 2,
            reward: step.reward,
            next_obs: &step.obs,
            terminated: step.terminated,
            episode_over: step.done(),
        });
        obs = if step.done() {
            env.reset().expect("reset")
        } else {
            step.obs
        };
    }
}
