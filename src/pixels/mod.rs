//! Pixel observations for any env with a scene, as the Atari DQN pipeline
//! prepares them: draw the state with our rasteriser straight at
//! `frame_width` × `frame_size` (each pixel the exact area of each shape it
//! covers: what drawing the full-size scene and averaging it down gives,
//! without drawing 240 000 pixels to keep 7 056), convert to greyscale,
//! stack the last `frame_stack`
//! frames, repeat each action `action_repeat` times summing the rewards,
//! and pass the summed reward on as it is (clipping, when asked for, is the
//! learner's: `train::dqn` clips what it stores, the reported returns stay raw).
//!
//! `cartpole-pixels` is `cartpole` seen this way (likewise `mountaincar-pixels`,
//! `acrobot-pixels`). The observation is the stack, oldest frame first, as
//! f32 grey levels in [0, 255]; the conv networks scale them to [0, 1].
//! At a reset the stack holds the first frame `frame_stack` times, as
//! Gymnasium's `FrameStackObservation` pads. `terminated` and `truncated`
//! pass through unchanged: a repeat stops at the step that ends the episode,
//! and the inner env's time limit stays the only truncation.
//!
//! A Gymnasium env with image observations (`gym:ALE/Pong-v5`) goes through
//! the same pipeline: its own frame (RGB or grey) stands in for the scene.

use std::collections::VecDeque;

use crate::env::{Env, EnvError, Step};
use crate::render::{Canvas, Scene};

/// How the wrapper turns states into observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelSettings {
    /// The frame's height in pixels.
    pub frame_size: usize,
    /// The frame's width in pixels.
    pub frame_width: usize,
    pub frame_stack: usize,
    pub action_repeat: usize,
    /// The part `[x0, y0, x1, y1]` of the scene (or the env's image) the
    /// frame shows, in its pixels, x right and y down; `None`: all of it.
    pub crop: Option<[usize; 4]>,
}

impl Default for PixelSettings {
    /// The Atari DQN values: 84 × 84, 4 frames, each action 4 times.
    fn default() -> Self {
        Self {
            frame_size: 84,
            frame_width: 84,
            frame_stack: 4,
            action_repeat: 4,
            crop: None,
        }
    }
}

/// Where the full-size frame comes from.
enum Source {
    /// Our scene, drawn from the inner env's state.
    Scene(Scene),
    /// The inner env's own observation: an image of this many channels (1 or 3).
    Image { channels: usize },
}

/// `crop` where it lies inside a `width` × `height` source and encloses
/// some of it, else the whole source (the config refuses such crops; this
/// keeps a `PixelSettings` made in code from reading outside the frame).
fn crop_within(crop: Option<[usize; 4]>, width: usize, height: usize) -> [usize; 4] {
    crop.filter(|&c| crop_fits(c, width, height))
        .unwrap_or([0, 0, width, height])
}

/// True when `[x0, y0, x1, y1]` lies inside a `width` × `height` source and
/// encloses some of it (the config's check of `frame_crop` too).
pub fn crop_fits([x0, y0, x1, y1]: [usize; 4], width: usize, height: usize) -> bool {
    x0 < x1 && y0 < y1 && x1 <= width && y1 <= height
}

/// An env observed through its scene (or its own images).
pub struct PixelEnv {
    inner: Box<dyn Env>,
    name: &'static str,
    source: Source,
    settings: PixelSettings,
    /// The RGB frame: the scene drawn at the frame's size, or an image source's full-size frame.
    canvas: Canvas,
    /// The inner env's last observation (an image source's frame).
    last_obs: Vec<f32>,
    /// For each output column (row), the source columns (rows) it averages
    /// (an image source's box filter; a scene is drawn at the frame's size).
    columns: Vec<(usize, usize)>,
    rows: Vec<(usize, usize)>,
    /// The last `frame_stack` frames, oldest first.
    frames: VecDeque<Vec<u8>>,
}

impl PixelEnv {
    /// `inner`, seen through `scene` (which draws its state), named `name`.
    pub fn new(inner: Box<dyn Env>, name: &'static str, scene: Scene, settings: PixelSettings) -> Self {
        let (width, height) = (scene.width, scene.height);
        let mut env = Self::with_source(inner, name, Source::Scene(scene), width, height, settings);
        let [x0, y0, x1, y1] = crop_within(settings.crop, width, height).map(|v| v as f64);
        env.canvas = Canvas::window(settings.frame_width, settings.frame_size, [x0, y0, x1, y1]);
        env
    }

    /// `inner`, whose observations are images of `(height, width, channels)`, seen as frames.
    pub fn from_images(
        inner: Box<dyn Env>,
        name: &'static str,
        (height, width, channels): (usize, usize, usize),
        settings: PixelSettings,
    ) -> Self {
        Self::with_source(inner, name, Source::Image { channels }, width, height, settings)
    }

    fn with_source(
        inner: Box<dyn Env>,
        name: &'static str,
        source: Source,
        width: usize,
        height: usize,
        settings: PixelSettings,
    ) -> Self {
        // Each output pixel averages the source pixels of [start, end) it covers.
        let spans = |start: usize, end: usize, to: usize| -> Vec<(usize, usize)> {
            let from = end.saturating_sub(start).max(1);
            (0..to)
                .map(|i| {
                    let lo = start + i * from / to;
                    let hi = (start + (i + 1) * from / to).max(lo + 1);
                    (lo, hi)
                })
                .collect()
        };
        let [x0, y0, x1, y1] = crop_within(settings.crop, width, height);
        Self {
            columns: spans(x0, x1, settings.frame_width),
            rows: spans(y0, y1, settings.frame_size),
            canvas: Canvas::new(width, height),
            last_obs: Vec::new(),
            frames: VecDeque::with_capacity(settings.frame_stack),
            inner,
            name,
            source,
            settings,
        }
    }

    /// An image source's full-size frame into the canvas.
    fn fill_canvas(&mut self) {
        match &self.source {
            Source::Scene(_) => {}
            Source::Image { channels } => {
                let pixels = &mut self.canvas.pixels;
                let grey = |v: f32| v.clamp(0.0, 255.0) as u8;
                if *channels == 3 && self.last_obs.len() == pixels.len() {
                    for (p, &v) in pixels.iter_mut().zip(&self.last_obs) {
                        *p = grey(v);
                    }
                } else if self.last_obs.len() * 3 == pixels.len() {
                    for (p, &v) in pixels.chunks_exact_mut(3).zip(&self.last_obs) {
                        p.fill(grey(v));
                    }
                }
            }
        }
    }

    /// The newest frame, greyscale by ITU-R BT.601 luma (as OpenCV's and
    /// Atari wrappers' `cvtColor`): the scene drawn at the frame's size, or
    /// the env's image with each output pixel the mean of the source pixels it covers.
    fn render_frame(&mut self) -> Vec<u8> {
        if let Source::Scene(scene) = &self.source {
            (scene.draw)(&self.inner.state(), &mut self.canvas);
            return self
                .canvas
                .pixels
                .chunks_exact(3)
                .map(|p| ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32 + 500) / 1000) as u8)
                .collect();
        }
        self.fill_canvas();
        let (width, pixels) = (self.canvas.width, &self.canvas.pixels);
        let mut frame = Vec::with_capacity(self.rows.len() * self.columns.len());
        for &(y0, y1) in &self.rows {
            for &(x0, x1) in &self.columns {
                let mut sum = 0u32;
                for y in y0..y1 {
                    let row = &pixels[(y * width + x0) * 3..(y * width + x1) * 3];
                    for px in row.chunks_exact(3) {
                        sum += 299 * px[0] as u32 + 587 * px[1] as u32 + 114 * px[2] as u32;
                    }
                }
                let count = ((y1 - y0) * (x1 - x0)) as u32 * 1000;
                frame.push(((sum + count / 2) / count) as u8);
            }
        }
        frame
    }

    /// The stack as the observation vector, oldest frame first.
    fn observation(&self) -> Vec<f32> {
        self.frames
            .iter()
            .flat_map(|f| f.iter().map(|&g| g as f32))
            .collect()
    }

    /// Fills the stack with the current frame, as after a reset.
    fn restart_stack(&mut self) -> Vec<f32> {
        let frame = self.render_frame();
        self.frames.clear();
        for _ in 0..self.settings.frame_stack {
            self.frames.push_back(frame.clone());
        }
        self.observation()
    }
}

impl Env for PixelEnv {
    fn name(&self) -> &'static str {
        self.name
    }

    fn observation_dim(&self) -> usize {
        self.settings.frame_stack * self.settings.frame_size * self.settings.frame_width
    }

    fn n_actions(&self) -> usize {
        self.inner.n_actions()
    }

    /// The inner limit in agent steps: each agent step is `action_repeat` env steps.
    fn max_episode_steps(&self) -> Option<usize> {
        let limit = self.inner.max_episode_steps()?;
        Some(limit.div_ceil(self.settings.action_repeat))
    }

    fn reward_threshold(&self) -> f64 {
        self.inner.reward_threshold()
    }

    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        vec![[0.0, 255.0]; self.observation_dim()]
    }

    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        self.last_obs = self.inner.reset()?;
        Ok(self.restart_stack())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let mut reward = 0.0;
        let (mut terminated, mut truncated) = (false, false);
        for _ in 0..self.settings.action_repeat {
            let step = self.inner.step(action)?;
            reward += step.reward;
            (terminated, truncated) = (step.terminated, step.truncated);
            self.last_obs = step.obs;
            if terminated || truncated {
                break;
            }
        }
        let frame = self.render_frame();
        self.frames.pop_front();
        self.frames.push_back(frame);
        Ok(Step {
            obs: self.observation(),
            reward,
            terminated,
            truncated,
        })
    }

    fn state(&self) -> Vec<f64> {
        self.inner.state()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        self.last_obs = self.inner.set_state(state)?;
        Ok(self.restart_stack())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::CartPole;
    use crate::env::TimeLimit;
    use crate::envs::EnvId;

    fn small() -> PixelSettings {
        PixelSettings {
            frame_size: 42,
            frame_width: 50,
            frame_stack: 3,
            action_repeat: 2,
            crop: None,
        }
    }

    fn wrapped(seed: u64, settings: PixelSettings) -> PixelEnv {
        let inner = TimeLimit::new(
            Box::new(CartPole::new(seed)),
            crate::env::cartpole::MAX_EPISODE_STEPS,
        );
        PixelEnv::new(
            Box::new(inner),
            "cartpole-pixels",
            crate::render::cartpole::SCENE,
            settings,
        )
    }

    #[test]
    fn frames_shift_through_the_stack_and_each_action_repeats() {
        let settings = small();
        let frame = settings.frame_size * settings.frame_width;
        let mut env = wrapped(3, settings);
        let mut plain = CartPole::new(3);
        let first = env.reset().expect("reset");
        plain.reset().expect("reset");
        assert_eq!(first.len(), 3 * frame);
        assert_eq!(
            &first[..frame],
            &first[2 * frame..],
            "a reset stacks the first frame"
        );
        let mut previous = first;
        // Balanced pushes keep the pole up for all six steps.
        let actions = [1, 0, 0, 1, 1, 0];
        for (t, &a) in actions.iter().enumerate() {
            let step = env.step(a).expect("step");
            let mut inner_reward = 0.0;
            for _ in 0..2 {
                inner_reward += plain.step(a).expect("step").reward;
            }
            assert_eq!(
                env.state(),
                plain.state(),
                "step {t}: the inner env took the action twice"
            );
            assert_eq!(step.reward, inner_reward);
            assert!(!step.done(), "step {t}: the episode should still run");
            assert_eq!(
                &step.obs[..2 * frame],
                &previous[frame..],
                "step {t}: the stack shifted by one"
            );
            assert_ne!(
                &step.obs[2 * frame..],
                &previous[2 * frame..],
                "step {t}: a new frame"
            );
            previous = step.obs;
        }
    }

    #[test]
    fn the_frame_is_the_scene_in_grey_and_the_cart_is_where_the_state_says() {
        let mut env = wrapped(0, PixelSettings::default());
        let obs = env.set_state(&[0.0, 0.0, 0.0, 0.0]).expect("state");
        let frame = &obs[3 * 84 * 84..];
        // The white background is 255, the black cart dark; at x = 0 the cart
        // sits in the middle columns, around Gymnasium's cart height (y 100
        // px from the bottom of 400, so row ≈ 84 · 300/400 = 63).
        assert_eq!(frame[0], 255.0);
        let cart_row = 63;
        let dark: Vec<usize> = (0..84).filter(|&x| frame[cart_row * 84 + x] < 60.0).collect();
        assert!(!dark.is_empty(), "no dark cart pixels on row {cart_row}");
        let centre = (dark[0] + dark[dark.len() - 1]) as f64 / 2.0;
        assert!((centre - 41.5).abs() <= 1.0, "cart centred at column {centre}");
        let right = env.set_state(&[1.0, 0.0, 0.0, 0.0]).expect("state");
        let frame = &right[3 * 84 * 84..];
        let dark: Vec<usize> = (0..84).filter(|&x| frame[cart_row * 84 + x] < 60.0).collect();
        assert!(!dark.is_empty(), "no dark cart pixels at x = 1");
        // 1 m is 125 px of 600, i.e. 17.5 of 84 columns.
        let moved = (dark[0] + dark[dark.len() - 1]) as f64 / 2.0 - centre;
        assert!((moved - 17.5).abs() <= 1.0, "moved {moved} columns");
    }

    #[test]
    fn termination_and_truncation_pass_through_and_repeats_stop_at_the_end() {
        let mut env = wrapped(0, small());
        env.reset().expect("reset");
        // Pushing one way knocks the pole over: terminated, never truncated.
        let mut steps = 0;
        let end = loop {
            let step = env.step(1).expect("step");
            steps += 1;
            if step.done() {
                break step;
            }
        };
        assert!(end.terminated && !end.truncated);
        let mut plain = CartPole::new(0);
        plain.reset().expect("reset");
        let mut inner_steps = 0;
        while !plain.step(1).expect("step").done() {
            inner_steps += 1;
        }
        assert_eq!(
            steps,
            (inner_steps + 1usize).div_ceil(2),
            "the repeat stopped at the last step"
        );
        assert_eq!(env.max_episode_steps(), Some(250));
    }

    /// The part `[x0, y0, x1, y1]` of the big frame averaged over each
    /// pixel's exact footprint in a `width` × `height` frame (fractional
    /// source pixels weighted by their overlap), in luma.
    fn box_filtered(big: &Canvas, (width, height): (usize, usize), [x0, y0, x1, y1]: [usize; 4]) -> Vec<f64> {
        let luma = |x: usize, y: usize| {
            let p = big.pixel(x, y);
            (299.0 * p[0] as f64 + 587.0 * p[1] as f64 + 114.0 * p[2] as f64) / 1000.0
        };
        let weights = |i: usize, start: usize, end: usize, size: usize| -> Vec<(usize, f64)> {
            let from = (end - start) as f64;
            let (lo, hi) = (
                start as f64 + i as f64 * from / size as f64,
                start as f64 + (i + 1) as f64 * from / size as f64,
            );
            (lo.floor() as usize..(hi.ceil() as usize).min(end))
                .map(|j| (j, (hi.min(j as f64 + 1.0) - lo.max(j as f64)).max(0.0)))
                .collect()
        };
        let mut out = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let (mut sum, mut area) = (0.0, 0.0);
                for &(sy, wy) in &weights(y, y0, y1, height) {
                    for &(sx, wx) in &weights(x, x0, x1, width) {
                        sum += wx * wy * luma(sx, sy);
                        area += wx * wy;
                    }
                }
                out.push(sum / area);
            }
        }
        out
    }

    #[test]
    fn frames_drawn_at_their_size_match_the_big_scene_box_filtered() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for id in [
            EnvId::CartPolePixels,
            EnvId::MountainCarPixels,
            EnvId::AcrobotPixels,
            EnvId::CatchPixels,
        ] {
            let scene = id.scene().expect("scene");
            let whole = [0, 0, scene.width, scene.height];
            // A crop: CartPole's band from the pole's highest tip to below the
            // cart, squeezed unevenly into the square or kept nearer its shape
            // in a wide frame; elsewhere an inner part.
            let crop = match id {
                EnvId::CartPolePixels => [0, 160, 600, 320],
                _ => [
                    scene.width / 8,
                    scene.height / 4,
                    scene.width * 7 / 8,
                    scene.height,
                ],
            };
            for (size, crop) in [
                ((84, 84), whole),
                ((40, 40), whole),
                ((60, 60), crop),
                ((124, 36), crop),
            ] {
                let settings = PixelSettings {
                    frame_width: size.0,
                    frame_size: size.1,
                    frame_stack: 1,
                    action_repeat: 1,
                    crop: (crop != whole).then_some(crop),
                };
                let mut env = crate::envs::make(id, 0, settings).expect("builds");
                let (mut worst, mut total, mut count) = (0f64, 0f64, 0usize);
                let mut off = 0usize;
                for _ in 0..20 {
                    env.reset().expect("reset");
                    for _ in 0..rng.random_range(0..30) {
                        let a = rng.random_range(0..env.n_actions());
                        if env.step(a).expect("step").done() {
                            env.reset().expect("reset");
                        }
                    }
                    let state = env.state();
                    let small = env.set_state(&state).expect("its own state");
                    let mut big = Canvas::new(scene.width, scene.height);
                    (scene.draw)(&state, &mut big);
                    for (s, b) in small.iter().zip(box_filtered(&big, size, crop)) {
                        let d = (*s as f64 - b).abs();
                        off += usize::from(d > 4.0);
                        worst = worst.max(d);
                        total += d;
                        count += 1;
                    }
                }
                let mean = total / count as f64;
                let share = off as f64 / count as f64;
                eprintln!(
                    "{id} at {size:?} of {crop:?}: worst {worst:.1}, mean {mean:.3}, share over 4 levels {share:.5}"
                );
                // The big frame's own edges are anti-aliased by distance, not
                // area (a few levels); where two shapes' edges share a small
                // pixel (the axle on the pole, MountainCar's hill segments at their
                // joints), coverage blending counts the
                // overlap twice (up to ~40 levels, a handful of pixels a frame).
                assert!(
                    worst <= 48.0 && mean <= 0.15 && share <= 0.008,
                    "{id} at {size:?} of {crop:?}: worst {worst:.1}, mean {mean:.3}, {share:.5} of pixels off by more than 4"
                );
            }
        }
    }
}
