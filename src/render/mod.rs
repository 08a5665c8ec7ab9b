//! Drawing environments: a software rasteriser (`canvas`), one scene per env
//! that is a function of the env's state alone, and GIF output (`gif`).

pub mod acrobot;
pub mod canvas;
pub mod cartpole;
pub mod catch;
pub mod font;
pub mod gif;
pub mod mountain_car;

pub use canvas::{Canvas, Rgb};

use crate::env::EnvId;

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

/// The scene of env `id` (a pixel view is drawn as the env it observes);
/// None for envs trainer does not draw (Gymnasium's, a user's).
pub fn scene(id: EnvId) -> Option<Scene> {
    Some(match id.base() {
        EnvId::CartPole | EnvId::CartPolePixels => Scene {
            width: cartpole::WIDTH,
            height: cartpole::HEIGHT,
            fps: cartpole::FPS,
            colors: cartpole::COLORS,
            draw: cartpole::draw,
            ink: canvas::BLACK,
        },
        EnvId::MountainCar | EnvId::MountainCarPixels => Scene {
            width: mountain_car::WIDTH,
            height: mountain_car::HEIGHT,
            fps: mountain_car::FPS,
            colors: mountain_car::COLORS,
            draw: mountain_car::draw,
            ink: canvas::BLACK,
        },
        EnvId::Acrobot | EnvId::AcrobotPixels => Scene {
            width: acrobot::SIZE,
            height: acrobot::SIZE,
            fps: acrobot::FPS,
            colors: acrobot::COLORS,
            draw: acrobot::draw,
            ink: canvas::BLACK,
        },
        EnvId::Catch | EnvId::CatchPixels => Scene {
            width: catch::WIDTH,
            height: catch::HEIGHT,
            fps: catch::FPS,
            colors: catch::COLORS,
            draw: catch::draw,
            ink: canvas::WHITE,
        },
        EnvId::Gym(_) | EnvId::Custom(_) => return None,
    })
}
