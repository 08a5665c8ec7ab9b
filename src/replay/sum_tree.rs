//! A sum-tree: priorities at the leaves, every inner node the sum of its
//! two children, so that setting one priority and drawing a leaf in
//! proportion to its priority both take O(log n) (Schaul et al. 2016,
//! appendix B.2.1).

/// Priorities of `capacity` slots with their running sums.
pub struct SumTree {
    /// Leaves start at `leaves`; node i's children are 2i and 2i + 1; node 1 is the root.
    leaves: usize,
    nodes: Vec<f64>,
}

impl SumTree {
    /// `capacity` slots, every priority 0.
    pub fn new(capacity: usize) -> Self {
        let leaves = capacity.max(1).next_power_of_two();
        Self {
            leaves,
            nodes: vec![0.0; 2 * leaves],
        }
    }

    /// Every node, leaves and sums, as they stand: an exact resume puts
    /// them back whole, since sums rebuilt in another order round otherwise.
    pub fn nodes(&self) -> &[f64] {
        &self.nodes
    }

    /// Puts back what [`SumTree::nodes`] gave; false (and nothing changed)
    /// when `nodes` is not of this tree's size.
    pub fn restore(&mut self, nodes: &[f64]) -> bool {
        if nodes.len() != self.nodes.len() {
            return false;
        }
        self.nodes.copy_from_slice(nodes);
        true
    }

    /// The sum of every priority.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// The priority of `slot`.
    pub fn get(&self, slot: usize) -> f64 {
        self.nodes[self.leaves + slot]
    }

    /// Sets the priority of `slot` (≥ 0) and the sums above it.
    pub fn set(&mut self, slot: usize, priority: f64) {
        let mut i = self.leaves + slot;
        self.nodes[i] = priority;
        while i > 1 {
            i /= 2;
            self.nodes[i] = self.nodes[2 * i] + self.nodes[2 * i + 1];
        }
    }

    /// The slot whose share of [0, total) holds `mass`: the first slot whose
    /// running sum of priorities exceeds it. Slots of priority 0 are never
    /// found; a `mass` at or past the total (rounding) finds the last slot
    /// with a priority.
    pub fn find(&self, mass: f64) -> usize {
        let mut mass = mass.max(0.0);
        let mut i = 1;
        while i < self.leaves {
            let left = self.nodes[2 * i];
            let right = self.nodes[2 * i + 1];
            if mass < left || right <= 0.0 {
                i *= 2;
            } else {
                mass -= left;
                i = 2 * i + 1;
            }
        }
        i - self.leaves
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn sums_and_lookups_follow_the_priorities() {
        let mut tree = SumTree::new(5); // 8 leaves, 3 never used
        for (slot, p) in [1.0, 0.0, 3.0, 2.0, 4.0].iter().enumerate() {
            tree.set(slot, *p);
        }
        assert_eq!(tree.total(), 10.0);
        // Running sums 1, 1, 4, 6, 10: slot 1 (priority 0) is never found.
        let found: Vec<usize> = [0.0, 0.99, 1.0, 3.99, 4.0, 5.99, 6.0, 9.99, 10.0, 12.0]
            .iter()
            .map(|&m| tree.find(m))
            .collect();
        assert_eq!(found, vec![0, 0, 2, 2, 3, 3, 4, 4, 4, 4]);
        tree.set(2, 0.5); // an update moves every sum above it
        assert_eq!(tree.total(), 7.5);
        assert_eq!(tree.find(1.2), 2);
        assert_eq!(tree.find(1.5), 3);
    }

    #[test]
    fn draws_come_in_proportion_to_the_priorities() {
        // 100 slots with priorities 1..=100, wrapped around twice as a ring
        // buffer overwrites them: the later values win.
        let capacity = 100;
        let mut tree = SumTree::new(capacity);
        for n in 0..250usize {
            tree.set(
                n % capacity,
                (n % capacity + 1) as f64 + if n >= 200 { 100.0 } else { 0.0 },
            );
        }
        let mut counts = vec![0usize; capacity];
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let draws = 400_000;
        for _ in 0..draws {
            counts[tree.find(rng.random::<f64>() * tree.total())] += 1;
        }
        // What the ring holds last: slots 0-49 written at n = 200..249.
        let want = |slot: usize| (slot + 1) as f64 + if slot < 50 { 100.0 } else { 0.0 };
        let total: f64 = (0..capacity).map(want).sum();
        assert!((total - tree.total()).abs() < 1e-6);
        for (slot, &c) in counts.iter().enumerate() {
            let p = want(slot) / total;
            let expected = p * draws as f64;
            // Binomial standard deviations; a tree off by one leaf, or one
            // that ignores an update, is many deviations out.
            let sd = (draws as f64 * p * (1.0 - p)).sqrt();
            assert!(
                (c as f64 - expected).abs() < 5.0 * sd,
                "slot {slot}: {c} draws, expected {expected:.0} ± {sd:.0}"
            );
        }
    }
}
