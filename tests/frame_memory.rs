//! The pixel replay stores each frame about once: the process's resident
//! memory grows by about one 84 × 84 frame per stored transition, not the
//! eight a naive buffer of obs and next_obs stacks would take. Measured from
//! /proc/self/status (Linux), in a test process of its own so no other test
//! allocates meanwhile.

use trainer::replay::{FrameReplay, Transition};

const FRAME: usize = 84 * 84;
const STACK: usize = 4;

/// Resident set size of this process in bytes, if the OS tells it.
fn resident_bytes() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

#[test]
fn resident_memory_grows_by_about_one_frame_a_transition() {
    let Some(before) = resident_bytes() else {
        eprintln!("no /proc/self/status here; nothing to measure");
        return;
    };
    let capacity = 6_000;
    let stack_at =
        |t: usize| -> Vec<f32> { (0..STACK * FRAME).map(|i| ((i + 7 * t) % 251) as f32).collect() };
    let mut replay = FrameReplay::new(capacity, STACK, FRAME);
    let (mut obs, mut next) = (stack_at(0), stack_at(1));
    for t in 0..capacity {
        replay.push(&Transition {
            obs: &obs,
            action: t % 2,
            reward: 1.0,
            next_obs: &next,
            terminated: false,
            episode_over: t % 200 == 199,
        });
        std::mem::swap(&mut obs, &mut next);
        next = stack_at(t + 2);
    }
    let after = resident_bytes().unwrap_or(before);
    let per_transition = (after - before) / capacity as f64;
    std::hint::black_box(&replay);
    assert!(
        (0.8 * FRAME as f64..1.5 * FRAME as f64).contains(&per_transition),
        "{per_transition:.0} bytes per transition resident; one frame is {FRAME}"
    );
}
