//! Envs a library user brings: [`register`] a name and a constructor, and
//! the name works wherever an env name is read (a config's `env`, `--set
//! env=…`, a run folder's `config.toml` in the same program), so training,
//! evaluation, checkpoints and TensorBoard treat it as one of ours.
//! `examples/custom_env.rs` shows the whole path.
//!
//! The constructor gets the run's seed and returns the env as it should be
//! trained, with its time limit if it has one (wrap it in
//! [`TimeLimit`](crate::env::TimeLimit) as Gymnasium registers a limit with an id).

use std::sync::{Arc, Mutex, OnceLock};

use super::EnvId;
use crate::env::{Env, EnvError};

/// Builds an env from a seed; called once per training run and per evaluation.
pub type Constructor = Arc<dyn Fn(u64) -> Box<dyn Env> + Send + Sync>;

fn registry() -> &'static Mutex<Vec<(&'static str, Constructor)>> {
    static REGISTRY: OnceLock<Mutex<Vec<(&'static str, Constructor)>>> = OnceLock::new();
    REGISTRY.get_or_init(Default::default)
}

/// Makes `name` an env id built by `make`. Names are lower-case letters,
/// digits, `-` and `_`, and may not be one of ours; registering a name again
/// replaces its constructor.
pub fn register(
    name: &str,
    make: impl Fn(u64) -> Box<dyn Env> + Send + Sync + 'static,
) -> Result<EnvId, EnvError> {
    let well_formed = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-' || c == '_');
    if !well_formed {
        return Err(EnvError::BadName {
            name: name.to_string(),
            why: "must be lower-case letters, digits, '-' and '_'",
        });
    }
    if EnvId::all()
        .iter()
        .any(|id| id.name() == name || id.gymnasium_id() == Some(name))
    {
        return Err(EnvError::BadName {
            name: name.to_string(),
            why: "is one of trainer's own envs",
        });
    }
    let mut envs = registry().lock().map_err(|_| EnvError::BadName {
        name: name.to_string(),
        why: "cannot be registered: the env registry was poisoned",
    })?;
    let make: Constructor = Arc::new(make);
    if let Some(entry) = envs.iter_mut().find(|(n, _)| *n == name) {
        entry.1 = make;
        return Ok(EnvId::Custom(entry.0));
    }
    let name: &'static str = Box::leak(name.to_string().into_boxed_str());
    envs.push((name, make));
    Ok(EnvId::Custom(name))
}

/// The registered name equal to `name`.
pub(crate) fn find(name: &str) -> Option<&'static str> {
    let envs = registry().lock().ok()?;
    envs.iter().find(|(n, _)| *n == name).map(|(n, _)| *n)
}

/// Every registered name, for messages.
pub(crate) fn names() -> Vec<&'static str> {
    registry()
        .lock()
        .map(|envs| envs.iter().map(|(n, _)| *n).collect())
        .unwrap_or_default()
}

/// Builds the registered env `name` for `seed`.
pub(crate) fn make(name: &str, seed: u64) -> Option<Box<dyn Env>> {
    let make = {
        let envs = registry().lock().ok()?;
        envs.iter()
            .find(|(n, _)| *n == name)
            .map(|(_, m)| Arc::clone(m))?
    };
    Some(make(seed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::CartPole;

    #[test]
    fn a_registered_name_parses_and_builds_its_env() {
        let id = register("test-cartpole-copy", |seed| Box::new(CartPole::new(seed))).expect("register");
        assert_eq!("test-cartpole-copy".parse::<EnvId>(), Ok(id));
        let env = crate::envs::make(id, 0, Default::default()).expect("make");
        assert_eq!(env.observation_dim(), 4);
        assert!(!id.is_pixels());
        assert_eq!(
            register("cartpole", |seed| Box::new(CartPole::new(seed)))
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("env name 'cartpole' is one of trainer's own envs")
        );
        assert!(register("Bad Name", |seed| Box::new(CartPole::new(seed))).is_err());
    }
}
