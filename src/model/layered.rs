//! Q-networks with the DQN extensions, trained through autograd: conv
//! layers or none, then dense layers that may be noisy (`model::noisy`),
//! a plain or a dueling head, and one value or a C51 distribution per
//! action. Plain conv nets are built here too (and name and draw their
//! weights as before); plain and dueling MLPs take `model::Mlp`, whose
//! gradient is written out.
//!
//! ```text
//! dueling:        Q(s, a) = V(s) + A(s, a) − mean_a' A(s, a')      (Wang et al. 2016)
//! distributional: logits(s, a) over N atoms z_i, p = softmax, Q(s, a) = Σ_i p_i z_i
//!                 (dueling adds V and A atom by atom before the softmax, as Rainbow)
//! ```
//!
//! The dueling streams each take the last hidden layer (the paper's two
//! 512-unit streams on the Nature net); the layers before it are shared.
//!
//! With `layer_norm` (PQN's nets), every hidden layer's output is
//! normalised before its ReLU: a dense layer's over its features, a conv
//! layer's over its channels at each position (as Flax's `LayerNorm` on
//! the NHWC maps of PQN's own conv nets). Each norm has its gain and bias
//! (`<layer>_norm.weight`, `.bias`, PyTorch's ε 1e-5).

use tch::{Kind, Tensor, nn};

use super::Architecture;
use super::init::{InitRng, bias_bound, weight_bound};
use super::noisy::{NoiseRng, NoisyLinear};
use crate::config::{Config, Network, WeightInit};

/// The head options a config picks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heads {
    pub dueling: bool,
    /// σ₀ of noisy layers; `None`: plain layers.
    pub noisy: Option<f64>,
    /// Atoms per action (1: one Q-value).
    pub atoms: i64,
    /// C51's support [v_min, v_max].
    pub support: (f64, f64),
    /// LayerNorm after every hidden layer (`layer_norm`).
    pub layer_norm: bool,
}

impl Heads {
    /// One plain Q-value per action: DQN's head.
    pub const PLAIN: Heads = Heads {
        dueling: false,
        noisy: None,
        atoms: 1,
        support: (0.0, 0.0),
        layer_norm: false,
    };

    pub fn from_config(cfg: &Config) -> Self {
        let r = &cfg.rainbow;
        Self {
            dueling: r.dueling,
            noisy: r.noisy.then_some(r.noisy_sigma),
            atoms: if r.distributional { r.n_atoms as i64 } else { 1 },
            support: (r.v_min, r.v_max),
            layer_norm: cfg.dqn.layer_norm,
        }
    }

    /// A net these options give needs autograd (noisy, distributional or normalised).
    pub fn needs_autograd(&self) -> bool {
        self.noisy.is_some() || self.atoms > 1 || self.layer_norm
    }

    /// `, dueling, noisy, 51 atoms` for messages; empty for the plain head.
    pub fn describe(&self) -> String {
        let mut out = String::new();
        if self.dueling {
            out += ", dueling";
        }
        if self.noisy.is_some() {
            out += ", noisy";
        }
        if self.atoms > 1 {
            out += &format!(", {} atoms", self.atoms);
        }
        if self.layer_norm {
            out += ", layer norm";
        }
        out
    }
}

/// A dense layer's weights, plain or noisy.
pub enum Weights {
    Plain(nn::Linear),
    Noisy(NoisyLinear),
}

/// A dense layer, and the LayerNorm after it (hidden layers under `layer_norm`).
pub struct Dense {
    weights: Weights,
    norm: Option<nn::LayerNorm>,
}

/// PyTorch's `nn.LayerNorm` ε (PQN's direct path normalises with it too).
pub(crate) const NORM_EPS: f64 = 1e-5;

/// A LayerNorm over `width` features under `<path>_norm`: gain 1, bias 0.
fn layer_norm(path: &nn::Path, name: &str, width: i64) -> nn::LayerNorm {
    let config = nn::LayerNormConfig {
        eps: NORM_EPS,
        ..Default::default()
    };
    nn::layer_norm(path / format!("{name}_norm"), vec![width], config)
}

impl Dense {
    /// A layer `from → to` named `name` under `path`, drawn from `rng`
    /// (bias first); a hidden layer under `layer_norm` gets its norm.
    #[allow(clippy::too_many_arguments)]
    fn new(
        path: &nn::Path,
        name: &str,
        (from, to): (i64, i64),
        hidden: bool,
        init: WeightInit,
        heads: &Heads,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let weights = match heads.noisy {
            Some(sigma0) => Weights::Noisy(NoisyLinear::new(&(path / name), from, to, sigma0, rng)?),
            None => Weights::Plain(super::linear(&(path / name), from, to, init, rng)?),
        };
        let norm = (hidden && heads.layer_norm).then(|| layer_norm(path, name, to));
        Ok(Self { weights, norm })
    }

    fn forward(&self, x: &Tensor, noise: bool) -> Tensor {
        let h = match &self.weights {
            Weights::Plain(l) => x.linear(&l.ws, l.bs.as_ref()),
            Weights::Noisy(l) => l.forward(x, noise),
        };
        match &self.norm {
            Some(norm) => h.apply(norm),
            None => h,
        }
    }
}

/// Dense layers with ReLU between them (none after the last).
fn run(layers: &[Dense], x: &Tensor, noise: bool) -> Tensor {
    let mut h = x.shallow_clone();
    for (i, layer) in layers.iter().enumerate() {
        h = layer.forward(&h, noise);
        if i + 1 < layers.len() {
            h = h.relu();
        }
    }
    h
}

enum Head {
    Single(Vec<Dense>),
    Dueling {
        value: Vec<Dense>,
        advantage: Vec<Dense>,
    },
}

/// The conv layers of a pixel net and how its input is shaped.
struct ConvStack {
    layers: Vec<nn::Conv2D>,
    /// Each layer's stride (none is padded, dilated or grouped).
    strides: Vec<i64>,
    /// Each layer's LayerNorm over its channels (`layer_norm`).
    norms: Vec<nn::LayerNorm>,
    stack: i64,
    height: i64,
    width: i64,
    /// What the input is divided by (`Network::input_scale`).
    scale: f64,
}

impl ConvStack {
    /// Grey levels or planes `[B, stack·height·width]` (u8 or f32) → features `[B, flat]`.
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h =
            x.to_kind(Kind::Float)
                .g_div_scalar(self.scale)
                .view([-1, self.stack, self.height, self.width]);
        for (i, layer) in self.layers.iter().enumerate() {
            h = h.apply(layer);
            if let Some(norm) = self.norms.get(i) {
                h = h.permute([0, 2, 3, 1]).apply(norm).permute([0, 3, 1, 2]);
            }
            h = h.relu();
        }
        h.flatten(1, -1)
    }
}

/// A net of one conv layer and plain dense layers, as
/// [`LayeredNet::as_plain_conv`] hands it out.
pub struct PlainConv<'a> {
    /// Unpadded, undilated, ungrouped.
    pub conv: &'a nn::Conv2D,
    pub stride: i64,
    /// The input's (channels, rows, columns).
    pub input: (i64, i64, i64),
    /// What the input is divided by.
    pub scale: f64,
    /// `fc` …, then `out`.
    pub dense: Vec<&'a nn::Linear>,
}

/// A Q-network of conv layers (or none), dense layers and a head.
pub struct LayeredNet {
    convs: Option<ConvStack>,
    /// Shared dense layers, ReLU after each.
    trunk: Vec<Dense>,
    head: Head,
    n_actions: i64,
    atoms: i64,
    /// C51's atoms z_i, `[atoms]`; unused with one atom.
    support: Tensor,
}

/// The conv layers of `network` on `stack` frames of `height` × `width`, drawn from
/// `rng` (bias first, as libtorch's `nn::conv2d` draws), their flattened
/// output width and the hidden FC width that follows.
fn conv_stack(
    path: &nn::Path,
    network: Network,
    stack: i64,
    (height, width): (i64, i64),
    normalised: bool,
    rng: &mut InitRng,
) -> Result<(ConvStack, i64, i64), tch::TchError> {
    let (shapes, fc) = network.conv_shapes();
    let (mut channels, mut rows, mut columns) = (stack, height, width);
    let mut layers = Vec::new();
    let mut norms = Vec::new();
    let strides = shapes.iter().map(|&(_, _, stride)| stride).collect();
    for (i, &(filters, kernel, stride)) in shapes.iter().enumerate() {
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
        layers.push(layer);
        if normalised {
            norms.push(layer_norm(path, &format!("conv{i}"), filters));
        }
        (channels, rows, columns) = (
            filters,
            (rows - kernel) / stride + 1,
            (columns - kernel) / stride + 1,
        );
    }
    let convs = ConvStack {
        layers,
        strides,
        norms,
        stack,
        height,
        width,
        scale: network.input_scale(),
    };
    Ok((convs, channels * rows * columns, fc))
}

impl LayeredNet {
    /// The net `arch` describes with `heads`, under `path`: an MLP's dense
    /// layers are `layer0` …, a conv net's `conv0` … then `fc` and `out`.
    pub fn new(
        path: &nn::Path,
        arch: &Architecture,
        heads: &Heads,
        n_actions: i64,
        rng: &mut InitRng,
    ) -> Result<Self, tch::TchError> {
        let (convs, input, hidden, names, init) = match arch {
            Architecture::Conv {
                network,
                stack,
                height,
                width,
            } => {
                let side = (*height as i64, *width as i64);
                let (stack, flat, fc) =
                    conv_stack(path, *network, *stack as i64, side, heads.layer_norm, rng)?;
                let names = vec!["fc".to_string(), "out".to_string()];
                (Some(stack), flat, vec![fc], names, WeightInit::Pytorch)
            }
            Architecture::Mlp {
                obs_dim,
                hidden,
                init,
            } => {
                let names = (0..=hidden.len()).map(|i| format!("layer{i}")).collect();
                (None, *obs_dim as i64, hidden.clone(), names, *init)
            }
        };
        let atoms = heads.atoms;
        let widths: Vec<i64> = std::iter::once(input).chain(hidden.iter().copied()).collect();
        // Dueling: the streams start at the last hidden layer (or at the
        // output layer when there is none).
        let shared = if heads.dueling {
            hidden.len().saturating_sub(1)
        } else {
            hidden.len()
        };
        let mut trunk = Vec::new();
        for i in 0..shared {
            let sides = (widths[i], widths[i + 1]);
            trunk.push(Dense::new(path, &names[i], sides, true, init, heads, rng)?);
        }
        let mut stream = |prefix: &str, out: i64| -> Result<Vec<Dense>, tch::TchError> {
            (shared..names.len())
                .map(|i| {
                    let last = i + 1 == names.len();
                    let to = if last { out } else { widths[i + 1] };
                    let p = if prefix.is_empty() {
                        path.clone()
                    } else {
                        path / prefix
                    };
                    Dense::new(&p, &names[i], (widths[i], to), !last, init, heads, rng)
                })
                .collect()
        };
        let head = if heads.dueling {
            let value = stream("value", atoms)?;
            let advantage = stream("advantage", n_actions * atoms)?;
            Head::Dueling { value, advantage }
        } else {
            Head::Single(stream("", n_actions * atoms)?)
        };
        let (lo, hi) = heads.support;
        let support = Tensor::linspace(lo, hi, atoms, (Kind::Float, path.device()));
        Ok(Self {
            convs,
            trunk,
            head,
            n_actions,
            atoms,
            support,
        })
    }

    /// Per action and atom, `[B, n_actions, atoms]`: Q-values (one atom)
    /// or the logits of the return distribution. `noise`: the noisy layers'
    /// drawn noise, else their mean weights.
    pub fn logits(&self, x: &Tensor, noise: bool) -> Tensor {
        let mut h = match &self.convs {
            Some(convs) => convs.forward(x),
            None => x.shallow_clone(),
        };
        for layer in &self.trunk {
            h = layer.forward(&h, noise).relu();
        }
        let shape = [-1, self.n_actions, self.atoms];
        match &self.head {
            Head::Single(layers) => run(layers, &h, noise).view(shape),
            Head::Dueling { value, advantage } => {
                let v = run(value, &h, noise).view([-1, 1, self.atoms]);
                let a = run(advantage, &h, noise).view(shape);
                let mean = a.mean_dim(1, true, Kind::Float);
                v + a - mean
            }
        }
    }

    /// Q-values `[B, n_actions]`: the logits, or the distribution's mean.
    pub fn q_values(&self, x: &Tensor, noise: bool) -> Tensor {
        let logits = self.logits(x, noise);
        if self.atoms == 1 {
            logits.squeeze_dim(2)
        } else {
            (logits.softmax(2, Kind::Float) * &self.support).sum_dim_intlist(2, false, Kind::Float)
        }
    }

    /// log p over the atoms, `[B, n_actions, atoms]` (C51).
    pub fn log_probs(&self, x: &Tensor, noise: bool) -> Tensor {
        self.logits(x, noise).log_softmax(2, Kind::Float)
    }

    /// Atoms per action (1: a plain Q-value).
    pub fn atoms(&self) -> i64 {
        self.atoms
    }

    /// The atoms z_i.
    pub fn support(&self) -> &Tensor {
        &self.support
    }

    /// This net as one conv layer, ReLU, then plain dense layers (ReLU
    /// between them, none after the last), which is what the direct update
    /// runs (`agent::conv`); `None` for anything else: more conv layers,
    /// LayerNorms, noisy or dueling heads, C51.
    pub fn as_plain_conv(&self) -> Option<PlainConv<'_>> {
        let convs = self.convs.as_ref()?;
        let ([conv], []) = (convs.layers.as_slice(), convs.norms.as_slice()) else {
            return None;
        };
        let Head::Single(head) = &self.head else {
            return None;
        };
        if self.atoms != 1 {
            return None;
        }
        let dense = self
            .trunk
            .iter()
            .chain(head)
            .map(|d| match (&d.weights, &d.norm) {
                (Weights::Plain(l), None) => Some(l),
                _ => None,
            })
            .collect::<Option<Vec<_>>>()?;
        Some(PlainConv {
            conv,
            stride: convs.strides[0],
            input: (convs.stack, convs.height, convs.width),
            scale: convs.scale,
            dense,
        })
    }

    fn noisy_layers(&self) -> Vec<&NoisyLinear> {
        let streams: Vec<&Dense> = match &self.head {
            Head::Single(layers) => layers.iter().collect(),
            Head::Dueling { value, advantage } => value.iter().chain(advantage).collect(),
        };
        self.trunk
            .iter()
            .chain(streams)
            .filter_map(|d| match &d.weights {
                Weights::Noisy(l) => Some(l),
                Weights::Plain(_) => None,
            })
            .collect()
    }

    /// New noise for every noisy layer.
    pub fn resample(&self, rng: &mut NoiseRng) {
        for layer in self.noisy_layers() {
            layer.resample(rng);
        }
    }

    /// The mean |σ| over every noisy layer; `None` without noisy layers.
    pub fn mean_sigma(&self) -> Option<f64> {
        let (sum, n) = self
            .noisy_layers()
            .iter()
            .map(|l| l.sigma_sum())
            .fold((0.0, 0), |(s, n), (a, b)| (s + a, n + b));
        (n > 0).then(|| sum / n as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::QNetwork;
    use tch::Device;

    fn mlp_arch(hidden: &[i64]) -> Architecture {
        Architecture::Mlp {
            obs_dim: 4,
            hidden: hidden.to_vec(),
            init: WeightInit::Pytorch,
        }
    }

    fn heads(dueling: bool, noisy: bool, atoms: i64) -> Heads {
        Heads {
            dueling,
            noisy: noisy.then_some(0.5),
            atoms,
            support: (-10.0, 10.0),
            layer_norm: false,
        }
    }

    /// Builds one network as `model::Mlp` and as a `LayeredNet` (forced by a
    /// head that needs autograd, whose extra draws come after the weights).
    fn pair(hidden: &[i64], dueling: bool) -> (QNetwork, LayeredNet, nn::VarStore) {
        let fast = QNetwork::build_with(
            &mlp_arch(hidden),
            &heads(dueling, false, 1),
            3,
            Device::Cpu,
            &mut InitRng::new(4),
        )
        .expect("mlp");
        let vs = nn::VarStore::new(Device::Cpu);
        let general = LayeredNet::new(
            &vs.root(),
            &mlp_arch(hidden),
            &heads(dueling, false, 1),
            3,
            &mut InitRng::new(4),
        )
        .expect("layered");
        (fast, general, vs)
    }

    #[test]
    fn the_layered_net_names_draws_and_computes_as_the_mlp() {
        for (hidden, dueling) in [
            (vec![16, 8], false),
            (vec![16, 8], true),
            (vec![], true),
            (vec![5], true),
        ] {
            let (fast, general, vs) = pair(&hidden, dueling);
            let (a, b) = (fast.vs.variables(), vs.variables());
            let mut names: Vec<&String> = a.keys().collect();
            names.sort();
            let mut theirs: Vec<&String> = b.keys().collect();
            theirs.sort();
            assert_eq!(names, theirs, "{hidden:?} dueling {dueling}");
            for name in names {
                assert!(a[name].equal(&b[name]), "{name}");
            }
            let x = InitRng::new(9)
                .uniform_tensor(&[6, 4], 2.0, Device::Cpu)
                .expect("x");
            assert!(
                fast.forward(&x)
                    .allclose(&general.q_values(&x, true), 1e-6, 1e-6, false)
            );
            if dueling {
                assert!(
                    b.keys().any(|k| k.starts_with("value."))
                        && b.keys().any(|k| k.starts_with("advantage."))
                );
            }
        }
    }

    #[test]
    fn dueling_q_is_v_plus_a_minus_the_mean_of_a() {
        let (fast, _, _) = pair(&[16, 8], true);
        let mlp = fast.as_mlp().expect("an mlp");
        let (value, advantage) = mlp.streams().expect("streams");
        let x = InitRng::new(2)
            .uniform_tensor(&[5, 4], 2.0, Device::Cpu)
            .expect("x");
        // By hand: the shared layer, then each stream.
        let shared = &mlp.layers()[0];
        let h = x.linear(&shared.ws, shared.bs.as_ref()).relu();
        let stream = |layers: &[nn::Linear]| {
            let h1 = h.linear(&layers[0].ws, layers[0].bs.as_ref()).relu();
            h1.linear(&layers[1].ws, layers[1].bs.as_ref())
        };
        let (v, a) = (stream(value), stream(advantage));
        assert_eq!((v.size(), a.size()), (vec![5, 1], vec![5, 3]));
        let q = &v + &a - a.mean_dim(1, true, Kind::Float);
        assert!(fast.forward(&x).allclose(&q, 1e-6, 1e-6, false));
        // One observation through the matrix-vector path gives the same.
        let row = Vec::<f32>::try_from(x.get(0)).expect("row");
        let one = mlp.forward_keeping(&Tensor::from_slice(&row), None);
        assert!(one.allclose(&q.get(0), 1e-6, 1e-6, false));
    }

    #[test]
    fn c51_q_values_are_the_means_of_distributions_that_sum_to_one() {
        for dueling in [false, true] {
            let vs = nn::VarStore::new(Device::Cpu);
            let net = LayeredNet::new(
                &vs.root(),
                &mlp_arch(&[8]),
                &heads(dueling, false, 11),
                2,
                &mut InitRng::new(1),
            )
            .expect("net");
            let x = InitRng::new(3)
                .uniform_tensor(&[4, 4], 1.0, Device::Cpu)
                .expect("x");
            let p = net.log_probs(&x, false).exp();
            assert_eq!(p.size(), vec![4, 2, 11]);
            let sums = p.sum_dim_intlist(2, false, Kind::Float);
            assert!(sums.allclose(&sums.ones_like(), 1e-5, 1e-6, false));
            let z = Tensor::linspace(-10.0, 10.0, 11, (Kind::Float, Device::Cpu));
            let mean = (p * z).sum_dim_intlist(2, false, Kind::Float);
            assert!(net.q_values(&x, false).allclose(&mean, 1e-5, 1e-5, false));
        }
    }

    #[test]
    fn noisy_nets_explore_on_their_noise_and_evaluate_on_their_mean() {
        let arch = mlp_arch(&[16]);
        let net = QNetwork::build_with(&arch, &heads(true, true, 1), 2, Device::Cpu, &mut InitRng::new(0))
            .expect("net");
        let x = InitRng::new(5)
            .uniform_tensor(&[8, 4], 1.0, Device::Cpu)
            .expect("x");
        let mean = net.forward_mean(&x);
        net.resample_noise(&mut NoiseRng::new(0));
        let noisy = net.forward(&x);
        assert!(!noisy.allclose(&mean, 1e-4, 1e-4, false));
        assert!(net.forward_mean(&x).equal(&mean), "the mean ignores the noise");
        let sigma = net.mean_sigma().expect("noisy layers");
        // σ₀/√fan_in over layers of fan-in 4 and 16 (and their biases).
        assert!(sigma > 0.5 / 4.0 && sigma < 0.5 / 2.0, "{sigma}");
        assert!(net.vs.variables().keys().any(|k| k.ends_with("weight_sigma")));
    }
}
