//! MinAtar's Freeway (`minatar/environments/freeway.py`): a chicken in
//! column 4 crosses eight lanes of cars, moving at most every third frame;
//! +1 at the top (it starts again from the bottom and the cars' speeds are
//! drawn anew), back to the bottom when hit. The episode ends after 2 500
//! frames. Channels: chicken, car, and five trails, one per car speed.

use super::random::RandomState;
use super::{Action, Planes, Rules};

const PLAYER_SPEED: i32 = 3;
const TIME_LIMIT: i32 = 2500;

/// A car: its cell, frames until it next moves, and its signed speed
/// (moves every |speed| frames, rightwards when positive).
#[derive(Clone, Copy)]
struct Car {
    x: i32,
    y: i32,
    timer: i32,
    speed: i32,
}

pub struct Freeway {
    cars: [Car; 8],
    pos: i32,
    move_timer: i32,
    terminate_timer: i32,
    terminal: bool,
}

impl Freeway {
    pub fn new() -> Self {
        Self {
            cars: [Car {
                x: 0,
                y: 0,
                timer: 0,
                speed: 1,
            }; 8],
            pos: 9,
            move_timer: PLAYER_SPEED,
            terminate_timer: TIME_LIMIT,
            terminal: false,
        }
    }

    /// New speeds and directions for every car: eight `randint(1, 6)`
    /// then eight `rand()`, direction the sign of `rand() − 0.5`.
    fn randomize_cars(&mut self, random: &mut RandomState, initialize: bool) {
        let speeds: Vec<i32> = (0..8).map(|_| 1 + random.randint(5) as i32).collect();
        let signs: Vec<i32> = (0..8)
            .map(|_| {
                let d = random.rand() - 0.5;
                (d > 0.0) as i32 - (d < 0.0) as i32
            })
            .collect();
        for (i, car) in self.cars.iter_mut().enumerate() {
            let speed = speeds[i] * signs[i];
            if initialize {
                (car.x, car.y) = (0, i as i32 + 1);
            }
            (car.timer, car.speed) = (speed.abs(), speed);
        }
    }
}

impl Rules for Freeway {
    fn reset(&mut self, random: &mut RandomState) {
        self.randomize_cars(random, true);
        self.pos = 9;
        self.move_timer = PLAYER_SPEED;
        self.terminate_timer = TIME_LIMIT;
        self.terminal = false;
    }

    fn act(&mut self, action: Action, random: &mut RandomState) -> f64 {
        if self.terminal {
            return 0.0;
        }
        let mut reward = 0.0;
        match action {
            Action::Up if self.move_timer == 0 => {
                self.move_timer = PLAYER_SPEED;
                self.pos = (self.pos - 1).max(0);
            }
            Action::Down if self.move_timer == 0 => {
                self.move_timer = PLAYER_SPEED;
                self.pos = (self.pos + 1).min(9);
            }
            _ => {}
        }
        if self.pos == 0 {
            reward += 1.0;
            self.randomize_cars(random, false);
            self.pos = 9;
        }
        for car in &mut self.cars {
            if (car.x, car.y) == (4, self.pos) {
                self.pos = 9;
            }
            if car.timer == 0 {
                car.timer = car.speed.abs();
                car.x += if car.speed > 0 { 1 } else { -1 };
                car.x = match car.x {
                    x if x < 0 => 9,
                    x if x > 9 => 0,
                    x => x,
                };
                if (car.x, car.y) == (4, self.pos) {
                    self.pos = 9;
                }
            } else {
                car.timer -= 1;
            }
        }
        if self.move_timer > 0 {
            self.move_timer -= 1;
        }
        self.terminate_timer -= 1;
        if self.terminate_timer < 0 {
            self.terminal = true;
        }
        reward
    }

    fn terminal(&self) -> bool {
        self.terminal
    }

    fn draw(&self, planes: &mut Planes) {
        planes.set(0, self.pos, 4);
        // A speed of 0 (a direction draw of exactly 0.5) has no trail
        // channel; the package then reuses the previous car's.
        let mut trail = None;
        for car in &self.cars {
            planes.set(1, car.y, car.x);
            let back = match if car.speed > 0 { car.x - 1 } else { car.x + 1 } {
                x if x < 0 => 9,
                x if x > 9 => 0,
                x => x,
            };
            if (1..=5).contains(&car.speed.abs()) {
                trail = Some(1 + car.speed.unsigned_abs() as usize);
            }
            if let Some(channel) = trail {
                planes.set(channel, car.y, back);
            }
        }
    }

    fn ramp(&self) -> Option<u32> {
        None
    }
}
