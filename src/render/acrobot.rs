//! The Acrobot scene, as Gymnasium's `AcrobotEnv.render` draws it: 500 ×
//! 500, two cyan links 0.2 wide hanging from the centre, yellow joints, and
//! the black target line one link length above the pivot; y points up.

use super::Scene;
use super::canvas::{BLACK, Canvas, Rgb, WHITE};

pub const SIZE: usize = 500;
pub const FPS: u32 = 15;
const BOUND: f64 = 2.2;
const SCALE: f64 = SIZE as f64 / (BOUND * 2.0);
const OFFSET: f64 = SIZE as f64 / 2.0;
pub const LINK_RGB: Rgb = [0, 204, 204];
pub const JOINT_RGB: Rgb = [204, 204, 0];
pub const COLORS: &[Rgb] = &[WHITE, BLACK, LINK_RGB, JOINT_RGB];

fn screen(x: f64, y_up: f64) -> (f64, f64) {
    (x, SIZE as f64 - y_up)
}

/// The screen position of the second joint and of the tip for (θ1, θ2).
pub fn joints(theta1: f64, theta2: f64) -> [(f64, f64); 2] {
    let p1 = (SCALE * theta1.sin(), -SCALE * theta1.cos());
    let p2 = (
        p1.0 + SCALE * (theta1 + theta2).sin(),
        p1.1 - SCALE * (theta1 + theta2).cos(),
    );
    [
        screen(p1.0 + OFFSET, p1.1 + OFFSET),
        screen(p2.0 + OFFSET, p2.1 + OFFSET),
    ]
}

/// Draws the state `[θ1, θ2, θ̇1, θ̇2]`.
pub fn draw(state: &[f64], canvas: &mut Canvas) {
    let (t1, t2) = (state[0], state[1]);
    canvas.clear(WHITE);
    // A crisp one-pixel row, as pygame's line between integer pixels.
    let target_row = (SIZE as f64 - (OFFSET + SCALE)).floor() + 0.5;
    canvas.line(
        (OFFSET - BOUND * SCALE, target_row),
        (OFFSET + BOUND * SCALE, target_row),
        1.0,
        BLACK,
    );
    let [j1, j2] = joints(t1, t2);
    let pivot = screen(OFFSET, OFFSET);
    for (from, to) in [(pivot, j1), (j1, j2)] {
        canvas.line(from, to, 0.2 * SCALE, LINK_RGB);
    }
    for joint in [pivot, j1] {
        canvas.fill_circle(joint, (0.1 * SCALE).floor(), JOINT_RGB);
    }
}

/// How this env is drawn.
pub const SCENE: Scene = Scene {
    width: SIZE,
    height: SIZE,
    fps: FPS,
    colors: COLORS,
    draw,
    ink: super::canvas::BLACK,
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hanging_links_point_down_from_the_centre() {
        let mut c = Canvas::new(SIZE, SIZE);
        draw(&[0.0, 0.0, 0.0, 0.0], &mut c);
        let [j1, j2] = joints(0.0, 0.0);
        assert_eq!(j1, (250.0, 250.0 + SCALE));
        assert_eq!(j2, (250.0, 250.0 + 2.0 * SCALE));
        assert_eq!(c.pixel(250, (250.0 + 1.5 * SCALE) as usize), LINK_RGB);
        assert_eq!(c.pixel(250, 250), JOINT_RGB);
        assert_eq!(c.pixel(100, (250.0 - SCALE) as usize), BLACK, "the target line");
    }
}
