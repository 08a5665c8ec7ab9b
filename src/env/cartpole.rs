//! CartPole-v1, step for step the same as Gymnasium 1.x's
//! `gymnasium/envs/classic_control/cartpole.py` with its `TimeLimit(500)`.
//!
//! State in f64 as Gymnasium computes it; observations cast to f32 as
//! Gymnasium returns them. Explicit Euler integration, reward +1 on every step
//! including the terminating one, `terminated` at |x| > 2.4 or
//! |θ| > 12°; the 500-step limit is `env::TimeLimit`'s, as Gymnasium's
//! `TimeLimit` wrapper. Parity with Gymnasium is checked against recorded
//! trajectories in `tests/parity.rs`.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Env, EnvError, Step, check_state};

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length, as in Gymnasium.
const LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
/// Seconds between state updates.
const TAU: f64 = 0.02;
/// 12 degrees, written the way Gymnasium writes it so the f64 is identical.
pub const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
pub const X_THRESHOLD: f64 = 2.4;
/// Gymnasium registers the env with this `TimeLimit` (`env::make` wraps it).
pub const MAX_EPISODE_STEPS: usize = 500;
pub const REWARD_THRESHOLD: f64 = 475.0;
const STATE_NAMES: &str = "x,x_dot,theta,theta_dot";

/// The cart-pole system (`env::make` adds its time limit).
#[derive(Debug, Clone)]
pub struct CartPole {
    /// x, x_dot, theta, theta_dot.
    state: [f64; 4],
    rng: StdRng,
    /// Set once a terminal state was reached; Gymnasium then pays 0 reward.
    terminated: bool,
}

impl CartPole {
    /// A CartPole whose resets draw from a generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            state: [0.0; 4],
            rng: StdRng::seed_from_u64(seed),
            terminated: false,
        }
    }

    fn obs(&self) -> Vec<f32> {
        self.state.iter().map(|&v| v as f32).collect()
    }

    fn start(&mut self, state: [f64; 4]) -> Vec<f32> {
        self.state = state;
        self.terminated = false;
        self.obs()
    }
}

impl Env for CartPole {
    fn name(&self) -> &'static str {
        "cartpole"
    }

    fn observation_dim(&self) -> usize {
        4
    }

    fn n_actions(&self) -> usize {
        2
    }

    fn reward_threshold(&self) -> f64 {
        REWARD_THRESHOLD
    }

    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        // Gymnasium bounds x and θ at twice the termination limits and leaves
        // the velocities unbounded; these are the ranges an episode visits.
        vec![
            [-X_THRESHOLD, X_THRESHOLD],
            [-3.0, 3.0],
            [-THETA_THRESHOLD, THETA_THRESHOLD],
            [-3.5, 3.5],
        ]
    }

    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        let state = std::array::from_fn(|_| self.rng.random_range(-0.05..0.05));
        Ok(self.start(state))
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        debug_assert!(action < 2, "CartPole action {action} is not 0 or 1");
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if action == 1 { FORCE_MAG } else { -FORCE_MAG };
        let (sin_theta, cos_theta) = theta.sin_cos();

        // Parenthesised as Gymnasium evaluates them (np.square first), so the f64
        // rounding is identical and long episodes do not drift apart.
        let temp = (force + POLE_MASS_LENGTH * (theta_dot * theta_dot) * sin_theta) / TOTAL_MASS;
        let theta_acc = (GRAVITY * sin_theta - cos_theta * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * (cos_theta * cos_theta) / TOTAL_MASS));
        let x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos_theta / TOTAL_MASS;

        // Explicit Euler: positions move with the old velocities.
        self.state = [
            x + TAU * x_dot,
            x_dot + TAU * x_acc,
            theta + TAU * theta_dot,
            theta_dot + TAU * theta_acc,
        ];

        let [x, _, theta, _] = self.state;
        let terminated = !(-X_THRESHOLD..=X_THRESHOLD).contains(&x)
            || !(-THETA_THRESHOLD..=THETA_THRESHOLD).contains(&theta);
        // Gymnasium pays +1 on the step that terminates and 0 on any step after.
        let reward = if self.terminated { 0.0 } else { 1.0 };
        self.terminated |= terminated;
        Ok(Step {
            obs: self.obs(),
            reward,
            terminated,
            truncated: false,
        })
    }

    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state("cartpole", STATE_NAMES, 4, state)?;
        Ok(self.start([state[0], state[1], state[2], state[3]]))
    }
}

/// Shaping potential `angle`: 1 − |θ|/12°, in [0, 1], 0 at the failure angle.
pub fn angle_potential(state: &[f64]) -> f64 {
    1.0 - (state[2].abs() / THETA_THRESHOLD).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reset_is_seeded_and_within_five_hundredths() {
        let (mut a, mut b) = (CartPole::new(7), CartPole::new(7));
        for _ in 0..100 {
            let obs = a.reset().expect("reset");
            assert_eq!(obs, b.reset().expect("reset"));
            assert!(obs.iter().all(|v| v.abs() < 0.05));
        }
        assert_ne!(
            CartPole::new(8).reset().expect("reset"),
            CartPole::new(7).reset().expect("reset")
        );
    }

    #[test]
    fn pushing_one_way_terminates_by_angle_with_reward_one() {
        let mut env = CartPole::new(0);
        env.set_state(&[0.0; 4]).ok();
        let mut steps = 0;
        loop {
            let s = env.step(1).expect("step");
            steps += 1;
            assert_eq!(s.reward, 1.0);
            if s.terminated {
                assert!(env.state()[2].abs() > THETA_THRESHOLD);
                break;
            }
            assert!(steps < 100, "pole never fell");
        }
        // A step past the end pays nothing, as in Gymnasium.
        assert_eq!(env.step(1).expect("step").reward, 0.0);
    }

    #[test]
    fn set_state_rejects_wrong_length_and_nan() {
        let mut env = CartPole::new(0);
        let err = env.set_state(&[0.0; 3]).err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("cartpole state needs 4 values (x,x_dot,theta,theta_dot), got 3")
        );
        assert!(env.set_state(&[0.0, f64::NAN, 0.0, 0.0]).is_err());
    }
}
