//! MinAtar's five games against the `minatar` package: trajectories
//! recorded from the package through Gymnasium
//! (`tests/fixtures/record_minatar.py`, thousands of steps a game, through
//! sticky actions, difficulty ramping and many episodes) replayed on ours
//! with the same seeds and actions: every reward and episode end at the
//! same step, and a hash chain over every observation, reward and
//! terminal flag equal at every checkpoint of the chain. Then the games'
//! names, and a short DQN run on Freeway that beats the random policy.

mod common;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Deserialize;
use trainer::env::Env;
use trainer::env::minatar::{Game, MinAtar};
use trainer::envs::{self, EnvId};
use trainer::pixels::PixelSettings;

#[derive(Deserialize)]
struct Fixture {
    chain_every: usize,
    trajectories: Vec<Trajectory>,
}

#[derive(Deserialize)]
struct Trajectory {
    game: String,
    version: String,
    seed: u64,
    actions: String,
    /// (step, reward, terminated) where a reward or an episode end came.
    events: Vec<(usize, i64, bool)>,
    /// (step, the chain after it) every `chain_every` steps and at the end.
    chain: Vec<(usize, String)>,
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0100_0000_01b3;

fn fnv(mut h: u64, bytes: impl IntoIterator<Item = u8>) -> u64 {
    for b in bytes {
        h = (h ^ b as u64).wrapping_mul(FNV_PRIME);
    }
    h
}

/// The chain folded over one observation (our planes read back in the
/// package's [row, column, channel] order), its reward and flag.
fn fold(h: u64, obs: &[f32], channels: usize, reward: i64, terminal: bool) -> u64 {
    let cells = (0..10).flat_map(|r| (0..10).flat_map(move |c| (0..channels).map(move |ch| (r, c, ch))));
    let h = fnv(
        h,
        cells.map(|(r, c, ch)| (obs[ch * 100 + r * 10 + c] != 0.0) as u8),
    );
    let h = fnv(h, reward.to_le_bytes());
    fnv(h, [terminal as u8])
}

fn game(name: &str) -> Game {
    *Game::ALL
        .iter()
        .find(|g| g.module().replace('_', "") == name.to_lowercase())
        .unwrap_or_else(|| panic!("no game {name}"))
}

#[test]
fn the_five_games_replay_the_packages_trajectories() {
    let text = include_str!("fixtures/minatar_trajectories.json");
    let fixture: Fixture = serde_json::from_str(text).expect("the fixture parses");
    assert_eq!(fixture.trajectories.len() % 5, 0);
    // Space Invaders' wave refill (and its ramp) is replayed, not only
    // translated: some recorded episode clears a wave.
    let aliens = |obs: &[f32]| obs[100..200].iter().sum::<f32>();
    let mut refills = 0;
    for t in &fixture.trajectories {
        let g = game(&t.game);
        let label = format!("{} {} seed {}", t.game, t.version, t.seed);
        let mut env = MinAtar::new(g, t.version == "v1", t.seed);
        let mut obs = env.reset().expect("resets");
        let mut h = fold(FNV_OFFSET, &obs, g.channels(), 0, false);
        let (mut events, mut chain) = (t.events.iter().peekable(), t.chain.iter().peekable());
        for (step, a) in t.actions.bytes().enumerate() {
            let s = env.step((a - b'0') as usize).expect("steps");
            assert!(!s.truncated);
            let reward = s.reward as i64;
            assert_eq!(s.reward, reward as f64, "{label}: integer rewards");
            h = fold(h, &s.obs, g.channels(), reward, s.terminated);
            if t.game == "SpaceInvaders" && !s.terminated && aliens(&s.obs) > aliens(&obs) {
                refills += 1;
            }
            if reward != 0 || s.terminated {
                let expected = events
                    .next()
                    .unwrap_or_else(|| panic!("{label}: an event at step {step} the package did not have"));
                assert_eq!(*expected, (step, reward, s.terminated), "{label}");
            } else if let Some(e) = events.peek() {
                assert_ne!(e.0, step, "{label}: the package had {e:?}");
            }
            obs = s.obs;
            if s.terminated {
                obs = env.reset().expect("resets");
                h = fold(h, &obs, g.channels(), 0, false);
            }
            if (step + 1) % fixture.chain_every == 0 || step + 1 == t.actions.len() {
                let (at, expected) = chain.next().expect("a chain point");
                assert_eq!(
                    (*at, format!("{h:016x}")),
                    (step, expected.clone()),
                    "{label}: observations differ before step {step}"
                );
            }
        }
        assert!(events.next().is_none() && chain.next().is_none(), "{label}");
    }
    assert!(refills > 0, "no recorded Space Invaders episode clears a wave");
}

#[test]
fn names_and_gymnasium_ids_name_the_same_games() {
    for (name, gym, actions, dim) in [
        ("minatar-breakout", "MinAtar/Breakout-v1", 3, 400),
        ("minatar-breakout-full", "MinAtar/Breakout-v0", 6, 400),
        ("minatar-seaquest", "MinAtar/Seaquest-v1", 6, 1000),
        ("minatar-space-invaders", "MinAtar/SpaceInvaders-v1", 4, 600),
        ("minatar-freeway", "MinAtar/Freeway-v1", 3, 700),
        ("minatar-asterix-full", "MinAtar/Asterix-v0", 6, 400),
    ] {
        let id: EnvId = name.parse().expect("a name");
        assert_eq!(gym.parse::<EnvId>().ok(), Some(id), "{gym}");
        assert_eq!(id.name(), name);
        let env = envs::make(id, 0, PixelSettings::default()).expect("builds");
        assert_eq!((env.n_actions(), env.observation_dim()), (actions, dim), "{name}");
        assert_eq!(env.max_episode_steps(), Some(10_000), "{name}");
    }
}

/// The mean and best return of `episodes` episodes of uniformly random actions.
fn random_policy(id: EnvId, episodes: u64) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(5);
    let returns: Vec<f64> = (0..episodes)
        .map(|e| {
            let mut env = envs::make(id, 10_000 + e, PixelSettings::default()).expect("builds");
            env.reset().expect("resets");
            let mut total = 0.0;
            loop {
                let step = env.step(rng.random_range(0..env.n_actions())).expect("steps");
                total += step.reward;
                if step.done() {
                    return total;
                }
            }
        })
        .collect();
    let best = returns.iter().copied().fold(f64::MIN, f64::max);
    (returns.iter().sum::<f64>() / episodes as f64, best)
}

/// 40 000 frames of DQN (MinAtar's net, Adam, ε over the first 10 000)
/// on Freeway: the final weights' greedy mean over 10 fresh episodes is
/// above the best of 100 random-policy episodes.
#[test]
fn a_short_dqn_run_on_freeway_beats_the_random_policy() {
    let id: EnvId = "minatar-freeway".parse().expect("a name");
    let (random_mean, random_best) = random_policy(id, 100);
    assert!(
        random_mean < 1.0 && random_best <= 3.0,
        "{random_mean} {random_best}"
    );
    let dir = common::temp_dir("minatar-freeway");
    let run = dir.join("run");
    let out = common::trainer()
        .args(["train", "--env", "minatar-freeway", "--quiet", "--run-dir"])
        .arg(&run)
        .args([
            "--set",
            "total_timesteps=40000",
            "--set",
            "exploration_fraction=0.25",
            "--set",
            "learning_starts=1000",
            "--set",
            "optimizer=\"adam\"",
            "--set",
            "learning_rate=1e-3",
            "--set",
            "target_network_frequency=500",
            "--set",
            "eval_frequency=0",
            "--set",
            "eval_episodes=10",
        ])
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(run.join("eval.json")).expect("eval.json");
    let eval: serde_json::Value = serde_json::from_str(&text).expect("json");
    let mean = eval["mean"].as_f64().expect("a mean");
    assert_eq!(eval["scored"], "final");
    assert!(
        mean > random_best,
        "greedy mean {mean} over 10 episodes; random policy mean {random_mean}, best {random_best} over 100"
    );
    // The trained agent as a GIF, drawn in the package's colours.
    let gif = dir.join("freeway.gif");
    let out = common::trainer()
        .args(["eval", "--episodes", "1", "--gif"])
        .arg(&gif)
        .arg("--run")
        .arg(&run)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let file = std::fs::File::open(&gif).expect("a GIF");
    let reader = gif::DecodeOptions::new().read_info(file).expect("decodes");
    assert_eq!((reader.width(), reader.height()), (300, 300));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Dueling, C51, noisy and LayerNorm heads, and PQN, train on MinAtar's
/// net (`network = "minatar"`, the games' default) as on the other nets:
/// a short run each finishes, takes autograd (named in eval.json), and
/// scores its final weights.
#[test]
fn every_head_and_pqn_train_on_the_minatar_net() {
    let dir = common::temp_dir("minatar-heads");
    for (i, set) in [
        &["dueling=true", "learning_starts=500"][..],
        &["distributional=true", "learning_starts=500"],
        &["noisy=true", "learning_starts=500"],
        &["layer_norm=true", "learning_starts=500"],
        &["algo=\"pqn\"", "num_envs=4", "num_steps=16", "num_minibatches=2"],
    ]
    .into_iter()
    .enumerate()
    {
        let run = dir.join(format!("run{i}"));
        let mut cmd = common::trainer();
        cmd.args(["train", "--env", "minatar-breakout", "--quiet", "--run-dir"])
            .arg(&run);
        for s in set
            .iter()
            .copied()
            .chain(["total_timesteps=1500", "eval_frequency=0", "eval_episodes=3"])
        {
            cmd.args(["--set", s]);
        }
        let out = cmd.output().expect("runs");
        assert!(
            out.status.success(),
            "{set:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = std::fs::read_to_string(run.join("eval.json")).expect("eval.json");
        let eval: serde_json::Value = serde_json::from_str(&text).expect("json");
        let update = eval["update"].as_str().unwrap_or_default();
        assert!(update.starts_with("autograd"), "{set:?}: update {update}");
        assert!(
            eval["mean"].as_f64().is_some_and(f64::is_finite),
            "{set:?}: {text}"
        );
        let config = std::fs::read_to_string(run.join("config.toml")).expect("config.toml");
        assert!(config.contains("network = \"minatar\""), "{set:?}: {config}");
    }
}
