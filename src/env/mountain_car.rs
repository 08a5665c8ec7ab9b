//! MountainCar-v0, step for step the same as Gymnasium 1.x's
//! `mountain_car.py` with its `TimeLimit(200)`.
//!
//! Force 0.001, gravity 0.0025, velocity clipped to ±0.07 before the
//! position moves, position clipped to [−1.2, 0.6], an inelastic wall on the
//! left (velocity set to 0 there when moving left), terminated at position
//! ≥ 0.5 (with velocity ≥ 0), reward −1 every step, reset position uniform
//! in [−0.6, −0.4] with velocity 0.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Env, EnvError, Step, check_state};

pub const MIN_POSITION: f64 = -1.2;
pub const MAX_POSITION: f64 = 0.6;
pub const MAX_SPEED: f64 = 0.07;
pub const GOAL_POSITION: f64 = 0.5;
const GOAL_VELOCITY: f64 = 0.0;
const FORCE: f64 = 0.001;
pub const GRAVITY: f64 = 0.0025;
/// Gymnasium registers the env with this `TimeLimit` (`env::make` wraps it).
pub const MAX_EPISODE_STEPS: usize = 200;
pub const REWARD_THRESHOLD: f64 = -110.0;

/// Height of the hill at `position`, as Gymnasium's `_height` (for drawing and shaping).
pub fn height(position: f64) -> f64 {
    (3.0 * position).sin() * 0.45 + 0.55
}

/// The car on the hill (`env::make` adds its time limit).
#[derive(Debug, Clone)]
pub struct MountainCar {
    /// position, velocity.
    state: [f64; 2],
    rng: StdRng,
}

impl MountainCar {
    pub fn new(seed: u64) -> Self {
        Self {
            state: [0.0; 2],
            rng: StdRng::seed_from_u64(seed),
        }
    }

    fn obs(&self) -> Vec<f32> {
        self.state.iter().map(|&v| v as f32).collect()
    }
}

impl Env for MountainCar {
    fn name(&self) -> &'static str {
        "mountaincar"
    }
    fn observation_dim(&self) -> usize {
        2
    }
    fn n_actions(&self) -> usize {
        3
    }
    fn reward_threshold(&self) -> f64 {
        REWARD_THRESHOLD
    }
    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        vec![[MIN_POSITION, MAX_POSITION], [-MAX_SPEED, MAX_SPEED]]
    }

    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        self.state = [self.rng.random_range(-0.6..-0.4), 0.0];
        Ok(self.obs())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        debug_assert!(action < 3, "MountainCar action {action} is not 0, 1 or 2");
        let [mut position, mut velocity] = self.state;
        // Parenthesised as Gymnasium's `velocity += (action - 1) * force + cos(3 p) * (-gravity)`.
        velocity += (action as f64 - 1.0) * FORCE + (3.0 * position).cos() * (-GRAVITY);
        velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
        position += velocity;
        position = position.clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        self.state = [position, velocity];
        Ok(Step {
            obs: self.obs(),
            reward: -1.0,
            terminated: position >= GOAL_POSITION && velocity >= GOAL_VELOCITY,
            truncated: false,
        })
    }

    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state("mountaincar", "position,velocity", 2, state)?;
        self.state = [state[0], state[1]];
        Ok(self.obs())
    }
}

/// Shaping potential `height`: the hill's height, (sin 3x − sin 1.5) / 2,
/// in [−1, 0] below the flag and 0 at it.
pub fn height_potential(state: &[f64]) -> f64 {
    ((3.0 * state[0]).sin() - (3.0 * GOAL_POSITION).sin()) / 2.0
}

/// Shaping potential `energy`: mechanical energy ½v² + g sin(3x)/3 against
/// the energy of standing at the flag, capped at 0, scaled to [−1, 0].
pub fn energy_potential(state: &[f64]) -> f64 {
    let energy = |x: f64, v: f64| 0.5 * v * v + GRAVITY * (3.0 * x).sin() / 3.0;
    let goal = energy(GOAL_POSITION, 0.0);
    let bottom = energy(-std::f64::consts::PI / 6.0, 0.0);
    ((energy(state[0], state[1]) - goal) / (goal - bottom)).min(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reset_is_seeded_in_range_at_rest() {
        let mut env = MountainCar::new(3);
        for _ in 0..100 {
            let obs = env.reset().expect("reset");
            assert!((-0.6..-0.4).contains(&obs[0]) && obs[1] == 0.0);
        }
    }

    #[test]
    fn the_left_wall_stops_the_car() {
        let mut env = MountainCar::new(0);
        env.set_state(&[-1.19, -0.05]).ok();
        let s = env.step(0).expect("step");
        assert_eq!(env.state(), vec![MIN_POSITION, 0.0]);
        assert!(!s.terminated && s.reward == -1.0);
    }

    #[test]
    fn reaching_the_flag_terminates_and_the_limit_truncates() {
        let mut env =
            crate::envs::make(crate::envs::EnvId::MountainCar, 0, Default::default()).expect("builds");
        env.set_state(&[0.49, 0.02]).ok();
        assert!(env.step(2).expect("step").terminated);
        env.reset().expect("reset");
        let last = (0..200)
            .map(|_| env.step(1).expect("step"))
            .last()
            .map(|s| (s.terminated, s.truncated));
        assert_eq!(last, Some((false, true)));
    }
}
