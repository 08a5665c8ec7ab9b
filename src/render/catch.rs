//! The Catch scene: bsuite's board drawn cell by cell, 20 × 20 px a cell
//! (100 × 200), the ball and the paddle white on black, as the observation
//! vector holds them.

use super::canvas::{BLACK, Canvas, Rgb, WHITE};
use crate::env::catch::{COLUMNS, ROWS};

const CELL: usize = 20;
pub const WIDTH: usize = COLUMNS * CELL;
pub const HEIGHT: usize = ROWS * CELL;
pub const FPS: u32 = 10;
pub const COLORS: &[Rgb] = &[BLACK, WHITE];

/// Draws the state `[ball column, ball row, paddle column]`.
pub fn draw(state: &[f64], canvas: &mut Canvas) {
    canvas.clear(BLACK);
    let cell = |column: f64, row: f64| {
        let (x, y) = (column * CELL as f64, row * CELL as f64);
        (x, y, x + CELL as f64, y + CELL as f64)
    };
    for (column, row) in [(state[0], state[1]), (state[2], (ROWS - 1) as f64)] {
        let (x0, y0, x1, y1) = cell(column, row);
        canvas.fill_rect(x0, y0, x1, y1, WHITE);
    }
}
