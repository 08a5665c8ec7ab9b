//! Your own environment, trained with trainer as a library: implement
//! [`Env`], register it under a name, and everything that takes an env name
//! (configs, `--set env=…`, run folders, evaluation, TensorBoard) takes it.
//!
//! The env here is a corridor of 8 cells: the agent starts in a random cell
//! of the left half, moves left or right, and is paid 1 when it reaches the
//! right end (−0.01 a step on the way, 30 steps at most). A random policy
//! rarely gets there; DQN learns to walk right within a few thousand steps.
//!
//! ```text
//! cargo run --release --example custom_env   # trains, evaluates, draws corridor.gif in the run folder
//! ```

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use trainer::checkpoint::load_network;
use trainer::config;
use trainer::env::{Env, EnvError, Step, TimeLimit};
use trainer::envs;
use trainer::metrics::progress::Verbosity;
use trainer::render::{Canvas, canvas, gif::GifWriter};
use trainer::run_dir::RunDir;
use trainer::run_dir::{Which, open_run};
use trainer::train;

const CELLS: usize = 8;

/// The corridor: the state is the cell, the observation its one-hot vector.
struct Corridor {
    cell: usize,
    rng: StdRng,
}

impl Corridor {
    fn observe(&self) -> Vec<f32> {
        (0..CELLS).map(|i| f32::from(u8::from(i == self.cell))).collect()
    }
}

impl Env for Corridor {
    fn name(&self) -> &'static str {
        "corridor"
    }
    fn observation_dim(&self) -> usize {
        CELLS
    }
    fn n_actions(&self) -> usize {
        2 // 0: left, 1: right
    }
    fn reward_threshold(&self) -> f64 {
        0.9 // reaching the end in at most 10 steps
    }
    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        vec![[0.0, 1.0]; CELLS]
    }
    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        self.cell = self.rng.random_range(0..CELLS / 2);
        Ok(self.observe())
    }
    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        self.cell = if action == 1 {
            self.cell + 1
        } else {
            self.cell.saturating_sub(1)
        };
        let terminated = self.cell == CELLS - 1;
        Ok(Step {
            obs: self.observe(),
            reward: if terminated { 1.0 } else { -0.01 },
            terminated,
            truncated: false,
        })
    }
    fn state(&self) -> Vec<f64> {
        vec![self.cell as f64]
    }
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        self.cell = state.first().map_or(0, |&c| (c.max(0.0) as usize).min(CELLS - 1));
        Ok(self.observe())
    }
}

/// One frame: the corridor's cells, the goal green, the agent blue.
fn draw(cell: usize, canvas: &mut Canvas) {
    canvas.clear(canvas::WHITE);
    for i in 0..CELLS {
        let x = 10.0 + 40.0 * i as f64;
        let color = if i == CELLS - 1 {
            [120, 200, 120]
        } else {
            [220, 220, 220]
        };
        canvas.fill_rect(x, 10.0, x + 36.0, 46.0, color);
    }
    let x = 28.0 + 40.0 * cell as f64;
    canvas.fill_circle((x, 28.0), 14.0, [40, 90, 200]);
}

fn main() -> anyhow::Result<()> {
    // 1. Register the env: the constructor gets the run's seed; the time limit
    //    is a wrapper, as Gymnasium registers it with an id.
    envs::custom::register("corridor", |seed| {
        let corridor = Corridor {
            cell: 0,
            rng: StdRng::seed_from_u64(seed),
        };
        Box::new(TimeLimit::new(Box::new(corridor), 30))
    })
    .map_err(anyhow::Error::msg)?;

    // 2. A config: the shipped default (CartPole's DDQN) with our env and a short run.
    let overrides: Vec<String> = [
        "env=corridor",
        "algo=dqn",
        "total_timesteps=4000",
        "hidden=[32]",
        "learning_rate=1e-3",
        "epsilon_schedule=linear",
        "exploration_fraction=0.3",
        "solved_window=20",
        "eval_frequency=1000",
        "eval_max_steps=30",
        "solved_threshold=0.9",
        "tensorboard=false",
    ]
    .map(String::from)
    .to_vec();
    let cfg = config::load(None, &overrides)?;

    // 3. Train into a run folder: metrics.csv, rewards.png, checkpoints, eval.json.
    let folder = std::env::temp_dir().join("trainer-example-corridor");
    let run = RunDir::create(Some(&folder), &cfg, true)?;
    let outcome = train::train(&cfg, &run, Verbosity::Quiet, false)?;
    let summary = outcome.eval_summary(&run);
    println!(
        "trained {} steps, {} episodes; the final weights' greedy mean return {:.2} over {} fresh episodes",
        outcome.steps, outcome.episodes, summary.scores.mean, summary.scores.episodes
    );

    // 4. Evaluate the final weights ourselves and draw the episodes as a GIF.
    let (cfg, weights) = open_run(&run.root, Which::Latest)?;
    let net = load_network(&cfg, &weights)?;
    let mut corridor = envs::make(cfg.common.env, 42, cfg.pixel_settings())?;
    let mut canvas = Canvas::new(10 + 40 * CELLS, 56);
    let colors = [canvas::WHITE, [220, 220, 220], [120, 200, 120], [40, 90, 200]];
    let gif = folder.join("corridor.gif");
    let mut writer = GifWriter::create(&gif, canvas.width, canvas.height, &colors)?;
    let mut steps_to_goal = Vec::new();
    for _ in 0..5 {
        let mut obs = corridor.reset()?;
        for t in 1..=30 {
            draw(corridor.state()[0] as usize, &mut canvas);
            writer.add(&canvas, 20)?;
            let step = corridor.step(net.greedy_action(&obs))?;
            if step.done() {
                steps_to_goal.push(t);
                break;
            }
            obs = step.obs;
        }
    }
    writer.finish()?;
    println!(
        "greedy episodes from 5 starts reached the goal in {steps_to_goal:?} steps; frames in {}",
        gif.display()
    );
    anyhow::ensure!(steps_to_goal.len() == 5, "the agent did not learn to walk right");
    Ok(())
}
