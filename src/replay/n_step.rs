//! n-step returns (Sutton 1988), put together from single steps when a
//! batch is drawn, so both buffers store one step a slot as before:
//!
//! ```text
//! G = r_t + γ r_{t+1} + … + γ^{m−1} r_{t+m−1},   y = G + γ^m (1 − terminated) max_a Q(s_{t+m}, a)
//! ```
//!
//! with m ≤ n: a termination inside the window stops the sum with no
//! bootstrap; a truncation (the episode ends without terminating) stops it
//! and bootstraps from the truncated state; no window runs into the next
//! episode. A window that reaches the newest step stored while its episode
//! goes on stops there too, bootstrapping from the newest state (a shorter
//! but still valid return, rather than leaving the newest steps out).

/// One stored step, as the window reads it.
#[derive(Debug, Clone, Copy)]
pub struct Step {
    pub reward: f32,
    pub terminated: bool,
    /// The next stored step belongs to the same episode (false at an
    /// episode's end and at the newest step).
    pub continues: bool,
}

/// The sum over a window and where it bootstraps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Σ γᵏ r_{t+k} over the window.
    pub reward: f32,
    /// m, the steps summed: the bootstrap is discounted by γ^m.
    pub steps: usize,
    /// The window ends in a termination (no bootstrap).
    pub terminated: bool,
    /// k of the last step: the bootstrap state is that step's next state.
    pub last: usize,
}

/// The window of at most `n` steps from the step `step(0)`, where `step(k)`
/// reads the k-th step after it (asked only while the episode continues).
pub fn window(n: usize, gamma: f64, step: impl Fn(usize) -> Step) -> Window {
    let (mut sum, mut discount) = (0.0f64, 1.0f64);
    let mut k = 0;
    loop {
        let s = step(k);
        sum += discount * f64::from(s.reward);
        discount *= gamma;
        if s.terminated || !s.continues || k + 1 >= n {
            return Window {
                reward: sum as f32,
                steps: k + 1,
                terminated: s.terminated,
                last: k,
            };
        }
        k += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steps with rewards 1, 2, 4, 8, …; `ends` at `end` (terminating or not).
    fn steps(end: usize, terminates: bool) -> impl Fn(usize) -> Step {
        move |k| Step {
            reward: (1u32 << k) as f32,
            terminated: terminates && k == end,
            continues: k != end,
        }
    }

    #[test]
    fn a_full_window_sums_n_discounted_rewards() {
        let w = window(3, 0.5, steps(10, true));
        // 1 + 0.5·2 + 0.25·4 = 3, bootstrapped with γ³ from the third step's next state.
        assert_eq!(
            w,
            Window {
                reward: 3.0,
                steps: 3,
                terminated: false,
                last: 2
            }
        );
    }

    #[test]
    fn a_termination_inside_the_window_stops_the_sum_without_bootstrap() {
        let w = window(5, 0.5, steps(1, true));
        assert_eq!(
            w,
            Window {
                reward: 2.0,
                steps: 2,
                terminated: true,
                last: 1
            }
        );
    }

    #[test]
    fn a_truncation_inside_the_window_stops_the_sum_and_bootstraps() {
        let w = window(5, 0.9, steps(2, false));
        assert_eq!(w.steps, 3);
        assert!(!w.terminated);
        assert_eq!(w.last, 2, "the truncated state is the bootstrap");
        assert!((w.reward - (1.0 + 0.9 * 2.0 + 0.81 * 4.0)).abs() < 1e-6);
    }

    #[test]
    fn a_window_never_reads_past_its_episode() {
        // The episode ends at k = 0: the step after it (which would start
        // the next episode) must not be read.
        let w = window(3, 0.99, |k| {
            assert_eq!(k, 0, "read step {k} of the next episode");
            Step {
                reward: -1.0,
                terminated: false,
                continues: false,
            }
        });
        assert_eq!((w.reward, w.steps, w.last), (-1.0, 1, 0));
        // One step: the reward unchanged, whatever comes after.
        assert_eq!(window(1, 0.99, steps(5, true)).reward, 1.0);
    }
}
