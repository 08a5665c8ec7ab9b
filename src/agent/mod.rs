//! Agents: what learns from transitions. `dqn` holds DQN, Double DQN and
//! their extensions, `backprop` the gradient they step along (written out
//! for an MLP, autograd otherwise), `distributional` C51's target and loss,
//! `tabular` Q-learning and SARSA over a table.

pub mod backprop;
pub mod distributional;
pub mod dqn;
pub mod tabular;

pub use dqn::DqnAgent;
