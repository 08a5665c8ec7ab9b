//! Which env a run uses, as a type: one list of names, Gymnasium's ids
//! accepted as aliases wherever a name is read (config files, `--set`,
//! `--env`), and the facts about an id (pixels or not, which env a pixel
//! view draws) answered in one place.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Every env trainer ships.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(into = "&'static str")]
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
    /// A Gymnasium env stepped in a Python child process; holds trainer's
    /// name for it, `gym:<Gymnasium id>` ([`super::gym`]).
    Gym(&'static str),
    /// An env a library user registered ([`super::custom::register`]); holds its name.
    Custom(&'static str),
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
            EnvId::Gym(name) | EnvId::Custom(name) => name,
        }
    }

    /// The name as a folder name: `gym:ALE/Pong-v5` → `gym-ALE-Pong-v5`.
    pub fn file_name(self) -> String {
        self.name().replace([':', '/', '\\'], "-")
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
    /// (C51's default support), where each agent step sums `repeat` env
    /// steps' rewards (a pixel env's unclipped `action_repeat`, else 1):
    /// CartPole [0, repeat/(1 − γ)] (+1 an env step), MountainCar and
    /// Acrobot [−repeat/(1 − γ), 0] (−1 an env step), Catch [−1, 1] (one
    /// reward, at the end). γ is capped at 0.999 so that γ = 1 stays
    /// finite. None for envs trainer does not know (Gymnasium's, a user's).
    pub fn return_range(self, gamma: f64, repeat: usize) -> Option<(f64, f64)> {
        let horizon = repeat.max(1) as f64 / (1.0 - gamma.min(0.999));
        match self.base() {
            EnvId::CartPole => Some((0.0, horizon)),
            EnvId::Catch => Some((-1.0, 1.0)),
            EnvId::MountainCar | EnvId::Acrobot => Some((-horizon, 0.0)),
            _ => None,
        }
    }

    /// Observed as stacked greyscale frames: drawn by our rasteriser, or a
    /// Gymnasium env's image observations.
    pub fn is_pixels(self) -> bool {
        match self {
            EnvId::Gym(name) => super::gym::spec(name).is_some_and(|s| s.is_image()),
            EnvId::Custom(_) => false,
            _ => self.base() != self,
        }
    }

    /// Lives outside this crate's list: a Gymnasium env or a user's.
    pub fn is_external(self) -> bool {
        matches!(self, EnvId::Gym(_) | EnvId::Custom(_))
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

    /// Every name and alias, for messages: `cartpole (CartPole-v1), …`,
    /// then any registered names and the Gymnasium form.
    pub fn allowed() -> String {
        let mut names: Vec<String> = EnvId::ALL
            .iter()
            .map(|id| match id.gymnasium_id() {
                Some(gym) => format!("{} ({gym})", id.name()),
                None => id.name().to_string(),
            })
            .collect();
        names.extend(super::custom::names().into_iter().map(String::from));
        names.push("gym:<Gymnasium id>".into());
        names.join(", ")
    }
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An env name that is none of ours, or a Gymnasium env that cannot run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UnknownEnv {
    #[error("unknown env '{0}'; allowed: {allowed}", allowed = EnvId::allowed())]
    Name(String),
    #[error("env '{name}' cannot run: {why}")]
    Gym { name: String, why: String },
}

impl FromStr for EnvId {
    type Err = UnknownEnv;

    /// A name or alias of ours, a registered name, or `gym:<id>` (which
    /// starts the Gymnasium env once to learn its spaces).
    fn from_str(text: &str) -> Result<Self, UnknownEnv> {
        let text = text.trim();
        if let Some(gym_id) = text.strip_prefix("gym:") {
            return super::gym::probe(gym_id)
                .map(EnvId::Gym)
                .map_err(|why| UnknownEnv::Gym {
                    name: text.to_string(),
                    why: why.to_string(),
                });
        }
        if let Some(name) = super::custom::find(text) {
            return Ok(EnvId::Custom(name));
        }
        EnvId::ALL
            .into_iter()
            .find(|id| id.name() == text || id.gymnasium_id() == Some(text))
            .ok_or_else(|| UnknownEnv::Name(text.to_string()))
    }
}

impl TryFrom<String> for EnvId {
    type Error = UnknownEnv;

    fn try_from(text: String) -> Result<Self, UnknownEnv> {
        text.parse()
    }
}

/// Read from its name, as [`FromStr`] does (serde's derive cannot, for the
/// `&'static str` the external ids hold).
impl<'de> Deserialize<'de> for EnvId {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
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
        let err = "pong"
            .parse::<EnvId>()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        // Names other tests register in this process may stand between the two.
        assert!(
            err.starts_with(
                "unknown env 'pong'; allowed: cartpole (CartPole-v1), mountaincar (MountainCar-v0), \
                 acrobot (Acrobot-v1), catch, cartpole-pixels, mountaincar-pixels, acrobot-pixels, catch-pixels, "
            ),
            "{err}"
        );
        assert!(err.ends_with(", gym:<Gymnasium id>"), "{err}");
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
