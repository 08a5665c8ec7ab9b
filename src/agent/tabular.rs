//! Tabular Q-learning and SARSA over discretised observations: the course's
//! "code and algorithm fixed, tune bins and reward" learner, at millions of
//! steps per second.
//!
//! ```text
//! Q-learning:  Q(s,a) ← Q(s,a) + α [r' + γ (1 − terminated) max_a' Q(s',a') − Q(s,a)]
//! SARSA:       Q(s,a) ← Q(s,a) + α [r' + γ (1 − terminated) Q(s',a')        − Q(s,a)]
//! r' = r + F(s, s')   (potential-based shaping; the returns reported are Σ r)
//! ```
//!
//! A time-limit cut is not terminal: its target still bootstraps from s'.
//! The table and its update live here; the loop that runs episodes over
//! it is `train::tabular` (as DQN's maths live in `agent`, its loop in `train`).

use crate::error::{Error, Result};

/// Q-values, one row of `n_actions` per discrete state.
#[derive(Debug, Clone, PartialEq)]
pub struct QTable {
    pub n_states: usize,
    pub n_actions: usize,
    pub values: Vec<f64>,
}

impl QTable {
    pub fn new(n_states: usize, n_actions: usize, init: f64) -> Self {
        Self {
            n_states,
            n_actions,
            values: vec![init; n_states * n_actions],
        }
    }

    pub fn row(&self, s: usize) -> &[f64] {
        &self.values[s * self.n_actions..(s + 1) * self.n_actions]
    }

    /// The first action with the largest value.
    pub fn greedy(&self, s: usize) -> usize {
        let row = self.row(s);
        (1..row.len()).fold(0, |best, a| if row[a] > row[best] { a } else { best })
    }

    /// Saves the table as a `[n_states, n_actions]` f64 tensor named `q_table`.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let t = tch::Tensor::from_slice(&self.values).view([self.n_states as i64, self.n_actions as i64]);
        crate::checkpoint::save_named(&[("q_table".to_string(), t)], path)
    }

    /// Loads a table saved by [`QTable::save`], checking its shape.
    pub fn load(path: &std::path::Path, n_states: usize, n_actions: usize) -> Result<Self> {
        let named = crate::checkpoint::load_named(path)?;
        let bad = |m: String| Error::Input(format!("checkpoint {}: {m}", path.display()));
        let t = named
            .get("q_table")
            .ok_or_else(|| bad("no tensor 'q_table' (not a tabular run?)".into()))?;
        let want = vec![n_states as i64, n_actions as i64];
        if t.size() != want {
            return Err(bad(format!(
                "'q_table' has shape {:?}, but the config's bins need {want:?}",
                t.size()
            )));
        }
        let values = Vec::<f64>::try_from(t.flatten(0, -1)).map_err(|e| bad(e.to_string()))?;
        Ok(Self {
            n_states,
            n_actions,
            values,
        })
    }
}

/// The bootstrap term of the target from s′: 0 when the episode
/// terminated, else Q(s′, a′) with a′ SARSA's next action or, for
/// Q-learning (`next_action` None), the greedy one.
pub fn bootstrap(table: &QTable, s2: usize, terminated: bool, next_action: Option<usize>) -> f64 {
    match (terminated, next_action) {
        (true, _) => 0.0,
        (false, Some(a2)) => table.row(s2)[a2],
        (false, None) => table.row(s2)[table.greedy(s2)],
    }
}

/// Q(s, a) ← Q(s, a) + α [r′ + γ · bootstrap − Q(s, a)].
pub fn td_update(q: &mut f64, alpha: f64, reward: f64, gamma: f64, bootstrap: f64) {
    *q += alpha * (reward + gamma * bootstrap - *q);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_breaks_ties_towards_the_first_action() {
        let mut t = QTable::new(2, 3, 0.0);
        assert_eq!(t.greedy(0), 0);
        t.values[4] = 1.0;
        assert_eq!(t.greedy(1), 1);
    }

    #[test]
    fn the_update_moves_alpha_of_the_way_and_terminal_steps_do_not_bootstrap() {
        let mut t = QTable::new(2, 2, 0.0);
        t.values[2] = 4.0; // Q(s′ = 1, 0)
        assert_eq!(bootstrap(&t, 1, false, None), 4.0);
        assert_eq!(bootstrap(&t, 1, false, Some(1)), 0.0);
        assert_eq!(bootstrap(&t, 1, true, None), 0.0);
        let mut q = 1.0;
        td_update(&mut q, 0.5, -1.0, 0.9, 4.0); // target −1 + 3.6 = 2.6
        assert!((q - 1.8).abs() < 1e-12);
    }
}
