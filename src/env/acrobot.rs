//! Acrobot-v1, step for step the same as Gymnasium 1.x's `acrobot.py`
//! ("book" dynamics) with its `TimeLimit(500)`.
//!
//! Two links of length 1 and mass 1; torque −1, 0 or +1 on the joint
//! between them; one RK4 step of 0.2 s over (θ1, θ2, θ̇1, θ̇2); angles
//! wrapped to [−π, π], velocities bounded by 4π and 9π. Terminated when the
//! tip is more than one link length above the pivot
//! (−cos θ1 − cos(θ1 + θ2) > 1), reward −1 a step and 0 on the terminal
//! one. Gymnasium draws the reset state as float32, so we round it the same
//! way before integrating in f64.

use std::f64::consts::PI;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Env, EnvError, Step, check_state};

const DT: f64 = 0.2;
const LINK_LENGTH_1: f64 = 1.0;
const LINK_MASS_1: f64 = 1.0;
const LINK_MASS_2: f64 = 1.0;
const LINK_COM_POS_1: f64 = 0.5;
const LINK_COM_POS_2: f64 = 0.5;
const LINK_MOI: f64 = 1.0;
pub const MAX_VEL_1: f64 = 4.0 * PI;
pub const MAX_VEL_2: f64 = 9.0 * PI;
const TORQUES: [f64; 3] = [-1.0, 0.0, 1.0];
/// Gymnasium registers the env with this `TimeLimit` (`env::make` wraps it).
pub const MAX_EPISODE_STEPS: usize = 500;
pub const REWARD_THRESHOLD: f64 = -100.0;

/// Height of the tip above the pivot, in link lengths; > 1 is terminal.
pub fn tip_height(theta1: f64, theta2: f64) -> f64 {
    -theta1.cos() - (theta2 + theta1).cos()
}

/// The two-link pendulum (`env::make` adds its time limit).
#[derive(Debug, Clone)]
pub struct Acrobot {
    /// θ1, θ2, θ̇1, θ̇2.
    state: [f64; 4],
    rng: StdRng,
}

/// Gymnasium's `_dsdt` for the "book" dynamics: the derivative of
/// (θ1, θ2, θ̇1, θ̇2, torque), each product in Gymnasium's order.
fn dsdt(s: &[f64; 5]) -> [f64; 5] {
    let (m1, m2, l1, lc1, lc2, i1, i2, g) = (
        LINK_MASS_1,
        LINK_MASS_2,
        LINK_LENGTH_1,
        LINK_COM_POS_1,
        LINK_COM_POS_2,
        LINK_MOI,
        LINK_MOI,
        9.8,
    );
    let [theta1, theta2, dtheta1, dtheta2, a] = *s;
    let d1 = m1 * (lc1 * lc1) + m2 * ((l1 * l1) + (lc2 * lc2) + 2.0 * l1 * lc2 * theta2.cos()) + i1 + i2;
    let d2 = m2 * ((lc2 * lc2) + l1 * lc2 * theta2.cos()) + i2;
    let phi2 = m2 * lc2 * g * (theta1 + theta2 - PI / 2.0).cos();
    let phi1 = -m2 * l1 * lc2 * (dtheta2 * dtheta2) * theta2.sin()
        - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * theta2.sin()
        + (m1 * lc1 + m2 * l1) * g * (theta1 - PI / 2.0).cos()
        + phi2;
    let ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * (dtheta1 * dtheta1) * theta2.sin() - phi2)
        / (m2 * (lc2 * lc2) + i2 - (d2 * d2) / d1);
    let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    [dtheta1, dtheta2, ddtheta1, ddtheta2, 0.0]
}

/// One classical Runge–Kutta step of length `dt`, as Gymnasium's `rk4` with t = [0, dt].
fn rk4(y0: &[f64; 5], dt: f64) -> [f64; 5] {
    let dt2 = dt / 2.0;
    let add = |y: &[f64; 5], h: f64, k: &[f64; 5]| std::array::from_fn(|i| y[i] + h * k[i]);
    let k1 = dsdt(y0);
    let k2 = dsdt(&add(y0, dt2, &k1));
    let k3 = dsdt(&add(y0, dt2, &k2));
    let k4 = dsdt(&add(y0, dt, &k3));
    std::array::from_fn(|i| y0[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// Gymnasium's `wrap`: shifts x by whole periods into [lo, hi]. A step moves
/// an angle by less than two periods, and there the loop is Gymnasium's, to
/// the last bit; an angle many periods out (a `set_state` of 1e30) is brought
/// back in one remainder instead of a loop that would never end.
fn wrap(mut x: f64, lo: f64, hi: f64) -> f64 {
    let diff = hi - lo;
    if x - hi > 8.0 * diff || lo - x > 8.0 * diff {
        return (lo + (x - lo).rem_euclid(diff)).clamp(lo, hi);
    }
    while x > hi {
        x -= diff;
    }
    while x < lo {
        x += diff;
    }
    x
}

impl Acrobot {
    pub fn new(seed: u64) -> Self {
        Self {
            state: [0.0; 4],
            rng: StdRng::seed_from_u64(seed),
        }
    }

    fn obs(&self) -> Vec<f32> {
        let [t1, t2, d1, d2] = self.state;
        [t1.cos(), t1.sin(), t2.cos(), t2.sin(), d1, d2]
            .iter()
            .map(|&v| v as f32)
            .collect()
    }
}

impl Env for Acrobot {
    fn name(&self) -> &'static str {
        "acrobot"
    }
    fn observation_dim(&self) -> usize {
        6
    }
    fn n_actions(&self) -> usize {
        3
    }
    fn reward_threshold(&self) -> f64 {
        REWARD_THRESHOLD
    }
    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        let mut b = vec![[-1.0, 1.0]; 4];
        b.push([-MAX_VEL_1, MAX_VEL_1]);
        b.push([-MAX_VEL_2, MAX_VEL_2]);
        b
    }

    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        // Gymnasium: uniform(-0.1, 0.1, size=4).astype(np.float32).
        self.state = std::array::from_fn(|_| self.rng.random_range(-0.1f64..0.1) as f32 as f64);
        Ok(self.obs())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        debug_assert!(action < 3, "Acrobot action {action} is not 0, 1 or 2");
        let [t1, t2, d1, d2] = self.state;
        let ns = rk4(&[t1, t2, d1, d2, TORQUES[action]], DT);
        self.state = [
            wrap(ns[0], -PI, PI),
            wrap(ns[1], -PI, PI),
            ns[2].clamp(-MAX_VEL_1, MAX_VEL_1),
            ns[3].clamp(-MAX_VEL_2, MAX_VEL_2),
        ];
        let terminated = tip_height(self.state[0], self.state[1]) > 1.0;
        Ok(Step {
            obs: self.obs(),
            reward: if terminated { 0.0 } else { -1.0 },
            terminated,
            truncated: false,
        })
    }

    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state("acrobot", "theta1,theta2,theta1_dot,theta2_dot", 4, state)?;
        // The velocities Acrobot-v1 can reach (its observation space); the
        // angles may be anything, a step wraps them.
        for (i, name, max) in [(2, "theta1_dot", MAX_VEL_1), (3, "theta2_dot", MAX_VEL_2)] {
            if state[i].abs() > max {
                return Err(EnvError::StateOutOfRange {
                    env: "acrobot",
                    name,
                    value: state[i],
                    lo: -max,
                    hi: max,
                });
            }
        }
        self.state = [state[0], state[1], state[2], state[3]];
        Ok(self.obs())
    }
}

/// Shaping potential `angle`: (tip height − 1)/3, in [−1, 0], 0 at the
/// target height.
pub fn angle_potential(state: &[f64]) -> f64 {
    ((tip_height(state[0], state[1]) - 1.0) / 3.0).min(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hanging_still_stays_still_and_pays_minus_one() {
        let mut env = Acrobot::new(0);
        env.set_state(&[0.0; 4]).ok();
        let s = env.step(1).expect("step");
        assert_eq!(s.reward, -1.0);
        assert!(env.state().iter().all(|v| v.abs() < 1e-12));
    }

    #[test]
    fn wrap_and_bounds() {
        assert!((wrap(3.5, -PI, PI) - (3.5 - 2.0 * PI)).abs() < 1e-12);
        assert!((wrap(-7.0, -PI, PI) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
        for far in [1e30, -1e30, 2e7, -55.0, f64::MAX] {
            let w = wrap(far, -PI, PI);
            assert!((-PI..=PI).contains(&w), "{far} wraps to {w}");
        }
        let mut env = Acrobot::new(0);
        for start in [[1e30, 0.0, 0.0, 0.0], [0.0, -1e300, MAX_VEL_1, -MAX_VEL_2]] {
            assert!(env.set_state(&start).is_ok(), "{start:?}");
            let s = env.step(1).expect("step");
            assert!(s.obs.iter().all(|v| v.is_finite()), "{start:?}: {:?}", s.obs);
        }
        let err = env.set_state(&[0.0, 0.0, 1e8, 0.0]).err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("acrobot state: theta1_dot = 1e8 is outside [-12.5664, 12.5664]")
        );
        // At the bounds, a step that would speed up further is clipped back.
        let mut env = Acrobot::new(0);
        assert!(env.set_state(&[0.0, 0.0, MAX_VEL_1, -MAX_VEL_2]).is_ok());
        for _ in 0..5 {
            env.step(0).expect("step");
            assert!(env.state()[2].abs() <= MAX_VEL_1 && env.state()[3].abs() <= MAX_VEL_2);
        }
    }

    #[test]
    fn reset_is_float32_rounded_and_small() {
        let mut env = Acrobot::new(5);
        env.reset().expect("reset");
        for v in env.state() {
            assert!(v.abs() <= 0.1 && v == v as f32 as f64);
        }
    }

    #[test]
    fn upright_tip_terminates_with_zero_reward() {
        let mut env = Acrobot::new(0);
        env.set_state(&[PI, 0.0, 0.0, 0.0]).ok();
        let s = env.step(1).expect("step");
        assert!(s.terminated && s.reward == 0.0);
    }
}
