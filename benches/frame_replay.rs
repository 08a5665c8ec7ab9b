//! The pixel replay's memory and speed: resident bytes per transition once
//! 100 000 transitions of 4 × 84 × 84 frames are stored (measured from the
//! process, /proc/self/statm), against a naive buffer that stores obs and
//! next_obs stacks as u8 (measured the same way at 10 000 transitions), and
//! microseconds to sample a batch of 32. `cargo bench --bench frame_replay`.

use std::time::Instant;

use rand::SeedableRng;
use rand::rngs::StdRng;
use trainer::replay::{FrameReplay, Transition};

const FRAME: usize = 84 * 84;
const STACK: usize = 4;

/// Resident set size of this process, in bytes (Linux).
fn resident_bytes() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: f64 = statm
        .split_whitespace()
        .nth(1)
        .and_then(|p| p.parse().ok())
        .unwrap_or(0.0);
    pages * 4096.0
}

/// Episodes of 200 steps whose frames differ (so nothing is shared by accident).
fn stack_at(t: usize) -> Vec<f32> {
    (0..STACK * FRAME).map(|i| ((i + 7 * t) % 251) as f32).collect()
}

fn main() {
    let capacity = 100_000;
    let before = resident_bytes();
    let mut replay = FrameReplay::new(capacity, STACK, FRAME);
    let (mut obs, mut next) = (stack_at(0), stack_at(1));
    for t in 0..capacity {
        let over = t % 200 == 199;
        replay.push(&Transition {
            obs: &obs,
            action: t % 2,
            reward: 1.0,
            next_obs: &next,
            terminated: false,
            episode_over: over,
        });
        std::mem::swap(&mut obs, &mut next);
        next = stack_at(t + 2);
    }
    let per_transition = (resident_bytes() - before) / capacity as f64;
    println!(
        "frame replay, {capacity} transitions of {STACK}×84×84: {per_transition:.0} bytes per transition (resident)"
    );

    let naive_capacity = 10_000;
    let before = resident_bytes();
    let mut naive: Vec<u8> = Vec::with_capacity(naive_capacity * 2 * STACK * FRAME);
    for t in 0..naive_capacity {
        let frame_byte = (t % 251) as u8;
        naive.extend(std::iter::repeat_n(frame_byte, 2 * STACK * FRAME));
    }
    let naive_per = (resident_bytes() - before) / naive_capacity as f64;
    std::hint::black_box(&naive);
    println!(
        "naive obs + next_obs as u8, {naive_capacity} transitions: {naive_per:.0} bytes per transition (resident)"
    );
    drop(naive);

    let mut rng = StdRng::seed_from_u64(0);
    let mut rounds = Vec::new();
    for _ in 0..5 {
        let start = Instant::now();
        for _ in 0..200 {
            std::hint::black_box(replay.sample(32, &mut rng));
        }
        rounds.push(start.elapsed().as_secs_f64() * 1e6 / 200.0);
    }
    rounds.sort_by(f64::total_cmp);
    println!(
        "sample a batch of 32 (obs and next_obs assembled, as tensors): {:.0} µs (median of 5 × 200)",
        rounds[2]
    );
}
