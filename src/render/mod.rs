//! Drawing environments: a software rasteriser (`canvas`), one scene per env
//! that is a function of the env's state alone (each file's `SCENE`, which
//! the env's row in `envs::table` names), and GIF output (`gif`).

pub mod acrobot;
pub mod canvas;
pub mod cartpole;
pub mod catch;
pub mod font;
pub mod gif;
pub mod minatar;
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
    /// The colour of text written over the scene (a GIF's episode label).
    pub ink: Rgb,
}
