//! MinAtar's Seaquest (`minatar/environments/seaquest.py`): a two-cell
//! submarine shoots fish and enemy subs (+1 each), picks up divers (at most
//! six) and must surface before its oxygen runs out; surfacing with six
//! divers pays the remaining oxygen, surfacing with none ends the episode,
//! as do an enemy, an enemy bullet or empty oxygen. Each surfacing speeds
//! up the enemies. Channels: sub front, sub back, friendly bullet, trail,
//! enemy bullet, fish, enemy sub, oxygen gauge, diver gauge, diver.
//!
//! The package keeps each kind of object in a Python list of lists and
//! walks them backwards while removing by value (`list.remove`, the first
//! equal element); [`Objects`] keeps exactly that behaviour, so an
//! episode with two equal objects unfolds as the package's does.

use super::random::RandomState;
use super::{Action, Planes, Rules};

const MAX_OXYGEN: i32 = 200;
const INIT_SPAWN_SPEED: i32 = 20;
const DIVER_SPAWN_SPEED: i32 = 30;
const INIT_MOVE_INTERVAL: i32 = 5;
const SHOT_COOL_DOWN: i32 = 5;
const ENEMY_SHOT_INTERVAL: i32 = 10;
const DIVER_MOVE_INTERVAL: i32 = 5;

/// Field positions in an object's list: its cell, its heading (1 right,
/// 0 left), then the kind's timers.
const X: usize = 0;
const Y: usize = 1;
const RIGHT: usize = 2;
const MOVE: usize = 3;
const SHOT: usize = 4;

/// One kind of object, a Python list of equal-length lists.
#[derive(Clone, Default)]
struct Objects<const N: usize>(Vec<[i32; N]>);

impl<const N: usize> Objects<N> {
    /// `list.remove(value)`: drops the first equal object, returns its index.
    fn remove(&mut self, value: &[i32; N]) -> Option<usize> {
        let i = self.0.iter().position(|o| o == value)?;
        self.0.remove(i);
        Some(i)
    }

    /// The index of the first object at `cell`.
    fn find_at(&self, cell: [i32; 2]) -> Option<usize> {
        self.0.iter().position(|o| o[X] == cell[0] && o[Y] == cell[1])
    }
}

/// The object a backward walk is on: its values, and where it sits in its
/// list (`None` once removed; removing an equal object before it moves it
/// one place down), so later changes reach the list only while it is there.
struct Current<const N: usize> {
    value: [i32; N],
    at: Option<usize>,
}

impl<const N: usize> Current<N> {
    fn removed(&mut self, index: Option<usize>) {
        match (self.at, index) {
            (Some(at), Some(i)) if i == at => self.at = None,
            (Some(at), Some(i)) if i < at => self.at = Some(at - 1),
            _ => {}
        }
    }

    fn store(&self, list: &mut Objects<N>) {
        if let Some(at) = self.at {
            list.0[at] = self.value;
        }
    }
}

/// Python's `for o in reversed(list)`: indices from the end down, ending
/// early if the list has shrunk below the next index.
fn walk_back<const N: usize>(list: &Objects<N>, index: &mut usize) -> Option<Current<N>> {
    if *index == 0 {
        return None;
    }
    *index -= 1;
    let value = *list.0.get(*index)?;
    Some(Current {
        value,
        at: Some(*index),
    })
}

fn step_x(o: &mut [i32], right: usize) {
    o[X] += if o[right] != 0 { 1 } else { -1 };
}

fn outside(x: i32) -> bool {
    !(0..=9).contains(&x)
}

pub struct Seaquest {
    oxygen: i32,
    diver_count: i32,
    sub_x: i32,
    sub_y: i32,
    /// Facing right.
    sub_or: bool,
    f_bullets: Objects<3>,
    e_bullets: Objects<3>,
    e_fish: Objects<4>,
    e_subs: Objects<5>,
    divers: Objects<4>,
    e_spawn_speed: i32,
    e_spawn_timer: i32,
    d_spawn_timer: i32,
    move_speed: i32,
    ramp_index: u32,
    shot_timer: i32,
    surface: bool,
    terminal: bool,
}

impl Seaquest {
    pub fn new() -> Self {
        Self {
            oxygen: MAX_OXYGEN,
            diver_count: 0,
            sub_x: 5,
            sub_y: 0,
            sub_or: false,
            f_bullets: Objects::default(),
            e_bullets: Objects::default(),
            e_fish: Objects::default(),
            e_subs: Objects::default(),
            divers: Objects::default(),
            e_spawn_speed: INIT_SPAWN_SPEED,
            e_spawn_timer: INIT_SPAWN_SPEED,
            d_spawn_timer: DIVER_SPAWN_SPEED,
            move_speed: INIT_MOVE_INTERVAL,
            ramp_index: 0,
            shot_timer: 0,
            surface: true,
            terminal: false,
        }
    }

    fn at_sub(&self, o: &[i32]) -> bool {
        o[X] == self.sub_x && o[Y] == self.sub_y
    }

    /// A fish or an enemy sub in a random row from a random side, unless a
    /// fish or sub already in that row heads the other way.
    fn spawn_enemy(&mut self, random: &mut RandomState) {
        let right = (random.rand() < 0.5) as i32;
        let is_sub = random.rand() < 1.0 / 3.0;
        let x = if right == 1 { 0 } else { 9 };
        let y = 1 + random.randint(8) as i32;
        let rows = self.e_subs.0.iter().map(|z| (z[Y], z[RIGHT]));
        let fish = self.e_fish.0.iter().map(|z| (z[Y], z[RIGHT]));
        if rows
            .chain(fish)
            .any(|(row, heading)| row == y && heading != right)
        {
            return;
        }
        if is_sub {
            self.e_subs
                .0
                .push([x, y, right, self.move_speed, ENEMY_SHOT_INTERVAL]);
        } else {
            self.e_fish.0.push([x, y, right, self.move_speed]);
        }
    }

    fn spawn_diver(&mut self, random: &mut RandomState) {
        let right = (random.rand() < 0.5) as i32;
        let x = if right == 1 { 0 } else { 9 };
        let y = 1 + random.randint(8) as i32;
        self.divers.0.push([x, y, right, DIVER_MOVE_INTERVAL]);
    }

    /// The friendly bullets move; one leaving the field goes, one on a fish
    /// or (else) a sub takes it with it (+1).
    fn move_friendly_bullets(&mut self) -> f64 {
        let mut reward = 0.0;
        let mut index = self.f_bullets.0.len();
        while let Some(mut b) = walk_back(&self.f_bullets, &mut index) {
            step_x(&mut b.value, RIGHT);
            b.store(&mut self.f_bullets);
            if outside(b.value[X]) {
                self.f_bullets.remove(&b.value);
                continue;
            }
            let cell = [b.value[X], b.value[Y]];
            if let Some(i) = self.e_fish.find_at(cell) {
                self.e_fish.0.remove(i);
                self.f_bullets.remove(&b.value);
                reward += 1.0;
            } else if let Some(i) = self.e_subs.find_at(cell) {
                self.e_subs.0.remove(i);
                self.f_bullets.remove(&b.value);
                reward += 1.0;
            }
        }
        reward
    }

    /// A diver on the sub (with room aboard) is picked up; the others move
    /// every `DIVER_MOVE_INTERVAL` + 1 frames.
    fn move_divers(&mut self) {
        let mut index = self.divers.0.len();
        while let Some(mut d) = walk_back(&self.divers, &mut index) {
            if self.at_sub(&d.value) && self.diver_count < 6 {
                self.divers.remove(&d.value);
                self.diver_count += 1;
            } else if d.value[MOVE] == 0 {
                d.value[MOVE] = DIVER_MOVE_INTERVAL;
                step_x(&mut d.value, RIGHT);
                d.store(&mut self.divers);
                if outside(d.value[X]) {
                    self.divers.remove(&d.value);
                } else if self.at_sub(&d.value) && self.diver_count < 6 {
                    self.divers.remove(&d.value);
                    self.diver_count += 1;
                }
            } else {
                d.value[MOVE] -= 1;
                d.store(&mut self.divers);
            }
        }
    }

    /// Enemy subs move and shoot (a sub removed this frame still fires);
    /// one reaching the player ends the episode, one moving onto a
    /// friendly bullet goes with it (+1).
    fn move_enemy_subs(&mut self) -> f64 {
        let mut reward = 0.0;
        let mut index = self.e_subs.0.len();
        while let Some(mut s) = walk_back(&self.e_subs, &mut index) {
            if self.at_sub(&s.value) {
                self.terminal = true;
            }
            if s.value[MOVE] == 0 {
                s.value[MOVE] = self.move_speed;
                step_x(&mut s.value, RIGHT);
                s.store(&mut self.e_subs);
                if outside(s.value[X]) {
                    let i = self.e_subs.remove(&s.value);
                    s.removed(i);
                } else if self.at_sub(&s.value) {
                    self.terminal = true;
                } else if let Some(j) = self.f_bullets.find_at([s.value[X], s.value[Y]]) {
                    let i = self.e_subs.remove(&s.value);
                    s.removed(i);
                    self.f_bullets.0.remove(j);
                    reward += 1.0;
                }
            } else {
                s.value[MOVE] -= 1;
                s.store(&mut self.e_subs);
            }
            if s.value[SHOT] == 0 {
                s.value[SHOT] = ENEMY_SHOT_INTERVAL;
                self.e_bullets.0.push([s.value[X], s.value[Y], s.value[RIGHT]]);
            } else {
                s.value[SHOT] -= 1;
            }
            s.store(&mut self.e_subs);
        }
        reward
    }

    /// Enemy bullets move one cell a frame; one on the player ends the episode.
    fn move_enemy_bullets(&mut self) {
        let mut index = self.e_bullets.0.len();
        while let Some(mut b) = walk_back(&self.e_bullets, &mut index) {
            if self.at_sub(&b.value) {
                self.terminal = true;
            }
            step_x(&mut b.value, RIGHT);
            b.store(&mut self.e_bullets);
            if outside(b.value[X]) {
                self.e_bullets.remove(&b.value);
            } else if self.at_sub(&b.value) {
                self.terminal = true;
            }
        }
    }

    /// Fish move as enemy subs do, without shooting.
    fn move_fish(&mut self) -> f64 {
        let mut reward = 0.0;
        let mut index = self.e_fish.0.len();
        while let Some(mut f) = walk_back(&self.e_fish, &mut index) {
            if self.at_sub(&f.value) {
                self.terminal = true;
            }
            if f.value[MOVE] == 0 {
                f.value[MOVE] = self.move_speed;
                step_x(&mut f.value, RIGHT);
                f.store(&mut self.e_fish);
                if outside(f.value[X]) {
                    self.e_fish.remove(&f.value);
                } else if self.at_sub(&f.value) {
                    self.terminal = true;
                } else if let Some(j) = self.f_bullets.find_at([f.value[X], f.value[Y]]) {
                    self.e_fish.remove(&f.value);
                    self.f_bullets.0.remove(j);
                    reward += 1.0;
                }
            } else {
                f.value[MOVE] -= 1;
                f.store(&mut self.e_fish);
            }
        }
        reward
    }

    /// At the surface: six divers pay the oxygen left (in tenths), oxygen
    /// refills, one diver leaves (the package takes one even after paying
    /// out six, leaving −1), and the enemies speed up.
    fn surface(&mut self) -> f64 {
        self.surface = true;
        let reward = if self.diver_count == 6 {
            self.diver_count = 0;
            (self.oxygen * 10).div_euclid(MAX_OXYGEN) as f64
        } else {
            0.0
        };
        self.oxygen = MAX_OXYGEN;
        self.diver_count -= 1;
        if self.e_spawn_speed > 1 || self.move_speed > 2 {
            if self.move_speed > 2 && self.ramp_index % 2 == 1 {
                self.move_speed -= 1;
            }
            if self.e_spawn_speed > 1 {
                self.e_spawn_speed -= 1;
            }
            self.ramp_index += 1;
        }
        reward
    }
}

impl Rules for Seaquest {
    fn reset(&mut self, _random: &mut RandomState) {
        *self = Self::new();
    }

    fn act(&mut self, action: Action, random: &mut RandomState) -> f64 {
        if self.terminal {
            return 0.0;
        }
        if self.e_spawn_timer == 0 {
            self.spawn_enemy(random);
            self.e_spawn_timer = self.e_spawn_speed;
        }
        if self.d_spawn_timer == 0 {
            self.spawn_diver(random);
            self.d_spawn_timer = DIVER_SPAWN_SPEED;
        }
        match action {
            Action::Fire if self.shot_timer == 0 => {
                self.f_bullets
                    .0
                    .push([self.sub_x, self.sub_y, self.sub_or as i32]);
                self.shot_timer = SHOT_COOL_DOWN;
            }
            Action::Left => {
                self.sub_x = (self.sub_x - 1).max(0);
                self.sub_or = false;
            }
            Action::Right => {
                self.sub_x = (self.sub_x + 1).min(9);
                self.sub_or = true;
            }
            Action::Up => self.sub_y = (self.sub_y - 1).max(0),
            Action::Down => self.sub_y = (self.sub_y + 1).min(8),
            _ => {}
        }
        let mut reward = self.move_friendly_bullets();
        self.move_divers();
        reward += self.move_enemy_subs();
        self.move_enemy_bullets();
        reward += self.move_fish();
        for timer in [
            &mut self.e_spawn_timer,
            &mut self.d_spawn_timer,
            &mut self.shot_timer,
        ] {
            if *timer > 0 {
                *timer -= 1;
            }
        }
        if self.oxygen <= 0 {
            self.terminal = true;
        }
        if self.sub_y > 0 {
            self.oxygen -= 1;
            self.surface = false;
        } else if !self.surface {
            if self.diver_count == 0 {
                self.terminal = true;
            } else {
                reward += self.surface();
            }
        }
        reward
    }

    fn terminal(&self) -> bool {
        self.terminal
    }

    fn draw(&self, planes: &mut Planes) {
        planes.set(0, self.sub_y, self.sub_x);
        let back = if self.sub_or {
            self.sub_x - 1
        } else {
            self.sub_x + 1
        };
        planes.set(1, self.sub_y, back);
        for x in 0..(self.oxygen.max(0) * 10).div_euclid(MAX_OXYGEN) {
            planes.set(7, 9, x);
        }
        for x in (9 - self.diver_count).max(0)..9 {
            planes.set(8, 9, x);
        }
        for b in &self.f_bullets.0 {
            planes.set(2, b[Y], b[X]);
        }
        for b in &self.e_bullets.0 {
            planes.set(4, b[Y], b[X]);
        }
        let trailed = [(5, &self.e_fish.0), (9, &self.divers.0)];
        for (channel, list) in trailed {
            for o in list {
                planes.set(channel, o[Y], o[X]);
                planes.trail(3, o[Y], o[X], o[RIGHT] != 0);
            }
        }
        for s in &self.e_subs.0 {
            planes.set(6, s[Y], s[X]);
            planes.trail(3, s[Y], s[X], s[RIGHT] != 0);
        }
    }

    fn ramp(&self) -> Option<u32> {
        Some(self.ramp_index)
    }
}
