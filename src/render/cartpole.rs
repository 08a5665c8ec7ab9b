//! The CartPole scene, drawn as Gymnasium's `CartPoleEnv.render` draws it:
//! 600 × 400, 125 px per metre, a black 50 × 30 cart whose top sits 100 px
//! above the bottom, a 10 × 125 px pole in (202, 152, 101) hinged a quarter
//! of the cart's height above its centre, the axle as a (129, 132, 203)
//! circle of radius 5, and a black track line; y points up, as there.

use super::Scene;
use super::canvas::{BLACK, Canvas, Rgb, WHITE};
use crate::env::cartpole::X_THRESHOLD;

pub const WIDTH: usize = 600;
pub const HEIGHT: usize = 400;
/// Frames per second of Gymnasium's `render_fps` for CartPole.
pub const FPS: u32 = 50;
pub const SCALE: f64 = WIDTH as f64 / (2.0 * X_THRESHOLD);
pub const CART_WIDTH: f64 = 50.0;
pub const CART_HEIGHT: f64 = 30.0;
/// Height of the cart's centre above the bottom edge (Gymnasium's `carty`).
pub const CART_Y: f64 = 100.0;
pub const POLE_WIDTH: f64 = 10.0;
/// Gymnasium: scale · (2 · length) with length = 0.5.
pub const POLE_LENGTH: f64 = SCALE * 1.0;
pub const AXLE_OFFSET: f64 = CART_HEIGHT / 4.0;
pub const POLE_RGB: Rgb = [202, 152, 101];
pub const AXLE_RGB: Rgb = [129, 132, 203];
/// Every colour the scene uses, for the GIF palette.
pub const COLORS: &[Rgb] = &[WHITE, BLACK, POLE_RGB, AXLE_RGB];

/// Screen position (x right, y down) of a point given in Gymnasium's y-up pixels.
fn screen(x: f64, y_up: f64) -> (f64, f64) {
    (x, HEIGHT as f64 - y_up)
}

/// The cart's centre in screen pixels for cart position `x` (metres).
pub fn cart_center(x: f64) -> (f64, f64) {
    screen(x * SCALE + WIDTH as f64 / 2.0, CART_Y)
}

/// The middle of the pole's far end, in screen pixels, for state (x, θ).
pub fn pole_tip(x: f64, theta: f64) -> (f64, f64) {
    let reach = POLE_LENGTH - POLE_WIDTH / 2.0;
    let cart_x = x * SCALE + WIDTH as f64 / 2.0;
    screen(
        cart_x + reach * theta.sin(),
        CART_Y + AXLE_OFFSET + reach * theta.cos(),
    )
}

/// Draws the state `[x, x_dot, theta, theta_dot]` onto a 600 × 400 canvas.
pub fn draw(state: &[f64], canvas: &mut Canvas) {
    let (x, theta) = (state[0], state[2]);
    canvas.clear(WHITE);
    let cart_x = x * SCALE + WIDTH as f64 / 2.0;

    let (l, r) = (cart_x - CART_WIDTH / 2.0, cart_x + CART_WIDTH / 2.0);
    let (b, t) = (CART_Y - CART_HEIGHT / 2.0, CART_Y + CART_HEIGHT / 2.0);
    canvas.fill_convex(&[screen(l, b), screen(l, t), screen(r, t), screen(r, b)], BLACK);

    // Gymnasium rotates the pole's corners by −θ around the hinge.
    let (sin, cos) = theta.sin_cos();
    let hinge = (cart_x, CART_Y + AXLE_OFFSET);
    let corner = |px: f64, py: f64| screen(hinge.0 + px * cos + py * sin, hinge.1 - px * sin + py * cos);
    let (pl, pr, pt, pb) = (
        -POLE_WIDTH / 2.0,
        POLE_WIDTH / 2.0,
        POLE_LENGTH - POLE_WIDTH / 2.0,
        -POLE_WIDTH / 2.0,
    );
    canvas.fill_convex(
        &[corner(pl, pb), corner(pl, pt), corner(pr, pt), corner(pr, pb)],
        POLE_RGB,
    );

    canvas.fill_circle(screen(hinge.0, hinge.1), (POLE_WIDTH / 2.0).floor(), AXLE_RGB);
    // A crisp one-pixel row, as pygame's hline (row 299 after the flip).
    let track = HEIGHT as f64 - CART_Y - 0.5;
    canvas.line((0.0, track), (WIDTH as f64, track), 1.0, BLACK);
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

    fn rendered(state: [f64; 4]) -> Canvas {
        let mut c = Canvas::new(WIDTH, HEIGHT);
        draw(&state, &mut c);
        c
    }

    fn at(c: &Canvas, p: (f64, f64)) -> Rgb {
        c.pixel(p.0 as usize, p.1 as usize)
    }

    #[test]
    fn upright_pole_at_the_centre() {
        let c = rendered([0.0, 0.0, 0.0, 0.0]);
        // Cart centre: x = 300, 100 px above the bottom → row 300.
        assert_eq!(cart_center(0.0), (300.0, 300.0));
        assert_eq!(at(&c, (290.0, 306.0)), BLACK);
        // The tip: 7.5 + 120 px above the cart centre.
        assert_eq!(pole_tip(0.0, 0.0), (300.0, 400.0 - 227.5));
        assert_eq!(at(&c, (300.0, 174.0)), POLE_RGB);
        assert_eq!(at(&c, (300.0, 160.0)), WHITE, "nothing above the pole");
        assert_eq!(at(&c, (300.0, 292.0)), AXLE_RGB);
    }

    #[test]
    fn tilted_pole_and_moved_cart_land_where_the_geometry_says() {
        let (x, theta) = (1.2, 0.2);
        let c = rendered([x, 0.0, theta, 0.0]);
        let (cx, cy) = cart_center(x);
        assert_eq!((cx, cy), (450.0, 300.0));
        assert_eq!(at(&c, (cx, cy + 5.0)), BLACK, "cart centre");
        assert_eq!(at(&c, (cx - 30.0, cy + 5.0)), WHITE, "left of the cart");
        assert_eq!(at(&c, (cx - 30.0, cy - 1.0)), BLACK, "the track");
        let (tx, ty) = pole_tip(x, theta);
        // 2 px back along the pole from the tip is pole; 4 px beyond it is background.
        let inside = (tx - 2.0 * theta.sin(), ty + 2.0 * theta.cos());
        let beyond = (tx + 4.0 * theta.sin(), ty - 4.0 * theta.cos());
        assert_eq!(at(&c, inside), POLE_RGB, "tip at {tx:.1},{ty:.1}");
        assert_eq!(at(&c, beyond), WHITE);
        // Tilted right: the tip is right of the cart.
        assert!(tx > cx + 20.0);
    }
}
