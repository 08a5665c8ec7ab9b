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
//! episode. A transition whose window would reach past the newest step
//! stored while its episode goes on is not drawn until that window is whole
//! ([`Pending`], as Dopamine and Kaixhin's Rainbow leave the newest steps
//! out), so no return is cut short by where the buffer happens to end and,
//! under prioritised replay, a transition's first priority is earned on a
//! whole window.

use std::collections::VecDeque;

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

/// The newest transitions of the episode under way whose n-step windows
/// are not whole yet: fewer than n − 1 steps of their episode follow them.
/// At most n − 1 slots; none for one-step returns.
#[derive(Debug, Clone, Default)]
pub struct Pending {
    n: usize,
    slots: VecDeque<usize>,
}

impl Pending {
    pub fn new(n: usize) -> Self {
        Self {
            n: n.max(1),
            slots: VecDeque::with_capacity(n),
        }
    }

    /// A transition was written to `slot` (`episode_over`: its episode ends
    /// there). Yields the slots whose windows became whole, oldest first:
    /// all pending ones at an episode's end, else the one with n − 1 steps
    /// after it now (no allocation: this runs every env step).
    pub fn push(&mut self, slot: usize, episode_over: bool) -> std::collections::vec_deque::Drain<'_, usize> {
        self.slots.retain(|&s| s != slot); // a slot the ring overwrote
        self.slots.push_back(slot);
        let whole = match episode_over {
            true => self.slots.len(),
            false => self.slots.len().saturating_sub(self.n - 1),
        };
        self.slots.drain(..whole)
    }

    /// `slot`'s window is not whole: it must not be drawn.
    pub fn contains(&self, slot: usize) -> bool {
        self.slots.contains(&slot)
    }

    /// Slots left out of sampling.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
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

    /// The slots `push` says became whole.
    fn whole(p: &mut Pending, slot: usize, over: bool) -> Vec<usize> {
        p.push(slot, over).collect()
    }

    #[test]
    fn windows_become_drawable_once_whole_or_at_the_episode_end() {
        let mut p = Pending::new(3);
        assert_eq!(whole(&mut p, 0, false), Vec::<usize>::new());
        assert_eq!(whole(&mut p, 1, false), Vec::<usize>::new());
        assert!(p.contains(0) && p.contains(1));
        assert_eq!(
            whole(&mut p, 2, false),
            vec![0],
            "0 has two steps after it: a whole 3-step window"
        );
        assert_eq!(
            whole(&mut p, 3, true),
            vec![1, 2, 3],
            "the episode ended: every window is whole"
        );
        assert!(p.is_empty());
        let mut one = Pending::new(1);
        assert_eq!(
            whole(&mut one, 7, false),
            vec![7],
            "one-step returns wait for nothing"
        );
    }
}
