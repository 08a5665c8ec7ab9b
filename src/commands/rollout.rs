//! `trainer rollout`: step an env from a chosen or seeded start with given or
//! random actions and print every step as one JSON object. This is how a
//! person compares our dynamics with Gymnasium's by eye or by script.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::io::{Read, Write};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::env::Env;
use crate::envs;
use crate::envs::EnvId;
use crate::error::{Error, Result};
use crate::pixels::PixelSettings;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Policy {
    /// Uniformly random actions, seeded by --seed.
    Random,
}

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct RolloutArgs {
    /// Environment (cartpole, mountaincar, acrobot, catch, a MinAtar game such as minatar-breakout, or gym:<Gymnasium id>).
    #[arg(long, default_value = "cartpole")]
    pub env: EnvId,
    /// Start state instead of a seeded reset, comma-separated (cartpole: x,x_dot,theta,theta_dot; mountaincar: position,velocity; acrobot: theta1,theta2,theta1_dot,theta2_dot).
    #[arg(long, allow_hyphen_values = true, value_name = "X,X_DOT,...")]
    pub state: Option<String>,
    /// File of whitespace-separated action indices, or - for stdin; the rollout stops when they run out.
    #[arg(long, value_name = "FILE|-")]
    pub actions: Option<String>,
    /// Policy for the actions when --actions is not given.
    #[arg(long, value_enum, default_value = "random")]
    pub policy: Policy,
    /// Seed for the reset and the random policy.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stop after this many steps even if the episode goes on.
    #[arg(long)]
    pub max_steps: Option<usize>,
}

/// One printed line.
#[derive(Debug, Serialize)]
pub struct StepRecord<'a> {
    /// Steps taken so far, this one included (1 for the first step).
    pub t: usize,
    pub obs: &'a [f32],
    pub action: usize,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

/// Where the actions come from.
pub enum Actions {
    /// Uniformly random, from a generator seeded with the rollout's seed.
    Random,
    /// Exactly these, in order; the rollout stops when they run out.
    Scripted(Vec<usize>),
}

/// `trainer rollout`: parses the state and actions, then prints one JSON line per step.
pub fn run(args: RolloutArgs) -> anyhow::Result<()> {
    let state = args.state.as_deref().map(parse_state).transpose()?;
    let actions = match args.actions.as_deref() {
        None => match args.policy {
            Policy::Random => Actions::Random,
        },
        Some(source) => {
            let text = read_source(source)?;
            let n_actions = envs::make(args.env, args.seed, PixelSettings::default())?.n_actions();
            Actions::Scripted(parse_actions(source, &text, n_actions)?)
        }
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    rollout(
        args.env,
        state.as_deref(),
        actions,
        args.seed,
        args.max_steps,
        &mut out,
    )?;
    Ok(())
}

fn read_source(source: &str) -> Result<String> {
    let mut text = String::new();
    if source == "-" {
        std::io::stdin()
            .read_to_string(&mut text)
            .map_err(|e| Error::io("stdin", e))?;
    } else {
        text = std::fs::read_to_string(source).map_err(|e| Error::io(source, e))?;
    }
    Ok(text)
}

/// Parses `x,x_dot,...` into numbers.
pub fn parse_state(text: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|part| {
            part.trim()
                .parse::<f64>()
                .map_err(|_| Error::Input(format!("--state '{text}': '{}' is not a number", part.trim())))
        })
        .collect()
}

/// Parses whitespace-separated action indices, each below `n_actions`.
pub fn parse_actions(source: &str, text: &str, n_actions: usize) -> Result<Vec<usize>> {
    text.split_whitespace()
        .enumerate()
        .map(|(i, word)| match word.parse::<usize>() {
            Ok(a) if a < n_actions => Ok(a),
            _ => Err(Error::Input(format!(
                "--actions {source}: action '{word}' (number {}) is not one of 0..={}",
                i + 1,
                n_actions - 1
            ))),
        })
        .collect()
}

/// Runs one episode (or up to `max_steps`, or until scripted actions run out)
/// and writes a JSON line per step to `out`.
pub fn rollout(
    env_id: EnvId,
    state: Option<&[f64]>,
    actions: Actions,
    seed: u64,
    max_steps: Option<usize>,
    out: &mut dyn Write,
) -> Result<usize> {
    let mut env: Box<dyn Env> = envs::make(env_id, seed, PixelSettings::default())?;
    match state {
        Some(s) => env.set_state(s)?,
        None => env.reset()?,
    };
    let mut rng = StdRng::seed_from_u64(seed);
    let limit = max_steps.unwrap_or(usize::MAX);
    let mut t = 0;
    while t < limit {
        let action = match &actions {
            Actions::Random => rng.random_range(0..env.n_actions()),
            Actions::Scripted(list) => match list.get(t) {
                Some(&a) => a,
                None => break,
            },
        };
        let step = env.step(action)?;
        t += 1;
        let record = StepRecord {
            t,
            obs: &step.obs,
            action,
            reward: step.reward,
            terminated: step.terminated,
            truncated: step.truncated,
        };
        let line = serde_json::to_string(&record).map_err(|e| Error::Input(e.to_string()))?;
        writeln!(out, "{line}").map_err(|e| Error::io("stdout", e))?;
        if step.done() {
            break;
        }
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_states_and_names_the_bad_part() {
        assert_eq!(
            parse_state("0.1, -2,3e-1,0").ok(),
            Some(vec![0.1, -2.0, 0.3, 0.0])
        );
        let err = parse_state("0.1,abc,0,0").err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("--state '0.1,abc,0,0': 'abc' is not a number")
        );
    }

    #[test]
    fn parses_actions_and_names_the_bad_index() {
        assert_eq!(parse_actions("-", "0 1\n1\t0", 2).ok(), Some(vec![0, 1, 1, 0]));
        let err = parse_actions("a.txt", "0 1 2", 2).err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("--actions a.txt: action '2' (number 3) is not one of 0..=1")
        );
        assert!(parse_actions("-", "0 -1", 2).is_err());
    }

    #[test]
    fn scripted_rollout_prints_one_line_per_step_and_stops_when_actions_run_out() {
        let mut out = Vec::new();
        let n = rollout(
            EnvId::CartPole,
            Some(&[0.0; 4]),
            Actions::Scripted(vec![0, 1, 0]),
            0,
            None,
            &mut out,
        );
        assert_eq!(n.ok(), Some(3));
        let text = String::from_utf8(out).unwrap_or_default();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[0]["t"], 1);
        assert_eq!(lines[1]["action"], 1);
        assert_eq!(lines[2]["terminated"], false);
    }

    #[test]
    fn random_rollout_ends_with_the_episode_and_is_seeded() {
        let go = |seed| {
            let mut out = Vec::new();
            rollout(EnvId::CartPole, None, Actions::Random, seed, None, &mut out).ok();
            String::from_utf8(out).unwrap_or_default()
        };
        let a = go(3);
        assert_eq!(a, go(3));
        let last: serde_json::Value = a
            .lines()
            .last()
            .and_then(|l| serde_json::from_str(l).ok())
            .unwrap_or_default();
        assert_eq!(last["terminated"], true);
    }
}
