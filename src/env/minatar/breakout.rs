//! MinAtar's Breakout (`minatar/environments/breakout.py`): a paddle on
//! the bottom row, a ball moving on diagonals, three rows of bricks (+1 a
//! brick, three new rows once all are gone); the episode ends when the
//! ball reaches the bottom row past the paddle. Channels: paddle, ball,
//! trail (the ball's last cell), brick.

use super::random::RandomState;
use super::{Action, Planes, Rules};

/// The ball's diagonal: up-left, up-right, down-right, down-left.
const STEP: [(i32, i32); 4] = [(-1, -1), (1, -1), (1, 1), (-1, 1)];
/// The direction after bouncing off a side wall, off the top or a brick,
/// and off the paddle's far side.
const OFF_SIDE: [usize; 4] = [1, 0, 3, 2];
const OFF_TOP: [usize; 4] = [3, 2, 1, 0];
const OFF_CORNER: [usize; 4] = [2, 3, 0, 1];

pub struct Breakout {
    ball_x: i32,
    ball_y: i32,
    ball_dir: usize,
    paddle: i32,
    bricks: [[bool; 10]; 10],
    /// A brick was struck last frame (the ball breaks one brick a contact).
    strike: bool,
    last_x: i32,
    last_y: i32,
    terminal: bool,
}

impl Breakout {
    pub fn new() -> Self {
        Self {
            ball_x: 0,
            ball_y: 3,
            ball_dir: 2,
            paddle: 4,
            bricks: [[false; 10]; 10],
            strike: false,
            last_x: 0,
            last_y: 3,
            terminal: false,
        }
    }

    fn refill(&mut self) {
        for row in &mut self.bricks[1..4] {
            *row = [true; 10];
        }
    }
}

impl Rules for Breakout {
    fn reset(&mut self, random: &mut RandomState) {
        self.ball_y = 3;
        (self.ball_x, self.ball_dir) = [(0, 2), (9, 3)][random.randint(2) as usize];
        self.paddle = 4;
        self.bricks = [[false; 10]; 10];
        self.refill();
        self.strike = false;
        (self.last_x, self.last_y) = (self.ball_x, self.ball_y);
        self.terminal = false;
    }

    fn act(&mut self, action: Action, _random: &mut RandomState) -> f64 {
        if self.terminal {
            return 0.0;
        }
        let mut reward = 0.0;
        match action {
            Action::Left => self.paddle = (self.paddle - 1).max(0),
            Action::Right => self.paddle = (self.paddle + 1).min(9),
            _ => {}
        }
        (self.last_x, self.last_y) = (self.ball_x, self.ball_y);
        let (dx, dy) = STEP[self.ball_dir];
        let (mut x, mut y) = (self.ball_x + dx, self.ball_y + dy);
        let mut struck = false;
        if !(0..=9).contains(&x) {
            x = x.clamp(0, 9);
            self.ball_dir = OFF_SIDE[self.ball_dir];
        }
        if y < 0 {
            y = 0;
            self.ball_dir = OFF_TOP[self.ball_dir];
        } else if self.bricks[y as usize][x as usize] {
            struck = true;
            if !self.strike {
                reward += 1.0;
                self.strike = true;
                self.bricks[y as usize][x as usize] = false;
                y = self.last_y;
                self.ball_dir = OFF_TOP[self.ball_dir];
            }
        } else if y == 9 {
            if self.bricks.iter().flatten().all(|&b| !b) {
                self.refill();
            }
            if self.ball_x == self.paddle {
                self.ball_dir = OFF_TOP[self.ball_dir];
                y = self.last_y;
            } else if x == self.paddle {
                self.ball_dir = OFF_CORNER[self.ball_dir];
                y = self.last_y;
            } else {
                self.terminal = true;
            }
        }
        if !struck {
            self.strike = false;
        }
        (self.ball_x, self.ball_y) = (x, y);
        reward
    }

    fn terminal(&self) -> bool {
        self.terminal
    }

    fn draw(&self, planes: &mut Planes) {
        planes.set(0, 9, self.paddle);
        planes.set(1, self.ball_y, self.ball_x);
        planes.set(2, self.last_y, self.last_x);
        for (y, row) in self.bricks.iter().enumerate() {
            for (x, &brick) in row.iter().enumerate() {
                if brick {
                    planes.set(3, y as i32, x as i32);
                }
            }
        }
    }

    fn ramp(&self) -> Option<u32> {
        None
    }
}
