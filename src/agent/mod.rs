//! Agents: what learns from transitions. The maths are pure functions:
//! `td` (the TD target, the TD loss and its gradient, Polyak),
//! `distributional` (C51's projection and cross-entropy). `dqn` is the
//! agent that holds the networks and their optimiser and updates them
//! through one of two paths, chosen once: autograd, or `direct` (a plain
//! MLP on the CPU, its products on libtorch's BLAS through `blas`; `conv`
//! puts MinAtar's one conv layer in front of it).
//! `pqn` is PQN's learner (Q(λ) returns over rollouts, no replay, no
//! target network), through autograd. `tabular` holds Q-learning and SARSA.

pub mod blas;
pub mod conv;
pub mod direct;
pub mod distributional;
pub mod dqn;
pub mod norm_mlp;
pub mod pqn;
pub mod tabular;
pub mod td;

pub use dqn::DqnAgent;
