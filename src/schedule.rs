//! Schedules as pure functions of progress: ε, as in CleanRL's
//! `linear_schedule`, the per-episode exponential decay the course uses,
//! prioritised replay's β, and when a thing done every so many env steps
//! falls due.

use crate::config::{Config, EpsilonSchedule};

/// ε = start + (end − start) · min(1, step / duration); `end` from `duration` on.
pub fn linear(start: f64, end: f64, duration: f64, step: u64) -> f64 {
    let progress = if duration > 0.0 {
        step as f64 / duration
    } else {
        1.0
    };
    if progress >= 1.0 {
        return end;
    }
    start + (end - start) * progress
}

/// ε = max(end, start · decay^episodes) after `episodes` finished episodes.
pub fn exponential(start: f64, end: f64, decay: f64, episodes: u64) -> f64 {
    let exponent = i32::try_from(episodes).unwrap_or(i32::MAX);
    (start * decay.powi(exponent)).max(end)
}

/// Prioritised replay's importance exponent β at `step`: from
/// `priority_beta` at the start to 1 at `total_timesteps`, linearly (a run
/// resumed with a larger budget anneals over the new one, so its β steps
/// back down at the resume).
pub fn priority_beta(cfg: &Config, step: u64) -> f64 {
    let beta0 = cfg.rainbow.priority_beta;
    linear(beta0, 1.0, cfg.common.total_timesteps as f64, step)
}

/// ε for the config's schedule at a given global step and episode count.
pub fn epsilon(cfg: &Config, step: u64, episodes: u64) -> f64 {
    match cfg.exploration.epsilon_schedule {
        EpsilonSchedule::Linear => linear(
            cfg.exploration.start_e,
            cfg.exploration.end_e,
            cfg.exploration.exploration_fraction * cfg.common.total_timesteps as f64,
            step,
        ),
        EpsilonSchedule::Exponential => exponential(
            cfg.exploration.start_e,
            cfg.exploration.end_e,
            cfg.exploration.epsilon_decay,
            episodes,
        ),
    }
}

/// The first multiple of `every` after `step`.
pub fn next_multiple(step: u64, every: u64) -> u64 {
    (step / every + 1) * every
}

/// Multiples of `every` in (`step` − `n`, `step`]: how often something due
/// every `every` env steps falls in a vector step of `n` envs ending at
/// `step` (one env: 1 when `step` is a multiple, else 0).
pub fn passed(step: u64, n: u64, every: u64) -> u64 {
    step / every - step.saturating_sub(n) / every
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_end_points_and_middle() {
        assert_eq!(linear(1.0, 0.05, 100.0, 0), 1.0);
        assert!((linear(1.0, 0.0, 100.0, 50) - 0.5).abs() < 1e-12);
        assert_eq!(linear(1.0, 0.05, 100.0, 100), 0.05);
        assert_eq!(linear(1.0, 0.05, 100.0, 10_000), 0.05);
        assert_eq!(linear(1.0, 0.05, 0.0, 0), 0.05);
    }

    #[test]
    fn exponential_end_points_and_floor() {
        assert_eq!(exponential(1.0, 0.01, 0.99, 0), 1.0);
        assert!((exponential(1.0, 0.01, 0.99, 1) - 0.99).abs() < 1e-12);
        assert!((exponential(1.0, 0.01, 0.99, 100) - 0.99f64.powi(100)).abs() < 1e-12);
        // 0.99^459 ≈ 0.00995 < 0.01: the floor holds from there on.
        assert_eq!(exponential(1.0, 0.01, 0.99, 459), 0.01);
        assert_eq!(exponential(1.0, 0.01, 0.99, u64::MAX), 0.01);
    }

    #[test]
    fn a_vector_step_passes_each_multiple_it_spans() {
        // One env: due exactly on the multiples.
        let one: Vec<u64> = (1..=9).map(|step| passed(step, 1, 3)).collect();
        assert_eq!(one, vec![0, 0, 1, 0, 0, 1, 0, 0, 1]);
        // Ten envs, every 10: once a vector step; every 4: two or three times.
        assert_eq!(passed(10, 10, 10), 1);
        assert_eq!(passed(20, 10, 10), 1);
        assert_eq!(passed(10, 10, 4), 2);
        assert_eq!(passed(20, 10, 4), 3);
        // Every 500 steps with 10 envs: at 500, not at 490 or 510.
        assert_eq!(
            (passed(490, 10, 500), passed(500, 10, 500), passed(510, 10, 500)),
            (0, 1, 0)
        );
        assert_eq!(next_multiple(0, 500), 500);
        assert_eq!(next_multiple(500, 500), 1000);
    }
}
