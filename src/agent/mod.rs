//! Agents: what learns from transitions. `dqn` holds DQN and Double DQN,
//! `backprop` the gradient they step along (written out for an MLP,
//! autograd otherwise), `tabular` Q-learning and SARSA over a table.

pub mod backprop;
pub mod dqn;
pub mod tabular;

pub use dqn::DqnAgent;
