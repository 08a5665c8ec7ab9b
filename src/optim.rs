//! Adam, RAdam and RMSProp written out over tensors, with PyTorch's exact
//! update rules and defaults, so that their state (moments, step count) can be
//! saved in a checkpoint and a resumed run continues where it stopped.
//! tch's built-in optimisers keep that state inside C++ where it cannot be
//! read back.
//!
//! ```text
//! Adam:    m ← β1 m + (1 − β1) g;  v ← β2 v + (1 − β2) g²
//!          θ ← θ − lr · (m / (1 − β1ᵗ)) / (√(v / (1 − β2ᵗ)) + ε)
//! RAdam:   m, v as Adam;  ρ∞ = 2 / (1 − β2) − 1,  ρₜ = ρ∞ − 2t β2ᵗ / (1 − β2ᵗ)
//!          ρₜ > 5: θ ← θ − lr · r · (m / (1 − β1ᵗ)) · √(1 − β2ᵗ) / (√v + ε),
//!                  r = √((ρₜ − 4)(ρₜ − 2) ρ∞ / ((ρ∞ − 4)(ρ∞ − 2) ρₜ))
//!          else:   θ ← θ − lr · m / (1 − β1ᵗ)
//! RMSProp: s ← α s + (1 − α) g²;   θ ← θ − lr · g / (√s + ε)
//! ```

use std::collections::HashMap;

use tch::{Kind, Tensor};

use crate::config::{OptimizerKind, Rms};

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-8;

/// An optimiser over a fixed list of named parameters.
///
/// The parameters are moved into one flat buffer (each parameter becomes a
/// view of its slice), so that an update is a handful of tensor operations
/// on that buffer rather than a handful per parameter: fewer calls into
/// libtorch on the hot path.
pub struct Optimizer {
    kind: OptimizerKind,
    lr: f64,
    /// Adam's ε.
    adam_eps: f64,
    rms: Rms,
    /// (name, parameter) in a fixed order; each a view into `flat`.
    params: Vec<(String, Tensor)>,
    /// Every parameter, end to end.
    flat: Tensor,
    /// The gradient the next step follows, laid out like `flat`.
    grad: Tensor,
    /// First moments (Adam) or gradient averages (centred RMSProp), laid out like `flat`.
    m: Tensor,
    /// Second moments (Adam) or squared-gradient averages (RMSProp).
    v: Tensor,
    /// Steps taken, for Adam's bias correction.
    count: i64,
}

impl Optimizer {
    /// An optimiser over `params`, state zeroed. The parameters keep their
    /// values but are re-seated into one flat buffer.
    pub fn new(kind: OptimizerKind, lr: f64, mut params: Vec<(String, Tensor)>) -> Self {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let total: i64 = params.iter().map(|(_, p)| p.numel() as i64).sum();
        let options = params
            .first()
            .map_or((Kind::Float, tch::Device::Cpu), |(_, p)| (p.kind(), p.device()));
        let flat = Tensor::zeros([total], options);
        let mut offset = 0;
        tch::no_grad(|| {
            for (_, p) in &mut params {
                let n = p.numel() as i64;
                let view = flat.narrow(0, offset, n).view(p.size().as_slice());
                view.shallow_clone().copy_(p);
                p.set_data(&view);
                offset += n;
            }
        });
        Self {
            kind,
            lr,
            adam_eps: ADAM_EPS,
            rms: Rms::default(),
            m: flat.zeros_like(),
            v: flat.zeros_like(),
            grad: flat.zeros_like(),
            params,
            flat,
            count: 0,
        }
    }

    /// With Adam's ε at `eps` (PyTorch's default is 1e-8).
    pub fn with_adam_eps(mut self, eps: f64) -> Self {
        self.adam_eps = eps;
        self
    }

    /// With RMSProp's settings at `rms`.
    pub fn with_rms(mut self, rms: Rms) -> Self {
        self.rms = rms;
        self
    }

    /// Sets the learning rate of the next steps (PQN anneals it).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// The number of values this optimiser's parameters hold.
    pub fn len(&self) -> i64 {
        self.flat.numel() as i64
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// (name, offset, shape) of each parameter in the flat buffer, in order.
    pub fn layout(&self) -> Vec<(String, i64, Vec<i64>)> {
        let mut offset = 0;
        self.params
            .iter()
            .map(|(name, p)| {
                let at = offset;
                offset += p.numel() as i64;
                (name.clone(), at, p.size())
            })
            .collect()
    }

    /// Moves the parameters, the gradient buffer and both moments into
    /// `flat`, `grad`, `m` and `v` (views of `len()` values each, such as
    /// one agent's slice of a group's buffers), values kept. The update
    /// stays this optimiser's own, now on those slices.
    pub fn rebase(&mut self, flat: Tensor, grad: Tensor, m: Tensor, v: Tensor) {
        tch::no_grad(|| {
            for (target, source) in [
                (&flat, &self.flat),
                (&m, &self.m),
                (&v, &self.v),
                (&grad, &self.grad),
            ] {
                target.shallow_clone().copy_(source);
            }
            let mut offset = 0;
            for (_, p) in &mut self.params {
                let n = p.numel() as i64;
                p.set_data(&flat.narrow(0, offset, n).view(p.size().as_slice()));
                offset += n;
            }
        });
        (self.flat, self.grad, self.m, self.v) = (flat, grad, m, v);
    }

    /// Where the gradient of parameter `name` is to be written before
    /// [`Optimizer::step`]: a view of its slice of the flat gradient.
    pub fn grad_of(&self, name: &str) -> Option<Tensor> {
        let mut offset = 0;
        for (n, p) in &self.params {
            let len = p.numel() as i64;
            if n == name {
                return Some(self.grad.narrow(0, offset, len).view(p.size().as_slice()));
            }
            offset += len;
        }
        None
    }

    /// Backpropagates `loss` into the gradient buffer (for [`Optimizer::step`]).
    /// Gradients are returned by autograd rather than accumulated into
    /// `.grad`, so nothing needs zeroing.
    pub fn backward(&mut self, loss: &Tensor) {
        let inputs: Vec<&Tensor> = self.params.iter().map(|(_, p)| p).collect();
        let grads = Tensor::run_backward(&[loss], &inputs, false, false);
        tch::no_grad(|| {
            let flat_grads: Vec<Tensor> = grads.iter().map(|g| g.reshape([-1])).collect();
            let _ = Tensor::cat_out(&self.grad, &flat_grads, 0);
        });
    }

    /// [`Optimizer::backward`], then [`Optimizer::step`].
    pub fn backward_step(&mut self, loss: &Tensor, max_grad_norm: f64) {
        self.backward(loss);
        self.step(max_grad_norm);
    }

    /// Clips the gradient buffer's global L2 norm to `max_grad_norm` (0: no
    /// clipping; as `clip_grad_norm_`) and updates the parameters from it:
    /// one fused Rust loop on the CPU, tensor operations elsewhere (CUDA).
    pub fn step(&mut self, max_grad_norm: f64) {
        self.count += 1;
        tch::no_grad(|| {
            if !self.apply_fused(max_grad_norm) {
                self.apply_tensors(max_grad_norm);
            }
        });
    }

    /// The same update as [`Optimizer::apply_fused`], in tensor operations,
    /// for buffers the fused loop cannot reach (a GPU's).
    fn apply_tensors(&mut self, max_grad_norm: f64) {
        let mut g = self.grad.shallow_clone();
        if let Some(scale) = clip_scale(g.norm().double_value(&[]), max_grad_norm) {
            g *= scale;
        }
        let t = self.count as i32;
        match self.kind {
            OptimizerKind::Adam => {
                let _ = self.m.lerp_(&g, 1.0 - BETA1);
                let _ = self
                    .v
                    .g_mul_scalar_(BETA2)
                    .addcmul_(&g, &g.g_mul_scalar(1.0 - BETA2));
                let bias1 = 1.0 - BETA1.powi(t);
                let bias2 = 1.0 - BETA2.powi(t);
                let denom = (self.v.sqrt() / bias2.sqrt()) + self.adam_eps;
                let _ = self.flat.addcdiv_(&self.m.g_mul_scalar(-self.lr / bias1), &denom);
            }
            OptimizerKind::Radam => {
                let _ = self.m.lerp_(&g, 1.0 - BETA1);
                let _ = self
                    .v
                    .g_mul_scalar_(BETA2)
                    .addcmul_(&g, &g.g_mul_scalar(1.0 - BETA2));
                let bias1 = 1.0 - BETA1.powi(t);
                match fused::radam_rectifier(t, BETA2) {
                    Some(r) => {
                        let bias2 = 1.0 - BETA2.powi(t);
                        let denom = self.v.sqrt() + self.adam_eps;
                        let step = -self.lr * r * bias2.sqrt() / bias1;
                        let _ = self.flat.addcdiv_(&self.m.g_mul_scalar(step), &denom);
                    }
                    None => {
                        let _ = self.flat.g_add_(&self.m.g_mul_scalar(-self.lr / bias1));
                    }
                }
            }
            OptimizerKind::Rmsprop => {
                let Rms { alpha, eps, centered } = self.rms;
                let _ = self
                    .v
                    .g_mul_scalar_(alpha)
                    .addcmul_(&g, &g.g_mul_scalar(1.0 - alpha));
                let spread = if centered {
                    let _ = self.m.g_mul_scalar_(alpha).g_add_(&g.g_mul_scalar(1.0 - alpha));
                    &self.v - &self.m * &self.m
                } else {
                    self.v.shallow_clone()
                };
                let denom = spread.sqrt() + eps;
                let _ = self.flat.addcdiv_(&g.g_mul_scalar(-self.lr), &denom);
            }
        }
    }

    /// The same update as one pass over the buffers in Rust, on contiguous
    /// f32 CPU tensors (false, and nothing done, for anything else). Five
    /// libtorch element-wise calls, three temporaries and an MKL square
    /// root become one loop the compiler vectorises (`fused`, built for the
    /// widest vectors this CPU has); what torch's `_fused_adam_` does, which
    /// tch does not expose.
    fn apply_fused(&mut self, max_grad_norm: f64) -> bool {
        let n = self.flat.numel();
        let fits = |t: &Tensor| {
            t.device() == tch::Device::Cpu && t.kind() == Kind::Float && t.is_contiguous() && t.numel() == n
        };
        if ![&self.flat, &self.m, &self.v, &self.grad].into_iter().all(fits) {
            return false;
        }
        // SAFETY: the four tensors are distinct contiguous CPU f32 buffers of
        // `n` elements (checked above), all allocated by this optimiser.
        // Nothing else reads or writes them while the slices live: libtorch
        // runs no work of its own here, the gradient views were written
        // before this call, and the parameter views into `flat` are only
        // read by the next forward pass, after this returns.
        let (theta, m, v, g) = unsafe {
            (
                std::slice::from_raw_parts_mut(self.flat.data_ptr() as *mut f32, n),
                std::slice::from_raw_parts_mut(self.m.data_ptr() as *mut f32, n),
                std::slice::from_raw_parts_mut(self.v.data_ptr() as *mut f32, n),
                std::slice::from_raw_parts_mut(self.grad.data_ptr() as *mut f32, n),
            )
        };
        if max_grad_norm > 0.0 {
            let norm = fused::squared_norm(g).sqrt();
            if let Some(scale) = clip_scale(norm, max_grad_norm) {
                fused::scale(g, scale as f32);
            }
        }
        let g = &*g;
        match self.kind {
            OptimizerKind::Adam => {
                let constants =
                    fused::AdamConstants::at_step(self.count as i32, self.lr, BETA1, BETA2, self.adam_eps);
                fused::adam(theta, m, v, g, constants);
            }
            OptimizerKind::Radam => {
                let t = self.count as i32;
                let bias1 = 1.0 - BETA1.powi(t);
                let constants = match fused::radam_rectifier(t, BETA2) {
                    // Adam's loop with RAdam's step size: a = lr r √(1 − β2ᵗ) / (1 − β1ᵗ), b = ε.
                    Some(r) => fused::AdamConstants {
                        beta1: BETA1 as f32,
                        beta2: BETA2 as f32,
                        step_size: (self.lr * r * (1.0 - BETA2.powi(t)).sqrt() / bias1) as f32,
                        eps: self.adam_eps as f32,
                    },
                    None => {
                        let step = (self.lr / bias1) as f32;
                        fused::momentum(theta, m, v, g, BETA1 as f32, BETA2 as f32, step);
                        return true;
                    }
                };
                fused::adam(theta, m, v, g, constants);
            }
            OptimizerKind::Rmsprop => {
                let Rms { alpha, eps, centered } = self.rms;
                let (lr, alpha, eps) = (self.lr as f32, alpha as f32, eps as f32);
                match centered {
                    true => fused::centered_rmsprop(theta, m, v, g, lr, alpha, eps),
                    false => fused::rmsprop(theta, v, g, lr, alpha, eps),
                }
            }
        }
        true
    }

    /// The state as named tensors, for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        vec![
            ("optim.step".to_string(), Tensor::from_slice(&[self.count])),
            ("optim.m".to_string(), self.m.shallow_clone()),
            ("optim.v".to_string(), self.v.shallow_clone()),
        ]
    }

    /// Restores a state written by [`Optimizer::state`]; names the first
    /// missing or mis-shaped entry. The error is that entry's message alone
    /// (`String`): the one caller knows the checkpoint file and names it.
    pub fn load_state(&mut self, named: &HashMap<String, Tensor>) -> Result<(), String> {
        let get = |key: &str| named.get(key).ok_or_else(|| format!("missing '{key}'"));
        let (m, v) = (get("optim.m")?, get("optim.v")?);
        for (key, t) in [("optim.m", m), ("optim.v", v)] {
            if t.kind() != self.m.kind() {
                return Err(format!(
                    "'{key}' holds {:?}, expected {:?}",
                    t.kind(),
                    self.m.kind()
                ));
            }
            if t.size() != self.flat.size() {
                return Err(format!(
                    "'{key}' has shape {:?}, expected {:?}",
                    t.size(),
                    self.flat.size()
                ));
            }
        }
        let step = get("optim.step")?;
        let step = match step.kind() {
            tch::Kind::Int64 => Vec::<i64>::try_from(step).unwrap_or_default(),
            _ => Vec::new(),
        };
        self.count = match step.as_slice() {
            [n] if *n >= 0 => *n,
            _ => return Err("'optim.step' is not one whole number ≥ 0".into()),
        };
        tch::no_grad(|| {
            self.m.copy_(m);
            self.v.copy_(v);
        });
        Ok(())
    }
}

/// The factor `clip_grad_norm_` scales a gradient of L2 norm `norm` by to
/// bring it within `max_grad_norm` (0: no clipping); `None` when it is within.
fn clip_scale(norm: f64, max_grad_norm: f64) -> Option<f64> {
    let scale = max_grad_norm / (norm + 1e-6);
    (max_grad_norm > 0.0 && scale < 1.0).then_some(scale)
}

pub mod fused {
    //! The optimisers' element loops over flat f32 buffers, built for the
    //! widest vectors this CPU has.
    //!
    //! A release build targets plain x86-64 (SSE2, four floats a vector) so
    //! that the binary runs anywhere; these few loops are where that costs
    //! (`cargo bench --bench hot_path` measures the update they end). Each
    //! loop is compiled three times (AVX-512, AVX2, baseline) and picks one at
    //! run time. Rust never fuses `a * b + c` into
    //! an FMA on its own, so every version rounds exactly as the baseline does
    //! (`every_version_gives_the_same_bits` checks it).

    /// One Adam step's constants.
    ///
    /// PyTorch writes the step as θ ← θ − (lr / (1 − β1ᵗ)) · m / (√v / √(1 − β2ᵗ) + ε),
    /// two divisions an element. Multiplying through by √(1 − β2ᵗ) gives the
    /// same step with one: θ ← θ − a · m / (√v + b), a = lr √(1 − β2ᵗ) / (1 − β1ᵗ),
    /// b = ε √(1 − β2ᵗ). It rounds differently in the last bit or two (the
    /// optimiser's tests compare it with tch's Adam to 1e-5); division is the
    /// slowest vector instruction in the loop.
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

    /// RAdam's rectifier r at step `t` (1 for the first) when its variance
    /// estimate is tractable (ρₜ > 5); `None` for the first steps, which
    /// take an unadapted momentum step.
    pub fn radam_rectifier(t: i32, beta2: f64) -> Option<f64> {
        let rho_inf = 2.0 / (1.0 - beta2) - 1.0;
        let beta2_t = beta2.powi(t);
        let rho_t = rho_inf - 2.0 * f64::from(t) * beta2_t / (1.0 - beta2_t);
        (rho_t > 5.0).then(|| {
            ((rho_t - 4.0) * (rho_t - 2.0) * rho_inf / ((rho_inf - 4.0) * (rho_inf - 2.0) * rho_t)).sqrt()
        })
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

    /// `fn name(args) -> ret { body }` (any visibility), compiled for AVX-512, AVX2 and the
    /// baseline, the widest [`width`] allows chosen when called.
    macro_rules! widest_vectors {
        ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
            $(#[$doc])*
            $vis fn $name($($arg: $ty),*) -> $ret {
                #[inline(always)]
                fn body($($arg: $ty),*) -> $ret $body
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx512f")]
                    fn avx512($($arg: $ty),*) -> $ret { body($($arg),*) }
                    #[target_feature(enable = "avx2")]
                    fn avx2($($arg: $ty),*) -> $ret { body($($arg),*) }
                    use $crate::optim::fused::{Width, width};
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
    pub(crate) use widest_vectors;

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
        /// Adam's moments, then θ ← θ − step · m: RAdam's first steps.
        pub fn momentum(theta: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], beta1: f32, beta2: f32, step: f32) -> () {
            for (((p, m), v), &g) in theta.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                *m += (1.0 - beta1) * (g - *m);
                *v = beta2 * *v + (1.0 - beta2) * g * g;
                *p -= step * *m;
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

    widest_vectors! {
        /// s ← α s + (1 − α) g²;  ḡ ← α ḡ + (1 − α) g;  θ ← θ − lr · g / (√(s − ḡ²) + ε).
        pub fn centered_rmsprop(theta: &mut [f32], mean: &mut [f32], s: &mut [f32], g: &[f32], lr: f32, alpha: f32, eps: f32) -> () {
            for (((p, mean), s), &g) in theta.iter_mut().zip(mean.iter_mut()).zip(s.iter_mut()).zip(g) {
                *s = alpha * *s + (1.0 - alpha) * g * g;
                *mean = alpha * *mean + (1.0 - alpha) * g;
                *p -= lr * g / ((*s - *mean * *mean).sqrt() + eps);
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
            let want =
                -(lr / (1.0 - 0.9f64.powi(t))) * m1 / (v1.sqrt() / (1.0 - 0.999f64.powi(t)).sqrt() + 1e-8);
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module, OptimizerConfig};

    /// Trains the same tiny net with ours and with tch's built-in optimiser
    /// and checks that the weights stay equal.
    fn matches_builtin(kind: OptimizerKind, rms: Rms) {
        // Two builds from one seed of our own generator: the same weights,
        // whatever other tests draw meanwhile.
        let build = || {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let net = crate::model::Mlp::new(
                &vs.root(),
                3,
                &[],
                2,
                crate::config::WeightInit::Pytorch,
                false,
                &mut crate::model::InitRng::new(3),
            )
            .expect("net");
            (vs, net)
        };
        let (vs_a, net_a) = build();
        let (vs_b, net_b) = build();
        let mut ours = Optimizer::new(kind, 0.01, vs_a.variables().into_iter().collect()).with_rms(rms);
        let x0 = Tensor::from_slice(&[1.0f32, 1.0, 1.0]).view([1, 3]);
        assert!(
            net_a.forward(&x0).equal(&net_b.forward(&x0)),
            "re-seating keeps the values"
        );
        let mut theirs = match kind {
            OptimizerKind::Adam => nn::Adam::default().build(&vs_b, 0.01),
            OptimizerKind::Rmsprop => nn::RmsProp {
                alpha: rms.alpha,
                eps: rms.eps,
                centered: rms.centered,
                ..Default::default()
            }
            .build(&vs_b, 0.01),
            OptimizerKind::Radam => panic!("tch has no RAdam; radam_takes_torchs_recorded_steps checks ours"),
        }
        .expect("optimiser");
        let x = Tensor::from_slice(&[0.5f32, -1.0, 2.0, 1.0, 0.0, -0.5]).view([2, 3]);
        let y = Tensor::from_slice(&[1.0f32, -1.0, 0.0, 2.0]).view([2, 2]);
        for _ in 0..20 {
            let loss = (net_a.forward(&x) - &y).square().mean(Kind::Float);
            ours.backward_step(&loss, 0.0);
            let loss = (net_b.forward(&x) - &y).square().mean(Kind::Float);
            theirs.backward_step(&loss);
        }
        let b = vs_b.variables();
        for (name, a) in vs_a.variables() {
            let b = &b[&name];
            assert!(
                a.allclose(b, 1e-5, 1e-6, false),
                "{kind:?} {name}: {a:?} vs {b:?}"
            );
        }
    }

    #[test]
    fn adam_matches_libtorch_adam() {
        matches_builtin(OptimizerKind::Adam, Rms::default());
    }

    #[test]
    fn rmsprop_matches_libtorch_rmsprop() {
        matches_builtin(OptimizerKind::Rmsprop, Rms::default());
    }

    /// The MinAtar paper's RMSProp: α 0.95, ε 0.01, centred.
    #[test]
    fn centred_rmsprop_matches_libtorchs() {
        let rms = Rms {
            alpha: 0.95,
            eps: 0.01,
            centered: true,
        };
        matches_builtin(OptimizerKind::Rmsprop, rms);
    }

    /// `tests/fixtures/record_radam.py` ran `torch.optim.RAdam` (lr 0.01,
    /// its defaults otherwise) on four parameters for 12 steps of set
    /// gradients, the first five before its rectifier switches on: both
    /// our paths take the same steps, to f32 noise.
    #[test]
    fn radam_takes_torchs_recorded_steps() {
        let fixture: serde_json::Value =
            serde_json::from_str(include_str!("../tests/fixtures/radam_steps.json")).expect("fixture");
        let floats = |v: &serde_json::Value| -> Vec<f32> {
            v.as_array()
                .expect("list")
                .iter()
                .map(|x| x.as_f64().expect("number") as f32)
                .collect()
        };
        let start = floats(&fixture["params"]);
        let grads: Vec<Vec<f32>> = fixture["grads"]
            .as_array()
            .expect("grads")
            .iter()
            .map(floats)
            .collect();
        let after: Vec<Vec<f32>> = fixture["after"]
            .as_array()
            .expect("after")
            .iter()
            .map(floats)
            .collect();
        let lr = fixture["lr"].as_f64().expect("lr");
        for fused_loop in [true, false] {
            let p = Tensor::from_slice(&start).set_requires_grad(true);
            let mut opt = Optimizer::new(OptimizerKind::Radam, lr, vec![("p".to_string(), p)]);
            for (t, (g, want)) in grads.iter().zip(&after).enumerate() {
                tch::no_grad(|| opt.grad.copy_(&Tensor::from_slice(g)));
                opt.count += 1;
                tch::no_grad(|| match fused_loop {
                    true => assert!(opt.apply_fused(0.0)),
                    false => opt.apply_tensors(0.0),
                });
                let got = Vec::<f32>::try_from(&opt.flat).expect("values");
                for (a, b) in got.iter().zip(want) {
                    assert!(
                        (a - b).abs() <= 1e-6 + 1e-5 * b.abs(),
                        "step {}: {got:?} against torch's {want:?}",
                        t + 1
                    );
                }
            }
        }
        assert!(fused::radam_rectifier(5, 0.999).is_none() && fused::radam_rectifier(6, 0.999).is_some());
    }

    #[test]
    fn the_tensor_path_steps_as_the_fused_loop_does() {
        // The tensor path runs where the fused loop cannot (CUDA); on the CPU
        // both must give the same weights and state, with and without clipping.
        for (kind, clip) in [
            (OptimizerKind::Adam, 0.0),
            (OptimizerKind::Adam, 0.3),
            (OptimizerKind::Radam, 0.3),
            (OptimizerKind::Rmsprop, 0.3),
        ] {
            let params = || {
                let p = Tensor::from_slice(&[3.0f32, -4.0, 0.5, 2.0]).set_requires_grad(true);
                vec![("p".to_string(), p)]
            };
            let (mut fused, mut tensors) = (
                Optimizer::new(kind, 0.05, params()),
                Optimizer::new(kind, 0.05, params()),
            );
            for step in 0..25 {
                let g = Tensor::from_slice(&[1.0f32, -2.0, 0.25, 3.0]) * (1.0 + step as f64 * 0.1);
                for opt in [&mut fused, &mut tensors] {
                    tch::no_grad(|| opt.grad.copy_(&g));
                    opt.count += 1;
                }
                tch::no_grad(|| {
                    assert!(fused.apply_fused(clip));
                    tensors.apply_tensors(clip);
                });
            }
            // Same formulas, other rounding (libtorch's vectorised sqrt and
            // division against Rust's): equal to f32 noise over 25 steps; a
            // wrong bias correction or clip is off by orders more.
            for (a, b) in [
                (&fused.flat, &tensors.flat),
                (&fused.m, &tensors.m),
                (&fused.v, &tensors.v),
            ] {
                assert!(
                    a.allclose(b, 1e-4, 1e-6, false),
                    "{kind:?} clip {clip}: {a:?} vs {b:?}"
                );
            }
            assert!(
                !fused
                    .flat
                    .allclose(&Tensor::from_slice(&[3.0f32, -4.0, 0.5, 2.0]), 1e-3, 1e-3, false)
            );
        }
    }

    #[test]
    fn clipping_bounds_the_step_like_a_unit_gradient() {
        // With clipping to 1, a gradient (6, 8) acts as (0.6, 0.8): RMSProp's
        // first step then moves each weight by lr·g/√((1−α)g²) regardless of
        // scale, so compare the second moment instead.
        let p = Tensor::from_slice(&[3.0f32, 4.0]).set_requires_grad(true);
        let mut opt = Optimizer::new(OptimizerKind::Rmsprop, 0.1, vec![("p".into(), p.shallow_clone())]);
        let loss = (&p * &p).sum(Kind::Float); // grad = (6, 8), norm 10
        opt.backward_step(&loss, 1.0);
        let want = Tensor::from_slice(&[0.36f32, 0.64]) * (1.0 - Rms::default().alpha);
        assert!(opt.v.allclose(&want, 1e-4, 1e-7, false), "{:?}", opt.v);
    }

    /// Adam's first step moves a weight by lr · g / (|g| + ε): about lr for
    /// PyTorch's ε, half of it where ε equals |g|.
    #[test]
    fn adam_eps_is_the_floor_of_the_steps_denominator() {
        for (eps, want) in [(1e-8, 0.1f32), (1e-3, 0.05)] {
            let p = Tensor::from_slice(&[0.0f32]).set_requires_grad(true);
            let mut opt = Optimizer::new(OptimizerKind::Adam, 0.1, vec![("p".into(), p.shallow_clone())])
                .with_adam_eps(eps);
            let loss = (&p * 1e-3).sum(Kind::Float); // grad = 1e-3
            opt.backward_step(&loss, 0.0);
            let moved = -p.double_value(&[0]) as f32;
            assert!((moved - want).abs() < 1e-4, "ε {eps}: moved {moved}, want {want}");
        }
    }

    #[test]
    fn state_round_trips() {
        let p = Tensor::from_slice(&[1.0f32, 2.0]).set_requires_grad(true);
        let mut a = Optimizer::new(OptimizerKind::Adam, 0.1, vec![("p".into(), p.shallow_clone())]);
        a.backward_step(&(&p * &p).sum(Kind::Float), 0.0);
        let saved: HashMap<String, Tensor> = a.state().into_iter().collect();
        let q = Tensor::from_slice(&[0.0f32, 0.0]).set_requires_grad(true);
        let mut b = Optimizer::new(OptimizerKind::Adam, 0.1, vec![("p".into(), q)]);
        assert_eq!(b.load_state(&saved), Ok(()));
        assert_eq!(b.count, 1);
        assert!(b.m.equal(&a.m) && b.v.equal(&a.v));
        let mut bad: HashMap<String, Tensor> = saved
            .iter()
            .map(|(k, v)| (k.clone(), v.shallow_clone()))
            .collect();
        bad.remove("optim.v");
        assert_eq!(b.load_state(&bad), Err("missing 'optim.v'".to_string()));
    }
}
