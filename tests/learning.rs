//! End-to-end learning checks through the library: DDQN on CartPole learns
//! far beyond a random policy within a CI-sized budget, and a seed fixes the
//! whole run.

use trainer::config::{self, Config};
use trainer::metrics::progress::Verbosity;
use trainer::run_dir::RunDir;
use trainer::train::{self, Outcome};

fn train_with(overrides: &[&str], name: &str) -> (Config, Outcome) {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let cfg = config::load(None, &overrides).expect("config");
    let dir = std::env::temp_dir().join(format!("trainer-learning-{name}-{}", std::process::id()));
    let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
    let outcome = train::train(&cfg, &run, Verbosity::Quiet, false).expect("training runs");
    assert!(run.best().is_file() && run.latest().is_file() && run.metrics_csv().is_file());
    let rows = std::fs::read_to_string(run.metrics_csv())
        .map(|t| t.lines().count())
        .unwrap_or(0);
    assert_eq!(
        rows as u64,
        outcome.episodes + 1,
        "one metrics row per episode plus the header"
    );
    std::fs::remove_dir_all(&dir).ok();
    (cfg, outcome)
}

#[test]
fn ddqn_on_cartpole_beats_what_a_random_policy_can_reach() {
    // A random policy averages about 22 on CartPole-v1; 150 is out of its reach.
    let (_, outcome) = train_with(&["algo=ddqn", "seed=0", "total_timesteps=30000"], "ddqn");
    let mean = outcome.eval_returns.iter().sum::<f64>() / outcome.eval_returns.len() as f64;
    assert_eq!(
        outcome.eval_returns.len(),
        100,
        "the final weights on 100 fresh episodes"
    );
    assert!(mean >= 150.0, "greedy mean {mean} after {} steps", outcome.steps);
}

#[test]
fn the_same_seed_and_config_give_identical_returns() {
    let short = [
        "total_timesteps=4000",
        "eval_frequency=2000",
        "eval_during_episodes=3",
    ];
    let with_seed = |seed: &str, name| {
        let mut o: Vec<&str> = short.to_vec();
        o.push(seed);
        train_with(&o, name).1
    };
    let a = with_seed("seed=7", "seed7a");
    let b = with_seed("seed=7", "seed7b");
    let c = with_seed("seed=8", "seed8");
    assert!(a.episodes > 20);
    assert_eq!(a.episode_returns, b.episode_returns);
    assert_eq!(a.eval_returns, b.eval_returns);
    assert_ne!(a.episode_returns, c.episode_returns);
}

/// The shipped PQN config (CleanRL's pqn.py defaults) with `overrides`.
fn pqn_config(overrides: &[&str]) -> Config {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    config::load_or(None, include_str!("../configs/cartpole_pqn.toml"), &overrides).expect("pqn config")
}

#[test]
fn pqn_on_cartpole_beats_what_a_random_policy_can_reach() {
    // The whole shipped budget (500 000 steps, seconds on the direct path):
    // its final weights score far past a random policy's 22 on every seed
    // measured (365.5 the lowest of seeds 0-9).
    let cfg = pqn_config(&["seed=0", "eval_frequency=0", "tensorboard=false"]);
    let dir = std::env::temp_dir().join(format!("trainer-learning-pqn-{}", std::process::id()));
    let run = RunDir::create(Some(&dir), &cfg, true).expect("run folder");
    let outcome = train::train(&cfg, &run, Verbosity::Quiet, false).expect("training runs");
    let mean = outcome.eval_returns.iter().sum::<f64>() / outcome.eval_returns.len() as f64;
    assert_eq!(outcome.steps, 499_712, "976 whole rollouts of 4 × 128 env steps");
    assert_eq!(
        outcome.update.as_deref(),
        Some("direct"),
        "an MLP on the CPU takes the direct path"
    );
    assert!(mean >= 150.0, "greedy mean {mean} after {} steps", outcome.steps);
    std::fs::remove_dir_all(&dir).ok();
}

/// A PQN run resumed from its saved state continues its step count and
/// its episode log, as a DQN run does.
#[test]
fn a_pqn_run_resumes_where_it_stopped() {
    let dir = std::env::temp_dir().join(format!("trainer-learning-pqn-resume-{}", std::process::id()));
    let short = pqn_config(&["total_timesteps=2048", "eval_frequency=0", "tensorboard=false"]);
    let run = RunDir::create(Some(&dir), &short, true).expect("run folder");
    let first = train::train(&short, &run, Verbosity::Quiet, false).expect("first part");
    assert_eq!(first.steps, 2048);
    let longer = pqn_config(&["total_timesteps=4096", "eval_frequency=0", "tensorboard=false"]);
    let run = RunDir::open(&dir).expect("the run folder opens");
    let second = train::train(&longer, &run, Verbosity::Quiet, true).expect("resumed");
    assert_eq!(second.steps, 4096);
    assert!(second.episodes > first.episodes);
    assert_eq!(
        &second.episode_returns[..first.episode_returns.len()],
        &first.episode_returns[..]
    );
    std::fs::remove_dir_all(&dir).ok();
}
