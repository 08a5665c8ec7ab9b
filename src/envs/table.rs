//! Everything trainer knows about each env it ships, one row an env: its
//! names, its physics and time limit, the returns an episode can have, how
//! it is drawn, its shaping potentials and the configs a run starts from.
//! A new built-in env is a physics file (`env/`), a scene file
//! (`render/`), a [`Builtin`] variant with its row here, and its TOMLs.

use crate::env::{Acrobot, CartPole, Catch, Env, MountainCar, acrobot, cartpole, catch, mountain_car};
use crate::render::{self, Scene};
use crate::shaping::Potential;

/// The envs trainer ships; each indexes its [`Row`] in [`ROWS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Builtin {
    CartPole,
    MountainCar,
    Acrobot,
    Catch,
}

/// The rewards an episode collects, for C51's default support.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Returns {
    /// +1 an env step (CartPole).
    PlusOneAStep,
    /// −1 an env step (MountainCar, Acrobot).
    MinusOneAStep,
    /// One reward, −1 or +1, at the end (Catch).
    OneAtTheEnd,
}

/// Whether a table over binned observations can learn the env.
#[derive(Debug, Clone, Copy)]
pub enum Table {
    /// Yes, from this shipped config.
    Config(&'static str),
    /// No, for this reason (said after the algo's name).
    Refused(&'static str),
}

/// Φ of an internal state, before scaling.
pub type PotentialFn = fn(&[f64]) -> f64;

/// One env's facts.
pub struct Row {
    pub env: Builtin,
    /// The name trainer reads and writes (`cartpole`).
    pub name: &'static str,
    /// Its pixel view's name (`cartpole-pixels`).
    pub pixels_name: &'static str,
    /// Gymnasium's id, accepted as an alias of `name`.
    pub gymnasium_id: Option<&'static str>,
    /// The physics, its resets seeded, without the time limit.
    pub physics: fn(u64) -> Box<dyn Env>,
    /// Gymnasium's time limit (bsuite's episode length for Catch).
    pub max_episode_steps: usize,
    pub returns: Returns,
    pub scene: Scene,
    /// The shaping potentials this env defines on its internal state
    /// (`none` is always allowed).
    pub potentials: &'static [(Potential, PotentialFn)],
    /// The shipped configs `trainer train` starts from with a network, on
    /// the state and on pixels.
    pub network_config: &'static str,
    pub pixels_config: &'static str,
    pub table: Table,
}

/// One row a built-in env, in [`Builtin`]'s order.
pub const ROWS: [Row; 4] = [
    Row {
        env: Builtin::CartPole,
        name: "cartpole",
        pixels_name: "cartpole-pixels",
        gymnasium_id: Some("CartPole-v1"),
        physics: |seed| Box::new(CartPole::new(seed)),
        max_episode_steps: cartpole::MAX_EPISODE_STEPS,
        returns: Returns::PlusOneAStep,
        scene: render::cartpole::SCENE,
        potentials: &[(Potential::Angle, cartpole::angle_potential)],
        network_config: include_str!("../../configs/cartpole_ddqn.toml"),
        pixels_config: include_str!("../../configs/cartpole_pixels_ddqn.toml"),
        table: Table::Config(include_str!("../../configs/cartpole_qlearning.toml")),
    },
    Row {
        env: Builtin::MountainCar,
        name: "mountaincar",
        pixels_name: "mountaincar-pixels",
        gymnasium_id: Some("MountainCar-v0"),
        physics: |seed| Box::new(MountainCar::new(seed)),
        max_episode_steps: mountain_car::MAX_EPISODE_STEPS,
        returns: Returns::MinusOneAStep,
        scene: render::mountain_car::SCENE,
        potentials: &[
            (Potential::Height, mountain_car::height_potential),
            (Potential::Energy, mountain_car::energy_potential),
        ],
        network_config: include_str!("../../configs/mountaincar_dqn.toml"),
        pixels_config: include_str!("../../configs/mountaincar_pixels_ddqn.toml"),
        table: Table::Config(include_str!("../../configs/mountaincar_qlearning.toml")),
    },
    Row {
        env: Builtin::Acrobot,
        name: "acrobot",
        pixels_name: "acrobot-pixels",
        gymnasium_id: Some("Acrobot-v1"),
        physics: |seed| Box::new(Acrobot::new(seed)),
        max_episode_steps: acrobot::MAX_EPISODE_STEPS,
        returns: Returns::MinusOneAStep,
        scene: render::acrobot::SCENE,
        potentials: &[(Potential::Angle, acrobot::angle_potential)],
        network_config: include_str!("../../configs/acrobot_ddqn.toml"),
        pixels_config: include_str!("../../configs/acrobot_pixels_ddqn.toml"),
        table: Table::Config(include_str!("../../configs/acrobot_qlearning.toml")),
    },
    Row {
        env: Builtin::Catch,
        name: "catch",
        pixels_name: "catch-pixels",
        gymnasium_id: None,
        physics: |seed| Box::new(Catch::new(seed)),
        max_episode_steps: catch::MAX_EPISODE_STEPS,
        returns: Returns::OneAtTheEnd,
        scene: render::catch::SCENE,
        potentials: &[],
        network_config: include_str!("../../configs/catch_ddqn.toml"),
        pixels_config: include_str!("../../configs/catch_pixels_ddqn.toml"),
        table: Table::Refused("keeps a table over binned values; catch observes a 50-cell board"),
    },
];

impl Builtin {
    /// This env's row.
    pub fn row(self) -> &'static Row {
        &ROWS[self as usize]
    }
}

impl Row {
    /// Φ of `potential` on this env, if the env defines it.
    pub fn potential(&self, potential: Potential) -> Option<PotentialFn> {
        match potential {
            Potential::None => Some(crate::shaping::no_potential),
            _ => self
                .potentials
                .iter()
                .find(|(p, _)| *p == potential)
                .map(|&(_, phi)| phi),
        }
    }

    /// The potentials a config may name for this env.
    pub fn allowed_potentials(&self) -> Vec<Potential> {
        std::iter::once(Potential::None)
            .chain(self.potentials.iter().map(|&(p, _)| p))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_row_sits_at_its_envs_index_with_names_of_its_own() {
        for (i, row) in ROWS.iter().enumerate() {
            assert_eq!(row.env as usize, i, "{}", row.name);
            assert_eq!(row.pixels_name, format!("{}-pixels", row.name));
            let env = (row.physics)(0);
            assert_eq!(env.name(), row.name);
        }
    }
}
