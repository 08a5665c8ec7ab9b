//! trainer: DQN-family agents on Gymnasium-faithful environments, on libtorch.
//!
//! The split follows Stable-Baselines3: the policy network (`model`), the
//! replay buffer (`replay`), the algorithm's update (`agent`) and the loop
//! that ties them together (`train`), each a small module that reads top to
//! bottom. Environments (`env`) follow Gymnasium 1.x step for step and keep
//! `terminated` and `truncated` apart; `envs` holds one row of facts per
//! env and the factory; `eval` scores saved policies.
//!
//! # Your own environment
//!
//! Implement [`env::Env`], register it with [`envs::custom::register`], and
//! train it through [`config::load`] and [`train::train`]; the run folder,
//! evaluation and checkpoints work as for the shipped envs. Any Gymnasium
//! env also runs as `gym:<id>` through a Python child process ([`env::gym`]).
//! This is `examples/custom_env.rs` (`cargo run --release --example custom_env`):
//!
#![doc = concat!("```no_run\n", include_str!("../examples/custom_env.rs"), "```")]

pub mod agent;
pub mod checkpoint;
pub mod cli;
pub mod commands;
pub mod config;
pub mod env;
pub mod envs;
pub mod error;
pub mod eval;
pub mod files;
pub mod float_mode;
pub mod group;
pub mod interrupt;
pub mod lock;
pub mod memory;
pub mod metrics;
pub mod model;
pub mod optim;
pub mod pixels;
pub mod render;
pub mod replay;
pub mod run_dir;
pub mod schedule;
pub mod shaping;
pub mod stats;
pub mod sweep;
pub mod train;

pub use error::{Error, Result};
