//! The MountainCar scene, as Gymnasium's `MountainCarEnv.render` draws it:
//! 600 × 400, the hill y = 0.45 sin(3x) + 0.55 as a black line, a black
//! 40 × 20 car tilted with the slope and lifted 10 px, two grey wheels, and
//! the flag at x = 0.5 (a 50 px pole with a yellow pennant); y points up.

use super::Scene;
use super::canvas::{BLACK, Canvas, Rgb, WHITE};
use crate::env::mountain_car::{GOAL_POSITION, MAX_POSITION, MIN_POSITION, height};

pub const WIDTH: usize = 600;
pub const HEIGHT: usize = 400;
pub const FPS: u32 = 30;
const SCALE: f64 = WIDTH as f64 / (MAX_POSITION - MIN_POSITION);
const CAR_WIDTH: f64 = 40.0;
const CAR_HEIGHT: f64 = 20.0;
const CLEARANCE: f64 = 10.0;
pub const WHEEL_RGB: Rgb = [128, 128, 128];
pub const FLAG_RGB: Rgb = [204, 204, 0];
pub const COLORS: &[Rgb] = &[WHITE, BLACK, WHEEL_RGB, FLAG_RGB];

fn screen(x: f64, y_up: f64) -> (f64, f64) {
    (x, HEIGHT as f64 - y_up)
}

/// Draws the state `[position, velocity]`.
pub fn draw(state: &[f64], canvas: &mut Canvas) {
    let pos = state[0];
    canvas.clear(WHITE);
    let hill: Vec<(f64, f64)> = (0..100)
        .map(|i| {
            let x = MIN_POSITION + (MAX_POSITION - MIN_POSITION) * i as f64 / 99.0;
            screen((x - MIN_POSITION) * SCALE, height(x) * SCALE)
        })
        .collect();
    for w in hill.windows(2) {
        canvas.line(w[0], w[1], 1.5, BLACK);
    }

    // Gymnasium rotates the car's corners by cos(3·pos) radians.
    let angle = (3.0 * pos).cos();
    let (sin, cos) = angle.sin_cos();
    let base = ((pos - MIN_POSITION) * SCALE, CLEARANCE + height(pos) * SCALE);
    let place = |x: f64, y: f64| screen(base.0 + x * cos - y * sin, base.1 + x * sin + y * cos);
    let (l, r, t, b) = (-CAR_WIDTH / 2.0, CAR_WIDTH / 2.0, CAR_HEIGHT, 0.0);
    canvas.fill_convex(&[place(l, b), place(l, t), place(r, t), place(r, b)], BLACK);
    for x in [CAR_WIDTH / 4.0, -CAR_WIDTH / 4.0] {
        canvas.fill_circle(place(x, 0.0), (CAR_HEIGHT / 2.5).floor(), WHEEL_RGB);
    }

    let flag_x = ((GOAL_POSITION - MIN_POSITION) * SCALE).floor();
    let flag_y1 = (height(GOAL_POSITION) * SCALE).floor();
    let flag_y2 = flag_y1 + 50.0;
    canvas.line(screen(flag_x, flag_y1), screen(flag_x, flag_y2), 1.0, BLACK);
    canvas.fill_convex(
        &[
            screen(flag_x, flag_y2),
            screen(flag_x, flag_y2 - 10.0),
            screen(flag_x + 25.0, flag_y2 - 5.0),
        ],
        FLAG_RGB,
    );
}

/// How this env is drawn.
pub const SCENE: Scene = Scene {
    width: WIDTH,
    height: HEIGHT,
    fps: FPS,
    colors: COLORS,
    draw,
    ink: super::canvas::BLACK,
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn car_sits_on_the_hill_and_the_flag_flies() {
        let mut c = Canvas::new(WIDTH, HEIGHT);
        let pos = -0.5;
        draw(&[pos, 0.0], &mut c);
        let x = (pos - MIN_POSITION) * SCALE;
        // The car body's middle: half its height above the lifted base, along the slope's normal.
        let angle = (3.0f64 * pos).cos();
        let mid = (
            x - 10.0 * angle.sin(),
            HEIGHT as f64 - (CLEARANCE + height(pos) * SCALE + 10.0 * angle.cos()),
        );
        assert_eq!(c.pixel(mid.0 as usize, mid.1 as usize), BLACK);
        let flag_x = ((GOAL_POSITION - MIN_POSITION) * SCALE).floor();
        let flag_y = HEIGHT as f64 - ((height(GOAL_POSITION) * SCALE).floor() + 45.0);
        assert_eq!(c.pixel(flag_x as usize + 5, flag_y as usize), FLAG_RGB);
    }
}
