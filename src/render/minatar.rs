//! MinAtar's games drawn as the package draws them (`Environment.display_state`
//! and the Gymnasium env's `rgb_array`): each cell the colour of the highest
//! object plane set in it, from seaborn's `cubehelix` palette of as many
//! colours as the game has planes, black where no plane is set; 30 × 30 px
//! a cell, crisp.

use super::Scene;
use super::canvas::{BLACK, Canvas, Rgb, WHITE};
use crate::env::minatar::{GRID, Game};

const CELL: usize = 30;
pub const SIZE: usize = GRID * CELL;
/// The package shows a frame for 50 ms by default (`display_time`).
pub const FPS: u32 = 20;

/// `seaborn.color_palette("cubehelix", n)` in 8-bit RGB, black first.
const PLANES_4: &[Rgb] = &[
    BLACK,
    [22, 61, 78],
    [84, 121, 47],
    [208, 126, 147],
    [193, 202, 243],
];
const PLANES_6: &[Rgb] = &[
    BLACK,
    [26, 36, 65],
    [27, 97, 69],
    [105, 123, 48],
    [200, 123, 124],
    [205, 162, 224],
    [198, 225, 241],
];
const PLANES_7: &[Rgb] = &[
    BLACK,
    [27, 30, 59],
    [22, 83, 76],
    [68, 119, 49],
    [161, 121, 74],
    [212, 132, 169],
    [198, 180, 238],
    [203, 232, 240],
];
const PLANES_10: &[Rgb] = &[
    BLACK,
    [25, 18, 43],
    [23, 52, 76],
    [24, 91, 72],
    [60, 118, 50],
    [126, 122, 54],
    [188, 121, 103],
    [212, 134, 175],
    [202, 169, 231],
    [194, 210, 243],
    [214, 240, 239],
];

/// The palette for `channels` planes, black first.
fn palette(channels: usize) -> &'static [Rgb] {
    match channels {
        4 => PLANES_4,
        6 => PLANES_6,
        7 => PLANES_7,
        _ => PLANES_10,
    }
}

/// Draws a game's planes (its observation, channel-major, as its state).
pub fn draw(state: &[f64], canvas: &mut Canvas) {
    canvas.clear(BLACK);
    let channels = state.len() / (GRID * GRID);
    let colors = palette(channels);
    for row in 0..GRID {
        for column in 0..GRID {
            let cell = row * GRID + column;
            let top = (0..channels).rev().find(|&c| state[c * GRID * GRID + cell] > 0.5);
            if let Some(c) = top {
                let (x, y) = ((column * CELL) as f64, (row * CELL) as f64);
                canvas.fill_rect(x, y, x + CELL as f64, y + CELL as f64, colors[c + 1]);
            }
        }
    }
}

/// How `game` is drawn.
pub fn scene(game: Game) -> Scene {
    Scene {
        width: SIZE,
        height: SIZE,
        fps: FPS,
        colors: palette(game.channels()),
        draw,
        ink: WHITE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cell shows its highest plane's colour; empty cells stay black.
    #[test]
    fn a_cell_takes_the_colour_of_its_highest_plane() {
        let mut state = vec![0.0; 4 * GRID * GRID];
        let at = |channel: usize, row: usize, column: usize| channel * 100 + row * 10 + column;
        state[at(3, 2, 5)] = 1.0; // a brick at row 2, column 5
        state[at(1, 2, 5)] = 1.0; // and the ball on it
        state[at(0, 9, 4)] = 1.0; // the paddle
        let mut canvas = Canvas::new(SIZE, SIZE);
        draw(&state, &mut canvas);
        assert_eq!(canvas.pixel(5 * CELL + 15, 2 * CELL + 15), PLANES_4[4]);
        assert_eq!(canvas.pixel(4 * CELL + 15, 9 * CELL + 15), PLANES_4[1]);
        assert_eq!(canvas.pixel(15, 15), BLACK);
        assert_eq!(
            canvas.pixel(5 * CELL, 2 * CELL),
            PLANES_4[4],
            "crisp to the cell's corner"
        );
    }
}
