//! Agents: what learns from transitions. `dqn` holds DQN, Double DQN and
//! their extensions, `backprop` the gradient they step along (written out
//! for an MLP, autograd otherwise), `distributional` C51's target and loss,
//! `rows` the per-row arithmetic of an MLP's update on the CPU, `direct`
//! that update with its products as direct calls to libtorch's BLAS
//! (`blas`) and bias gradients summed in libtorch's order (`sums`), `tabular`
//! Q-learning and SARSA over a table.

pub mod backprop;
pub mod blas;
pub mod direct;
pub mod distributional;
pub mod dqn;
pub mod rows;
pub mod sums;
pub mod tabular;

pub use dqn::DqnAgent;
