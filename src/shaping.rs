//! Potential-based reward shaping (Ng, Harada & Russell 1999):
//! F(s, s') = γ Φ(s') − Φ(s), with Φ(terminal) = 0. Added to the reward the
//! agent learns from, it leaves the optimal policy unchanged; the returns we
//! report are always the unshaped ones.
//!
//! Termination and truncation matter here. A terminal state's potential is
//! 0; a time-limit cut is not terminal, so s' keeps its potential and the
//! target still bootstraps. Because the step into a terminal state pays
//! −Φ(s), every potential below is shaped to be 0 at the terminal boundary
//! itself: ≤ 0 and rising to 0 at MountainCar's flag and Acrobot's target
//! height, ≥ 0 and falling to 0 at CartPole's failure angle. A potential
//! that is large and positive next to the goal instead makes finishing the
//! most expensive step there is, and a learner that has not converged
//! learns to hover short of the flag.

use serde::{Deserialize, Serialize};

/// A named potential function.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Potential {
    /// No shaping.
    None,
    /// MountainCar: the hill's height, (sin 3x − sin 1.5) / 2, in [−1, 0] below the flag.
    Height,
    /// MountainCar: mechanical energy ½v² + g sin(3x)/3 against the energy of
    /// standing at the flag, capped at 0, scaled to [−1, 0].
    Energy,
    /// CartPole: 1 − |θ|/12°, in [0, 1]; Acrobot: (tip height − 1)/3, in [−1, 0].
    Angle,
}

impl Potential {
    pub const NAMES: &'static str = "none, height, energy, angle";

    pub fn name(self) -> &'static str {
        match self {
            Potential::None => "none",
            Potential::Height => "height",
            Potential::Energy => "energy",
            Potential::Angle => "angle",
        }
    }
}

/// The shaping term for one env, potential, scale and discount.
#[derive(Debug, Clone)]
pub struct Shaper {
    pub potential: Potential,
    /// Φ of a non-terminal internal state, before scaling: the env's own
    /// function for `potential` (its row in `envs::table` names it).
    pub phi: fn(&[f64]) -> f64,
    pub scale: f64,
    pub gamma: f64,
}

/// Φ = 0 everywhere: no shaping.
pub fn no_potential(_: &[f64]) -> f64 {
    0.0
}

impl Shaper {
    /// F = γ Φ(s') − Φ(s), with Φ(s') = 0 when s' is terminal.
    pub fn bonus(&self, state: &[f64], next_state: &[f64], terminated: bool) -> f64 {
        if self.potential == Potential::None {
            return 0.0;
        }
        let phi = |s: &[f64]| self.scale * (self.phi)(s);
        let next = if terminated { 0.0 } else { phi(next_state) };
        self.gamma * next - phi(state)
    }
}

/// The reward the learner stores: the env's, clipped to its sign when
/// `clip` (the Atari DQN's rule), plus the shaping term. Reported returns
/// are the env's, unclipped and unshaped.
pub fn learnt_reward(reward: f64, clip: bool, shaping_bonus: f64) -> f64 {
    let reward = match clip {
        false => reward,
        true if reward > 0.0 => 1.0,
        true if reward < 0.0 => -1.0,
        true => 0.0,
    };
    reward + shaping_bonus
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small stochastic MDP: a corridor of 8 cells, the last one terminal;
    /// "right" moves right with probability 0.8 (else stays), "left" moves
    /// left; reward −1 a step. `potential[s]` shapes it.
    struct Corridor {
        n: usize,
        gamma: f64,
    }

    impl Corridor {
        /// (probability, next state, reward, terminal) for taking `a` in `s`.
        fn outcomes(&self, s: usize, a: usize) -> Vec<(f64, usize, f64, bool)> {
            let goal = self.n - 1;
            let moved = if a == 1 {
                (s + 1).min(goal)
            } else {
                s.saturating_sub(1)
            };
            let mut out = vec![(0.8, moved, -1.0, moved == goal)];
            out.push((0.2, s, -1.0, false));
            out
        }

        /// Optimal Q by value iteration, with rewards shaped by `phi` (Φ(terminal) = 0).
        fn solve(&self, phi: &[f64]) -> Vec<[f64; 2]> {
            let mut q = vec![[0.0f64; 2]; self.n];
            for _ in 0..2000 {
                let v: Vec<f64> = q.iter().map(|r| r[0].max(r[1])).collect();
                for s in 0..self.n - 1 {
                    for (a, q_sa) in q[s].iter_mut().enumerate() {
                        *q_sa = self
                            .outcomes(s, a)
                            .iter()
                            .map(|&(p, s2, r, term)| {
                                let next_phi = if term { 0.0 } else { phi[s2] };
                                let shaped = r + self.gamma * next_phi - phi[s];
                                p * (shaped + if term { 0.0 } else { self.gamma * v[s2] })
                            })
                            .sum();
                    }
                }
            }
            q
        }
    }

    fn greedy(q: &[[f64; 2]]) -> Vec<usize> {
        q.iter().map(|r| if r[1] > r[0] { 1 } else { 0 }).collect()
    }

    #[test]
    fn shaping_keeps_the_optimal_policy_of_a_small_mdp() {
        let mdp = Corridor { n: 8, gamma: 0.9 };
        let zero = vec![0.0; 8];
        let plain = mdp.solve(&zero);
        let optimal = greedy(&plain[..7]);
        assert_eq!(optimal, vec![1; 7], "always go right");
        let potentials: [Vec<f64>; 3] = [
            (0..8).map(|s| s as f64 - 7.0).collect(),  // ≤ 0, rising to the goal
            (0..8).map(|s| 10.0 * s as f64).collect(), // large and positive next to the goal
            vec![3.0, -5.0, 8.0, 0.5, -2.0, 7.0, -9.0, 4.0], // anything at all
        ];
        for phi in &potentials {
            let shaped = mdp.solve(phi);
            assert_eq!(greedy(&shaped[..7]), optimal, "potential {phi:?}");
            // And the values differ by exactly −Φ(s) (Ng et al., Theorem 1).
            for s in 0..7 {
                let (v, vs) = (plain[s][0].max(plain[s][1]), shaped[s][0].max(shaped[s][1]));
                assert!(
                    (vs - (v - phi[s])).abs() < 1e-9,
                    "state {s}: {vs} vs {v} − {}",
                    phi[s]
                );
            }
        }
    }

    #[test]
    fn potentials_are_zero_at_the_terminal_boundary() {
        use crate::env::{acrobot, cartpole, mountain_car};
        let (height, energy) = (mountain_car::height_potential, mountain_car::energy_potential);
        let goal = [mountain_car::GOAL_POSITION, 0.0];
        assert!(height(&goal).abs() < 1e-12);
        assert!(energy(&goal).abs() < 1e-12);
        assert!((energy(&[-std::f64::consts::PI / 6.0, 0.0]) + 1.0).abs() < 1e-12);
        assert!(height(&[-0.5, 0.0]) < 0.0 && energy(&[-0.5, 0.03]) <= 0.0);
        let cp = |theta| cartpole::angle_potential(&[0.0, 0.0, theta, 0.0]);
        assert_eq!(cp(0.0), 1.0);
        assert!(cp(cartpole::THETA_THRESHOLD).abs() < 1e-12);
        let ac = |t1, t2| acrobot::angle_potential(&[t1, t2, 0.0, 0.0]);
        assert!((ac(0.0, 0.0) + 1.0).abs() < 1e-12, "hanging down");
        assert!(
            ac(std::f64::consts::PI, 0.0).abs() < 1e-12,
            "upright: terminal side"
        );
    }

    #[test]
    fn the_terminal_step_uses_phi_zero_and_truncation_keeps_phi() {
        let s = Shaper {
            potential: Potential::Height,
            phi: crate::env::mountain_car::height_potential,
            scale: 10.0,
            gamma: 0.99,
        };
        let (a, b) = ([-0.5, 0.0], [0.45, 0.01]);
        let phi = |x: &[f64]| 10.0 * crate::env::mountain_car::height_potential(x);
        assert!((s.bonus(&a, &b, false) - (0.99 * phi(&b) - phi(&a))).abs() < 1e-12);
        assert!((s.bonus(&b, &[0.5, 0.01], true) - (-phi(&b))).abs() < 1e-12);
        // Entering the goal from just below it is (almost) free, not a penalty.
        assert!(s.bonus(&b, &[0.5, 0.01], true) > 0.0);
    }

    #[test]
    fn the_learnt_reward_is_clipped_to_its_sign_and_shaped() {
        assert_eq!(learnt_reward(2.0, true, 0.0), 1.0);
        assert_eq!(learnt_reward(-3.5, true, 0.0), -1.0);
        assert_eq!(learnt_reward(0.0, true, 0.0), 0.0);
        assert_eq!(learnt_reward(2.0, false, 0.0), 2.0);
        assert_eq!(learnt_reward(-1.0, false, 0.25), -0.75);
    }
}
