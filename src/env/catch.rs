//! Catch, bsuite's smallest pixel-control test (Osband et al. 2020,
//! `bsuite/environments/catch.py`): a board of 10 rows × 5 columns; a ball
//! starts in a random column of the top row and falls one row a step; the
//! paddle starts in the middle column of the bottom row and moves left,
//! stays or moves right (actions 0, 1, 2; clipped at the walls) before the
//! ball falls. When the ball reaches the bottom row the episode terminates
//! with reward +1 if the paddle is under it and −1 if not, after 9 steps;
//! every other step gives 0. A random policy scores about −0.6.
//!
//! The observation is the board, row by row, 1 where the ball or the paddle
//! is and 0 elsewhere (50 values); `catch-pixels` draws the same board.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Env, EnvError, Step, check_state};

pub const ROWS: usize = 10;
pub const COLUMNS: usize = 5;
/// Never reached (an episode ends after `ROWS - 1` steps); `env::make`
/// wraps every env in a time limit.
pub const MAX_EPISODE_STEPS: usize = 100;
/// The greedy mean the shipped configs aim for.
pub const REWARD_THRESHOLD: f64 = 0.9;

/// The board's state (`env::make` adds its time limit).
#[derive(Debug, Clone)]
pub struct Catch {
    ball_column: usize,
    ball_row: usize,
    paddle_column: usize,
    rng: StdRng,
}

impl Catch {
    pub fn new(seed: u64) -> Self {
        Self {
            ball_column: 0,
            ball_row: 0,
            paddle_column: COLUMNS / 2,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    fn obs(&self) -> Vec<f32> {
        let mut board = vec![0.0; ROWS * COLUMNS];
        board[self.ball_row * COLUMNS + self.ball_column] = 1.0;
        board[(ROWS - 1) * COLUMNS + self.paddle_column] = 1.0;
        board
    }
}

impl Env for Catch {
    fn name(&self) -> &'static str {
        "catch"
    }
    fn observation_dim(&self) -> usize {
        ROWS * COLUMNS
    }
    fn n_actions(&self) -> usize {
        3
    }
    fn reward_threshold(&self) -> f64 {
        REWARD_THRESHOLD
    }
    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        vec![[0.0, 1.0]; ROWS * COLUMNS]
    }
    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        self.ball_column = self.rng.random_range(0..COLUMNS);
        self.ball_row = 0;
        self.paddle_column = COLUMNS / 2;
        Ok(self.obs())
    }
    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        self.paddle_column = match action {
            0 => self.paddle_column.saturating_sub(1),
            2 => (self.paddle_column + 1).min(COLUMNS - 1),
            _ => self.paddle_column,
        };
        self.ball_row = (self.ball_row + 1).min(ROWS - 1);
        let landed = self.ball_row == ROWS - 1;
        let reward = match (landed, self.paddle_column == self.ball_column) {
            (false, _) => 0.0,
            (true, true) => 1.0,
            (true, false) => -1.0,
        };
        Ok(Step {
            obs: self.obs(),
            reward,
            terminated: landed,
            truncated: false,
        })
    }
    fn state(&self) -> Vec<f64> {
        vec![
            self.ball_column as f64,
            self.ball_row as f64,
            self.paddle_column as f64,
        ]
    }
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state("catch", "ball column, ball row, paddle column", 3, state)?;
        let limits = [
            ("ball column", COLUMNS),
            ("ball row", ROWS - 1),
            ("paddle column", COLUMNS),
        ];
        for (&value, (name, n)) in state.iter().zip(limits) {
            if value < 0.0 || value >= n as f64 || value.fract() != 0.0 {
                return Err(EnvError::StateOutOfRange {
                    env: "catch",
                    name,
                    value,
                    lo: 0.0,
                    hi: (n - 1) as f64,
                });
            }
        }
        (self.ball_column, self.ball_row, self.paddle_column) =
            (state[0] as usize, state[1] as usize, state[2] as usize);
        Ok(self.obs())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ball_lands_after_nine_steps_and_pays_for_the_paddle_under_it() {
        let mut env = Catch::new(0);
        let obs = env.reset().expect("reset");
        assert_eq!(obs.iter().sum::<f32>(), 2.0, "one ball, one paddle");
        assert_eq!(
            obs[(ROWS - 1) * COLUMNS + 2],
            1.0,
            "the paddle starts in the middle"
        );
        let ball = env.state()[0] as usize;
        // Walk the paddle under the ball, then stay.
        for t in 1..=9 {
            let paddle = env.state()[2] as usize;
            let action = match paddle.cmp(&ball) {
                std::cmp::Ordering::Less => 2,
                std::cmp::Ordering::Greater => 0,
                std::cmp::Ordering::Equal => 1,
            };
            let step = env.step(action).expect("step");
            assert_eq!(step.terminated, t == 9, "step {t}");
            assert_eq!(step.reward, if t == 9 { 1.0 } else { 0.0 });
        }
        // Moving away from the ball loses.
        env.set_state(&[0.0, 0.0, 4.0]).expect("state");
        let rewards: Vec<f64> = (0..9).map(|_| env.step(2).expect("step").reward).collect();
        assert_eq!(rewards.iter().sum::<f64>(), -1.0);
        assert_eq!(env.state()[2], 4.0, "clipped at the right wall");
    }

    #[test]
    fn balls_start_in_every_column_and_a_random_policy_scores_about_minus_six_tenths() {
        let mut env = Catch::new(3);
        let mut rng = StdRng::seed_from_u64(4);
        let mut columns = [0usize; COLUMNS];
        let mut total = 0.0;
        let episodes = 20_000;
        for _ in 0..episodes {
            env.reset().expect("reset");
            columns[env.state()[0] as usize] += 1;
            loop {
                let step = env.step(rng.random_range(0..3)).expect("step");
                total += step.reward;
                if step.terminated {
                    break;
                }
            }
        }
        assert!(columns.iter().all(|&c| c > episodes / 6), "{columns:?}");
        let mean = total / episodes as f64;
        assert!((-0.7..-0.5).contains(&mean), "random policy {mean}");
        assert!(env.set_state(&[5.0, 0.0, 0.0]).is_err());
        assert!(env.set_state(&[1.5, 0.0, 0.0]).is_err());
    }
}
