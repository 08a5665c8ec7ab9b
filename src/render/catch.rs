//! The Catch scene: bsuite's board drawn cell by cell, 20 × 20 px a cell
//! (100 × 200), the ball and the paddle white on black, as the observation
//! vector holds them.

use super::Scene;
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
    // Cells (column, row) from `a` to `b` inclusive, in scene pixels.
    let cells = |a: (f64, f64), b: (f64, f64)| {
        let c = CELL as f64;
        let (x0, y0) = (a.0.min(b.0) * c, a.1.min(b.1) * c);
        let (x1, y1) = ((a.0.max(b.0) + 1.0) * c, (a.1.max(b.1) + 1.0) * c);
        (x0, y0, x1, y1)
    };
    // A ball on the paddle or beside it along an edge is one white rectangle
    // with it: drawn as two, coverage blending would leave a grey seam where
    // their edges meet inside a pixel of a frame drawn smaller than the scene.
    let (dx, dy) = ((ball.0 - paddle.0).abs(), (ball.1 - paddle.1).abs());
    let rects = if dx + dy <= 1.0 {
        vec![cells(ball, paddle)]
    } else {
        vec![cells(ball, ball), cells(paddle, paddle)]
    };
    for (x0, y0, x1, y1) in rects {
        canvas.fill_rect(x0, y0, x1, y1, WHITE);
    }
}

/// How this env is drawn.
pub const SCENE: Scene = Scene {
    width: WIDTH,
    height: HEIGHT,
    fps: FPS,
    colors: COLORS,
    draw,
    ink: super::canvas::WHITE,
};

#[cfg(test)]
mod tests {
    use super::*;

    /// A ball beside or above the paddle, drawn into a 44 × 44 frame, is
    /// white all through the pixels the two cells cover whole: no seam
    /// where their shared edge falls inside a pixel (at x = 17.6, y = 39.6).
    #[test]
    fn a_ball_touching_the_paddle_leaves_no_seam() {
        // (state, whole pixel columns, whole pixel rows) of the two cells together.
        let cases = [
            ([1.0, 9.0, 2.0], 9..26, 40..44),
            ([1.0, 8.0, 1.0], 9..17, 36..44),
            ([2.0, 9.0, 2.0], 18..26, 40..44),
        ];
        for (state, columns, rows) in cases {
            let mut canvas = Canvas::window(44, 44, [0.0, 0.0, WIDTH as f64, HEIGHT as f64]);
            draw(&state, &mut canvas);
            for y in rows.clone() {
                for x in columns.clone() {
                    assert_eq!(canvas.pixel(x, y), WHITE, "{state:?} at ({x}, {y})");
                }
            }
        }
    }
}
