//! Q-networks: an MLP from the observation vector, or a conv net from
//! stacked frames, to one Q-value per action.
//!
//! Each builder is a plain `nn::seq()` so the architecture reads in one
//! place; layer names (`layer0`, `layer1`, …; `conv0`, …, `fc`, `out`) are
//! stable so that checkpoints and the target network line up by name.

use std::cell::Cell;
use std::sync::Mutex;

use tch::nn::{self, Module};
use tch::{Device, Kind};

use crate::config::{Config, Network};

/// libtorch's generator is process-wide; this lock keeps two threads (two
/// tests, say) from interleaving their initialisations, so a seeded build
/// draws from the generator alone.
static INIT_LOCK: Mutex<()> = Mutex::new(());

thread_local! {
    /// Whether this thread holds `INIT_LOCK` (inside [`seeded`]).
    static HOLDING: Cell<bool> = const { Cell::new(false) };
}

/// Runs `build` right after `tch::manual_seed(seed)`, with no other
/// network initialisation in between, so the weights it creates depend on
/// `seed` alone.
pub fn seeded<T>(seed: u64, build: impl FnOnce() -> T) -> T {
    let _guard = INIT_LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    HOLDING.with(|h| h.set(true));
    tch::manual_seed(seed as i64);
    let out = build();
    HOLDING.with(|h| h.set(false));
    out
}

/// Runs `build` under the initialisation lock unless this thread holds it already.
fn locked<T>(build: impl FnOnce() -> T) -> T {
    if HOLDING.with(|h| h.get()) {
        build()
    } else {
        let _guard = INIT_LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        build()
    }
}

/// An MLP `obs_dim → hidden[0] → … → n_actions` with ReLU between layers and
/// a linear output.
pub fn mlp(path: &nn::Path, obs_dim: i64, hidden: &[i64], n_actions: i64) -> nn::Sequential {
    let mut seq = nn::seq();
    let mut width = obs_dim;
    for (i, &h) in hidden.iter().enumerate() {
        seq = seq
            .add(nn::linear(
                path / format!("layer{i}"),
                width,
                h,
                Default::default(),
            ))
            .add_fn(|x| x.relu());
        width = h;
    }
    seq.add(nn::linear(
        path / format!("layer{}", hidden.len()),
        width,
        n_actions,
        Default::default(),
    ))
}

/// The conv Q-network of the 2013 DQN paper or the 2015 Nature paper on
/// `stack` frames of `size` × `size`. Its input is `[B, stack·size²]` grey
/// levels (u8 from the replay, f32 from the env), scaled to [0, 1] inside.
pub fn conv(path: &nn::Path, network: Network, stack: i64, size: i64, n_actions: i64) -> nn::Sequential {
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
        let config = nn::ConvConfig {
            stride,
            ..Default::default()
        };
        seq = seq
            .add(nn::conv2d(
                path / format!("conv{i}"),
                channels,
                filters,
                kernel,
                config,
            ))
            .add_fn(|x| x.relu());
        (channels, side) = (filters, (side - kernel) / stride + 1);
    }
    seq.add_fn(|x| x.flatten(1, -1))
        .add(nn::linear(
            path / "fc",
            channels * side * side,
            fc,
            Default::default(),
        ))
        .add_fn(|x| x.relu())
        .add(nn::linear(path / "out", fc, n_actions, Default::default()))
}

/// What a Q-network reads and how it is built.
#[derive(Debug, Clone, PartialEq)]
pub enum Architecture {
    Mlp {
        obs_dim: usize,
        hidden: Vec<i64>,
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
        if cfg.network.is_conv() {
            Architecture::Conv {
                network: cfg.network,
                stack: cfg.frame_stack,
                size: cfg.frame_size,
            }
        } else {
            Architecture::Mlp {
                obs_dim,
                hidden: cfg.hidden.clone(),
            }
        }
    }

    /// One line for error messages: `4 → [16, 64, 16] → 2`, `nature on 4×84×84 → 2`.
    pub fn describe(&self, n_actions: usize) -> String {
        match self {
            Architecture::Mlp { obs_dim, hidden } => format!("{obs_dim} → {hidden:?} → {n_actions}"),
            Architecture::Conv { network, stack, size } => {
                format!("{} on {stack}×{size}×{size} → {n_actions}", network.name())
            }
        }
    }
}

/// A Q-network with the variables it owns.
pub struct QNetwork {
    pub vs: nn::VarStore,
    pub net: nn::Sequential,
}

impl QNetwork {
    /// A freshly initialised MLP Q-network on the CPU.
    pub fn new(obs_dim: usize, hidden: &[i64], n_actions: usize) -> Self {
        let arch = Architecture::Mlp {
            obs_dim,
            hidden: hidden.to_vec(),
        };
        Self::build(&arch, n_actions, Device::Cpu)
    }

    /// A freshly initialised Q-network of any architecture on `device`.
    pub fn build(arch: &Architecture, n_actions: usize, device: Device) -> Self {
        locked(|| {
            let vs = nn::VarStore::new(device);
            let net = match arch {
                Architecture::Mlp { obs_dim, hidden } => {
                    mlp(&vs.root(), *obs_dim as i64, hidden, n_actions as i64)
                }
                Architecture::Conv { network, stack, size } => conv(
                    &vs.root(),
                    *network,
                    *stack as i64,
                    *size as i64,
                    n_actions as i64,
                ),
            };
            Self { vs, net }
        })
    }

    /// Q-values, shape `[batch, n_actions]`.
    pub fn forward(&self, obs: &tch::Tensor) -> tch::Tensor {
        self.net.forward(obs)
    }

    /// argmax_a Q(obs, a) for one observation (the first on a tie, as
    /// `torch.argmax`). The Q-values are copied out and compared in Rust:
    /// two libtorch calls fewer per environment step than `argmax` plus
    /// reading its result back.
    pub fn greedy_action(&self, obs: &[f32]) -> usize {
        tch::no_grad(|| {
            let input = tch::Tensor::from_slice(obs).view([1, obs.len() as i64]);
            let q = self.forward(&input.to_device(self.vs.device()));
            let q = q.to_device(Device::Cpu);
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
        let q = QNetwork::new(4, &[16, 64, 16], 2);
        let out = q.forward(&tch::Tensor::zeros([5, 4], (tch::Kind::Float, tch::Device::Cpu)));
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
            let q = QNetwork::build(&arch, 3, Device::Cpu);
            let frames = tch::Tensor::zeros([5, 4 * 84 * 84], (Kind::Uint8, Device::Cpu));
            assert_eq!(q.forward(&frames).size(), vec![5, 3], "{network:?}");
            let count: usize = q.vs.trainable_variables().iter().map(|t| t.numel()).sum();
            assert_eq!(count, params, "{network:?}");
            let obs = vec![128.0f32; 4 * 84 * 84];
            assert!(q.greedy_action(&obs) < 3);
        }
    }

    #[test]
    fn greedy_action_is_libtorch_argmax() {
        let q = seeded(7, || QNetwork::new(6, &[32], 3));
        let obs = seeded(8, || {
            tch::Tensor::randn([200, 6], (tch::Kind::Float, tch::Device::Cpu))
        });
        let expected = Vec::<i64>::try_from(q.forward(&obs).argmax(1, false)).expect("i64s");
        let rows = Vec::<f32>::try_from(obs.reshape([-1])).expect("f32s");
        let ours: Vec<i64> = rows.chunks(6).map(|o| q.greedy_action(o) as i64).collect();
        assert_eq!(ours, expected);
        let distinct: std::collections::HashSet<i64> = expected.iter().copied().collect();
        assert!(distinct.len() >= 2, "the observations pick more than one action");
    }
}
