//! MinAtar (Young & Tian 2019, the `minatar` package 1.0.15): five Atari
//! games on a 10 × 10 grid, one boolean plane per kind of object, with
//! sticky actions (p = 0.1) and difficulty ramping. Each game's rules are
//! its own file, written from the package's; this file is the package's
//! `Environment` wrapper around them: the shared random stream, sticky
//! actions, the action sets and the observation as planes.
//!
//! One `RandomState` serves the wrapper's sticky-action draw and the
//! game's own draws, as in the package once seeded, so an env seeded alike
//! plays the package's episode step for step (`tests/minatar.rs` replays
//! recorded ones). The observation is the package's `state()` transposed
//! to channel-major planes, `[channel][row][column]`, as 0.0 and 1.0: the
//! layout a conv net reads.

mod asterix;
mod breakout;
mod freeway;
pub mod random;
mod seaquest;
mod space_invaders;

use self::random::RandomState;
use super::{Env, EnvError, Step};

/// The package's six actions, in its `action_map` order ('n', 'l', 'u', 'r', 'd', 'f').
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    Noop,
    Left,
    Up,
    Right,
    Down,
    Fire,
}

const ACTIONS: [Action; 6] = [
    Action::Noop,
    Action::Left,
    Action::Up,
    Action::Right,
    Action::Down,
    Action::Fire,
];

/// The five games.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Game {
    Asterix,
    Breakout,
    Freeway,
    Seaquest,
    SpaceInvaders,
}

impl Game {
    pub const ALL: [Game; 5] = [
        Game::Asterix,
        Game::Breakout,
        Game::Freeway,
        Game::Seaquest,
        Game::SpaceInvaders,
    ];

    /// The package's module name (`minatar.environments.<name>`).
    pub fn module(self) -> &'static str {
        match self {
            Game::Asterix => "asterix",
            Game::Breakout => "breakout",
            Game::Freeway => "freeway",
            Game::Seaquest => "seaquest",
            Game::SpaceInvaders => "space_invaders",
        }
    }

    /// Our names: the minimal action set (`minatar-breakout`, Gymnasium's
    /// `-v1`, the set gymnax and PQN's MinAtar results use) and all six
    /// actions (`minatar-breakout-full`, `-v0`, the set of the package's
    /// own `examples/dqn.py`).
    pub fn name(self, minimal: bool) -> &'static str {
        let (small, full) = match self {
            Game::Asterix => ("minatar-asterix", "minatar-asterix-full"),
            Game::Breakout => ("minatar-breakout", "minatar-breakout-full"),
            Game::Freeway => ("minatar-freeway", "minatar-freeway-full"),
            Game::Seaquest => ("minatar-seaquest", "minatar-seaquest-full"),
            Game::SpaceInvaders => ("minatar-space-invaders", "minatar-space-invaders-full"),
        };
        if minimal { small } else { full }
    }

    /// Gymnasium's id (`MinAtar/Breakout-v1` minimal, `-v0` all six actions).
    pub fn gymnasium_id(self, minimal: bool) -> &'static str {
        let (v1, v0) = match self {
            Game::Asterix => ("MinAtar/Asterix-v1", "MinAtar/Asterix-v0"),
            Game::Breakout => ("MinAtar/Breakout-v1", "MinAtar/Breakout-v0"),
            Game::Freeway => ("MinAtar/Freeway-v1", "MinAtar/Freeway-v0"),
            Game::Seaquest => ("MinAtar/Seaquest-v1", "MinAtar/Seaquest-v0"),
            Game::SpaceInvaders => ("MinAtar/SpaceInvaders-v1", "MinAtar/SpaceInvaders-v0"),
        };
        if minimal { v1 } else { v0 }
    }

    /// Object planes in an observation.
    pub fn channels(self) -> usize {
        match self {
            Game::Asterix | Game::Breakout => 4,
            Game::Freeway => 7,
            Game::Seaquest => 10,
            Game::SpaceInvaders => 6,
        }
    }

    /// The package's `minimal_action_set` (Gymnasium's `-v1` ids).
    pub fn minimal_actions(self) -> &'static [Action] {
        use Action::*;
        match self {
            Game::Asterix => &[Noop, Left, Up, Right, Down],
            Game::Breakout => &[Noop, Left, Right],
            Game::Freeway => &[Noop, Up, Down],
            Game::Seaquest => &[Noop, Left, Up, Right, Down, Fire],
            Game::SpaceInvaders => &[Noop, Left, Right, Fire],
        }
    }

    fn rules(self) -> Box<dyn Rules> {
        match self {
            Game::Asterix => Box::new(asterix::Asterix::new()),
            Game::Breakout => Box::new(breakout::Breakout::new()),
            Game::Freeway => Box::new(freeway::Freeway::new()),
            Game::Seaquest => Box::new(seaquest::Seaquest::new()),
            Game::SpaceInvaders => Box::new(space_invaders::SpaceInvaders::new()),
        }
    }
}

/// One game's rules: its state, how a frame advances, what it shows.
trait Rules {
    /// A new episode's start (drawing from `random` where the game does).
    fn reset(&mut self, random: &mut RandomState);
    /// One frame under `action`; the reward. A terminal game stays put.
    fn act(&mut self, action: Action, random: &mut RandomState) -> f64;
    fn terminal(&self) -> bool;
    /// Sets the cells of the objects into cleared planes.
    fn draw(&self, planes: &mut Planes);
    /// The difficulty level reached (`None` for games that do not ramp).
    fn ramp(&self) -> Option<u32>;
}

/// The observation being drawn: `channels` planes of 10 × 10 cells.
pub struct Planes<'a> {
    cells: &'a mut [f32],
}

impl Planes<'_> {
    /// Marks cell (`row`, `column`) of plane `channel`; a column of −1 is
    /// the last, as numpy indexes.
    fn set(&mut self, channel: usize, row: i32, column: i32) {
        let (row, column) = (row.rem_euclid(10) as usize, column.rem_euclid(10) as usize);
        self.cells[channel * 100 + row * 10 + column] = 1.0;
    }

    /// The trail of an object at (`row`, `column`): the cell behind it on
    /// plane `channel`, when that cell is on the grid.
    fn trail(&mut self, channel: usize, row: i32, column: i32, right: bool) {
        let back = if right { column - 1 } else { column + 1 };
        if (0..=9).contains(&back) {
            self.set(channel, row, back);
        }
    }
}

/// The probability that the previous action repeats instead of the chosen one.
pub const STICKY_ACTION_PROB: f64 = 0.1;

/// The time limit trainer puts on a game (the package registers none; a
/// policy that never loses Breakout would otherwise never end an
/// episode): Gym-MinAtar's 10 000 steps. Freeway ends itself at 2 500.
pub const MAX_EPISODE_STEPS: usize = 10_000;

/// Rows and columns of the grid.
pub const GRID: usize = 10;

/// A MinAtar game as an env: the package's `Environment` behind
/// Gymnasium's `MinAtar/<Game>-v0` (all six actions) or `-v1` (the
/// minimal set), seeded as `reset(seed=seed)` seeds it.
pub struct MinAtar {
    game: Game,
    name: &'static str,
    rules: Box<dyn Rules>,
    random: RandomState,
    actions: &'static [Action],
    /// The last action taken (after stickiness); it carries across
    /// episodes, as in the package.
    last_action: Action,
    obs: Vec<f32>,
}

impl MinAtar {
    /// `game` under the name `name`, all six actions or the minimal set;
    /// the stream is `RandomState(seed)` (the seed's low 32 bits: numpy
    /// takes seeds below 2³²).
    pub fn new(game: Game, minimal: bool, seed: u64) -> Self {
        Self {
            game,
            name: game.name(minimal),
            rules: game.rules(),
            random: RandomState::new(seed as u32),
            actions: if minimal { game.minimal_actions() } else { &ACTIONS },
            last_action: Action::Noop,
            obs: vec![0.0; game.channels() * 100],
        }
    }

    pub fn game(&self) -> Game {
        self.game
    }

    /// The difficulty level the episode has reached (`difficulty_ramp()`).
    pub fn ramp(&self) -> Option<u32> {
        self.rules.ramp()
    }

    fn observe(&mut self) -> Vec<f32> {
        self.obs.fill(0.0);
        self.rules.draw(&mut Planes { cells: &mut self.obs });
        self.obs.clone()
    }
}

impl Env for MinAtar {
    fn name(&self) -> &'static str {
        self.name
    }

    fn observation_dim(&self) -> usize {
        self.game.channels() * 100
    }

    fn n_actions(&self) -> usize {
        self.actions.len()
    }

    /// The package registers no `reward_threshold`.
    fn reward_threshold(&self) -> f64 {
        f64::INFINITY
    }

    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        vec![[0.0, 1.0]; self.observation_dim()]
    }

    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        self.rules.reset(&mut self.random);
        Ok(self.observe())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let mut chosen = self.actions[action];
        if self.random.rand() < STICKY_ACTION_PROB {
            chosen = self.last_action;
        }
        self.last_action = chosen;
        let reward = self.rules.act(chosen, &mut self.random);
        Ok(Step {
            obs: self.observe(),
            reward,
            terminated: self.rules.terminal(),
            truncated: false,
        })
    }

    /// The observation: a game's state is its objects, which the planes show.
    fn state(&self) -> Vec<f64> {
        self.obs.iter().map(|&v| v as f64).collect()
    }

    fn set_state(&mut self, _state: &[f64]) -> Result<Vec<f32>, EnvError> {
        Err(EnvError::Failed {
            env: self.name.to_string(),
            why: "a MinAtar game cannot be started from a given state".into(),
        })
    }
}
