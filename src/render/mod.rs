//! Drawing environments: a software rasteriser (`canvas`), one scene per env
//! that is a function of the env's state alone, and GIF output (`gif`).

pub mod acrobot;
pub mod canvas;
pub mod cartpole;
pub mod font;
pub mod gif;
pub mod mountain_car;

pub use canvas::{Canvas, Rgb};

/// How one env is drawn.
#[derive(Clone, Copy)]
pub struct Scene {
    pub width: usize,
    pub height: usize,
    /// Frames per second (Gymnasium's `render_fps`).
    pub fps: u32,
    /// The colours the scene uses; anti-aliased edges blend between them.
    pub colors: &'static [Rgb],
    /// Draws the internal state onto a `width` × `height` canvas.
    pub draw: fn(&[f64], &mut Canvas),
}

/// The scene of the env called `name`, if it has one.
pub fn scene(name: &str) -> Option<Scene> {
    match name {
        "cartpole" => Some(Scene {
            width: cartpole::WIDTH,
            height: cartpole::HEIGHT,
            fps: cartpole::FPS,
            colors: cartpole::COLORS,
            draw: cartpole::draw,
        }),
        "mountaincar" => Some(Scene {
            width: mountain_car::WIDTH,
            height: mountain_car::HEIGHT,
            fps: mountain_car::FPS,
            colors: mountain_car::COLORS,
            draw: mountain_car::draw,
        }),
        "acrobot" => Some(Scene {
            width: acrobot::SIZE,
            height: acrobot::SIZE,
            fps: acrobot::FPS,
            colors: acrobot::COLORS,
            draw: acrobot::draw,
        }),
        _ => None,
    }
}
