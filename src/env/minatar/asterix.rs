//! MinAtar's Asterix (`minatar/environments/asterix.py`): the player moves
//! in four directions on rows 1–8; enemies and gold enter from the sides,
//! one per row at most; +1 for gold, the episode ends on touching an
//! enemy. Every 100 frames the spawn and move intervals shorten.
//! Channels: player, enemy, trail, gold.

use super::random::RandomState;
use super::{Action, Planes, Rules};

const RAMP_INTERVAL: i32 = 100;
const INIT_SPAWN_SPEED: i32 = 10;
const INIT_MOVE_INTERVAL: i32 = 5;

/// An enemy or a piece of gold: its cell, its heading and which it is.
#[derive(Clone, Copy)]
struct Entity {
    x: i32,
    y: i32,
    right: bool,
    gold: bool,
}

pub struct Asterix {
    player_x: i32,
    player_y: i32,
    /// Slot i runs along row i + 1.
    entities: [Option<Entity>; 8],
    spawn_speed: i32,
    spawn_timer: i32,
    move_speed: i32,
    move_timer: i32,
    ramp_timer: i32,
    ramp_index: u32,
    terminal: bool,
}

impl Asterix {
    pub fn new() -> Self {
        Self {
            player_x: 5,
            player_y: 5,
            entities: [None; 8],
            spawn_speed: INIT_SPAWN_SPEED,
            spawn_timer: INIT_SPAWN_SPEED,
            move_speed: INIT_MOVE_INTERVAL,
            move_timer: INIT_MOVE_INTERVAL,
            ramp_timer: RAMP_INTERVAL,
            ramp_index: 0,
            terminal: false,
        }
    }

    /// An entity in a random free row, from a random side (nothing when
    /// every row is taken; the side and kind are drawn first regardless).
    fn spawn(&mut self, random: &mut RandomState) {
        let right = random.rand() < 0.5;
        let gold = random.rand() < 1.0 / 3.0;
        let free: Vec<usize> = (0..8).filter(|&i| self.entities[i].is_none()).collect();
        if free.is_empty() {
            return;
        }
        let slot = free[random.randint(free.len() as u32) as usize];
        self.entities[slot] = Some(Entity {
            x: if right { 0 } else { 9 },
            y: slot as i32 + 1,
            right,
            gold,
        });
    }

    /// The player meets entity `i`: gold is taken (+1), an enemy ends the episode.
    fn meet(&mut self, i: usize) -> f64 {
        match self.entities[i] {
            Some(e) if (e.x, e.y) == (self.player_x, self.player_y) => {
                if e.gold {
                    self.entities[i] = None;
                    1.0
                } else {
                    self.terminal = true;
                    0.0
                }
            }
            _ => 0.0,
        }
    }
}

impl Rules for Asterix {
    fn reset(&mut self, _random: &mut RandomState) {
        *self = Self::new();
    }

    fn act(&mut self, action: Action, random: &mut RandomState) -> f64 {
        if self.terminal {
            return 0.0;
        }
        let mut reward = 0.0;
        if self.spawn_timer == 0 {
            self.spawn(random);
            self.spawn_timer = self.spawn_speed;
        }
        match action {
            Action::Left => self.player_x = (self.player_x - 1).max(0),
            Action::Right => self.player_x = (self.player_x + 1).min(9),
            Action::Up => self.player_y = (self.player_y - 1).max(1),
            Action::Down => self.player_y = (self.player_y + 1).min(8),
            _ => {}
        }
        for i in 0..8 {
            reward += self.meet(i);
        }
        if self.move_timer == 0 {
            self.move_timer = self.move_speed;
            for i in 0..8 {
                if let Some(e) = &mut self.entities[i] {
                    e.x += if e.right { 1 } else { -1 };
                    if !(0..=9).contains(&e.x) {
                        self.entities[i] = None;
                    }
                }
                reward += self.meet(i);
            }
        }
        self.spawn_timer -= 1;
        self.move_timer -= 1;
        if self.spawn_speed > 1 || self.move_speed > 1 {
            if self.ramp_timer >= 0 {
                self.ramp_timer -= 1;
            } else {
                if self.move_speed > 1 && self.ramp_index % 2 == 1 {
                    self.move_speed -= 1;
                }
                if self.spawn_speed > 1 {
                    self.spawn_speed -= 1;
                }
                self.ramp_index += 1;
                self.ramp_timer = RAMP_INTERVAL;
            }
        }
        reward
    }

    fn terminal(&self) -> bool {
        self.terminal
    }

    fn draw(&self, planes: &mut Planes) {
        planes.set(0, self.player_y, self.player_x);
        for e in self.entities.iter().flatten() {
            planes.set(if e.gold { 3 } else { 1 }, e.y, e.x);
            let back = if e.right { e.x - 1 } else { e.x + 1 };
            if (0..=9).contains(&back) {
                planes.set(2, e.y, back);
            }
        }
    }

    fn ramp(&self) -> Option<u32> {
        Some(self.ramp_index)
    }
}
