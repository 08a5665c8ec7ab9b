//! The rolling window of episode returns: the solved check, the progress
//! line, the sweep's "episodes to threshold" and the plot's mean line all
//! average the last N returns through this one type.

use std::collections::VecDeque;

/// The last `len` values pushed.
#[derive(Debug, Clone)]
pub struct RollingWindow {
    len: usize,
    values: VecDeque<f64>,
}

impl RollingWindow {
    /// An empty window over `len` values (at least one).
    pub fn new(len: usize) -> Self {
        Self {
            len: len.max(1),
            // Grown as returns come: a window longer than the run never fills.
            values: VecDeque::with_capacity(len.clamp(1, 1024)),
        }
    }

    /// Adds `value`, dropping the oldest once the window is full.
    pub fn push(&mut self, value: f64) {
        if self.values.len() == self.len {
            self.values.pop_front();
        }
        self.values.push_back(value);
    }

    /// Mean of the values in the window (0 when empty), summed oldest first.
    pub fn mean(&self) -> f64 {
        self.values.iter().sum::<f64>() / self.values.len().max(1) as f64
    }

    /// Values in the window so far.
    pub fn filled(&self) -> usize {
        self.values.len()
    }

    pub fn is_full(&self) -> bool {
        self.values.len() == self.len
    }

    /// The mean after each of `values` (over fewer at the start), for plots.
    pub fn means(values: &[f64], len: usize) -> Vec<f64> {
        let mut window = Self::new(len);
        values
            .iter()
            .map(|&v| {
                window.push(v);
                window.mean()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_last_values_and_averages_fewer_at_the_start() {
        assert_eq!(
            RollingWindow::means(&[2.0, 4.0, 6.0, 8.0], 2),
            vec![2.0, 3.0, 5.0, 7.0]
        );
        let mut w = RollingWindow::new(3);
        assert_eq!((w.mean(), w.filled(), w.is_full()), (0.0, 0, false));
        for v in [1.0, 2.0, 3.0, 10.0] {
            w.push(v);
        }
        assert_eq!((w.mean(), w.filled(), w.is_full()), (5.0, 3, true));
    }
}
