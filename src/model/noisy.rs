//! Factorised Gaussian noisy linear layers (Fortunato et al. 2018, §3.2):
//!
//! ```text
//! y = (μ_w + σ_w ⊙ ε_w) x + μ_b + σ_b ⊙ ε_b,   ε_w = f(ε_out) f(ε_in)ᵀ,  ε_b = f(ε_out),
//! f(x) = sgn(x) √|x|,  ε_in, ε_out ~ N(0, 1)
//! ```
//!
//! μ starts at U(±1/√fan_in) and σ at σ₀/√fan_in. The noise is drawn in Rust
//! from a generator the agent owns (so a run depends on its seed alone) and
//! kept until the next [`NoisyLinear::resample`]; a forward pass uses it or,
//! for greedy evaluation, the mean weights μ alone. μ is stored under the
//! names a plain layer has (`weight`, `bias`), σ as `weight_sigma` and
//! `bias_sigma`: a noisy net's mean is read like a plain one.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;
use tch::{Device, Tensor, nn};

use super::init::{InitRng, bias_bound};

/// The noise generator of one agent's noisy layers.
pub struct NoiseRng(ChaCha12Rng);

impl NoiseRng {
    pub fn new(seed: u64) -> Self {
        Self(ChaCha12Rng::seed_from_u64(seed ^ 0x6e6f_6973_795f_6e65))
    }

    /// The generator itself (its state is saved for an exact resume).
    pub fn generator(&self) -> &ChaCha12Rng {
        &self.0
    }

    /// Continues from a generator saved with [`NoiseRng::generator`].
    pub fn from_generator(rng: ChaCha12Rng) -> Self {
        Self(rng)
    }

    /// f(x) = sgn(x) √|x| of `n` standard normal draws (Box–Muller).
    fn scaled_normals(&mut self, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| {
                let u1: f64 = 1.0 - self.0.random::<f64>(); // (0, 1]
                let u2: f64 = self.0.random();
                let x = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                (x.signum() * x.abs().sqrt()) as f32
            })
            .collect()
    }
}

/// A linear layer `in → out` with learnt noise.
pub struct NoisyLinear {
    pub weight: Tensor,
    pub bias: Tensor,
    pub weight_sigma: Tensor,
    pub bias_sigma: Tensor,
    /// f(ε_in) `[in]` and f(ε_out) `[out]`, as last drawn (zeros until then).
    eps_in: Tensor,
    eps_out: Tensor,
}

impl NoisyLinear {
    /// A layer under `path`, μ drawn from `rng` (bias first, as a plain
    /// layer draws), σ at `sigma0`/√in.
    pub fn new(
        path: &nn::Path,
        from: i64,
        to: i64,
        sigma0: f64,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let device = path.device();
        let bound = bias_bound(from);
        let bias = path.f_var_copy("bias", &rng.uniform_tensor(&[to], bound, device)?)?;
        let weight = path.f_var_copy("weight", &rng.uniform_tensor(&[to, from], bound, device)?)?;
        let sigma = sigma0 / (from as f64).sqrt();
        let filled = |dims: &[i64]| Tensor::full(dims, sigma, (tch::Kind::Float, device));
        let weight_sigma = path.f_var_copy("weight_sigma", &filled(&[to, from]))?;
        let bias_sigma = path.f_var_copy("bias_sigma", &filled(&[to]))?;
        let zeros = |n: i64| Tensor::zeros([n], (tch::Kind::Float, device));
        Ok(Self {
            weight,
            bias,
            weight_sigma,
            bias_sigma,
            eps_in: zeros(from),
            eps_out: zeros(to),
        })
    }

    /// Draws new noise for the next forward passes.
    pub fn resample(&self, rng: &mut NoiseRng) {
        let device = self.eps_in.device();
        for eps in [&self.eps_in, &self.eps_out] {
            let values = rng.scaled_normals(eps.numel());
            let drawn = Tensor::from_slice(&values).to_device(device);
            tch::no_grad(|| eps.shallow_clone().copy_(&drawn));
        }
    }

    /// y for `x` `[B, in]`: with the drawn noise, or with μ alone (`noise` false).
    pub fn forward(&self, x: &Tensor, noise: bool) -> Tensor {
        if !noise {
            return x.linear(&self.weight, Some(&self.bias));
        }
        let weight = &self.weight + &self.weight_sigma * self.eps_out.outer(&self.eps_in);
        let bias = &self.bias + &self.bias_sigma * &self.eps_out;
        x.linear(&weight, Some(&bias))
    }

    /// Σ|σ| and how many σ there are (for the mean |σ| TensorBoard shows).
    pub fn sigma_sum(&self) -> (f64, usize) {
        let sum = self.weight_sigma.abs().sum(tch::Kind::Double).double_value(&[])
            + self.bias_sigma.abs().sum(tch::Kind::Double).double_value(&[]);
        (sum, self.weight_sigma.numel() + self.bias_sigma.numel())
    }

    /// The device the layer lives on.
    pub fn device(&self) -> Device {
        self.weight.device()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_factorised_and_the_mean_is_the_plain_layer() {
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = NoisyLinear::new(&vs.root(), 3, 2, 0.5, &mut InitRng::new(0)).expect("layer");
        let sigma = layer.weight_sigma.double_value(&[0, 0]);
        assert!((sigma - 0.5 / 3f64.sqrt()).abs() < 1e-6, "σ₀/√fan_in");
        let x = Tensor::from_slice(&[0.5f32, -1.0, 2.0]).view([1, 3]);
        let mean = x.linear(&layer.weight, Some(&layer.bias));
        assert!(
            layer.forward(&x, true).allclose(&mean, 1e-6, 1e-7, false),
            "no noise drawn yet"
        );
        layer.resample(&mut NoiseRng::new(1));
        let noisy = layer.forward(&x, true);
        assert!(
            !noisy.allclose(&mean, 1e-4, 1e-4, false),
            "noise moves the output"
        );
        assert!(layer.forward(&x, false).equal(&mean), "greedy evaluation uses μ");
        // By hand: w = μ + σ ⊙ (f(ε_out) f(ε_in)ᵀ).
        let w = &layer.weight + &layer.weight_sigma * layer.eps_out.outer(&layer.eps_in);
        let b = &layer.bias + &layer.bias_sigma * &layer.eps_out;
        assert!(noisy.allclose(&(x.matmul(&w.tr()) + b), 1e-6, 1e-6, false));
        // f(x) = sgn(x)√|x| of normals: E|f(x)|² = E|x| = √(2/π).
        let draws = NoiseRng::new(2).scaled_normals(200_000);
        let second: f64 = draws.iter().map(|&v| f64::from(v * v)).sum::<f64>() / draws.len() as f64;
        assert!(
            (second - (2.0 / std::f64::consts::PI).sqrt()).abs() < 0.01,
            "{second}"
        );
    }
}
