//! The envs a run can name and the one factory that builds them: ours from
//! their rows (`table`: physics with Gymnasium's time limit, seen through
//! the pixel view where the id asks for it), a MinAtar game under its time
//! limit, a Gymnasium env in its child
//! process (through the pixel view where it observes images), or one a
//! library user registered (`custom`). It sits above `env`, `pixels` and
//! `render`, so that none of them imports another's caller.

pub mod custom;
pub mod id;
pub mod table;

pub use id::{EnvId, UnknownEnv};
pub use table::{Builtin, ROWS, Row};

use crate::env::minatar::{self, MinAtar};
use crate::env::{Env, EnvError, TimeLimit, gym};
use crate::pixels::{PixelEnv, PixelSettings};

/// Builds env `id`, its resets seeded by `seed`; a pixel env draws its
/// state as `pixels` says. Fails only for a Gymnasium env whose child
/// process cannot start, or a name no one registered.
pub fn make(id: EnvId, seed: u64, pixels: PixelSettings) -> Result<Box<dyn Env>, EnvError> {
    match id {
        EnvId::Ours { env, pixels: view } => {
            let row = env.row();
            let physics: Box<dyn Env> = Box::new(TimeLimit::new((row.physics)(seed), row.max_episode_steps));
            Ok(match view {
                true => Box::new(PixelEnv::new(physics, row.pixels_name, row.scene, pixels)),
                false => physics,
            })
        }
        EnvId::MinAtar { game, minimal } => Ok(Box::new(TimeLimit::new(
            Box::new(MinAtar::new(game, minimal, seed)),
            minatar::MAX_EPISODE_STEPS,
        ))),
        EnvId::Gym(name) => {
            let env = gym::GymEnv::new(name, seed)?;
            Ok(match env.spec().image_dims() {
                Some(dims) => Box::new(PixelEnv::from_images(Box::new(env), name, dims, pixels)),
                None => Box::new(env),
            })
        }
        EnvId::Custom(name) => custom::make(name, seed).ok_or_else(|| EnvError::Failed {
            env: name.to_string(),
            why: "no such env is registered in this program".into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn make_builds_every_id_with_its_time_limit() {
        for id in EnvId::all() {
            let env = make(id, 0, PixelSettings::default()).expect("ours always build");
            assert_eq!(env.name(), id.name());
            assert!(env.max_episode_steps().is_some(), "{id}");
        }
        let pixels = make(EnvId::AcrobotPixels, 0, PixelSettings::default()).expect("builds");
        assert_eq!(pixels.observation_dim(), 4 * 84 * 84);
        assert_eq!(pixels.max_episode_steps(), Some(125));
    }
}
