//! Q-networks: an MLP from the observation vector, or a conv net from
//! stacked frames, to one Q-value per action.
//!
//! The MLP is a list of linear layers with a forward loop of its own (in
//! place ReLU, and matrix-vector products for the one observation an
//! acting step sees); the conv net is a plain `nn::seq()`. Layer names
//! (`layer0`, `layer1`, …; `conv0`, …, `fc`, `out`) are stable so that
//! checkpoints and the target network line up by name.

pub mod init;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

pub use init::InitRng;

use crate::config::{Config, Network, WeightInit};
use init::{bias_bound, weight_bound};

/// A linear layer `from → to` under `path`, its bias then its weight drawn
/// from `rng` (the order libtorch's `nn::linear` draws them in).
fn linear(
    path: &nn::Path,
    from: i64,
    to: i64,
    init: WeightInit,
    rng: &mut InitRng,
) -> Result<nn::Linear, tch::TchError> {
    let device = path.device();
    let bs = path.f_var_copy("bias", &rng.uniform_tensor(&[to], bias_bound(from), device)?)?;
    let ws = path.f_var_copy(
        "weight",
        &rng.uniform_tensor(&[to, from], weight_bound(init, from), device)?,
    )?;
    Ok(nn::Linear { ws, bs: Some(bs) })
}

/// An MLP `obs_dim → hidden[0] → … → n_actions` with ReLU between layers and
/// a linear output.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    /// Layers `layer0` … `layer{hidden.len()}` under `path`, weights drawn
    /// from `rng` as `init` says.
    pub fn new(
        path: &nn::Path,
        obs_dim: i64,
        hidden: &[i64],
        n_actions: i64,
        init: WeightInit,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let widths: Vec<i64> = std::iter::once(obs_dim).chain(hidden.iter().copied()).collect();
        let outputs = hidden.iter().copied().chain(std::iter::once(n_actions));
        let layers = widths
            .iter()
            .zip(outputs)
            .enumerate()
            .map(|(i, (&from, to))| linear(&(path / format!("layer{i}")), from, to, init, rng))
            .collect::<Result<_, _>>()?;
        Ok(Self { layers })
    }

    /// Another handle on the same layers (the tensors are shared, not copied).
    pub fn shallow_clone(&self) -> Self {
        let layers = self
            .layers
            .iter()
            .map(|l| nn::Linear {
                ws: l.ws.shallow_clone(),
                bs: l.bs.as_ref().map(Tensor::shallow_clone),
            })
            .collect();
        Self { layers }
    }

    /// The linear layers, input first.
    pub fn layers(&self) -> &[nn::Linear] {
        &self.layers
    }

    /// Q-values of `xs`, `[B, obs_dim]` → `[B, n_actions]` or one observation
    /// `[obs_dim]` → `[n_actions]`; with `keep`, the input of every layer
    /// (`h_0 … h_{L-1}`) is pushed there for the written-out backward pass.
    ///
    /// One observation goes through matrix-vector products: MKL's one-row
    /// matrix product with a transposed weight took about twice as long
    /// here (9.1 against 4.8 µs for the 16-64-16 forward).
    pub fn forward_keeping(&self, xs: &Tensor, mut keep: Option<&mut Vec<Tensor>>) -> Tensor {
        let last = self.layers.len() - 1;
        let one = xs.dim() == 1;
        let mut h = xs.shallow_clone();
        for (l, layer) in self.layers.iter().enumerate() {
            let mut z = match (&layer.bs, one) {
                (Some(b), true) => b.addmv(&layer.ws, &h),
                (None, true) => layer.ws.mv(&h),
                (bias, false) => h.linear(&layer.ws, bias.as_ref()),
            };
            if l < last {
                // In place: the linear output is this loop's own temporary.
                z = z.relu_();
            }
            let input = std::mem::replace(&mut h, z);
            if let Some(kept) = keep.as_deref_mut() {
                kept.push(input);
            }
        }
        h
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> Tensor {
        self.forward_keeping(xs, None)
    }
}

/// The conv Q-network of the 2013 DQN paper or the 2015 Nature paper on
/// `stack` frames of `size` × `size`. Its input is `[B, stack·size²]` grey
/// levels (u8 from the replay, f32 from the env), scaled to [0, 1] inside.
pub fn conv(
    path: &nn::Path,
    network: Network,
    stack: i64,
    size: i64,
    n_actions: i64,
    rng: &mut InitRng,
) -> Result<nn::Sequential, tch::TchError> {
    // (filters, kernel, stride) per conv layer, then the hidden FC width.
    let (layers, fc): (&[(i64, i64, i64)], i64) = match network {
        Network::Nature => (&[(32, 8, 4), (64, 4, 2), (64, 3, 1)], 512),
        Network::Cnn2013 | Network::Mlp => (&[(16, 8, 4), (32, 4, 2)], 256),
    };
    let mut seq = nn::seq().add_fn(move |x| {
        x.to_kind(Kind::Float)
            .g_div_scalar(255.0)
            .view([-1, stack, size, size])
    });
    let (mut channels, mut side) = (stack, size);
    for (i, &(filters, kernel, stride)) in layers.iter().enumerate() {
        // Built with zeros, then filled from `rng`: bias first, as libtorch's
        // `nn::conv2d` draws them.
        let config = nn::ConvConfig {
            stride,
            ws_init: nn::Init::Const(0.0),
            bs_init: nn::Init::Const(0.0),
            ..Default::default()
        };
        let layer = nn::conv2d(path / format!("conv{i}"), channels, filters, kernel, config);
        let fan_in = channels * kernel * kernel;
        let device = path.device();
        tch::no_grad(|| -> Result<(), tch::TchError> {
            if let Some(bs) = &layer.bs {
                bs.shallow_clone()
                    .f_copy_(&rng.uniform_tensor(&[filters], bias_bound(fan_in), device)?)?;
            }
            let bound = weight_bound(WeightInit::Pytorch, fan_in);
            layer
                .ws
                .shallow_clone()
                .f_copy_(&rng.uniform_tensor(&layer.ws.size(), bound, device)?)
        })?;
        seq = seq.add(layer).add_fn(|x| x.relu());
        (channels, side) = (filters, (side - kernel) / stride + 1);
    }
    let flat = channels * side * side;
    Ok(seq
        .add_fn(|x| x.flatten(1, -1))
        .add(linear(&(path / "fc"), flat, fc, WeightInit::Pytorch, rng)?)
        .add_fn(|x| x.relu())
        .add(linear(&(path / "out"), fc, n_actions, WeightInit::Pytorch, rng)?))
}

/// What a Q-network reads and how it is built.
#[derive(Debug, Clone, PartialEq)]
pub enum Architecture {
    Mlp {
        obs_dim: usize,
        hidden: Vec<i64>,
        init: WeightInit,
    },
    Conv {
        network: Network,
        stack: usize,
        size: usize,
    },
}

impl Architecture {
    /// The network `cfg` asks for, on observations of `obs_dim` values.
    pub fn from_config(cfg: &Config, obs_dim: usize) -> Self {
        if cfg.dqn.network.is_conv() {
            Architecture::Conv {
                network: cfg.dqn.network,
                stack: cfg.pixels.frame_stack,
                size: cfg.pixels.frame_size,
            }
        } else {
            Architecture::Mlp {
                obs_dim,
                hidden: cfg.dqn.hidden.clone(),
                init: cfg.dqn.weight_init,
            }
        }
    }

    /// One line for error messages: `4 → [16, 64, 16] → 2`, `nature on 4×84×84 → 2`.
    pub fn describe(&self, n_actions: usize) -> String {
        match self {
            Architecture::Mlp { obs_dim, hidden, .. } => format!("{obs_dim} → {hidden:?} → {n_actions}"),
            Architecture::Conv { network, stack, size } => {
                format!("{} on {stack}×{size}×{size} → {n_actions}", network.name())
            }
        }
    }
}

/// A Q-network's layers.
enum Body {
    Mlp(Mlp),
    Conv(nn::Sequential),
}

/// A Q-network with the variables it owns.
pub struct QNetwork {
    pub vs: nn::VarStore,
    body: Body,
}

impl QNetwork {
    /// Every weight is a finite number (no NaN, no ±inf).
    pub fn is_finite(&self) -> bool {
        self.vs
            .trainable_variables()
            .iter()
            .all(|t| t.isfinite().all().int64_value(&[]) != 0)
    }
}

impl QNetwork {
    /// A freshly initialised MLP Q-network on the CPU, PyTorch's init,
    /// drawn from `rng`.
    pub fn mlp(
        obs_dim: usize,
        hidden: &[i64],
        n_actions: usize,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let arch = Architecture::Mlp {
            obs_dim,
            hidden: hidden.to_vec(),
            init: WeightInit::Pytorch,
        };
        Self::build(&arch, n_actions, Device::Cpu, rng)
    }

    /// A freshly initialised Q-network of any architecture on `device`, its
    /// weights drawn from `rng` (so a build depends on its own seed alone,
    /// whatever other threads are doing).
    pub fn build(
        arch: &Architecture,
        n_actions: usize,
        device: Device,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let vs = nn::VarStore::new(device);
        let body = match arch {
            Architecture::Mlp {
                obs_dim,
                hidden,
                init,
            } => Body::Mlp(Mlp::new(
                &vs.root(),
                *obs_dim as i64,
                hidden,
                n_actions as i64,
                *init,
                rng,
            )?),
            Architecture::Conv { network, stack, size } => Body::Conv(conv(
                &vs.root(),
                *network,
                *stack as i64,
                *size as i64,
                n_actions as i64,
                rng,
            )?),
        };
        Ok(Self { vs, body })
    }

    /// The MLP's layers, when this is an MLP (the written-out gradient needs them).
    pub fn as_mlp(&self) -> Option<&Mlp> {
        match &self.body {
            Body::Mlp(mlp) => Some(mlp),
            Body::Conv(_) => None,
        }
    }

    /// Q-values, shape `[batch, n_actions]`.
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        match &self.body {
            Body::Mlp(mlp) => mlp.forward(obs),
            Body::Conv(net) => net.forward(obs),
        }
    }

    /// argmax_a Q(obs, a) for one observation (the first on a tie, as
    /// `torch.argmax`). The Q-values are copied out and compared in Rust:
    /// two libtorch calls fewer per environment step than `argmax` plus
    /// reading its result back.
    pub fn greedy_action(&self, obs: &[f32]) -> usize {
        tch::no_grad(|| {
            let device = self.vs.device();
            let q = match &self.body {
                Body::Mlp(mlp) if device == Device::Cpu => mlp.forward(&Tensor::from_slice(obs)),
                _ => {
                    let input = Tensor::from_slice(obs).view([1, obs.len() as i64]);
                    self.forward(&input.to_device(device)).to_device(Device::Cpu)
                }
            };
            let n = q.numel();
            let mut values = vec![0f32; n];
            q.copy_data(&mut values, n);
            values
                .iter()
                .enumerate()
                .fold(
                    (0, f32::NEG_INFINITY),
                    |best, (a, &v)| if v > best.1 { (a, v) } else { best },
                )
                .0
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mlp_shapes_and_parameter_count() {
        let q = QNetwork::mlp(4, &[16, 64, 16], 2, &mut InitRng::new(0)).expect("net");
        let out = q.forward(&Tensor::zeros([5, 4], (tch::Kind::Float, tch::Device::Cpu)));
        assert_eq!(out.size(), vec![5, 2]);
        let params: i64 = q.vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
        assert_eq!(
            params,
            (4 * 16 + 16) + (16 * 64 + 64) + (64 * 16 + 16) + (16 * 2 + 2)
        );
    }

    #[test]
    fn conv_networks_map_stacked_frames_to_one_value_per_action() {
        for (network, params) in [
            // conv 4→16 8×8, 16→32 4×4, FC 2592→256, 256→3
            (
                Network::Cnn2013,
                (4 * 16 * 64 + 16) + (16 * 32 * 16 + 32) + (2592 * 256 + 256) + (256 * 3 + 3),
            ),
            // conv 4→32 8×8, 32→64 4×4, 64→64 3×3, FC 3136→512, 512→3
            (
                Network::Nature,
                (4 * 32 * 64 + 32)
                    + (32 * 64 * 16 + 64)
                    + (64 * 64 * 9 + 64)
                    + (3136 * 512 + 512)
                    + (512 * 3 + 3),
            ),
        ] {
            let arch = Architecture::Conv {
                network,
                stack: 4,
                size: 84,
            };
            let q = QNetwork::build(&arch, 3, Device::Cpu, &mut InitRng::new(0)).expect("net");
            let frames = Tensor::zeros([5, 4 * 84 * 84], (Kind::Uint8, Device::Cpu));
            assert_eq!(q.forward(&frames).size(), vec![5, 3], "{network:?}");
            let count: usize = q.vs.trainable_variables().iter().map(|t| t.numel()).sum();
            assert_eq!(count, params, "{network:?}");
            let obs = vec![128.0f32; 4 * 84 * 84];
            assert!(q.greedy_action(&obs) < 3);
        }
    }

    #[test]
    fn weights_start_as_pytorchs_default_init() {
        // nn.Linear and nn.Conv2d: weight and bias U(±1/√fan_in). tch's
        // own default would put the weights out to √6/√fan_in.
        let mlp = QNetwork::mlp(4, &[16, 64, 16], 2, &mut InitRng::new(1)).expect("net");
        let arch = Architecture::Conv {
            network: Network::Nature,
            stack: 4,
            size: 84,
        };
        let conv = QNetwork::build(&arch, 2, Device::Cpu, &mut InitRng::new(2)).expect("net");
        for (name, t) in mlp.vs.variables().into_iter().chain(conv.vs.variables()) {
            let fan_in: i64 = if name.ends_with("bias") {
                let weight = name.replace("bias", "weight");
                let vars = if name.starts_with("layer") {
                    mlp.vs.variables()
                } else {
                    conv.vs.variables()
                };
                vars[&weight].size()[1..].iter().product()
            } else {
                t.size()[1..].iter().product()
            };
            let bound = 1.0 / (fan_in as f64).sqrt();
            let largest = t.abs().max().double_value(&[]);
            assert!(largest <= bound, "{name}: |w| up to {largest}, bound {bound}");
            if t.numel() >= 64 {
                assert!(
                    largest > 0.9 * bound,
                    "{name}: |w| only up to {largest} of {bound}"
                );
            }
        }
    }

    #[test]
    fn kaiming_init_is_he_uniform() {
        let arch = Architecture::Mlp {
            obs_dim: 4,
            hidden: vec![256],
            init: WeightInit::Kaiming,
        };
        let q = QNetwork::build(&arch, 2, Device::Cpu, &mut InitRng::new(3)).expect("net");
        let w = &q.vs.variables()["layer1.weight"]; // fan_in 256
        let (bound, largest) = ((6.0f64 / 256.0).sqrt(), w.abs().max().double_value(&[]));
        assert!(
            largest <= bound && largest > 0.9 * bound,
            "|w| up to {largest}, bound {bound}"
        );
    }

    #[test]
    fn greedy_action_is_libtorch_argmax() {
        let mut rng = InitRng::new(7);
        let q = QNetwork::mlp(6, &[32], 3, &mut rng).expect("net");
        let obs = rng.uniform_tensor(&[200, 6], 2.0, Device::Cpu).expect("obs");
        let expected = Vec::<i64>::try_from(q.forward(&obs).argmax(1, false)).expect("i64s");
        let rows = Vec::<f32>::try_from(obs.reshape([-1])).expect("f32s");
        let ours: Vec<i64> = rows.chunks(6).map(|o| q.greedy_action(o) as i64).collect();
        assert_eq!(ours, expected);
        let distinct: std::collections::HashSet<i64> = expected.iter().copied().collect();
        assert!(distinct.len() >= 2, "the observations pick more than one action");
    }
}
