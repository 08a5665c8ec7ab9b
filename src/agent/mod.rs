//! Agents: what learns from transitions. `dqn` holds DQN and Double DQN.

pub mod dqn;

pub use dqn::DqnAgent;
