//! `model::InitRng` against PyTorch's generator: draws recorded from
//! PyTorch (`tests/fixtures/record_torch_init.py`), and whole networks
//! built by libtorch after `tch::manual_seed` (the way trainer built them
//! before it owned its generator) against ours from the same seed.
//!
//! This file is its own test process and its one test is the only user of
//! libtorch's process-wide generator, so nothing can draw from it in between.

use serde::Deserialize;
use tch::nn::{self, init::FanInOut, init::NonLinearity, init::NormalOrUniform};
use tch::{Device, Kind, Tensor};
use trainer::config::{Network, WeightInit};
use trainer::model::{Architecture, InitRng, QNetwork};

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    seed: u64,
    draws: Vec<Draw>,
}

#[derive(Deserialize)]
struct Draw {
    bound: f64,
    values: Vec<f64>,
}

fn pytorch_uniform_draws_are_reproduced() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/torch_uniform.json"
    ))
    .expect("fixture");
    let fixture: Fixture = serde_json::from_str(&text).expect("fixture parses");
    let mut total = 0;
    for case in &fixture.cases {
        let mut rng = InitRng::new(case.seed);
        for draw in &case.draws {
            for (i, &want) in draw.values.iter().enumerate() {
                let got = rng.uniform(-draw.bound, draw.bound);
                assert_eq!(got, want as f32, "seed {} value {i}", case.seed);
                total += 1;
            }
        }
    }
    assert!(total > 3000, "{total} values compared");
}

/// A network as trainer built it with libtorch's generator: tch's layer
/// constructors with PyTorch's bounds (`weight_init` as given).
#[allow(clippy::disallowed_methods)]
fn libtorch_built(arch: &Architecture, n_actions: i64, seed: i64) -> nn::VarStore {
    let gain = |init| match init {
        WeightInit::Pytorch => NonLinearity::ExplicitGain(0.577_350_269_189_625_8),
        WeightInit::Kaiming => NonLinearity::ReLU,
        WeightInit::Orthogonal => {
            unreachable!("orthogonal weights are checked by their Gram matrices (model::init)")
        }
    };
    let kaiming = |init| nn::Init::Kaiming {
        dist: NormalOrUniform::Uniform,
        fan: FanInOut::FanIn,
        non_linearity: gain(init),
    };
    let linear = |p: nn::Path, from, to, init| {
        let config = nn::LinearConfig {
            ws_init: kaiming(init),
            ..Default::default()
        };
        nn::linear(p, from, to, config);
    };
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    match arch {
        Architecture::Mlp {
            obs_dim,
            hidden,
            init,
        } => {
            let widths: Vec<i64> = std::iter::once(*obs_dim as i64)
                .chain(hidden.iter().copied())
                .collect();
            let outs = hidden.iter().copied().chain(std::iter::once(n_actions));
            for (i, (&from, to)) in widths.iter().zip(outs).enumerate() {
                linear(&root / format!("layer{i}"), from, to, *init);
            }
        }
        Architecture::Conv {
            network,
            stack,
            height,
            width,
        } => {
            let (layers, fc): (&[(i64, i64, i64)], i64) = match network {
                Network::Nature => (&[(32, 8, 4), (64, 4, 2), (64, 3, 1)], 512),
                _ => (&[(16, 8, 4), (32, 4, 2)], 256),
            };
            let (mut channels, mut rows, mut columns) = (*stack as i64, *height as i64, *width as i64);
            for (i, &(filters, kernel, stride)) in layers.iter().enumerate() {
                let bound = 1.0 / ((channels * kernel * kernel) as f64).sqrt();
                let config = nn::ConvConfig {
                    stride,
                    ws_init: kaiming(WeightInit::Pytorch),
                    bs_init: nn::Init::Uniform {
                        lo: -bound,
                        up: bound,
                    },
                    ..Default::default()
                };
                nn::conv2d(&root / format!("conv{i}"), channels, filters, kernel, config);
                (channels, rows, columns) = (
                    filters,
                    (rows - kernel) / stride + 1,
                    (columns - kernel) / stride + 1,
                );
            }
            linear(&root / "fc", channels * rows * columns, fc, WeightInit::Pytorch);
            linear(&root / "out", fc, n_actions, WeightInit::Pytorch);
        }
    }
    vs
}

fn networks_equal_libtorchs_from_the_same_seed() {
    let archs = [
        Architecture::Mlp {
            obs_dim: 4,
            hidden: vec![16, 64, 16],
            init: WeightInit::Pytorch,
        },
        Architecture::Mlp {
            obs_dim: 6,
            hidden: vec![256, 256],
            init: WeightInit::Kaiming,
        },
        Architecture::Conv {
            network: Network::Cnn2013,
            stack: 4,
            height: 84,
            width: 84,
        },
        Architecture::Conv {
            network: Network::Nature,
            stack: 2,
            height: 64,
            width: 52,
        },
    ];
    for (k, arch) in archs.iter().enumerate() {
        for seed in [0u64, 1, 42] {
            let theirs = libtorch_built(arch, 3, seed as i64).variables();
            let ours = QNetwork::build(arch, 3, Device::Cpu, &mut InitRng::new(seed)).expect("net");
            let ours = ours.vs.variables();
            assert_eq!(ours.len(), theirs.len(), "{arch:?}");
            for (name, t) in &ours {
                let want: &Tensor = &theirs[name];
                assert_eq!(t.kind(), Kind::Float);
                assert!(t.equal(want), "arch {k} seed {seed}: {name} differs");
            }
        }
    }
}

#[test]
fn init_matches_pytorchs_generator() {
    // One test, run in order: the libtorch builds seed the global generator.
    pytorch_uniform_draws_are_reproduced();
    networks_equal_libtorchs_from_the_same_seed();
}
