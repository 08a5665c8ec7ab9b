//! The optimisers' element loops over flat f32 buffers, built for the
//! widest vectors this CPU has.
//!
//! A release build targets plain x86-64 (SSE2, four floats a vector) so
//! that the binary runs anywhere; these few loops are where that costs:
//! Adam's pass over the 67 000 weights of a 256-256 net took 44 µs of a
//! 490 µs update here. Each loop is compiled three times (AVX-512, AVX2,
//! baseline) and picks one at run time. Rust never fuses `a * b + c` into
//! an FMA on its own, so every version rounds exactly as the baseline does
//! (`every_version_gives_the_same_bits` checks it).

/// One Adam step's constants.
///
/// PyTorch writes the step as θ ← θ − (lr / (1 − β1ᵗ)) · m / (√v / √(1 − β2ᵗ) + ε),
/// two divisions an element. Multiplying through by √(1 − β2ᵗ) gives the
/// same step with one: θ ← θ − a · m / (√v + b), a = lr √(1 − β2ᵗ) / (1 − β1ᵗ),
/// b = ε √(1 − β2ᵗ). It rounds differently in the last bit or two (the
/// optimiser's tests compare it with tch's Adam to 1e-5) and took the pass
/// over a 256-256 net from 41 to 28 µs here: division is the slowest
/// vector instruction in the loop.
#[derive(Clone, Copy, Debug)]
pub struct AdamConstants {
    pub beta1: f32,
    pub beta2: f32,
    /// a = lr √(1 − β2ᵗ) / (1 − β1ᵗ)
    pub step_size: f32,
    /// b = ε √(1 − β2ᵗ)
    pub eps: f32,
}

impl AdamConstants {
    /// The constants of step `t` (1 for the first) at learning rate `lr`.
    pub fn at_step(t: i32, lr: f64, beta1: f64, beta2: f64, eps: f64) -> Self {
        let bias2_sqrt = (1.0 - beta2.powi(t)).sqrt();
        Self {
            beta1: beta1 as f32,
            beta2: beta2 as f32,
            step_size: (lr * bias2_sqrt / (1.0 - beta1.powi(t))) as f32,
            eps: (eps * bias2_sqrt) as f32,
        }
    }
}

/// The widest vectors the loops may use: what the CPU has, capped by
/// `TRAINER_SIMD` (`avx2` or `baseline`), which lets a machine with
/// AVX-512 run the code a narrower one runs (`scripts/test` does).
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
pub enum Width {
    Baseline,
    Avx2,
    Avx512,
}

/// This process's [`Width`], decided once.
pub fn width() -> Width {
    static WIDTH: std::sync::OnceLock<Width> = std::sync::OnceLock::new();
    *WIDTH.get_or_init(|| {
        let cap = match std::env::var("TRAINER_SIMD").as_deref() {
            Ok("baseline") => Width::Baseline,
            Ok("avx2") => Width::Avx2,
            _ => Width::Avx512,
        };
        #[cfg(target_arch = "x86_64")]
        let has = if std::is_x86_feature_detected!("avx512f") {
            Width::Avx512
        } else if std::is_x86_feature_detected!("avx2") {
            Width::Avx2
        } else {
            Width::Baseline
        };
        #[cfg(not(target_arch = "x86_64"))]
        let has = Width::Baseline;
        has.min(cap)
    })
}

/// `pub fn name(args) -> ret { body }`, compiled for AVX-512, AVX2 and the
/// baseline, the widest [`width`] allows chosen when called.
macro_rules! widest_vectors {
    ($(#[$doc:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) -> $ret {
            #[inline(always)]
            fn body($($arg: $ty),*) -> $ret $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) -> $ret { body($($arg),*) }
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) -> $ret { body($($arg),*) }
                if width() == Width::Avx512 {
                    // SAFETY: `width()` reports AVX-512 only where the CPU has AVX-512F.
                    return unsafe { avx512($($arg),*) };
                }
                if width() >= Width::Avx2 {
                    // SAFETY: `width()` reports AVX2 or wider only where the CPU has AVX2.
                    return unsafe { avx2($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}

widest_vectors! {
    /// Σ g², summed in f64 over eight running sums (one order, whatever
    /// the vector width, so the same bits on every version).
    pub fn squared_norm(g: &[f32]) -> f64 {
        let mut sums = [0f64; 8];
        let chunks = g.chunks_exact(8);
        let rest = chunks.remainder();
        for chunk in chunks {
            for (sum, &x) in sums.iter_mut().zip(chunk) {
                *sum += f64::from(x) * f64::from(x);
            }
        }
        let tail: f64 = rest.iter().map(|&x| f64::from(x) * f64::from(x)).sum();
        sums.iter().sum::<f64>() + tail
    }
}

widest_vectors! {
    /// g ← g · scale.
    pub fn scale(g: &mut [f32], by: f32) -> () {
        g.iter_mut().for_each(|x| *x *= by);
    }
}

widest_vectors! {
    /// m ← β1 m + (1 − β1) g;  v ← β2 v + (1 − β2) g²;  θ ← θ − a · m / (√v + b).
    pub fn adam(theta: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], c: AdamConstants) -> () {
        for (((p, m), v), &g) in theta.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
            *m += (1.0 - c.beta1) * (g - *m);
            *v = c.beta2 * *v + (1.0 - c.beta2) * g * g;
            *p -= c.step_size * *m / (v.sqrt() + c.eps);
        }
    }
}

widest_vectors! {
    /// s ← α s + (1 − α) g²;  θ ← θ − lr · g / (√s + ε).
    pub fn rmsprop(theta: &mut [f32], s: &mut [f32], g: &[f32], lr: f32, alpha: f32, eps: f32) -> () {
        for ((p, s), &g) in theta.iter_mut().zip(s.iter_mut()).zip(g) {
            *s = alpha * *s + (1.0 - alpha) * g * g;
            *p -= lr * g / (s.sqrt() + eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Numbers from a fixed linear congruential stream, in about [−1, 1).
    fn numbers(n: usize, seed: u64) -> Vec<f32> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    #[test]
    fn one_division_takes_pytorchs_step() {
        // PyTorch's two-division form in f64 against ours in f32.
        let (lr, t, m, v, g) = (1e-3f64, 7, 0.2f64, 0.03f64, -0.4f64);
        let (m1, v1) = (0.9 * m + 0.1 * g, 0.999 * v + 0.001 * g * g);
        let want = -(lr / (1.0 - 0.9f64.powi(t))) * m1 / (v1.sqrt() / (1.0 - 0.999f64.powi(t)).sqrt() + 1e-8);
        let c = AdamConstants::at_step(t, lr, 0.9, 0.999, 1e-8);
        let (mut theta, mut mm, mut vv) = ([0f32], [m as f32], [v as f32]);
        adam(&mut theta, &mut mm, &mut vv, &[g as f32], c);
        assert!(
            (f64::from(theta[0]) - want).abs() < 1e-6 * want.abs(),
            "{} vs {want}",
            theta[0]
        );
    }

    #[test]
    fn every_version_gives_the_same_bits() {
        // 1003: whole vectors of every width and a remainder.
        let g = numbers(1003, 1);
        let (theta0, m0) = (numbers(1003, 2), numbers(1003, 3));
        let v0: Vec<f32> = numbers(1003, 4).iter().map(|x| x.abs()).collect();
        let c = AdamConstants::at_step(3, 1e-3, 0.9, 0.999, 1e-8);
        let (mut theta, mut m, mut v) = (theta0.clone(), m0.clone(), v0.clone());
        adam(&mut theta, &mut m, &mut v, &g, c);
        // The same rule, one element at a time, as plainly as it is written.
        for i in 0..g.len() {
            let mi = m0[i] + (1.0 - c.beta1) * (g[i] - m0[i]);
            let vi = c.beta2 * v0[i] + (1.0 - c.beta2) * g[i] * g[i];
            let pi = theta0[i] - c.step_size * mi / (vi.sqrt() + c.eps);
            assert_eq!((m[i], v[i], theta[i]), (mi, vi, pi), "element {i}");
        }
        let (mut theta, mut s) = (theta0.clone(), v0.clone());
        rmsprop(&mut theta, &mut s, &g, 1e-2, 0.99, 1e-8);
        for i in 0..g.len() {
            let si = 0.99 * v0[i] + (1.0 - 0.99) * g[i] * g[i];
            assert_eq!(
                (s[i], theta[i]),
                (si, theta0[i] - 1e-2 * g[i] / (si.sqrt() + 1e-8))
            );
        }
        let norm = squared_norm(&g);
        let mut sums = [0f64; 8];
        for (i, &x) in g[..1000].iter().enumerate() {
            sums[i % 8] += f64::from(x) * f64::from(x);
        }
        let tail: f64 = g[1000..].iter().map(|&x| f64::from(x) * f64::from(x)).sum();
        assert_eq!(norm, sums.iter().sum::<f64>() + tail);
        let mut scaled = g.clone();
        scale(&mut scaled, 0.5);
        assert!(scaled.iter().zip(&g).all(|(a, b)| *a == b * 0.5));
    }
}
