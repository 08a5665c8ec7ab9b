//! The one factory that builds every env a run names: its physics from
//! `env` (ours with Gymnasium's time limit, a Gymnasium env in its child
//! process, or a registered one), seen through the pixel view (`pixels`)
//! where the id is a pixel env or the Gymnasium env observes images. It
//! sits above both, so that neither imports the other's caller.

use crate::env::{self, Env, EnvError, EnvId, gym};
use crate::pixels::{PixelEnv, PixelSettings};

/// Builds env `id`, its resets seeded by `seed`; a pixel env draws its
/// state as `pixels` says. Fails only for a Gymnasium env whose child
/// process cannot start, or a name no one registered.
pub fn make(id: EnvId, seed: u64, pixels: PixelSettings) -> Result<Box<dyn Env>, EnvError> {
    let env = env::make_base(id, seed)?;
    Ok(match id {
        EnvId::Gym(name) => match gym::spec(name).and_then(|s| s.image_dims()) {
            Some(dims) => Box::new(PixelEnv::from_images(env, name, dims, pixels)),
            None => env,
        },
        _ if id.is_pixels() => Box::new(PixelEnv::new(env, id, pixels)),
        _ => env,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn make_builds_every_id_with_its_time_limit() {
        for id in EnvId::ALL {
            let env = make(id, 0, PixelSettings::default()).expect("ours always build");
            assert_eq!(env.name(), id.name());
            assert!(env.max_episode_steps().is_some(), "{id}");
        }
        let pixels = make(EnvId::AcrobotPixels, 0, PixelSettings::default()).expect("builds");
        assert_eq!(pixels.observation_dim(), 4 * 84 * 84);
        assert_eq!(pixels.max_episode_steps(), Some(125));
    }
}
