//! Agents: what learns from transitions. `dqn` holds DQN and Double DQN.

pub mod dqn;
pub mod tabular;

pub use dqn::DqnAgent;
