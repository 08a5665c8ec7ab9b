//! Which env a run uses, as a type: one of ours (a row of `envs::table`,
//! its state or its pixel view), a Gymnasium env, or a user's. Names and
//! Gymnasium's ids are read wherever a name is (config files, `--set`,
//! `--env`); the facts about an id come from its row. Parsing has no side
//! effects: a `gym:` id is checked for its form only, and its child process
//! starts when its spaces are first needed (`env::gym::spec`).

use std::collections::HashSet;
use std::fmt;
use std::str::FromStr;
use std::sync::{Mutex, OnceLock};

use serde::{Deserialize, Serialize};

use super::custom;
use super::table::{Builtin, ROWS, Returns, Row};
use crate::env::gym;
use crate::env::minatar::{self, Game};
use crate::render::Scene;

/// An env a run can name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(into = "&'static str")]
pub enum EnvId {
    /// One of ours: its physics observed as its state, or as stacked frames
    /// its scene draws (`pixels`).
    Ours { env: Builtin, pixels: bool },
    /// A MinAtar game (`env::minatar`), with the minimal action set or all six.
    MinAtar { game: Game, minimal: bool },
    /// A Gymnasium env stepped in a Python child process; holds trainer's
    /// name for it, `gym:<Gymnasium id>` ([`gym`]).
    Gym(&'static str),
    /// An env a library user registered ([`custom::register`]); holds its name.
    Custom(&'static str),
}

#[allow(non_upper_case_globals)]
impl EnvId {
    pub const CartPole: EnvId = EnvId::ours(Builtin::CartPole);
    pub const MountainCar: EnvId = EnvId::ours(Builtin::MountainCar);
    pub const Acrobot: EnvId = EnvId::ours(Builtin::Acrobot);
    pub const Catch: EnvId = EnvId::ours(Builtin::Catch);
    pub const CartPolePixels: EnvId = EnvId::ours(Builtin::CartPole).pixel_view();
    pub const MountainCarPixels: EnvId = EnvId::ours(Builtin::MountainCar).pixel_view();
    pub const AcrobotPixels: EnvId = EnvId::ours(Builtin::Acrobot).pixel_view();
    pub const CatchPixels: EnvId = EnvId::ours(Builtin::Catch).pixel_view();

    const fn ours(env: Builtin) -> EnvId {
        EnvId::Ours { env, pixels: false }
    }

    const fn pixel_view(self) -> EnvId {
        match self {
            EnvId::Ours { env, .. } => EnvId::Ours { env, pixels: true },
            other => other,
        }
    }

    /// Every id of ours: vector envs, their pixel views, then the MinAtar
    /// games (minimal action sets, then all six actions).
    pub fn all() -> Vec<EnvId> {
        let vector = ROWS.iter().map(|r| EnvId::ours(r.env));
        let minatar = [true, false]
            .into_iter()
            .flat_map(|minimal| Game::ALL.map(|game| EnvId::MinAtar { game, minimal }));
        vector
            .clone()
            .chain(vector.map(EnvId::pixel_view))
            .chain(minatar)
            .collect()
    }

    /// The row of an env of ours (a pixel view's is its env's; MinAtar's
    /// games keep their facts in `env::minatar`).
    pub fn row(self) -> Option<&'static Row> {
        match self {
            EnvId::Ours { env, .. } => Some(env.row()),
            EnvId::MinAtar { .. } | EnvId::Gym(_) | EnvId::Custom(_) => None,
        }
    }

    /// The name trainer writes (`cartpole`, `cartpole-pixels`, `minatar-breakout`).
    pub fn name(self) -> &'static str {
        match self {
            EnvId::Ours { env, pixels: false } => env.row().name,
            EnvId::Ours { env, pixels: true } => env.row().pixels_name,
            EnvId::MinAtar { game, minimal } => game.name(minimal),
            EnvId::Gym(name) | EnvId::Custom(name) => name,
        }
    }

    /// A MinAtar game's planes (channels, rows, columns), the input of its
    /// conv net, natively or through the bridge (`gym:MinAtar/…`, which
    /// starts its child to ask); None for other envs.
    pub fn planes(self) -> Option<(usize, usize, usize)> {
        match self {
            EnvId::MinAtar { game, .. } => Some((game.channels(), minatar::GRID, minatar::GRID)),
            EnvId::Gym(name) => gym::spec(name).ok()?.planes(),
            _ => None,
        }
    }

    /// The name as a folder name: `gym:ALE/Pong-v5` → `gym-ALE-Pong-v5`.
    pub fn file_name(self) -> String {
        self.name().replace([':', '/', '\\'], "-")
    }

    /// Gymnasium's id of the env, accepted as an alias of [`EnvId::name`].
    pub fn gymnasium_id(self) -> Option<&'static str> {
        match self {
            EnvId::Ours { env, pixels: false } => env.row().gymnasium_id,
            EnvId::MinAtar { game, minimal } => Some(game.gymnasium_id(minimal)),
            _ => None,
        }
    }

    /// The discounted returns an episode can have at discount `gamma`
    /// (C51's default support), where each agent step sums `repeat` env
    /// steps' rewards (a pixel env's unclipped `action_repeat`, else 1):
    /// [0, repeat/(1 − γ)] for +1 an env step, [−repeat/(1 − γ), 0] for −1,
    /// [−1, 1] for one reward at the end. γ is capped at 0.999 so that
    /// γ = 1 stays finite. None for envs trainer does not know (Gymnasium's,
    /// a user's).
    pub fn return_range(self, gamma: f64, repeat: usize) -> Option<(f64, f64)> {
        let horizon = repeat.max(1) as f64 / (1.0 - gamma.min(0.999));
        Some(match self.row()?.returns {
            Returns::PlusOneAStep => (0.0, horizon),
            Returns::MinusOneAStep => (-horizon, 0.0),
            Returns::OneAtTheEnd => (-1.0, 1.0),
        })
    }

    /// The lowest undiscounted return an episode can have: 0 for +1 a
    /// step, minus the time limit for −1 a step, −1 for one reward at the
    /// end, 0 for a MinAtar game (its rewards are never negative). None for
    /// envs trainer does not know.
    pub fn worst_return(self) -> Option<f64> {
        if let EnvId::MinAtar { .. } = self {
            return Some(0.0);
        }
        let row = self.row()?;
        Some(match row.returns {
            Returns::PlusOneAStep => 0.0,
            Returns::MinusOneAStep => -(row.max_episode_steps as f64),
            Returns::OneAtTheEnd => -1.0,
        })
    }

    /// How the env is drawn (a pixel view as the env it observes); None
    /// for envs trainer does not draw (Gymnasium's, a user's).
    pub fn scene(self) -> Option<Scene> {
        match self {
            EnvId::MinAtar { game, .. } => Some(crate::render::minatar::scene(game)),
            _ => self.row().map(|r| r.scene),
        }
    }

    /// Observed as stacked greyscale frames: drawn by our rasteriser, or a
    /// Gymnasium env's image observations (which asks the env for its
    /// spaces the first time; an env that cannot start is not pixels here,
    /// and says why when it is built).
    pub fn is_pixels(self) -> bool {
        match self {
            EnvId::Ours { pixels, .. } => pixels,
            EnvId::Gym(name) => gym::spec(name).is_ok_and(|s| s.is_image()),
            EnvId::MinAtar { .. } | EnvId::Custom(_) => false,
        }
    }

    /// Lives outside this crate's list: a Gymnasium env or a user's.
    pub fn is_external(self) -> bool {
        matches!(self, EnvId::Gym(_) | EnvId::Custom(_))
    }

    /// The vector env whose state is drawn (itself for a vector env).
    pub fn base(self) -> EnvId {
        match self {
            EnvId::Ours { env, .. } => EnvId::ours(env),
            other => other,
        }
    }

    /// Every name and alias, for messages: `cartpole (CartPole-v1), …`,
    /// then any registered names and the Gymnasium form.
    pub fn allowed() -> String {
        let mut names: Vec<String> = EnvId::all()
            .into_iter()
            .map(|id| match id.gymnasium_id() {
                Some(gym) => format!("{} ({gym})", id.name()),
                None => id.name().to_string(),
            })
            .collect();
        names.extend(custom::names().into_iter().map(String::from));
        names.push("gym:<Gymnasium id>".into());
        names.join(", ")
    }
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An env name that is none of ours.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UnknownEnv {
    #[error("unknown env '{0}'; allowed: {allowed}", allowed = EnvId::allowed())]
    Name(String),
    #[error("env '{0}' is not a Gymnasium id such as gym:LunarLander-v3 or gym:ALE/Pong-v5")]
    Gym(String),
}

/// `gym:<id>` as one `&'static str` per id, however often it is read.
fn interned(name: String) -> &'static str {
    static NAMES: OnceLock<Mutex<HashSet<&'static str>>> = OnceLock::new();
    let mut names = NAMES
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    if let Some(&known) = names.get(name.as_str()) {
        return known;
    }
    let leaked: &'static str = Box::leak(name.into_boxed_str());
    names.insert(leaked);
    leaked
}

impl FromStr for EnvId {
    type Err = UnknownEnv;

    /// A name or alias of ours, a registered name, or `gym:<id>` (checked
    /// for its form only).
    fn from_str(text: &str) -> Result<Self, UnknownEnv> {
        let text = text.trim();
        if let Some(gym_id) = text.strip_prefix("gym:") {
            if gym_id.is_empty() || gym_id.chars().any(|c| c.is_whitespace() || c.is_control()) {
                return Err(UnknownEnv::Gym(text.to_string()));
            }
            return Ok(EnvId::Gym(interned(gym::name_of(gym_id))));
        }
        if let Some(name) = custom::find(text) {
            return Ok(EnvId::Custom(name));
        }
        EnvId::all()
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
        for id in EnvId::all() {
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
    fn a_gymnasium_id_parses_without_starting_anything() {
        let id: EnvId = "gym:NoSuchEnv-v9".parse().expect("parses");
        assert_eq!(id.name(), "gym:NoSuchEnv-v9");
        assert_eq!("gym:NoSuchEnv-v9".parse::<EnvId>().ok(), Some(id), "one name");
        let bad = "gym:two words".parse::<EnvId>().err().map(|e| e.to_string());
        assert!(bad.unwrap_or_default().contains("gym:LunarLander-v3"));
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
