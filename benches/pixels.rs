//! What a pixel agent's step and update cost, and how close the conv update
//! comes to what libtorch reaches on its own. `cargo bench --bench pixels`.
//!
//! - A `cartpole-pixels` step (4 env steps, one 84 × 84 frame): the frame
//!   drawn straight at 84 × 84 (what `pixels` does) against drawing
//!   the 600 × 400 scene and averaging it down (what it did before).
//! - The Double DQN update on 32 stacked frames, each conv net, one and two
//!   libtorch threads, as GFLOP/s: an update costs about five forward passes
//!   of the online net (online on s; target and online on s′ for Double
//!   DQN's target; the backward pass about twice a forward).
//! - Libtorch alone on the same shapes: each conv layer's forward, in
//!   libtorch's default (NCHW) layout and channels-last (NHWC strides), and
//!   a large single-precision matrix product, the CPU's ceiling here.
//!
//! `TRAINER_BENCH_DEVICE=cuda` times the updates on the GPU instead (the
//! rest stays on the CPU); `bench/gpu-check` runs both.

use rand::SeedableRng;
use rand::rngs::StdRng;
use tch::{Kind, Tensor};
use trainer::agent::dqn::DqnAgent;
use trainer::config;
use trainer::envs;
use trainer::envs::EnvId;
use trainer::model::InitRng;
use trainer::pixels::PixelSettings;
use trainer::render::Canvas;
use trainer::replay::FrameReplay;

mod common;
use common::median_us;

/// The frame as it was made before: the full scene, then each output pixel
/// the mean of the source pixels it covers (luma).
fn big_then_shrunk(state: &[f64], canvas: &mut Canvas, size: usize) -> Vec<u8> {
    let scene = EnvId::CartPole.scene().expect("scene");
    (scene.draw)(state, canvas);
    let spans = |from: usize| -> Vec<(usize, usize)> {
        (0..size)
            .map(|i| (i * from / size, ((i + 1) * from / size).max(i * from / size + 1)))
            .collect()
    };
    let (columns, rows) = (spans(canvas.width), spans(canvas.height));
    let mut frame = Vec::with_capacity(size * size);
    for &(y0, y1) in &rows {
        for &(x0, x1) in &columns {
            let mut sum = 0u32;
            for y in y0..y1 {
                for px in
                    canvas.pixels[(y * canvas.width + x0) * 3..(y * canvas.width + x1) * 3].chunks_exact(3)
                {
                    sum += 299 * px[0] as u32 + 587 * px[1] as u32 + 114 * px[2] as u32;
                }
            }
            let count = ((y1 - y0) * (x1 - x0)) as u32 * 1000;
            frame.push(((sum + count / 2) / count) as u8);
        }
    }
    frame
}

/// FLOPs of one forward pass of `network` on one stack of `stack` × `size`² frames.
fn forward_flops(network: config::Network, stack: i64, size: i64, n_actions: i64) -> f64 {
    let (shapes, fc) = network.conv_shapes();
    let (mut channels, mut side, mut flops) = (stack, size, 0.0);
    for &(filters, kernel, stride) in shapes {
        side = (side - kernel) / stride + 1;
        flops += 2.0 * (filters * channels * kernel * kernel * side * side) as f64;
        channels = filters;
    }
    let flat = channels * side * side;
    flops + 2.0 * (flat * fc + fc * n_actions) as f64
}

fn main() {
    trainer::float_mode::flush_denormals();
    tch::set_num_threads(1);

    // 1. The step.
    let mut pixels = envs::make(EnvId::CartPolePixels, 0, PixelSettings::default()).expect("builds");
    pixels.reset().expect("reset");
    let mut t = 0usize;
    let step_us = median_us(2000, || {
        t += 1;
        if pixels.step(t % 2).expect("step").done() {
            pixels.reset().expect("reset");
        }
    });
    let mut plain = envs::make(EnvId::CartPole, 0, PixelSettings::default()).expect("builds");
    plain.reset().expect("reset");
    let mut canvas = Canvas::new(600, 400);
    let old_us = median_us(500, || {
        for _ in 0..4 {
            if plain.step(t % 2).expect("step").done() {
                plain.reset().expect("reset");
            }
        }
        std::hint::black_box(big_then_shrunk(&plain.state(), &mut canvas, 84));
        t += 1;
    });
    println!("cartpole-pixels step (4 env steps, one 84×84 frame):");
    println!("  drawn at 84×84 (now)                 {step_us:7.1} µs");
    println!("  drawn at 600×400, then averaged down {old_us:7.1} µs");

    // 2. The update.
    let mut replay = FrameReplay::new(2_000, 4, 84 * 84);
    common::play(pixels.as_mut(), 2_000, |t| replay.push(t));
    let mut rng = StdRng::seed_from_u64(1);
    let mut init = InitRng::new(3);
    let mut draw = |shape: &[i64]| init.uniform_tensor(shape, 1.0, tch::Device::Cpu).expect("draw");
    for network in [config::Network::Cnn2013, config::Network::Nature] {
        let name = network.name();
        let overrides = vec![
            "env=\"cartpole-pixels\"".to_string(),
            format!("network={name}"),
            "batch_size=32".to_string(),
            "loss=huber".to_string(),
            "device=cpu".to_string(),
        ];
        let cfg = config::load(None, &overrides).expect("config");
        let flops = 5.0 * 32.0 * forward_flops(network, 4, 84, 2);
        let device = match std::env::var("TRAINER_BENCH_DEVICE").as_deref() {
            Ok("cuda") => tch::Device::Cuda(0),
            _ => tch::Device::Cpu,
        };
        for threads in [1, 2] {
            tch::set_num_threads(threads);
            let mut agent = DqnAgent::new(&cfg, 4 * 84 * 84, 2, device, &mut InitRng::new(0)).expect("agent");
            let us = median_us(20, || {
                let batch = replay.sample(32, &mut rng);
                let _ = agent.update(&batch);
            });
            println!(
                "ddqn update on {device:?}, {name}, batch 32 of 4×84×84, {threads} thread(s): {:.1} ms = {:.1} GFLOP/s",
                us / 1000.0,
                flops / us / 1e3
            );
        }
        tch::set_num_threads(1);

        // 3. libtorch alone: each conv layer's forward on the same shapes.
        let (shapes, _) = network.conv_shapes();
        let (mut channels, mut side) = (4i64, 84i64);
        for (i, &(filters, kernel, stride)) in shapes.iter().enumerate() {
            let x = draw(&[32, channels, side, side]);
            let w = draw(&[filters, channels, kernel, kernel]);
            let b = Tensor::zeros([filters], (Kind::Float, tch::Device::Cpu));
            let out = (side - kernel) / stride + 1;
            let layer_flops = 2.0 * 32.0 * (filters * channels * kernel * kernel * out * out) as f64;
            let nchw = median_us(50, || {
                let _ = std::hint::black_box(x.conv2d(&w, Some(&b), [stride, stride], [0, 0], [1, 1], 1));
            });
            // Channels-last: the same tensors with NHWC strides.
            let x_cl = x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2]);
            let w_cl = w.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2]);
            let nhwc = median_us(50, || {
                let _ =
                    std::hint::black_box(x_cl.conv2d(&w_cl, Some(&b), [stride, stride], [0, 0], [1, 1], 1));
            });
            println!(
                "  libtorch conv{i} forward alone ({channels}→{filters}, {kernel}×{kernel}/{stride} on {side}²): \
                 NCHW {:.2} ms = {:.1} GFLOP/s, channels-last {:.2} ms = {:.1} GFLOP/s",
                nchw / 1000.0,
                layer_flops / nchw / 1e3,
                nhwc / 1000.0,
                layer_flops / nhwc / 1e3
            );
            (channels, side) = (filters, out);
        }
    }
    let n = 1024;
    let a = draw(&[n, n]);
    let b = draw(&[n, n]);
    for threads in [1, 2] {
        tch::set_num_threads(threads);
        let us = median_us(10, || {
            let _ = std::hint::black_box(a.matmul(&b));
        });
        println!(
            "libtorch matmul {n}×{n}×{n}, {threads} thread(s): {:.1} GFLOP/s (this CPU's ceiling for these kernels)",
            2.0 * (n * n * n) as f64 / us / 1e3
        );
    }
}
