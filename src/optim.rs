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

use tch::{Kind, Tensor};

use crate::config::OptimizerKind;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-8;
const RMS_ALPHA: f64 = 0.99;
const RMS_EPS: f64 = 1e-8;

/// An optimiser over a fixed list of named parameters.
pub struct Optimizer {
    kind: OptimizerKind,
    lr: f64,
    /// (name, parameter) in a fixed order.
    params: Vec<(String, Tensor)>,
    /// First moments (Adam) — one per parameter.
    m: Vec<Tensor>,
    /// Second moments (Adam) or squared-gradient averages (RMSProp).
    v: Vec<Tensor>,
    /// Steps taken, for Adam's bias correction.
    step: i64,
}

impl Optimizer {
    /// An optimiser over `params`, state zeroed.
    pub fn new(kind: OptimizerKind, lr: f64, mut params: Vec<(String, Tensor)>) -> Self {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |p: &Tensor| p.zeros_like().detach();
        Self {
            kind,
            lr,
            m: params.iter().map(|(_, p)| zeros(p)).collect(),
            v: params.iter().map(|(_, p)| zeros(p)).collect(),
            params,
            step: 0,
        }
    }

    /// Clears the gradients before the next backward pass.
    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Scales the gradients so their global L2 norm is at most `max_norm`
    /// (as `torch.nn.utils.clip_grad_norm_`).
    pub fn clip_grad_norm(&mut self, max_norm: f64) {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self
                .params
                .iter()
                .map(|(_, p)| p.grad())
                .filter(|g| g.defined())
                .collect();
            if grads.is_empty() {
                return;
            }
            let squares: Vec<Tensor> = grads.iter().map(|g| g.square().sum(Kind::Float)).collect();
            let norm = Tensor::stack(&squares, 0)
                .sum(Kind::Float)
                .sqrt()
                .double_value(&[]);
            let scale = max_norm / (norm + 1e-6);
            if scale < 1.0 {
                for mut g in grads {
                    let _ = g.g_mul_scalar_(scale);
                }
            }
        });
    }

    /// One update from the current gradients.
    pub fn step(&mut self) {
        self.step += 1;
        let t = self.step as i32;
        tch::no_grad(|| {
            for (i, (_, p)) in self.params.iter().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let mut p = p.shallow_clone();
                match self.kind {
                    OptimizerKind::Adam => {
                        let _ = self.m[i].lerp_(&g, 1.0 - BETA1);
                        let _ = self.v[i]
                            .g_mul_scalar_(BETA2)
                            .addcmul_(&g, &g.g_mul_scalar(1.0 - BETA2));
                        let bias1 = 1.0 - BETA1.powi(t);
                        let bias2 = 1.0 - BETA2.powi(t);
                        let denom = (self.v[i].sqrt() / bias2.sqrt()) + ADAM_EPS;
                        let _ = p.addcdiv_(&self.m[i].g_mul_scalar(-self.lr / bias1), &denom);
                    }
                    OptimizerKind::Rmsprop => {
                        let _ = self.v[i]
                            .g_mul_scalar_(RMS_ALPHA)
                            .addcmul_(&g, &g.g_mul_scalar(1.0 - RMS_ALPHA));
                        let denom = self.v[i].sqrt() + RMS_EPS;
                        let _ = p.addcdiv_(&g.g_mul_scalar(-self.lr), &denom);
                    }
                }
            }
        });
    }

    /// The state as named tensors, for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![("optim.step".to_string(), Tensor::from_slice(&[self.step]))];
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.push((format!("optim.m.{name}"), self.m[i].shallow_clone()));
            out.push((format!("optim.v.{name}"), self.v[i].shallow_clone()));
        }
        out
    }

    /// Restores a state written by [`Optimizer::state`]; names the first
    /// missing or mis-shaped entry.
    pub fn load_state(&mut self, named: &std::collections::HashMap<String, Tensor>) -> Result<(), String> {
        let get = |key: &str, like: Option<&Tensor>| -> Result<Tensor, String> {
            let t = named.get(key).ok_or_else(|| format!("missing '{key}'"))?;
            if let Some(like) = like
                && t.size() != like.size()
            {
                return Err(format!(
                    "'{key}' has shape {:?}, expected {:?}",
                    t.size(),
                    like.size()
                ));
            }
            Ok(t.shallow_clone())
        };
        self.step = get("optim.step", None)?.int64_value(&[0]);
        for (i, (name, p)) in self.params.iter().enumerate() {
            tch::no_grad(|| -> Result<(), String> {
                self.m[i].copy_(&get(&format!("optim.m.{name}"), Some(p))?);
                self.v[i].copy_(&get(&format!("optim.v.{name}"), Some(p))?);
                Ok(())
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module, OptimizerConfig};

    /// Trains the same tiny net with ours and with tch's built-in optimiser
    /// and checks that the weights stay equal.
    fn matches_builtin(kind: OptimizerKind) {
        let build = || {
            tch::manual_seed(3);
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let net = nn::linear(vs.root() / "l", 3, 2, Default::default());
            (vs, net)
        };
        let (vs_a, net_a) = build();
        let (vs_b, net_b) = build();
        let mut ours = Optimizer::new(kind, 0.01, vs_a.variables().into_iter().collect());
        let mut theirs = match kind {
            OptimizerKind::Adam => nn::Adam::default().build(&vs_b, 0.01),
            OptimizerKind::Rmsprop => nn::RmsProp::default().build(&vs_b, 0.01),
        }
        .expect("optimiser");
        let x = Tensor::from_slice(&[0.5f32, -1.0, 2.0, 1.0, 0.0, -0.5]).view([2, 3]);
        let y = Tensor::from_slice(&[1.0f32, -1.0, 0.0, 2.0]).view([2, 2]);
        for _ in 0..20 {
            let loss = (net_a.forward(&x) - &y).square().mean(Kind::Float);
            ours.zero_grad();
            loss.backward();
            ours.step();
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
    fn clipping_bounds_the_global_norm() {
        let p = Tensor::from_slice(&[3.0f32, 4.0]).set_requires_grad(true);
        let mut opt = Optimizer::new(OptimizerKind::Adam, 0.1, vec![("p".into(), p.shallow_clone())]);
        (&p * &p).sum(Kind::Float).backward(); // grad = (6, 8), norm 10
        opt.clip_grad_norm(1.0);
        let norm = p.grad().norm().double_value(&[]);
        assert!((norm - 1.0).abs() < 1e-4, "{norm}");
    }

    #[test]
    fn state_round_trips() {
        let p = Tensor::from_slice(&[1.0f32, 2.0]).set_requires_grad(true);
        let mut a = Optimizer::new(OptimizerKind::Adam, 0.1, vec![("p".into(), p.shallow_clone())]);
        (&p * &p).sum(Kind::Float).backward();
        a.step();
        let saved: std::collections::HashMap<String, Tensor> = a.state().into_iter().collect();
        let q = Tensor::from_slice(&[0.0f32, 0.0]).set_requires_grad(true);
        let mut b = Optimizer::new(OptimizerKind::Adam, 0.1, vec![("p".into(), q)]);
        assert_eq!(b.load_state(&saved), Ok(()));
        assert_eq!(b.step, 1);
        assert!(b.m[0].equal(&a.m[0]) && b.v[0].equal(&a.v[0]));
        let mut bad: std::collections::HashMap<String, Tensor> = saved
            .iter()
            .map(|(k, v)| (k.clone(), v.shallow_clone()))
            .collect();
        bad.remove("optim.v.p");
        assert_eq!(b.load_state(&bad), Err("missing 'optim.v.p'".to_string()));
    }
}
