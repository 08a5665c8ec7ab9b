//! `trainer eval`: load a run folder's config and weights, play greedy
//! episodes, report them (stdout, `eval.json`, TensorBoard) and, with
//! `--gif`, record them as an animated GIF drawn by our rasteriser.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::agent::tabular::QTable;
use crate::config::Config;
use crate::env::EnvId;
use crate::envs;
use anyhow::Context as _;

use crate::checkpoint::load_network;
use crate::error::{Error, Result};
use crate::greedy::{self, EvalSummary, FINAL_EVAL_SEED_OFFSET, Moment};
use crate::interrupt;
use crate::metrics::{EventWriter, MetricsCsv};
use crate::render::{self, Canvas, gif::GifWriter};
use crate::run_dir::{RunDir, Which, open_run};

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct EvalArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// Which weights: the best greedy evaluation during training, or the last.
    #[arg(long, value_enum, default_value = "best")]
    pub checkpoint: Which,
    /// Greedy episodes to play.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: u64,
    /// Step cap per episode.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_steps: u64,
    /// Seed of the evaluation episodes (default: the run's final-evaluation seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Record the episodes as an animated GIF here (a copy goes into the run folder).
    #[arg(long, value_name = "FILE")]
    pub gif: Option<PathBuf>,
    /// Record only the first N episodes into the GIF.
    #[arg(long, value_name = "N", requires = "gif", value_parser = clap::value_parser!(u64).range(1..))]
    pub gif_episodes: Option<u64>,
    /// Keep every K-th frame in the GIF (each shown K times as long).
    #[arg(long, value_name = "K", default_value_t = 1, requires = "gif", value_parser = clap::value_parser!(u64).range(1..))]
    pub gif_every: u64,
    /// Draw the GIF's scene at this fraction of its full size (0.25 to 1;
    /// 0.5 halves each side, for a smaller file).
    #[arg(long, value_name = "S", default_value_t = 1.0, requires = "gif", value_parser = gif_scale)]
    pub gif_scale: f64,
    /// The GIF scene's edges: crisp (no anti-aliasing, the scene's own
    /// colours: a file about a third the size) or smooth (anti-aliased).
    #[arg(long, value_enum, default_value = "crisp", requires = "gif")]
    pub gif_edges: Edges,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A `--gif-scale` value: a number from 0.25 to 1. A clap value parser,
/// whose error clap prints after the flag's name (hence `String`).
fn gif_scale(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if (0.25..=1.0).contains(&s) => Ok(s),
        _ => Err("expected a number from 0.25 to 1 (the scene's full size)".to_string()),
    }
}

/// How a GIF's scene draws its edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Edges {
    /// No anti-aliasing: the scene's own colours, about a third of the file
    /// (10 CartPole episodes at 600 × 400: 1.3 MB against 4.2 MB).
    Crisp,
    /// Anti-aliased, as the pixel observations are drawn.
    Smooth,
}

/// What to evaluate and record.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub run: PathBuf,
    pub checkpoint: Which,
    pub episodes: usize,
    pub max_steps: usize,
    /// Seed of the evaluation env (default: the run's final-evaluation seed).
    pub seed: Option<u64>,
    pub gif: Option<PathBuf>,
    /// Episodes recorded into the GIF (default: all).
    pub gif_episodes: Option<usize>,
    /// Keep every k-th frame.
    pub gif_every: usize,
    /// The scene drawn at this fraction of its full size (0.25 to 1).
    pub gif_scale: f64,
    /// The scene's edges: crisp (the default) or anti-aliased.
    pub gif_edges: Edges,
}

/// A written GIF.
#[derive(Debug, Clone, Serialize)]
pub struct GifReport {
    pub path: PathBuf,
    /// The copy in the run folder.
    pub copy: PathBuf,
    pub frames: usize,
    pub bytes: u64,
    pub width: usize,
    pub height: usize,
    /// Mean microseconds to draw one frame (scene only).
    pub draw_us_per_frame: f64,
    /// Mean microseconds to palette-map and encode one frame.
    pub encode_us_per_frame: f64,
}

/// What an evaluation found: `eval.json`'s fields, the run and the GIF.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub run: PathBuf,
    #[serde(flatten)]
    pub summary: EvalSummary,
    pub gif: Option<GifReport>,
}

/// `trainer eval`: evaluates a run folder, prints the report (text or
/// JSON), then records it in the run folder (`eval.json`, a TensorBoard
/// point). A folder it cannot write still gets its returns printed.
/// Ctrl-C (or SIGTERM) stops it between episodes: nothing is recorded, a
/// GIF under way is removed, and the exit code is 130 (143).
pub fn run(args: EvalArgs) -> anyhow::Result<u8> {
    interrupt::install();
    let run = match args.run {
        Some(dir) => dir,
        None => {
            let newest = newest_run(Path::new("runs"))?;
            eprintln!(
                "eval: no --run given; using the newest run folder, {}",
                newest.display()
            );
            newest
        }
    };
    let opts = EvalOptions {
        run,
        checkpoint: args.checkpoint,
        episodes: args.episodes as usize,
        max_steps: args.max_steps as usize,
        seed: args.seed,
        gif: args.gif,
        gif_episodes: args.gif_episodes.map(|n| n as usize),
        gif_every: args.gif_every as usize,
        gif_scale: args.gif_scale,
        gif_edges: args.gif_edges,
    };
    // eval.json and the GIF's copy go into the run folder: one writer at a
    // time. A folder this process may not write is still evaluated.
    let _lock = match opts
        .run
        .is_dir()
        .then(|| crate::group::lock_run_folder(&opts.run))
    {
        Some(Ok(lock)) => Some(lock),
        Some(Err(e @ Error::Input(_))) => return Err(e.into()),
        _ => None,
    };
    let report = evaluate(&opts);
    if interrupt::requested() {
        eprintln!("interrupted ({}); nothing recorded", interrupt::signal_name());
        return Ok(interrupt::exit_code());
    }
    let report = report?;
    print_report(&report, args.json)?;
    record(&report).context("the evaluation above was printed but not recorded in the run folder")?;
    Ok(0)
}

/// The report on stdout: JSON on one line, or a line per episode.
fn print_report(report: &EvalReport, json: bool) -> Result<()> {
    if json {
        let json = serde_json::to_string(report).map_err(|e| Error::Input(e.to_string()))?;
        println!("{json}");
        return Ok(());
    }
    println!(
        "{} ({} episodes, seed {})",
        report.summary.checkpoint.display(),
        report.summary.episodes,
        report.summary.seed
    );
    for (i, r) in report.summary.returns.iter().enumerate() {
        println!("episode {:>3}: return {r}", i + 1);
    }
    println!("mean {:.1} ± {:.1}", report.summary.mean, report.summary.std);
    if let Some(gif) = &report.gif {
        println!(
            "gif: {} ({} frames, {}×{}, {:.1} MB; {:.0} µs to draw and {:.0} µs to encode a frame); copy in {}",
            gif.path.display(),
            gif.frames,
            gif.width,
            gif.height,
            gif.bytes as f64 / 1e6,
            gif.draw_us_per_frame,
            gif.encode_us_per_frame,
            gif.copy.display()
        );
    }
    Ok(())
}

/// The newest run folder (by its config.toml's modification time) under `root`.
pub fn newest_run(root: &Path) -> Result<PathBuf> {
    let entries = std::fs::read_dir(root).map_err(|_| {
        Error::Input(format!(
            "no --run given and no run folders under {}/",
            root.display()
        ))
    })?;
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let modified = e.path().join("config.toml").metadata().ok()?.modified().ok()?;
            Some((modified, e.path()))
        })
        .max()
        .map(|(_, p)| p)
        .ok_or_else(|| {
            Error::Input(format!(
                "no --run given and no run folders under {}/",
                root.display()
            ))
        })
}

/// A greedy policy: observation in, action out.
type Policy = Box<dyn Fn(&[f32]) -> usize>;

/// The greedy policy of a saved network or table.
fn load_policy(cfg: &Config, weights: &Path, n_actions: usize) -> Result<Policy> {
    if cfg.common.algo.is_tabular() {
        let disc = cfg.discretizer()?;
        let table = QTable::load(weights, disc.n_states(), n_actions)?;
        Ok(Box::new(move |obs: &[f32]| table.greedy(disc.index(obs))))
    } else {
        let net = load_network(cfg, weights)?;
        Ok(Box::new(move |obs: &[f32]| net.greedy_action(obs)))
    }
}

/// Runs the evaluation `opts` describes.
pub fn evaluate(opts: &EvalOptions) -> Result<EvalReport> {
    let (cfg, weights) = open_run(&opts.run, opts.checkpoint)?;
    let run = RunDir {
        root: opts.run.clone(),
    };
    let seed = opts
        .seed
        .unwrap_or(cfg.common.seed.wrapping_add(FINAL_EVAL_SEED_OFFSET));
    let mut env = envs::make(cfg.common.env, seed, cfg.pixel_settings())?;
    let policy = load_policy(&cfg, &weights, env.n_actions())?;

    let mut recorder = match &opts.gif {
        Some(path) => {
            let repeat = if cfg.common.env.is_pixels() {
                cfg.pixels.action_repeat
            } else {
                1
            };
            let pixels = cfg.common.env.is_pixels().then(|| cfg.pixel_settings());
            Some(Recorder::new(path, cfg.common.env, repeat, pixels, opts)?)
        }
        None => None,
    };
    let mut observe = |m: Moment| match recorder.as_mut() {
        Some(r) => r.observe(&m),
        None => Ok(()),
    };
    let returns =
        greedy::episode_returns_with(env.as_mut(), &policy, opts.episodes, opts.max_steps, &mut observe)?;
    if interrupt::requested() {
        // Cut short: the GIF under way is dropped (its temporary removed).
        return Err(Error::Input("the evaluation was interrupted".to_string()));
    }
    let gif = match recorder {
        Some(r) => Some(r.finish(&run)?),
        None => None,
    };
    Ok(EvalReport {
        run: opts.run.clone(),
        summary: EvalSummary::new(weights, seed, returns),
        gif,
    })
}

/// Writes the report's `eval.json` into its run folder, and its mean as an
/// `eval/episodic_return` point at the run's last step.
pub fn record(report: &EvalReport) -> Result<()> {
    let run = RunDir {
        root: report.run.clone(),
    };
    report.summary.write(&run.eval_json())?;
    let step = MetricsCsv::last_step(&run.metrics_csv()).unwrap_or(0);
    let mut events = EventWriter::create(&run.root)?;
    events.scalar("eval/episodic_return", report.summary.mean, step)?;
    events.flush()
}

/// Draws the chosen frames and feeds them to the GIF: the scene, and for a
/// pixel env, beside it, the frames the network receives (the grey stack
/// at its own resolution, each pixel a `zoom` × `zoom` block).
struct Recorder {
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
    fn new(
        path: &Path,
        env: EnvId,
        steps_per_frame: usize,
        pixels: Option<crate::pixels::PixelSettings>,
        opts: &EvalOptions,
    ) -> Result<Self> {
        // A pixel env is drawn as the env it wraps, at full size.
        let scene = render::scene(env).ok_or_else(|| {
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

    fn observe(&mut self, m: &Moment) -> Result<()> {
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

    fn finish(self, run: &RunDir) -> Result<GifReport> {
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
