//! The keys of the pixel envs (`cartpole-pixels`, ...): the frame the
//! rasteriser draws, how many are stacked, action repeat and reward clipping.

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};
use super::common::CommonKeys;
use super::dqn::pixel_envs;
use crate::envs::EnvId;
use crate::pixels::PixelSettings;

/// The keys of the pixel envs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PixelKeys {
    /// Height of the greyscale frame in pixels, and its width unless
    /// `frame_width` is given.
    pub frame_size: usize,
    /// Width of the frame in pixels; 0: `frame_size` (a square frame).
    pub frame_width: usize,
    /// Frames stacked into one observation.
    pub frame_stack: usize,
    /// Environment steps each action is repeated for, rewards summed.
    pub action_repeat: usize,
    /// Clip the reward the learner stores to its sign (−1, 0 or 1), as the
    /// Atari DQN does; the returns reported, evaluated and used to keep the
    /// best weights stay raw.
    pub clip_rewards: bool,
    /// The part `[x0, y0, x1, y1]` of the scene the frame shows (the
    /// scene's pixels, x right, y down), scaled to the frame's width ×
    /// height; `[]`: the whole scene.
    pub frame_crop: Vec<usize>,
    /// DrQ's random shift of sampled states, in pixels (each state's frames
    /// padded by this much, edges repeated, and cropped back at a random
    /// offset; a state and its next state shifted apart); 0: off.
    pub augment_shift: usize,
}

impl Default for PixelKeys {
    fn default() -> Self {
        Self {
            frame_size: 84,
            frame_width: 0,
            frame_stack: 4,
            action_repeat: 4,
            clip_rewards: false,
            frame_crop: Vec::new(),
            augment_shift: 0,
        }
    }
}

impl PixelKeys {
    /// These keys mean something only where the observation is frames.
    pub fn applies(common: &CommonKeys) -> Result<(), Invalid> {
        if common.env.is_pixels() {
            Ok(())
        } else {
            Err(Invalid::Inapplicable(format!(
                "applies to the pixel envs ({}), not env = '{}'",
                pixel_envs(),
                common.env
            )))
        }
    }

    /// The frame's width in pixels.
    pub fn width(&self) -> usize {
        if self.frame_width == 0 {
            self.frame_size
        } else {
            self.frame_width
        }
    }

    pub fn validate(&self) -> Result<(), Invalid> {
        if !(36..=512).contains(&self.frame_size) {
            return Err(Invalid::Rule(format!(
                "frame_size = {} is outside [36, 512] (the conv nets need at least 36 pixels)",
                self.frame_size
            )));
        }
        if self.frame_width != 0 && !(36..=512).contains(&self.frame_width) {
            return Err(Invalid::Rule(format!(
                "frame_width = {} is outside [36, 512] (the conv nets need at least 36 pixels; 0: frame_size)",
                self.frame_width
            )));
        }
        check::count("frame_stack", self.frame_stack as u64, 1, 16)?;
        check::count("action_repeat", self.action_repeat as u64, 1, 100)?;
        let (side, name) = if self.width() < self.frame_size {
            (self.width(), "frame_width")
        } else {
            (self.frame_size, "frame_size")
        };
        if self.augment_shift > side / 4 {
            return Err(Invalid::Rule(format!(
                "augment_shift = {} is outside [0, {}] (a quarter of {name} = {side})",
                self.augment_shift,
                side / 4,
            )));
        }
        Ok(())
    }

    /// `frame_crop` against the scene of `env`: `[]`, or four values
    /// inside it that enclose some of it.
    pub fn validate_crop(&self, env: EnvId) -> Result<(), Invalid> {
        if self.frame_crop.is_empty() {
            return Ok(());
        }
        let shown = format!("frame_crop = {:?}", self.frame_crop);
        let Some(scene) = env.scene() else {
            return Err(Invalid::Rule(format!(
                "{shown}: crops trainer's own scenes only; env = '{env}' brings its own images"
            )));
        };
        let (w, h) = (scene.width, scene.height);
        match <[usize; 4]>::try_from(self.frame_crop.as_slice()) {
            Ok(crop) if crate::pixels::crop_fits(crop, w, h) => Ok(()),
            _ => Err(Invalid::Rule(format!(
                "{shown}: expected [] (the whole scene) or [x0, y0, x1, y1] with x0 < x1 ≤ {w} and y0 < y1 ≤ {h} ({env}'s scene is {w} × {h}, x right, y down)"
            ))),
        }
    }

    /// The pixel wrapper's settings.
    pub fn settings(&self) -> PixelSettings {
        PixelSettings {
            frame_size: self.frame_size,
            frame_width: self.width(),
            frame_stack: self.frame_stack,
            action_repeat: self.action_repeat,
            crop: <[usize; 4]>::try_from(self.frame_crop.as_slice()).ok(),
        }
    }
}
