//! The GIF of greedy episodes: each chosen frame drawn by the env's scene
//! and, for a pixel env, beside it the frames the network receives.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::greedy::Moment;
use super::{Edges, EvalOptions, GifReport};
use crate::envs::EnvId;
use crate::error::{Error, Result};
use crate::render::{self, Canvas, gif::GifWriter};
use crate::run_dir::RunDir;

/// Draws the chosen frames and feeds them to the GIF: the scene, and for a
/// pixel env, beside it, the frames the network receives (the grey stack
/// at its own resolution, each pixel a `zoom` × `zoom` block).
pub struct Recorder {
    scene: render::Scene,
    /// The scene alone, then the whole GIF frame.
    scene_canvas: Canvas,
    canvas: Canvas,
    view: Option<AgentView>,
    writer: GifWriter,
    path: PathBuf,
    episodes: usize,
    every: usize,
    /// Env steps between two recorded moments (a pixel env's action repeat).
    steps_per_frame: usize,
    delay_cs: u16,
    frame_count: usize,
    /// The label's episode, step and return, and env steps since they were set.
    label: (usize, usize, f64),
    label_age: usize,
    draw_time: Duration,
    encode_time: Duration,
}

impl Recorder {
    /// `steps_per_frame`: env steps between two recorded moments (a pixel
    /// env's action repeat), so the GIF plays at the env's real speed.
    /// `pixels`: a pixel env's settings (its frames are drawn beside the scene).
    pub fn new(
        path: &Path,
        env: EnvId,
        steps_per_frame: usize,
        pixels: Option<crate::pixels::PixelSettings>,
        opts: &EvalOptions,
    ) -> Result<Self> {
        // A pixel env is drawn as the env it wraps, at full size.
        let scene = env.scene().ok_or_else(|| {
            Error::Input(format!(
                "--gif draws trainer's own scenes; {env} has none (Gymnasium's and registered envs are not drawn)"
            ))
        })?;
        let delay_cs = ((100.0 * (opts.gif_every * steps_per_frame) as f64) / scene.fps as f64)
            .round()
            .max(1.0) as u16;
        // At a smaller scale the scene is drawn straight at that size, each
        // pixel the exact area it covers (as a pixel env's frames are), or
        // crisp, the colour of a shape that covers half of it.
        let scale = opts.gif_scale.clamp(0.25, 1.0);
        let at = |n: usize| ((n as f64 * scale).round() as usize).max(1);
        let (scene_width, height) = (at(scene.width), at(scene.height));
        let crisp = opts.gif_edges == Edges::Crisp;
        let scene_canvas = if scale < 1.0 {
            Canvas::scaled(scene_width, height, scene.width, scene.height)
        } else {
            Canvas::new(scene.width, scene.height)
        }
        .crisp(crisp);
        let mut palette = render::gif::scene_palette(scene.colors, crisp);
        let view = pixels.map(|p| AgentView::new(p, (scene_width, height)));
        if view.is_some() {
            // The panel's ground right after the scene's colours (64 even
            // grey levels need not hold it; blends past it may give way).
            let ground = [PANEL_GROUND; 3];
            if !palette.contains(&ground) {
                palette.insert(scene.colors.len().min(palette.len()), ground);
            }
            palette = render::gif::with_greys(palette, 64);
        }
        let width = scene_width + view.as_ref().map_or(0, |v| v.width());
        Ok(Self {
            scene,
            scene_canvas,
            canvas: Canvas::new(width, height),
            view,
            writer: GifWriter::with_palette(path, width, height, palette)?,
            path: path.to_path_buf(),
            episodes: opts.gif_episodes.unwrap_or(usize::MAX),
            every: opts.gif_every,
            steps_per_frame,
            delay_cs,
            frame_count: 0,
            label: (1, 0, 0.0),
            label_age: 0,
            draw_time: Duration::ZERO,
            encode_time: Duration::ZERO,
        })
    }

    pub fn observe(&mut self, m: &Moment) -> Result<()> {
        if m.episode >= self.episodes || !m.t.is_multiple_of(self.every) {
            return Ok(());
        }
        let started = Instant::now();
        (self.scene.draw)(&m.env.state(), &mut self.scene_canvas);
        // The label's numbers move five times a second (and at an episode's
        // first and last frame): a counter changing at 50 fps cannot be read,
        // and one redrawn every frame would stretch every frame's changed
        // rectangle from the corner to the cart, tripling the GIF.
        let refresh = (self.scene.fps as usize / 5).max(1);
        if m.t == 0 || m.done || self.label_age >= refresh {
            self.label = (m.episode + 1, m.t, m.total);
            self.label_age = 0;
        }
        // Counted in env steps, so the label moves as often on a pixel run.
        self.label_age += self.every * self.steps_per_frame;
        let (episode, t, total) = self.label;
        // The long label is 32 characters of 6 pixels at most: doubled where
        // the scene is 400 wide; a narrow scene (Catch's board) gets a short one.
        let long = format!("EPISODE {episode}  STEP {t}  RETURN {total}");
        let (label, scale) = match self.scene_canvas.width {
            w if w >= 400 => (long, 2),
            w if w >= 200 => (long, 1),
            _ => (format!("E{episode} T{t} R{total}"), 1),
        };
        self.scene_canvas.text(8, 8, scale, &label, self.scene.ink);
        blit(&self.scene_canvas, &mut self.canvas, 0, 0);
        if let Some(view) = &self.view {
            view.draw(m.obs, &mut self.canvas, self.scene_canvas.width);
        }
        self.draw_time += started.elapsed();
        let started = Instant::now();
        self.writer.add(&self.canvas, self.delay_cs)?;
        self.encode_time += started.elapsed();
        self.frame_count += 1;
        Ok(())
    }

    pub fn finish(self, run: &RunDir) -> Result<GifReport> {
        let frames = self.frame_count;
        self.writer.finish()?;
        let name = self
            .path
            .file_name()
            .map(PathBuf::from)
            .unwrap_or_else(|| "eval.gif".into());
        let copy = run.root.join(name);
        let same = std::fs::canonicalize(&copy).ok() == std::fs::canonicalize(&self.path).ok();
        if !same {
            std::fs::copy(&self.path, &copy).map_err(|e| Error::io(&copy, e))?;
        }
        let per = |d: Duration| d.as_secs_f64() * 1e6 / frames.max(1) as f64;
        Ok(GifReport {
            bytes: std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0),
            path: self.path,
            copy,
            frames,
            width: self.canvas.width,
            height: self.canvas.height,
            draw_us_per_frame: per(self.draw_time),
            encode_us_per_frame: per(self.encode_time),
        })
    }
}

/// Copies `from` into `to` with its top-left corner at (`x`, `y`).
fn blit(from: &Canvas, to: &mut Canvas, x: usize, y: usize) {
    for row in 0..from.height.min(to.height.saturating_sub(y)) {
        let width = from.width.min(to.width.saturating_sub(x));
        let src = row * from.width * 3;
        let dst = ((y + row) * to.width + x) * 3;
        to.pixels[dst..dst + width * 3].copy_from_slice(&from.pixels[src..src + width * 3]);
    }
}

/// How a pixel agent's observation is laid out beside the scene: the
/// `stack` frames of `width` × `height` grey levels in a grid of two columns
/// (one for a single frame), each pixel a `zoom` × `zoom` block, `GAP` pixels apart.
struct AgentView {
    width: usize,
    height: usize,
    stack: usize,
    columns: usize,
    zoom: usize,
}

const GAP: usize = 8;
/// The panel's mid-grey ground, around and between the frames.
const PANEL_GROUND: u8 = 96;

impl AgentView {
    /// The largest whole zoom at which the grid fits the scene's height and
    /// is no wider than the scene's longer side (wide frames would otherwise
    /// make the panel several scenes wide).
    fn new(p: crate::pixels::PixelSettings, (width, height): (usize, usize)) -> Self {
        let columns = p.frame_stack.min(2);
        let rows = p.frame_stack.div_ceil(columns);
        let fits =
            |room: usize, count: usize, side: usize| room.saturating_sub(GAP * (count + 1)) / (count * side);
        let zoom = fits(height, rows, p.frame_size)
            .min(fits(width.max(height), columns, p.frame_width))
            .max(1);
        Self {
            width: p.frame_width,
            height: p.frame_size,
            stack: p.frame_stack,
            columns,
            zoom,
        }
    }

    /// Width of the panel, gaps included.
    fn width(&self) -> usize {
        self.columns * (self.width * self.zoom + GAP) + GAP
    }

    /// Draws the stack `obs` (oldest frame first, grey levels in [0, 255])
    /// into `canvas` from column `left` on, on a mid-grey ground.
    fn draw(&self, obs: &[f32], canvas: &mut Canvas, left: usize) {
        for y in 0..canvas.height {
            let row = (y * canvas.width + left) * 3;
            canvas.pixels[row..row + self.width() * 3].fill(PANEL_GROUND);
        }
        let frame = self.width * self.height;
        for (k, grey) in obs.chunks(frame).take(self.stack).enumerate() {
            let (x0, y0) = (
                left + GAP + (k % self.columns) * (self.width * self.zoom + GAP),
                GAP + (k / self.columns) * (self.height * self.zoom + GAP),
            );
            for (i, &g) in grey.iter().enumerate() {
                let g = g.clamp(0.0, 255.0) as u8;
                let (px, py) = (
                    x0 + (i % self.width) * self.zoom,
                    y0 + (i / self.width) * self.zoom,
                );
                for dy in 0..self.zoom {
                    let at = ((py + dy) * canvas.width + px) * 3;
                    if let Some(block) = canvas.pixels.get_mut(at..at + self.zoom * 3) {
                        block.fill(g);
                    }
                }
            }
        }
    }
}
