//! Tabular learning speed: environment steps per second of Q-learning on
//! MountainCar (20 × 20 bins), with and without energy shaping, on one core.
//! `cargo bench --bench tabular`.

use std::time::Instant;

use trainer::config;
use trainer::train::tabular::{Flow, learn};

fn main() {
    for (label, shaping) in [("unshaped", "none"), ("energy shaping", "energy")] {
        let overrides = vec![
            "bins=[20, 20]".to_string(),
            format!("shaping={shaping}"),
            "shaping_scale=100".to_string(),
            "max_episodes=5000".to_string(),
        ];
        let cfg = config::load_or(None, config::SWEEP_DEFAULT_TOML, &overrides).expect("config");
        let mut rates = Vec::new();
        for _ in 0..5 {
            let start = Instant::now();
            let run = learn(&cfg, &mut |_, _| Ok(Flow::Continue)).expect("runs");
            rates.push(run.steps as f64 / start.elapsed().as_secs_f64());
        }
        rates.sort_by(f64::total_cmp);
        println!(
            "mountaincar q-learning 20x20, {label}: median {:.2} M steps/s (5 runs of 5000 episodes, one thread)",
            rates[2] / 1e6
        );
    }
}
