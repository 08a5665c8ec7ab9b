//! MinAtar's Space Invaders (`minatar/environments/space_invaders.py`): a
//! cannon on the bottom row shoots at a block of aliens that sweeps side
//! to side and steps down at the edges, faster as fewer are left; +1 an
//! alien, a new, faster wave once all are gone; the episode ends when an
//! alien or an alien's bullet reaches the cannon. Channels: cannon, alien,
//! aliens moving left, aliens moving right, the cannon's bullets, the
//! aliens' bullets.

use super::random::RandomState;
use super::{Action, Planes, Rules};

const SHOT_COOL_DOWN: i32 = 5;
const ENEMY_MOVE_INTERVAL: i32 = 12;
const ENEMY_SHOT_INTERVAL: i32 = 10;

type Map = [[bool; 10]; 10];

/// Rows rolled by `shift` (numpy's `roll(map, shift, axis=0)`: row r
/// takes row r − shift, wrapping).
fn roll_rows(map: &Map, shift: i32) -> Map {
    std::array::from_fn(|r| map[(r as i32 - shift).rem_euclid(10) as usize])
}

/// Columns rolled by `shift` (`roll(map, shift, axis=1)`).
fn roll_columns(map: &Map, shift: i32) -> Map {
    std::array::from_fn(|r| std::array::from_fn(|c| map[r][(c as i32 - shift).rem_euclid(10) as usize]))
}

fn count(map: &Map) -> i32 {
    map.iter().flatten().filter(|&&b| b).count() as i32
}

fn wave() -> Map {
    std::array::from_fn(|r| std::array::from_fn(|c| r < 4 && (2..8).contains(&c)))
}

pub struct SpaceInvaders {
    pos: i32,
    friendly: Map,
    enemy: Map,
    aliens: Map,
    /// −1 left, +1 right.
    alien_dir: i32,
    enemy_move_interval: i32,
    alien_move_timer: i32,
    alien_shot_timer: i32,
    ramp_index: u32,
    shot_timer: i32,
    terminal: bool,
}

impl SpaceInvaders {
    pub fn new() -> Self {
        Self {
            pos: 5,
            friendly: [[false; 10]; 10],
            enemy: [[false; 10]; 10],
            aliens: wave(),
            alien_dir: -1,
            enemy_move_interval: ENEMY_MOVE_INTERVAL,
            alien_move_timer: ENEMY_MOVE_INTERVAL,
            alien_shot_timer: ENEMY_SHOT_INTERVAL,
            ramp_index: 0,
            shot_timer: 0,
            terminal: false,
        }
    }

    /// The lowest alien of the column nearest the cannon (ties: the left
    /// column), the one that shoots.
    fn nearest_alien(&self) -> Option<(usize, usize)> {
        let mut columns: Vec<usize> = (0..10).collect();
        columns.sort_by_key(|&c| (c as i32 - self.pos).abs());
        columns
            .into_iter()
            .find_map(|c| (0..10).rev().find(|&r| self.aliens[r][c]).map(|r| (r, c)))
    }

    fn column_has_alien(&self, c: usize) -> bool {
        self.aliens.iter().any(|row| row[c])
    }
}

impl Rules for SpaceInvaders {
    fn reset(&mut self, _random: &mut RandomState) {
        *self = Self::new();
    }

    fn act(&mut self, action: Action, _random: &mut RandomState) -> f64 {
        if self.terminal {
            return 0.0;
        }
        let pos = |s: &Self| s.pos as usize;
        match action {
            Action::Fire if self.shot_timer == 0 => {
                self.friendly[9][pos(self)] = true;
                self.shot_timer = SHOT_COOL_DOWN;
            }
            Action::Left => self.pos = (self.pos - 1).max(0),
            Action::Right => self.pos = (self.pos + 1).min(9),
            _ => {}
        }
        self.friendly = roll_rows(&self.friendly, -1);
        self.friendly[9] = [false; 10];
        self.enemy = roll_rows(&self.enemy, 1);
        self.enemy[0] = [false; 10];
        if self.enemy[9][pos(self)] || self.aliens[9][pos(self)] {
            self.terminal = true;
        }
        if self.alien_move_timer == 0 {
            self.alien_move_timer = count(&self.aliens).min(self.enemy_move_interval);
            let at_edge = (self.column_has_alien(0) && self.alien_dir < 0)
                || (self.column_has_alien(9) && self.alien_dir > 0);
            if at_edge {
                self.alien_dir = -self.alien_dir;
                if self.aliens[9].iter().any(|&a| a) {
                    self.terminal = true;
                }
                self.aliens = roll_rows(&self.aliens, 1);
            } else {
                self.aliens = roll_columns(&self.aliens, self.alien_dir);
            }
            if self.aliens[9][pos(self)] {
                self.terminal = true;
            }
        }
        if self.alien_shot_timer == 0 {
            self.alien_shot_timer = ENEMY_SHOT_INTERVAL;
            // A wave is never empty here (an emptied one is refilled below).
            if let Some((r, c)) = self.nearest_alien() {
                self.enemy[r][c] = true;
            }
        }
        let mut reward = 0.0;
        for r in 0..10 {
            for c in 0..10 {
                if self.aliens[r][c] && self.friendly[r][c] {
                    reward += 1.0;
                    self.aliens[r][c] = false;
                    self.friendly[r][c] = false;
                }
            }
        }
        if self.shot_timer > 0 {
            self.shot_timer -= 1;
        }
        self.alien_move_timer -= 1;
        self.alien_shot_timer -= 1;
        if count(&self.aliens) == 0 {
            if self.enemy_move_interval > 6 {
                self.enemy_move_interval -= 1;
                self.ramp_index += 1;
            }
            self.aliens = wave();
        }
        reward
    }

    fn terminal(&self) -> bool {
        self.terminal
    }

    fn draw(&self, planes: &mut Planes) {
        planes.set(0, 9, self.pos);
        let heading = if self.alien_dir < 0 { 2 } else { 3 };
        for r in 0..10 {
            for c in 0..10 {
                let (y, x) = (r as i32, c as i32);
                if self.aliens[r][c] {
                    planes.set(1, y, x);
                    planes.set(heading, y, x);
                }
                if self.friendly[r][c] {
                    planes.set(4, y, x);
                }
                if self.enemy[r][c] {
                    planes.set(5, y, x);
                }
            }
        }
    }

    fn ramp(&self) -> Option<u32> {
        Some(self.ramp_index)
    }
}
