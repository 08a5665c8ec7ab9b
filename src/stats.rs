//! Interval estimates over runs, as Agarwal et al. (2021, the `rliable`
//! library) recommend for deep RL: the interquartile mean (the mean of the
//! middle half of the runs, robust to one lucky or broken seed) and the
//! mean, each with a 95 % percentile bootstrap interval over runs; the
//! probability that one algorithm's run beats another's; and performance
//! profiles (the fraction of runs scoring above each threshold). With one
//! task, rliable's stratified bootstrap is this plain bootstrap over seeds.
//! `tests/rliable.rs` checks these against the `rliable` package on the
//! same scores.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Resamples per interval (rliable uses 2 000 to 50 000; 10 000 keeps the
/// interval's ends steady to about 1 % here and takes milliseconds).
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;

/// The mean of `values` (NaN for none).
pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.iter().sum::<f64>() / values.len() as f64
}

/// The interquartile mean: the mean after cutting ⌊n/4⌋ values from each
/// end of the sorted values, as `scipy.stats.trim_mean(x, 0.25)` (what
/// rliable calls IQM).
pub fn iqm(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let cut = sorted.len() / 4;
    mean(&sorted[cut..sorted.len() - cut])
}

/// A point estimate and its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Estimate {
    pub value: f64,
    pub low: f64,
    pub high: f64,
}

/// `statistic` of `values`, with the 2.5 % and 97.5 % percentiles of the
/// statistic over `BOOTSTRAP_RESAMPLES` resamples (with replacement) of
/// the values; the resampling is seeded, so the same values give the same
/// interval.
pub fn bootstrap(values: &[f64], statistic: fn(&[f64]) -> f64) -> Estimate {
    let value = statistic(values);
    if values.len() < 2 {
        return Estimate {
            value,
            low: value,
            high: value,
        };
    }
    let mut rng = StdRng::seed_from_u64(0x5EED_B007);
    let mut sample = vec![0.0; values.len()];
    let stats: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            for s in sample.iter_mut() {
                *s = values[rng.random_range(0..values.len())];
            }
            statistic(&sample)
        })
        .collect();
    percentile_interval(value, stats)
}

/// `value` with the 2.5 % and 97.5 % percentiles (nearest rank) of its
/// bootstrap `resampled` statistics.
fn percentile_interval(value: f64, mut resampled: Vec<f64>) -> Estimate {
    if resampled.is_empty() {
        return Estimate {
            value,
            low: value,
            high: value,
        };
    }
    resampled.sort_by(f64::total_cmp);
    let at = |q: f64| resampled[((resampled.len() - 1) as f64 * q).round() as usize];
    Estimate {
        value,
        low: at(0.025),
        high: at(0.975),
    }
}

/// Resamples each of `x` and `y` on its own (rliable's
/// `StratifiedIndependentBootstrap`): `statistic(x, y)` with the 2.5 % and
/// 97.5 % percentiles over `BOOTSTRAP_RESAMPLES` resample pairs, seeded.
pub fn bootstrap_pair(x: &[f64], y: &[f64], statistic: fn(&[f64], &[f64]) -> f64) -> Estimate {
    let value = statistic(x, y);
    if x.len() < 2 && y.len() < 2 {
        return Estimate {
            value,
            low: value,
            high: value,
        };
    }
    let mut rng = StdRng::seed_from_u64(0x5EED_B007);
    let (mut sx, mut sy) = (vec![0.0; x.len()], vec![0.0; y.len()]);
    let stats: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            for s in sx.iter_mut() {
                *s = x[rng.random_range(0..x.len())];
            }
            for s in sy.iter_mut() {
                *s = y[rng.random_range(0..y.len())];
            }
            statistic(&sx, &sy)
        })
        .collect();
    percentile_interval(value, stats)
}

/// The probability that a run of `x` scores above a run of `y`, ties
/// counting half: P(X > Y) + ½ P(X = Y) over all pairs, the Mann-Whitney U
/// statistic over m·n (rliable's `probability_of_improvement`, one task).
pub fn probability_of_improvement(x: &[f64], y: &[f64]) -> f64 {
    if x.is_empty() || y.is_empty() {
        return f64::NAN;
    }
    let wins: f64 = x
        .iter()
        .map(|a| {
            y.iter()
                .map(|b| match a.total_cmp(b) {
                    std::cmp::Ordering::Greater => 1.0,
                    std::cmp::Ordering::Equal => 0.5,
                    std::cmp::Ordering::Less => 0.0,
                })
                .sum::<f64>()
        })
        .sum();
    wins / (x.len() * y.len()) as f64
}

/// The run-score distribution at each of `thresholds`: the fraction of
/// `values` strictly above it (rliable's performance profile with
/// `use_score_distribution`).
pub fn score_profile(values: &[f64], thresholds: &[f64]) -> Vec<f64> {
    thresholds
        .iter()
        .map(|&t| values.iter().filter(|&&v| v > t).count() as f64 / values.len().max(1) as f64)
        .collect()
}

/// [`score_profile`] with a 95 % percentile bootstrap band at each
/// threshold, over `PROFILE_RESAMPLES` resamples of the runs (seeded).
pub fn profile_with_bands(values: &[f64], thresholds: &[f64]) -> Vec<Estimate> {
    let point = score_profile(values, thresholds);
    let mut rng = StdRng::seed_from_u64(0x5EED_B007);
    let mut sample = vec![0.0; values.len()];
    let mut per_threshold: Vec<Vec<f64>> = vec![Vec::with_capacity(PROFILE_RESAMPLES); thresholds.len()];
    if values.len() >= 2 {
        for _ in 0..PROFILE_RESAMPLES {
            for s in sample.iter_mut() {
                *s = values[rng.random_range(0..values.len())];
            }
            for (column, p) in per_threshold.iter_mut().zip(score_profile(&sample, thresholds)) {
                column.push(p);
            }
        }
    }
    point
        .into_iter()
        .zip(per_threshold)
        .map(|(value, column)| percentile_interval(value, column))
        .collect()
}

/// Resamples per performance-profile band (rliable's default, 2 000).
pub const PROFILE_RESAMPLES: usize = 2_000;

/// Fewer seeds than this give no interval: a bootstrap over 3 or 4 values
/// has a handful of distinct resamples, and the IQM of fewer than 4 is the mean.
pub const MIN_SEEDS_FOR_AN_INTERVAL: usize = 5;

/// The 95 % Wilson score interval of a fraction `k` of `n` (Wilson 1927):
/// unlike the normal approximation it stays inside [0, 1] and is not
/// empty at 0 of n or n of n.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n_f) = (1.959_963_984_540_054_f64, n as f64);
    let p = k as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let center = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    ((center - half).max(0.0), (center + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_cuts_a_quarter_from_each_end_as_scipy_does() {
        let v: Vec<f64> = (1..=8).map(f64::from).collect();
        assert_eq!(iqm(&v), 4.5); // mean of 3, 4, 5, 6
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(iqm(&v), 5.5); // scipy.stats.trim_mean(range(1, 11), 0.25): cuts 2 each side
        assert_eq!(iqm(&[500.0, 500.0, 9.0, 500.0, 480.0]), 493.3333333333333); // cuts one each side
        assert_eq!(iqm(&[3.0]), 3.0);
        assert_eq!(mean(&[1.0, 2.0, 6.0]), 3.0);
    }

    #[test]
    fn bootstrap_intervals_hold_the_estimate_and_shrink_with_agreement() {
        let same = bootstrap(&[500.0; 10], iqm);
        assert_eq!((same.value, same.low, same.high), (500.0, 500.0, 500.0));
        let spread: Vec<f64> = vec![
            500.0, 500.0, 500.0, 136.0, 122.0, 500.0, 480.0, 500.0, 19.8, 500.0,
        ];
        let e = bootstrap(&spread, mean);
        assert!(e.low < e.value && e.value < e.high, "{e:?}");
        assert!((e.value - 375.78).abs() < 1e-9);
        // The mean of a resample lies between the smallest and largest value.
        assert!(e.low >= 19.8 && e.high <= 500.0);
        assert_eq!(bootstrap(&spread, mean), e, "seeded: the same interval again");
        let iq = bootstrap(&spread, iqm);
        assert!(
            iq.value > e.value,
            "the IQM discounts the broken seeds: {iq:?} vs {e:?}"
        );
    }

    #[test]
    fn probability_of_improvement_counts_ties_half() {
        assert_eq!(probability_of_improvement(&[2.0, 3.0], &[1.0, 1.0]), 1.0);
        assert_eq!(probability_of_improvement(&[1.0, 1.0], &[2.0, 3.0]), 0.0);
        // 3 > 1, 3 > 2, 3 = 3 (half), 1 < 2, 1 = 1 (half), 1 < 3: 3 of 6.
        assert_eq!(probability_of_improvement(&[3.0, 1.0], &[1.0, 2.0, 3.0]), 0.5);
        assert_eq!(probability_of_improvement(&[5.0; 4], &[5.0; 3]), 0.5);
        let e = bootstrap_pair(
            &[3.0, 4.0, 5.0, 9.0],
            &[1.0, 2.0, 6.0, 7.0],
            probability_of_improvement,
        );
        assert_eq!(e.value, 0.625);
        assert!(
            e.low < e.value && e.value < e.high && e.low >= 0.0 && e.high <= 1.0,
            "{e:?}"
        );
    }

    #[test]
    fn the_score_profile_is_the_fraction_strictly_above() {
        let v = [10.0, 20.0, 20.0, 40.0];
        assert_eq!(
            score_profile(&v, &[0.0, 10.0, 20.0, 39.0, 40.0]),
            vec![1.0, 0.75, 0.25, 0.25, 0.0]
        );
        let bands = profile_with_bands(&v, &[15.0]);
        assert_eq!(bands[0].value, 0.75);
        assert!(bands[0].low <= 0.75 && bands[0].high >= 0.75 && bands[0].high <= 1.0);
    }

    #[test]
    fn the_wilson_interval_matches_known_values() {
        let close = |(a, b): (f64, f64), (x, y): (f64, f64)| (a - x).abs() < 5e-4 && (b - y).abs() < 5e-4;
        assert!(close(wilson(3, 10), (0.1078, 0.6032)), "{:?}", wilson(3, 10));
        assert!(close(wilson(5, 5), (0.5655, 1.0)), "{:?}", wilson(5, 5));
        assert!(close(wilson(0, 10), (0.0, 0.2775)), "{:?}", wilson(0, 10));
    }
}
