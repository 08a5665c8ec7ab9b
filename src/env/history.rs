//! The resets and actions an env was given, kept so that a fresh copy made
//! from the same seed can be brought to the same point by giving it the
//! same ones again (an exact resume, `train::history`). Deterministic envs
//! (ours, and Gymnasium's once seeded) end up in the same state.

use super::{Env, EnvError};

/// An action, or [`RESET`].
pub type Event = i16;
/// An episode's reset.
pub const RESET: Event = -1;
/// The most actions an env may have for its actions to be kept (`i16`).
pub const MAX_ACTIONS: usize = i16::MAX as usize;

/// An action as an event (the caller has checked it is below [`MAX_ACTIONS`]).
pub fn action(a: usize) -> Event {
    a.min(MAX_ACTIONS) as Event
}

/// Gives `env` the `events` in order: resets and steps.
pub fn replay(env: &mut dyn Env, events: &[Event]) -> Result<(), EnvError> {
    for &e in events {
        if e == RESET {
            env.reset()?;
        } else {
            env.step(e as usize)?;
        }
    }
    Ok(())
}
