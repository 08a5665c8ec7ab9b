//! Proportional prioritised replay's bookkeeping (Schaul et al. 2016),
//! shared by both buffers: P(i) = p_iᵅ / Σ_k p_kᵅ with p_i = |δ_i| + ε,
//! new transitions at the largest priority seen so far (so each is drawn
//! at least once soon), one draw from each of B equal strata of the total
//! mass, and importance weights w_i = (N · P(i))^−β divided by the batch's
//! largest, as in Dopamine's Rainbow.

use rand::Rng;

use super::sum_tree::SumTree;

/// The priorities of a buffer's slots.
pub struct Priorities {
    tree: SumTree,
    alpha: f64,
    eps: f64,
    /// The largest p = |δ| + ε seen so far (before the exponent α).
    max_priority: f64,
}

impl Priorities {
    /// `capacity` slots at priority 0, exponent `alpha`, offset `eps`.
    pub fn new(capacity: usize, alpha: f64, eps: f64) -> Self {
        Self {
            tree: SumTree::new(capacity),
            alpha,
            eps,
            max_priority: 1.0,
        }
    }

    /// The tree's nodes and the largest priority, for an exact resume.
    pub fn state(&self) -> (&[f64], f64) {
        (self.tree.nodes(), self.max_priority)
    }

    /// Puts back what [`Priorities::state`] gave; false when the sizes differ.
    pub fn restore(&mut self, nodes: &[f64], max_priority: f64) -> bool {
        self.max_priority = max_priority;
        self.tree.restore(nodes)
    }

    /// A transition was written to `slot`: it gets the largest priority so far.
    pub fn add(&mut self, slot: usize) {
        self.tree.set(slot, self.max_priority.powf(self.alpha));
    }

    /// `slot` holds nothing to draw (a frame that starts an episode).
    pub fn clear(&mut self, slot: usize) {
        self.tree.set(slot, 0.0);
    }

    /// A slot from stratum `j` of `strata` equal parts of the total mass
    /// (`strata` = 1: anywhere), and the probability P(i) it had.
    pub fn draw(&self, j: usize, strata: usize, rng: &mut impl Rng) -> (usize, f64) {
        let total = self.tree.total();
        let mass = (j as f64 + rng.random::<f64>()) / strata as f64 * total;
        let slot = self.tree.find(mass);
        (slot, self.tree.get(slot) / total)
    }

    /// After a gradient step: p = |error| + ε for each slot drawn (a
    /// non-finite error gets the largest priority seen).
    pub fn update(&mut self, slots: &[usize], errors: &[f32]) {
        for (&slot, &error) in slots.iter().zip(errors) {
            let p = f64::from(error).abs() + self.eps;
            let p = if p.is_finite() { p } else { self.max_priority };
            self.max_priority = self.max_priority.max(p);
            self.tree.set(slot, p.powf(self.alpha));
        }
    }
}

/// w_i = (N · P(i))^−β / max_j w_j over the batch: 1 for the least likely
/// transition drawn, less for the more likely ones.
pub fn importance_weights(probabilities: &[f64], stored: usize, beta: f64) -> Vec<f32> {
    let raw: Vec<f64> = probabilities
        .iter()
        .map(|&p| (stored as f64 * p).powf(-beta))
        .collect();
    let largest = raw.iter().copied().fold(0.0, f64::max);
    raw.iter().map(|w| (w / largest) as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn importance_weights_equal_hand_computed_values() {
        // A buffer of 4 with priorities 1, 2, 3, 4 and α = 1: P = 0.1 … 0.4.
        let mut p = Priorities::new(4, 1.0, 0.0);
        for slot in 0..4 {
            p.add(slot);
        }
        p.update(&[0, 1, 2, 3], &[1.0, -2.0, 3.0, 4.0]);
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        // Four strata of the mass 10: [0, 2.5) holds slots 0 and 1, … [7.5, 10) slot 3.
        let drawn: Vec<(usize, f64)> = (0..4).map(|j| p.draw(j, 4, &mut rng)).collect();
        assert_eq!(drawn[3], (3, 0.4));
        let probs = [0.1, 0.2, 0.4];
        let w = importance_weights(&probs, 4, 0.5);
        // (4 · 0.1)^−½ = 1.5811, (4 · 0.2)^−½ = 1.1180, (4 · 0.4)^−½ = 0.7906; over the largest.
        let want = [1.0, 1.118_034 / 1.581_139, 0.790_569 / 1.581_139];
        for (got, want) in w.iter().zip(want) {
            assert!((f64::from(*got) - want).abs() < 1e-5, "{w:?}");
        }
        assert_eq!(
            importance_weights(&probs, 4, 0.0),
            vec![1.0; 3],
            "β = 0: no correction"
        );
    }

    #[test]
    fn new_transitions_come_in_at_the_largest_priority_and_alpha_flattens() {
        let mut p = Priorities::new(3, 0.5, 0.01);
        p.add(0);
        p.update(&[0], &[8.99]); // p = 9, stored 9^0.5 = 3
        p.add(1); // the largest so far, 9, at 3 after α
        assert!((p.tree.get(0) - 3.0).abs() < 1e-6 && (p.tree.get(1) - 3.0).abs() < 1e-6);
        p.update(&[1], &[f32::NAN]);
        assert!(
            (p.tree.get(1) - 3.0).abs() < 1e-6,
            "a NaN error keeps the largest priority"
        );
        p.clear(0);
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        assert!((0..100).all(|_| p.draw(0, 1, &mut rng).0 == 1));
    }
}
