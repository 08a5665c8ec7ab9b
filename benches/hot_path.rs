//! The DQN hot path, piece by piece, on one libtorch thread: microseconds
//! per Double DQN update (target, loss, gradient, Adam on a batch of 64)
//! and per sampled batch for the 16-64-16 and 256-256 networks, on each
//! of the two update paths (direct and autograd), per greedy action (on the direct path and through libtorch), and CartPole environment steps per second; for pixels, milliseconds per
//! update of each conv net on a batch of 32 stacked frames and per
//! `cartpole-pixels` step (draw, grey, shrink, stack); and what each DQN
//! extension costs per update (sampling, update, priority update) against
//! plain DDQN, and prioritised sampling alone at capacity 100 000; for
//! PQN (`configs/cartpole_pqn.toml`: a 120-84 LayerNorm MLP, RAdam), the
//! greedy actions of its 4 envs, a minibatch update of 128 and the
//! bootstrap values of a 512-step rollout, on both paths; for MinAtar
//! (`configs/minatar_dqn.toml` on Breakout's six actions), microseconds per
//! DQN update on a batch of 32 from the byte frame replay and per greedy
//! action, on both paths.
//! `cargo bench --bench hot_path` runs every section; naming some runs
//! those alone (`cargo bench --bench hot_path -- pqn`; the sections are
//! `dqn`, `extensions`, `pqn`, `pixels`, `minatar`, `env`).
//! Each figure is the median of 5 timed rounds after one warm-up round.

use rand::SeedableRng;
use rand::rngs::StdRng;
use trainer::agent::dqn::DqnAgent;
use trainer::config;
use trainer::envs;
use trainer::model::InitRng;
use trainer::pixels;
use trainer::replay::uniform::ReplayBuffer;
use trainer::replay::{FrameReplay, Sampling, Transition};

mod common;
use common::median_us;

/// A replay buffer filled with CartPole transitions under alternating actions.
fn filled_buffer(n: usize) -> ReplayBuffer {
    let mut buffer = ReplayBuffer::new(100_000, 4);
    fill(&mut buffer, n, 0);
    buffer
}

fn main() {
    // As `trainer train` runs: denormals flushed, one libtorch thread.
    trainer::float_mode::flush_denormals();
    tch::set_num_threads(1);
    let named: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let wanted = |section: &str| named.is_empty() || named.iter().any(|n| n == section);
    if wanted("dqn") {
        dqn();
    }
    if wanted("extensions") {
        extensions();
    }
    if wanted("pqn") {
        pqn();
    }
    if wanted("pixels") {
        conv_updates();
    }
    if wanted("minatar") {
        minatar();
    }
    if wanted("env") {
        env_steps();
    }
}

/// The DDQN update on both paths, sampling, and acting, for both MLPs.
fn dqn() {
    let mut buffer = filled_buffer(20_000);
    let mut rng = StdRng::seed_from_u64(0);
    for hidden in ["[16, 64, 16]", "[256, 256]"] {
        let overrides = vec![format!("hidden={hidden}"), "algo=ddqn".to_string()];
        let cfg = config::load(None, &overrides).expect("config");
        // The update on batches sampled beforehand (as the plain-tch
        // figures were taken), then the sampling on its own; the update as
        // `trainer train` runs it (direct BLAS calls, `agent::direct`) and
        // on libtorch calls (where the direct path does not apply).
        let batches: Vec<_> = (0..64).map(|_| buffer.sample(64, &mut rng)).collect();
        let update_us = |direct: bool| {
            let mut cfg = cfg.clone();
            if !direct {
                cfg.dqn.update = config::UpdateChoice::Autograd;
            }
            let mut agent = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
            let mut k = 0;
            median_us(2000, || {
                k += 1;
                let _ = agent.update(&batches[k % batches.len()]);
            })
        };
        let (us, on_libtorch) = (update_us(true), update_us(false));
        println!(
            "ddqn update, net {hidden}, batch 64: {us:.1} µs on the direct path (autograd: {on_libtorch:.1} µs)"
        );
        let floor = matmul_floor(&cfg.dqn.hidden, 64);
        println!(
            "  its matrix products alone (bare libtorch, same shapes): {floor:.1} µs; the update runs at {:.0} % of that floor ({:.0} % on autograd)",
            100.0 * floor / us,
            100.0 * floor / on_libtorch
        );
        let mut agent = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
        let sample_us = median_us(2000, || {
            let _ = buffer.sample(64, &mut rng);
        });
        println!("  sampling a batch of 64 (besides): {sample_us:.1} µs");
        // Acting as `trainer train` does (the direct path's one-row forward
        // on its own buffers), and through the network's libtorch forward.
        let obs = [0.01f32, -0.02, 0.03, 0.04];
        let act_us = median_us(20_000, || {
            std::hint::black_box(agent.greedy_action(&obs).expect("act"));
        });
        let libtorch_act_us = median_us(20_000, || {
            std::hint::black_box(agent.online.greedy_action(&obs));
        });
        println!(
            "greedy action, net {hidden}: {act_us:.2} µs on the direct path (through libtorch: {libtorch_act_us:.2} µs)"
        );
        let rows: Vec<f32> = (0..10).flat_map(|i| obs.map(|v| v * (1.0 + i as f32))).collect();
        let mut actions = Vec::new();
        let batch_us = median_us(20_000, || {
            agent.greedy_actions(&rows, 10, &mut actions).expect("act");
        });
        println!("  greedy actions of 10 observations (num_envs = 10), one forward: {batch_us:.2} µs");
    }
}

/// CartPole's raw step.
fn env_steps() {
    let mut env = envs::make(envs::EnvId::CartPole, 0, pixels::PixelSettings::default()).expect("builds");
    env.reset().expect("reset");
    let mut i = 0usize;
    let step_us = median_us(1_000_000, || {
        i += 1;
        let step = env.step(i % 2).expect("step");
        if step.terminated || step.truncated {
            env.reset().expect("reset");
        }
    });
    println!(
        "cartpole env step: {:.1} ns ({:.1} M steps/s)",
        step_us * 1e3,
        1.0 / step_us
    );
}

/// Microseconds of the matrix products one Double DQN update of an MLP
/// with `hidden` layers (4 inputs, 2 actions) needs on a batch of `b`,
/// each as a bare libtorch call on tensors made beforehand: three forwards
/// (online on s and s′, target on s′: `addmm` per layer), the weight
/// gradients (`mm` per layer) and the input gradients (`mm` per layer but
/// the first). The floor an update of this shape cannot go below here.
fn matmul_floor(hidden: &[i64], b: i64) -> f64 {
    let mut rng = InitRng::new(3);
    let mut draw = |shape: &[i64]| rng.uniform_tensor(shape, 1.0, tch::Device::Cpu).expect("draw");
    let widths: Vec<i64> = std::iter::once(4)
        .chain(hidden.iter().copied())
        .chain(std::iter::once(2))
        .collect();
    let layers: Vec<(tch::Tensor, tch::Tensor, tch::Tensor, tch::Tensor)> = widths
        .windows(2)
        .map(|w| {
            (
                draw(&[w[1], w[0]]),
                draw(&[w[1]]),
                draw(&[b, w[0]]),
                draw(&[b, w[1]]),
            )
        })
        .collect();
    median_us(2000, || {
        tch::no_grad(|| {
            for _ in 0..3 {
                for (weight, bias, input, _) in &layers {
                    let _ = std::hint::black_box(bias.addmm(input, &weight.tr()));
                }
            }
            for (l, (weight, _, input, dz)) in layers.iter().enumerate() {
                let _ = std::hint::black_box(dz.tr().mm(input));
                if l > 0 {
                    let _ = std::hint::black_box(dz.mm(weight));
                }
            }
        })
    })
}

/// PQN's pieces on the direct path (`agent::norm_mlp`) and on autograd.
fn pqn() {
    use trainer::agent::pqn::{Minibatch, PqnAgent};
    let base = include_str!("../configs/cartpole_pqn.toml");
    let mut rng = InitRng::new(5);
    let rollout: Vec<f32> = (0..512 * 4).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let actions: Vec<i64> = (0..128).map(|i| i % 2).collect();
    let returns: Vec<f32> = (0..128).map(|_| rng.uniform(0.0, 50.0)).collect();
    let timed = |update: &str| {
        let cfg = config::load_or(None, base, &[format!("update={update}")]).expect("config");
        let mut agent = PqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
        let mut greedy = Vec::new();
        let act = median_us(20_000, || {
            agent.greedy_actions(&rollout[..16], 4, &mut greedy).expect("act");
        });
        let batch = Minibatch {
            obs: &rollout[..128 * 4],
            actions: &actions,
            returns: &returns,
        };
        let learn = median_us(2000, || {
            agent.learn(&batch, false).expect("learn");
        });
        let bootstrap = median_us(2000, || {
            std::hint::black_box(agent.max_q(&rollout, 512).expect("max q"));
        });
        (act, learn, bootstrap, agent.path_name().to_string())
    };
    let (direct, autograd) = (timed("auto"), timed("autograd"));
    println!(
        "pqn, net [120, 84] with layer norm ({} against {}): greedy actions of 4 envs {:.2} µs ({:.2}); minibatch update of 128 with RAdam {:.1} µs ({:.1}); bootstrap values of 512 rows {:.1} µs ({:.1})",
        direct.3, autograd.3, direct.0, autograd.0, direct.1, autograd.1, direct.2, autograd.2
    );
}

/// µs per training step of each DQN extension on the default CartPole
/// config (16-64-16, batch 64): sampling a batch, the update and, for
/// prioritised replay, the priority update, from a buffer of 100 000
/// transitions; then prioritised sampling and the priority update alone
/// against uniform sampling.
fn extensions() {
    let variants: [(&str, &[&str]); 7] = [
        ("ddqn", &[]),
        ("+dueling", &["dueling=true"]),
        ("+prioritized", &["replay=prioritized"]),
        ("+n_step 3", &["n_step=3"]),
        ("+noisy", &["noisy=true"]),
        ("+c51", &["distributional=true"]),
        ("rainbow", &["algo=rainbow"]),
    ];
    let mut plain = 0.0;
    for (name, set) in variants {
        let overrides: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        let cfg = config::load(None, &overrides).expect("config");
        let mut buffer = ReplayBuffer::with_sampling(100_000, 4, Sampling::from_config(&cfg));
        fill(&mut buffer, 100_000, 1);
        let mut agent = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
        let mut rng = StdRng::seed_from_u64(2);
        let prioritized = cfg.rainbow.prioritized();
        let us = median_us(1000, || {
            let batch = buffer.sample_weighted(64, 0.7, &mut rng);
            let stats = agent.update(&batch).expect("update");
            if prioritized {
                buffer.update_priorities(&batch.slots, &stats.errors().expect("errors"));
            }
        });
        if name == "ddqn" {
            plain = us;
        }
        println!(
            "{name:>13}: {us:6.1} µs per sample + update ({:+.1} µs against ddqn)",
            us - plain
        );
    }
    let cfg = config::load(None, &["replay=prioritized".to_string()]).expect("config");
    let mut uniform = ReplayBuffer::new(100_000, 4);
    fill(&mut uniform, 100_000, 1);
    let mut prioritized = ReplayBuffer::with_sampling(100_000, 4, Sampling::from_config(&cfg));
    fill(&mut prioritized, 100_000, 1);
    let mut rng = StdRng::seed_from_u64(3);
    let errors: Vec<f32> = (0..64).map(|i| i as f32 * 0.01).collect();
    let u = median_us(5000, || {
        std::hint::black_box(uniform.sample_weighted(64, 0.7, &mut rng));
    });
    let p = median_us(5000, || {
        let batch = prioritized.sample_weighted(64, 0.7, &mut rng);
        prioritized.update_priorities(&batch.slots, &errors);
    });
    println!(
        "sampling 64 of 100 000: uniform {u:.1} µs, prioritised with its priority update {p:.1} µs ({:+.1} µs)",
        p - u
    );
}

/// Pushes `n` CartPole transitions (env seed `seed`) under alternating actions.
fn fill(buffer: &mut ReplayBuffer, n: usize, seed: u64) {
    let mut env = envs::make(envs::EnvId::CartPole, seed, pixels::PixelSettings::default()).expect("builds");
    common::play(env.as_mut(), n, |t| buffer.push(t));
}

/// Pixel updates: a frame replay filled from `cartpole-pixels` under random
/// actions, then Double DQN updates with each conv net.
fn conv_updates() {
    let mut env =
        envs::make(envs::EnvId::CartPolePixels, 0, pixels::PixelSettings::default()).expect("builds");
    let mut replay = FrameReplay::new(2_000, 4, 84 * 84);
    let mut obs = env.reset().expect("reset");
    let mut t = 0usize;
    let step_us = median_us(400, || {
        t += 1;
        let step = env.step(t % 2).expect("step");
        replay.push(&Transition {
            obs: &obs,
            action: t % 2,
            reward: step.reward,
            next_obs: &step.obs,
            terminated: step.terminated,
            episode_over: step.done(),
        });
        obs = if step.done() {
            env.reset().expect("reset")
        } else {
            step.obs
        };
    });
    println!("cartpole-pixels step (4 env steps, one 84×84 frame drawn): {step_us:.0} µs");
    let mut rng = StdRng::seed_from_u64(1);
    for network in ["cnn2013", "nature"] {
        let overrides = vec![
            "env=\"cartpole-pixels\"".to_string(),
            format!("network={network}"),
            "batch_size=32".to_string(),
            "loss=huber".to_string(),
            "device=cpu".to_string(),
        ];
        let cfg = config::load(None, &overrides).expect("config");
        let mut agent =
            DqnAgent::new(&cfg, 4 * 84 * 84, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
        let us = median_us(30, || {
            let batch = replay.sample(32, &mut rng);
            let _ = agent.update(&batch);
        });
        println!(
            "ddqn update, {network}, batch 32 of 4×84×84: {:.1} ms ({:.0} updates/s)",
            us / 1000.0,
            1e6 / us
        );
    }
}

/// MinAtar: the paper's DQN update on Breakout's planes from the byte
/// frame replay (batches sampled beforehand), and acting, on both paths.
fn minatar() {
    let id: envs::EnvId = "minatar-breakout-full".parse().expect("an env");
    let mut env = envs::make(id, 0, pixels::PixelSettings::default()).expect("builds");
    let n_actions = env.n_actions();
    let overrides = vec![format!("env=\"{}\"", id.name())];
    let cfg =
        config::load(Some(std::path::Path::new("configs/minatar_dqn.toml")), &overrides).expect("config");
    let mut replay = trainer::replay::Replay::for_config(&cfg, env.observation_dim());
    common::play(env.as_mut(), 5_000, |t| replay.push(t));
    let obs = env.reset().expect("reset");
    let mut rng = StdRng::seed_from_u64(2);
    let batches: Vec<_> = (0..64).map(|_| replay.sample(32, 1.0, &mut rng)).collect();
    let agent = |update| {
        let mut cfg = cfg.clone();
        cfg.dqn.update = update;
        DqnAgent::new(&cfg, obs.len(), n_actions, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent")
    };
    let mut times = Vec::new();
    for update in [config::UpdateChoice::Auto, config::UpdateChoice::Autograd] {
        let mut agent = agent(update);
        let mut k = 0;
        let update_us = median_us(300, || {
            k += 1;
            let _ = agent.update(&batches[k % batches.len()]);
        });
        let act_us = median_us(3_000, || {
            std::hint::black_box(agent.greedy_action(&obs).expect("act"));
        });
        times.push((agent.update_path().to_string(), update_us, act_us));
    }
    for (path, update_us, act_us) in &times {
        println!(
            "minatar-breakout-full dqn update, batch 32: {update_us:.0} µs, greedy action {act_us:.1} µs ({path})"
        );
    }
    println!(
        "  direct against autograd: {:.2}x the update's speed",
        times[1].1 / times[0].1
    );
}
