//! Which env a run uses, as a type: one list of names, Gymnasium's ids
//! accepted as aliases wherever a name is read (config files, `--set`,
//! `--env`), and the facts about an id (pixels or not, which env a pixel
//! view draws) answered in one place.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Every env trainer ships.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum EnvId {
    CartPole,
    MountainCar,
    Acrobot,
    /// bsuite's Catch (no Gymnasium id).
    Catch,
    CartPolePixels,
    MountainCarPixels,
    AcrobotPixels,
    CatchPixels,
}

impl EnvId {
    /// Every id, vector envs first, then their pixel views.
    pub const ALL: [EnvId; 8] = [
        EnvId::CartPole,
        EnvId::MountainCar,
        EnvId::Acrobot,
        EnvId::Catch,
        EnvId::CartPolePixels,
        EnvId::MountainCarPixels,
        EnvId::AcrobotPixels,
        EnvId::CatchPixels,
    ];

    /// The name trainer writes (`cartpole`, `cartpole-pixels`).
    pub fn name(self) -> &'static str {
        match self {
            EnvId::CartPole => "cartpole",
            EnvId::MountainCar => "mountaincar",
            EnvId::Acrobot => "acrobot",
            EnvId::Catch => "catch",
            EnvId::CartPolePixels => "cartpole-pixels",
            EnvId::MountainCarPixels => "mountaincar-pixels",
            EnvId::AcrobotPixels => "acrobot-pixels",
            EnvId::CatchPixels => "catch-pixels",
        }
    }

    /// Gymnasium's id of the env, accepted as an alias of [`EnvId::name`].
    pub fn gymnasium_id(self) -> Option<&'static str> {
        match self {
            EnvId::CartPole => Some("CartPole-v1"),
            EnvId::MountainCar => Some("MountainCar-v0"),
            EnvId::Acrobot => Some("Acrobot-v1"),
            _ => None,
        }
    }

    /// The discounted returns an episode can have at discount `gamma`
    /// (C51's default support): CartPole [0, 1/(1 − γ)] (+1 a step),
    /// MountainCar and Acrobot [−1/(1 − γ), 0] (−1 a step), Catch [−1, 1]
    /// (one reward, at the end). γ is capped at 0.999 so that γ = 1 stays finite.
    pub fn return_range(self, gamma: f64) -> (f64, f64) {
        let horizon = 1.0 / (1.0 - gamma.min(0.999));
        match self.base() {
            EnvId::CartPole => (0.0, horizon),
            EnvId::Catch => (-1.0, 1.0),
            _ => (-horizon, 0.0),
        }
    }

    /// Observed as stacked frames drawn by our rasteriser.
    pub fn is_pixels(self) -> bool {
        self.base() != self
    }

    /// The vector env whose state is drawn (itself for a vector env).
    pub fn base(self) -> EnvId {
        match self {
            EnvId::CartPolePixels => EnvId::CartPole,
            EnvId::MountainCarPixels => EnvId::MountainCar,
            EnvId::AcrobotPixels => EnvId::Acrobot,
            EnvId::CatchPixels => EnvId::Catch,
            vector => vector,
        }
    }

    /// Every name and alias, for messages: `cartpole (CartPole-v1), …`.
    pub fn allowed() -> String {
        EnvId::ALL
            .iter()
            .map(|id| match id.gymnasium_id() {
                Some(gym) => format!("{} ({gym})", id.name()),
                None => id.name().to_string(),
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An env name that is none of ours.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown env '{0}'; allowed: {allowed}", allowed = EnvId::allowed())]
pub struct UnknownEnv(pub String);

impl FromStr for EnvId {
    type Err = UnknownEnv;

    fn from_str(text: &str) -> Result<Self, UnknownEnv> {
        let text = text.trim();
        EnvId::ALL
            .into_iter()
            .find(|id| id.name() == text || id.gymnasium_id() == Some(text))
            .ok_or_else(|| UnknownEnv(text.to_string()))
    }
}

impl TryFrom<String> for EnvId {
    type Error = UnknownEnv;

    fn try_from(text: String) -> Result<Self, UnknownEnv> {
        text.parse()
    }
}

impl From<EnvId> for &'static str {
    fn from(id: EnvId) -> Self {
        id.name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_gymnasium_ids_parse_to_the_same_id() {
        for id in EnvId::ALL {
            assert_eq!(id.name().parse(), Ok(id));
            if let Some(gym) = id.gymnasium_id() {
                assert_eq!(gym.parse(), Ok(id));
            }
            assert_eq!(id.is_pixels(), id.name().ends_with("-pixels"));
            assert!(!id.base().is_pixels());
        }
        let err = "pong".parse::<EnvId>().err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some(
                "unknown env 'pong'; allowed: cartpole (CartPole-v1), mountaincar (MountainCar-v0), \
                 acrobot (Acrobot-v1), catch, cartpole-pixels, mountaincar-pixels, acrobot-pixels, catch-pixels"
            )
        );
    }

    #[test]
    fn serde_reads_aliases_and_writes_names() {
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct T {
            env: EnvId,
        }
        let t: T = toml::from_str("env = \"MountainCar-v0\"").expect("alias");
        assert_eq!(t.env, EnvId::MountainCar);
        assert_eq!(
            toml::to_string(&t).ok().as_deref(),
            Some("env = \"mountaincar\"\n")
        );
        let bad = toml::from_str::<T>("env = \"pong\"").err().map(|e| e.to_string());
        assert!(bad.unwrap_or_default().contains("unknown env 'pong'"));
    }
}
