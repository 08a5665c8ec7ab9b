//! One file per subcommand: each turns its parsed flags into library calls
//! and prints its report. `cli` holds the flags and dispatches here.

pub mod compare;
pub mod eval;
pub mod export;
pub mod rollout;
pub mod sweep;
pub mod train;
