//! Q-networks: an MLP from the observation vector, or a conv net from
//! stacked frames, to one Q-value per action.
//!
//! The MLP (plain or dueling) is a list of linear layers with a forward
//! loop of its own (in place ReLU, and matrix-vector products for the one
//! observation an acting step sees); a plain MLP on the CPU learns through
//! the direct update (`agent::direct`), which reads its layers, and every
//! other net through autograd. Conv nets and nets with noisy layers or a
//! C51 head are `layered::LayeredNet`. Layer names
//! (`layer0`, `layer1`, …; `conv0`, …, `fc`, `out`; a dueling net's
//! streams under `value.` and `advantage.`) are stable so that checkpoints
//! and the target network line up by name.

pub mod init;
pub mod layered;
pub mod noisy;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

pub use init::InitRng;
pub use layered::Heads;
pub use noisy::NoiseRng;

use crate::config::{Config, Network, WeightInit};
use init::{bias_bound, weight_bound};

/// A linear layer `from → to` under `path`, its bias then its weight drawn
/// from `rng` (the order libtorch's `nn::linear` draws them in).
pub(crate) fn linear(
    path: &nn::Path,
    from: i64,
    to: i64,
    init: WeightInit,
    rng: &mut InitRng,
) -> Result<nn::Linear, tch::TchError> {
    let device = path.device();
    if init == WeightInit::Orthogonal {
        let bs = path.f_var_copy("bias", &Tensor::f_zeros([to], (Kind::Float, device))?)?;
        let ws = path.f_var_copy(
            "weight",
            &rng.orthogonal_tensor(to, from, init::ORTHOGONAL_GAIN, device)?,
        )?;
        return Ok(nn::Linear { ws, bs: Some(bs) });
    }
    let bs = path.f_var_copy("bias", &rng.uniform_tensor(&[to], bias_bound(from), device)?)?;
    let ws = path.f_var_copy(
        "weight",
        &rng.uniform_tensor(&[to, from], weight_bound(init, from), device)?,
    )?;
    Ok(nn::Linear { ws, bs: Some(bs) })
}

/// An MLP `obs_dim → hidden[0] → … → n_actions` with ReLU between layers and
/// a linear output; with dueling streams, the last hidden layer and the
/// output are two streams, V (one output) and A (one per action).
#[derive(Debug)]
pub struct Mlp {
    /// The shared layers (every layer when there are no streams).
    layers: Vec<nn::Linear>,
    /// The dueling streams (value, advantage), each ending in its output layer.
    streams: Option<(Vec<nn::Linear>, Vec<nn::Linear>)>,
}

fn shallow(layers: &[nn::Linear]) -> Vec<nn::Linear> {
    layers
        .iter()
        .map(|l| nn::Linear {
            ws: l.ws.shallow_clone(),
            bs: l.bs.as_ref().map(Tensor::shallow_clone),
        })
        .collect()
}

impl Mlp {
    /// Layers `layer0` … `layer{hidden.len()}` under `path`, weights drawn
    /// from `rng` as `init` says; with `dueling`, the last hidden layer and
    /// the output stand twice, under `value.` and `advantage.` (drawn in
    /// that order, after the shared layers; as `layered::LayeredNet` draws).
    pub fn new(
        path: &nn::Path,
        obs_dim: i64,
        hidden: &[i64],
        n_actions: i64,
        init: WeightInit,
        dueling: bool,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let widths: Vec<i64> = std::iter::once(obs_dim).chain(hidden.iter().copied()).collect();
        let shared = if dueling {
            hidden.len().saturating_sub(1)
        } else {
            hidden.len()
        };
        let mut layer = |path: nn::Path, i: usize, out: Option<i64>| {
            let to = out.unwrap_or_else(|| widths[i + 1]);
            linear(&(path / format!("layer{i}")), widths[i], to, init, rng)
        };
        let last = hidden.len();
        let mut layers = Vec::new();
        for i in 0..shared {
            layers.push(layer(path.clone(), i, None)?);
        }
        if !dueling {
            layers.push(layer(path.clone(), last, Some(n_actions))?);
            return Ok(Self {
                layers,
                streams: None,
            });
        }
        let mut stream = |name: &str, out: i64| -> Result<Vec<nn::Linear>, tch::TchError> {
            (shared..=last)
                .map(|i| layer(path / name, i, (i == last).then_some(out)))
                .collect()
        };
        let value = stream("value", 1)?;
        let advantage = stream("advantage", n_actions)?;
        Ok(Self {
            layers,
            streams: Some((value, advantage)),
        })
    }

    /// Another handle on the same layers (the tensors are shared, not copied).
    pub fn shallow_clone(&self) -> Self {
        Self {
            layers: shallow(&self.layers),
            streams: self.streams.as_ref().map(|(v, a)| (shallow(v), shallow(a))),
        }
    }

    /// The shared linear layers, input first (every layer without streams).
    pub fn layers(&self) -> &[nn::Linear] {
        &self.layers
    }

    /// The dueling streams (value, advantage), when there are streams.
    pub fn streams(&self) -> Option<(&[nn::Linear], &[nn::Linear])> {
        self.streams.as_ref().map(|(v, a)| (v.as_slice(), a.as_slice()))
    }

    /// Q-values of `xs`, `[B, obs_dim]` → `[B, n_actions]` or one observation
    /// `[obs_dim]` → `[n_actions]`; with `keep`, the input of every layer
    /// is pushed there (the shared layers' `h_0 …`, then the value
    /// stream's, then the advantage stream's), for a caller that steps back
    /// through the layers by hand.
    ///
    /// One observation goes through matrix-vector products: MKL's one-row
    /// matrix product with a transposed weight took about twice as long
    /// here (9.1 against 4.8 µs for the 16-64-16 forward).
    pub fn forward_keeping(&self, xs: &Tensor, mut keep: Option<&mut Vec<Tensor>>) -> Tensor {
        let one = xs.dim() == 1;
        let Some((value, advantage)) = &self.streams else {
            return chain(&self.layers, xs, one, true, keep);
        };
        let h = chain(&self.layers, xs, one, false, keep.as_deref_mut());
        let v = chain(value, &h, one, true, keep.as_deref_mut());
        let a = chain(advantage, &h, one, true, keep);
        let mean = a.mean_dim(-1, true, Kind::Float);
        v + a - mean
    }
}

/// `layers` applied to `xs` (one observation when `one`), ReLU in place
/// after each but the last when `linear_end`; each layer's input pushed to `keep`.
fn chain(
    layers: &[nn::Linear],
    xs: &Tensor,
    one: bool,
    linear_end: bool,
    mut keep: Option<&mut Vec<Tensor>>,
) -> Tensor {
    let mut h = xs.shallow_clone();
    for (l, layer) in layers.iter().enumerate() {
        let mut z = match (&layer.bs, one) {
            (Some(b), true) => b.addmv(&layer.ws, &h),
            (None, true) => layer.ws.mv(&h),
            (bias, false) => h.linear(&layer.ws, bias.as_ref()),
        };
        if !(linear_end && l + 1 == layers.len()) {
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

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> Tensor {
        self.forward_keeping(xs, None)
    }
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
        height: usize,
        width: usize,
    },
}

impl Architecture {
    /// The network `cfg` asks for, on observations of `obs_dim` values.
    pub fn from_config(cfg: &Config, obs_dim: usize) -> Self {
        if let (true, Some((channels, rows, columns))) = (cfg.dqn.network.is_conv(), cfg.common.env.planes())
        {
            return Architecture::Conv {
                network: cfg.dqn.network,
                stack: channels,
                height: rows,
                width: columns,
            };
        }
        if cfg.dqn.network.is_conv() {
            Architecture::Conv {
                network: cfg.dqn.network,
                stack: cfg.pixels.frame_stack,
                height: cfg.pixels.frame_size,
                width: cfg.pixels.width(),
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
            Architecture::Conv {
                network,
                stack,
                height,
                width,
            } => {
                format!("{} on {stack}×{height}×{width} → {n_actions}", network.name())
            }
        }
    }
}

/// The network `cfg` builds, in one line for error messages:
/// `4 → [16, 64, 16] → 2, dueling`.
pub fn describe(cfg: &Config, obs_dim: usize, n_actions: usize) -> String {
    let arch = Architecture::from_config(cfg, obs_dim);
    format!(
        "{}{}",
        arch.describe(n_actions),
        Heads::from_config(cfg).describe()
    )
}

/// A Q-network's layers.
enum Body {
    /// Plain or dueling MLP: its gradient is written out.
    Mlp(Mlp),
    /// Conv nets, noisy layers, C51: autograd.
    Layered(layered::LayeredNet),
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

    /// A freshly initialised Q-network of any architecture with DQN's plain
    /// head on `device`, its weights drawn from `rng` (so a build depends
    /// on its own seed alone, whatever other threads are doing).
    pub fn build(
        arch: &Architecture,
        n_actions: usize,
        device: Device,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        Self::build_with(arch, &Heads::PLAIN, n_actions, device, rng)
    }

    /// The network `cfg` asks for (architecture and heads) on observations
    /// of `obs_dim` values.
    pub fn from_config(
        cfg: &Config,
        obs_dim: usize,
        n_actions: usize,
        device: Device,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let arch = Architecture::from_config(cfg, obs_dim);
        Self::build_with(&arch, &Heads::from_config(cfg), n_actions, device, rng)
    }

    /// As [`QNetwork::build`], with `heads` (dueling, noisy, C51).
    pub fn build_with(
        arch: &Architecture,
        heads: &Heads,
        n_actions: usize,
        device: Device,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let n = n_actions as i64;
        let body = match arch {
            Architecture::Mlp {
                obs_dim,
                hidden,
                init,
            } if !heads.needs_autograd() => Body::Mlp(Mlp::new(
                &root,
                *obs_dim as i64,
                hidden,
                n,
                *init,
                heads.dueling,
                rng,
            )?),
            _ => Body::Layered(layered::LayeredNet::new(&root, arch, heads, n, rng)?),
        };
        Ok(Self { vs, body })
    }

    /// The MLP's layers, when this is a plain or dueling MLP (the direct update reads them).
    pub fn as_mlp(&self) -> Option<&Mlp> {
        match &self.body {
            Body::Mlp(mlp) => Some(mlp),
            Body::Layered(_) => None,
        }
    }

    /// The net with conv, noisy or C51 layers, when it is one.
    pub fn as_layered(&self) -> Option<&layered::LayeredNet> {
        match &self.body {
            Body::Mlp(_) => None,
            Body::Layered(net) => Some(net),
        }
    }

    /// Q-values, shape `[batch, n_actions]`, as training sees them: noisy
    /// layers with their drawn noise.
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        match &self.body {
            Body::Mlp(mlp) => mlp.forward(obs),
            Body::Layered(net) => net.q_values(obs, true),
        }
    }

    /// Q-values with the mean weights of noisy layers (greedy evaluation).
    pub fn forward_mean(&self, obs: &Tensor) -> Tensor {
        match &self.body {
            Body::Mlp(mlp) => mlp.forward(obs),
            Body::Layered(net) => net.q_values(obs, false),
        }
    }

    /// New noise for the noisy layers (nothing without them).
    pub fn resample_noise(&self, rng: &mut NoiseRng) {
        if let Body::Layered(net) = &self.body {
            net.resample(rng);
        }
    }

    /// The mean |σ| of the noisy layers; `None` without them.
    pub fn mean_sigma(&self) -> Option<f64> {
        self.as_layered().and_then(layered::LayeredNet::mean_sigma)
    }

    /// argmax_a Q(obs, a) for one observation with the mean weights (the
    /// greedy policy; the first on a tie, as `torch.argmax`). The Q-values
    /// are copied out and compared in Rust: two libtorch calls fewer per
    /// environment step than `argmax` plus reading its result back.
    pub fn greedy_action(&self, obs: &[f32]) -> usize {
        self.action(obs, false)
    }

    /// As [`QNetwork::greedy_action`] with the noisy layers' drawn noise
    /// (how a noisy net explores while it trains).
    pub fn noisy_action(&self, obs: &[f32]) -> usize {
        self.action(obs, true)
    }

    /// The greedy action of each of `n` observations (`rows`, one after
    /// another), from one forward of all of them.
    pub fn greedy_actions(&self, rows: &[f32], n: usize) -> Vec<usize> {
        if n == 0 {
            return Vec::new();
        }
        tch::no_grad(|| {
            let device = self.vs.device();
            let input = Tensor::from_slice(rows).view([n as i64, -1]).to_device(device);
            let q = match &self.body {
                Body::Layered(net) => net.q_values(&input, false),
                Body::Mlp(mlp) => mlp.forward(&input),
            };
            let q = q.to_device(Device::Cpu).contiguous();
            let len = q.numel();
            let mut values = vec![0f32; len];
            q.copy_data(&mut values, len);
            values.chunks_exact(values.len() / n).map(first_argmax).collect()
        })
    }

    fn action(&self, obs: &[f32], noise: bool) -> usize {
        tch::no_grad(|| {
            let device = self.vs.device();
            let q = match &self.body {
                Body::Mlp(mlp) if device == Device::Cpu => mlp.forward(&Tensor::from_slice(obs)),
                _ => {
                    let input = Tensor::from_slice(obs)
                        .view([1, obs.len() as i64])
                        .to_device(device);
                    let q = match &self.body {
                        Body::Layered(net) => net.q_values(&input, noise),
                        Body::Mlp(mlp) => mlp.forward(&input),
                    };
                    q.to_device(Device::Cpu)
                }
            };
            let n = q.numel();
            let mut values = vec![0f32; n];
            q.copy_data(&mut values, n);
            first_argmax(&values)
        })
    }
}

/// The index of the first largest value (libtorch's `argmax` on ties; a
/// NaN counts as the largest, as there): the greedy action over Q-values.
pub fn first_argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (j, &v) in values.iter().enumerate().skip(1) {
        let b = values[best];
        if v > b || (v.is_nan() && !b.is_nan()) {
            best = j;
        }
    }
    best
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
                height: 84,
                width: 84,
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
            height: 84,
            width: 84,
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
    fn the_first_largest_value_wins_as_in_libtorch() {
        assert_eq!(first_argmax(&[1.0, 3.0, 3.0]), 1);
        assert_eq!(first_argmax(&[2.0]), 0);
        assert_eq!(first_argmax(&[1.0, f32::NAN, 5.0]), 1);
        let t = Tensor::from_slice(&[1.0f32, 3.0, 3.0, f32::NAN, 7.0]);
        assert_eq!(t.narrow(0, 0, 3).argmax(0, false).int64_value(&[]), 1);
        assert_eq!(t.argmax(0, false).int64_value(&[]), 3);
        assert_eq!(first_argmax(&Vec::<f32>::try_from(&t).expect("f32s")), 3);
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
