//! Agents: what learns from transitions. `dqn` holds DQN and Double DQN,
//! `backprop` the MLP's gradient they step along.

pub mod backprop;
pub mod dqn;
pub mod tabular;

pub use dqn::DqnAgent;
