//! Adam and RMSProp written out over tensors, with PyTorch's exact update
//! rules and defaults, so that their state (moments, step count) can be
//! saved in a checkpoint and a resumed run continues where it stopped.
//! tch's built-in optimisers keep that state inside C++ where it cannot be
//! read back.
//!
//! ```text
//! Adam:    m ← β1 m + (1 − β1) g;  v ← β2 v + (1 − β2) g²
//!          θ ← θ − lr · (m / (1 − β1ᵗ)) / (√(v / (1 − β2ᵗ)) + ε)
//! RMSProp: s ← α s + (1 − α) g²;   θ ← θ − lr · g / (√s + ε)
//! ```

mod fused;

use std::collections::HashMap;

use tch::{Kind, Tensor};

use crate::config::OptimizerKind;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-8;
const RMS_ALPHA: f64 = 0.99;
const RMS_EPS: f64 = 1e-8;

/// An optimiser over a fixed list of named parameters.
///
/// The parameters are moved into one flat buffer (each parameter becomes a
/// view of its slice), so that an update is a handful of tensor operations
/// on that buffer rather than a handful per parameter: fewer calls into
/// libtorch on the hot path.
pub struct Optimizer {
    kind: OptimizerKind,
    lr: f64,
    /// (name, parameter) in a fixed order; each a view into `flat`.
    params: Vec<(String, Tensor)>,
    /// Every parameter, end to end.
    flat: Tensor,
    /// The gradient the next step follows, laid out like `flat`.
    grad: Tensor,
    /// First moments (Adam), laid out like `flat`.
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
            m: flat.zeros_like(),
            v: flat.zeros_like(),
            grad: flat.zeros_like(),
            params,
            flat,
            count: 0,
        }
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
                let denom = (self.v.sqrt() / bias2.sqrt()) + ADAM_EPS;
                let _ = self.flat.addcdiv_(&self.m.g_mul_scalar(-self.lr / bias1), &denom);
            }
            OptimizerKind::Rmsprop => {
                let _ = self
                    .v
                    .g_mul_scalar_(RMS_ALPHA)
                    .addcmul_(&g, &g.g_mul_scalar(1.0 - RMS_ALPHA));
                let denom = self.v.sqrt() + RMS_EPS;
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
                    fused::AdamConstants::at_step(self.count as i32, self.lr, BETA1, BETA2, ADAM_EPS);
                fused::adam(theta, m, v, g, constants);
            }
            OptimizerKind::Rmsprop => {
                fused::rmsprop(theta, v, g, self.lr as f32, RMS_ALPHA as f32, RMS_EPS as f32);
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
    /// missing or mis-shaped entry.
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

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module, OptimizerConfig};

    /// Trains the same tiny net with ours and with tch's built-in optimiser
    /// and checks that the weights stay equal.
    fn matches_builtin(kind: OptimizerKind) {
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
        let mut ours = Optimizer::new(kind, 0.01, vs_a.variables().into_iter().collect());
        let x0 = Tensor::from_slice(&[1.0f32, 1.0, 1.0]).view([1, 3]);
        assert!(
            net_a.forward(&x0).equal(&net_b.forward(&x0)),
            "re-seating keeps the values"
        );
        let mut theirs = match kind {
            OptimizerKind::Adam => nn::Adam::default().build(&vs_b, 0.01),
            OptimizerKind::Rmsprop => nn::RmsProp::default().build(&vs_b, 0.01),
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
        matches_builtin(OptimizerKind::Adam);
    }

    #[test]
    fn rmsprop_matches_libtorch_rmsprop() {
        matches_builtin(OptimizerKind::Rmsprop);
    }

    #[test]
    fn the_tensor_path_steps_as_the_fused_loop_does() {
        // The tensor path runs where the fused loop cannot (CUDA); on the CPU
        // both must give the same weights and state, with and without clipping.
        for (kind, clip) in [
            (OptimizerKind::Adam, 0.0),
            (OptimizerKind::Adam, 0.3),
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
        let want = Tensor::from_slice(&[0.36f32, 0.64]) * (1.0 - RMS_ALPHA);
        assert!(opt.v.allclose(&want, 1e-4, 1e-7, false), "{:?}", opt.v);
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
