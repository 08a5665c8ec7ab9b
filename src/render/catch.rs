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
    let (ball, paddle) = ((state[0], state[1]), (state[2], (ROWS - 1) as f64));
    let cell = |(column, row): (f64, f64), rows: f64| {
        let (x, y) = (column * CELL as f64, row * CELL as f64);
        (x, y, x + CELL as f64, y + rows * CELL as f64)
    };
    // A ball on or just above the paddle is one white rectangle: drawn as two,
    // coverage blending would leave a grey seam where their edges meet inside
    // a pixel of a frame drawn smaller than the scene.
    if ball.0 == paddle.0 && ball.1 >= paddle.1 - 1.0 {
        let (x0, y0, x1, y1) = cell(ball, paddle.1 - ball.1 + 1.0);
        canvas.fill_rect(x0, y0, x1, y1, WHITE);
        return;
    }
    for at in [ball, paddle] {
        let (x0, y0, x1, y1) = cell(at, 1.0);
        canvas.fill_rect(x0, y0, x1, y1, WHITE);
    }
}
