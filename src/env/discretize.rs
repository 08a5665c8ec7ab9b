//! Discretising continuous observations into a table index, as the course
//! does: per dimension, `n` equal-width bins over `[low, high]` (edges
//! `linspace(low, high, n + 1)`), index = clip(digitize(x) − 1, 0, n − 1),
//! so values outside the interval land in the end bins and a value on an
//! edge belongs to the bin above it (NumPy's `digitize` with `right=False`).
//! The per-dimension indices combine into one state index, last dimension
//! fastest.

/// Why a discretisation cannot be built; each names the offending part.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum DiscretizeError {
    #[error("bins has {got} entries but the {env} observation has {expected} dimensions")]
    BinsLength {
        env: String,
        expected: usize,
        got: usize,
    },
    #[error("intervals has {got} entries but the {env} observation has {expected} dimensions")]
    IntervalsLength {
        env: String,
        expected: usize,
        got: usize,
    },
    #[error("bins[{dim}] = 0; every dimension needs at least one bin")]
    ZeroBins { dim: usize },
    #[error("intervals[{dim}] = [{low}, {high}] needs low < high")]
    EmptyInterval { dim: usize, low: f64, high: f64 },
    #[error("bins {bins:?} make {states} states, more than the {max} a table may have")]
    TooManyStates {
        bins: Vec<usize>,
        states: u128,
        max: usize,
    },
}

/// The most states a table may have (4 GB of f64 Q-values at 3 actions).
pub const MAX_STATES: usize = 1 << 27;

/// Bins and intervals for every observation dimension.
#[derive(Debug, Clone, PartialEq)]
pub struct Discretizer {
    bins: Vec<usize>,
    /// Per dimension, the n + 1 bin edges as `np.linspace(low, high, n + 1)` computes them.
    edges: Vec<Vec<f64>>,
    n_states: usize,
}

/// `np.linspace(low, high, count)`: `k · step + low`, the last exactly `high`.
fn linspace(low: f64, high: f64, count: usize) -> Vec<f64> {
    let step = (high - low) / (count - 1) as f64;
    let mut v: Vec<f64> = (0..count).map(|k| k as f64 * step + low).collect();
    if let Some(last) = v.last_mut() {
        *last = high;
    }
    v
}

impl Discretizer {
    /// Checks `bins` and `intervals` against an observation of `dims` dimensions.
    pub fn new(
        env: &str,
        dims: usize,
        bins: &[usize],
        intervals: &[[f64; 2]],
    ) -> Result<Self, DiscretizeError> {
        if bins.len() != dims {
            return Err(DiscretizeError::BinsLength {
                env: env.into(),
                expected: dims,
                got: bins.len(),
            });
        }
        if intervals.len() != dims {
            return Err(DiscretizeError::IntervalsLength {
                env: env.into(),
                expected: dims,
                got: intervals.len(),
            });
        }
        if let Some(dim) = bins.iter().position(|&n| n == 0) {
            return Err(DiscretizeError::ZeroBins { dim });
        }
        if let Some(dim) = intervals
            .iter()
            .position(|[lo, hi]| lo >= hi || !lo.is_finite() || !hi.is_finite())
        {
            let [low, high] = intervals[dim];
            return Err(DiscretizeError::EmptyInterval { dim, low, high });
        }
        let states: u128 = bins.iter().map(|&n| n as u128).product();
        if states > MAX_STATES as u128 {
            return Err(DiscretizeError::TooManyStates {
                bins: bins.to_vec(),
                states,
                max: MAX_STATES,
            });
        }
        Ok(Self {
            bins: bins.to_vec(),
            edges: bins
                .iter()
                .zip(intervals)
                .map(|(&n, &[lo, hi])| linspace(lo, hi, n + 1))
                .collect(),
            n_states: states as usize,
        })
    }

    /// Number of distinct state indices.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// The bin of `x` in dimension `dim`: the number of edges ≤ x, minus
    /// one, clipped (NaN, which no edge is ≤, lands in bin 0).
    pub fn bin(&self, dim: usize, x: f64) -> usize {
        let digitize = self.edges[dim].partition_point(|&e| e <= x);
        digitize.saturating_sub(1).min(self.bins[dim] - 1)
    }

    /// The table index of an observation.
    pub fn index(&self, obs: &[f32]) -> usize {
        obs.iter()
            .enumerate()
            .fold(0, |acc, (dim, &x)| acc * self.bins[dim] + self.bin(dim, x as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn course() -> Discretizer {
        Discretizer::new("mountaincar", 2, &[20, 20], &[[-1.2, 0.6], [-0.07, 0.07]]).expect("valid")
    }

    /// NumPy's answer, computed the slow way: count the edges ≤ x.
    fn numpy_bin(x: f64, low: f64, high: f64, n: usize) -> usize {
        let step = (high - low) / n as f64;
        let edges: Vec<f64> = (0..=n)
            .map(|k| if k == n { high } else { k as f64 * step + low })
            .collect();
        let digitize = edges.iter().filter(|&&e| e <= x).count() as i64;
        (digitize - 1).clamp(0, n as i64 - 1) as usize
    }

    #[test]
    fn edges_belong_to_the_bin_above_and_outside_values_clip() {
        let d = Discretizer::new("t", 1, &[4], &[[0.0, 1.0]]).expect("valid");
        assert_eq!(d.bin(0, 0.0), 0);
        assert_eq!(d.bin(0, 0.2499), 0);
        assert_eq!(d.bin(0, 0.25), 1);
        assert_eq!(d.bin(0, 0.75), 3);
        assert_eq!(d.bin(0, 1.0), 3, "the top edge clips into the last bin");
        assert_eq!(d.bin(0, -5.0), 0);
        assert_eq!(d.bin(0, 5.0), 3);
        assert_eq!(d.bin(0, f64::NAN), 0);
    }

    #[test]
    fn matches_numpy_digitize_on_edges_and_between() {
        let d = course();
        let step = 1.8 / 20.0;
        for k in 0..=20 {
            let edge = k as f64 * step - 1.2;
            for x in [edge, edge + 1e-12, edge - 1e-12, edge + step / 2.0] {
                assert_eq!(d.bin(0, x), numpy_bin(x, -1.2, 0.6, 20), "x = {x}");
            }
        }
    }

    #[test]
    fn index_combines_dimensions_last_fastest() {
        let d = course();
        assert_eq!(d.n_states(), 400);
        assert_eq!(d.index(&[-1.2, -0.07]), 0);
        assert_eq!(d.index(&[-1.2, 0.0699]), 19);
        assert_eq!(d.index(&[0.6, 0.07]), 399);
        assert_eq!(d.index(&[-1.2 + 0.0901, -0.07]), 20);
    }

    #[test]
    fn bad_specs_name_what_is_wrong() {
        let err = |b: &[usize], i: &[[f64; 2]]| {
            Discretizer::new("mountaincar", 2, b, i)
                .err()
                .map(|e| e.to_string())
        };
        assert_eq!(
            err(&[20], &[[0.0, 1.0], [0.0, 1.0]]).as_deref(),
            Some("bins has 1 entries but the mountaincar observation has 2 dimensions")
        );
        assert_eq!(
            err(&[20, 0], &[[0.0, 1.0], [0.0, 1.0]]).as_deref(),
            Some("bins[1] = 0; every dimension needs at least one bin")
        );
        assert_eq!(
            err(&[2, 2], &[[0.0, 1.0], [1.0, 1.0]]).as_deref(),
            Some("intervals[1] = [1, 1] needs low < high")
        );
        assert!(err(&[2, 2], &[[0.0, 1.0]]).is_some());
    }
}
