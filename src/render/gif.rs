//! Animated GIFs of rendered frames, with one global palette.
//!
//! The palette is the scene's colours (a [`Canvas::crisp`] drawing uses no
//! others) or those and the blends between every pair of them (anti-aliased
//! edges are such blends), and each frame is mapped onto it through a
//! lookup table filled as colours appear. After the first frame only the
//! rectangle that changed is stored, and inside it the pixels that did not
//! change are transparent, which LZW packs into almost nothing: that is
//! what keeps a 5 000-frame CartPole GIF shareable. The transparent index
//! is the one right after the palette's colours, so a frame of a crisp
//! scene's 4 colours has an LZW minimum code size of 3, not 8: its codes
//! start 4 bits wide, not 9.
//! The rectangle is found on the RGB frames (row slices compared, so memcmp
//! does the work) and only its pixels are palette-mapped and compressed,
//! so a frame costs about what changed in it, not the whole canvas.

use std::borrow::Cow;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use gif::{DisposalMethod, Encoder, Frame, Repeat};

use super::canvas::{Canvas, Rgb};
use crate::error::{Error, Result};
use crate::files::Partial;

/// The most colours a palette holds: one of a GIF's 256 indices stays
/// free to mean "unchanged from the last frame".
const MAX_COLORS: usize = 255;

/// Up to 255 colours: the scene's, plus evenly spaced blends of each pair.
pub fn palette(colors: &[Rgb]) -> Vec<Rgb> {
    let mut out: Vec<Rgb> = Vec::new();
    let add = |c: Rgb, out: &mut Vec<Rgb>| {
        if out.len() < MAX_COLORS && !out.contains(&c) {
            out.push(c);
        }
    };
    for &c in colors {
        add(c, &mut out);
    }
    let pairs = (colors.len() * colors.len().saturating_sub(1) / 2).max(1);
    let levels = ((MAX_COLORS.saturating_sub(colors.len())) / pairs).max(1) + 1;
    for i in 0..colors.len() {
        for j in i + 1..colors.len() {
            for k in 1..levels {
                let t = k as f64 / levels as f64;
                let mix = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * t).round() as u8;
                let (a, b) = (colors[i], colors[j]);
                add([mix(a[0], b[0]), mix(a[1], b[1]), mix(a[2], b[2])], &mut out);
            }
        }
    }
    out
}

/// The palette of a scene of `colors`: those alone where it is drawn
/// crisp, with their blends where anti-aliased.
pub fn scene_palette(colors: &[Rgb], crisp: bool) -> Vec<Rgb> {
    if crisp { colors.to_vec() } else { palette(colors) }
}

/// `palette` with `greys` evenly spaced grey levels added, black to white
/// (for the frames a pixel agent sees, drawn beside the scene), its last
/// colours given up where all would not fit.
pub fn with_greys(palette: Vec<Rgb>, greys: usize) -> Vec<Rgb> {
    let greys = greys.clamp(2, MAX_COLORS);
    let mut out = palette;
    out.truncate(MAX_COLORS - greys);
    for k in 0..greys {
        let g = (255 * k / (greys - 1)) as u8;
        if !out.contains(&[g, g, g]) {
            out.push([g, g, g]);
        }
    }
    out
}

/// Writes frames to an animated, looping GIF: under a temporary name until
/// [`GifWriter::finish`], so a GIF cut short (a full disk, an error, Ctrl-C)
/// is removed rather than left truncated.
pub struct GifWriter {
    path: PathBuf,
    partial: Partial,
    encoder: Encoder<BufWriter<File>>,
    palette: Vec<Rgb>,
    /// The index that means "unchanged": the first one past the palette.
    transparent: u8,
    /// Palette index + 1 for each 24-bit colour seen so far (0: not yet looked up).
    lookup: Vec<u8>,
    width: usize,
    height: usize,
    /// The last frame's RGB pixels.
    previous: Option<Vec<u8>>,
}

impl GifWriter {
    /// Creates `path` for `width` × `height` frames over `palette(colors)`
    /// (anti-aliased drawings).
    pub fn create(path: &Path, width: usize, height: usize, colors: &[Rgb]) -> Result<Self> {
        Self::with_palette(path, width, height, palette(colors))
    }

    /// As [`GifWriter::create`], over the colours `palette` (the first 255;
    /// a crisp drawing's are the scene's colours alone).
    pub fn with_palette(path: &Path, width: usize, height: usize, mut palette: Vec<Rgb>) -> Result<Self> {
        palette.truncate(MAX_COLORS);
        if palette.is_empty() {
            palette.push([255, 255, 255]);
        }
        let too_big = |_| {
            Error::Input(format!(
                "--gif {}: frames of {width}×{height} are too large",
                path.display()
            ))
        };
        let (w, h) = (
            u16::try_from(width).map_err(too_big)?,
            u16::try_from(height).map_err(too_big)?,
        );
        let mut flat: Vec<u8> = palette.iter().flatten().copied().collect();
        flat.resize(256 * 3, 0);
        let (partial, file) = Partial::create(path)?;
        let gif_error = |e: gif::EncodingError| gif_error(path, e);
        let mut encoder = Encoder::new(BufWriter::new(file), w, h, &flat).map_err(gif_error)?;
        encoder.set_repeat(Repeat::Infinite).map_err(gif_error)?;
        Ok(Self {
            path: path.to_path_buf(),
            partial,
            encoder,
            transparent: palette.len() as u8,
            palette,
            lookup: vec![0; 1 << 24],
            width,
            height,
            previous: None,
        })
    }

    fn index_of(&mut self, c: Rgb) -> u8 {
        let key = (c[0] as usize) << 16 | (c[1] as usize) << 8 | c[2] as usize;
        if self.lookup[key] == 0 {
            let nearest = self
                .palette
                .iter()
                .enumerate()
                .min_by_key(|(_, p)| (0..3).map(|i| (p[i] as i32 - c[i] as i32).pow(2)).sum::<i32>())
                .map_or(0, |(i, _)| i);
            self.lookup[key] = nearest as u8 + 1;
        }
        self.lookup[key] - 1
    }

    /// Appends a frame shown for `delay_cs` hundredths of a second.
    pub fn add(&mut self, canvas: &Canvas, delay_cs: u16) -> Result<()> {
        debug_assert_eq!((canvas.width, canvas.height), (self.width, self.height));
        let (w, h) = (self.width, self.height);
        let rgb = &canvas.pixels;
        let mut frame = match self.previous.take() {
            None => {
                let indices: Vec<u8> = rgb
                    .chunks_exact(3)
                    .map(|p| self.index_of([p[0], p[1], p[2]]))
                    .collect();
                Frame {
                    width: w as u16,
                    height: h as u16,
                    buffer: Cow::Owned(indices),
                    ..Frame::default()
                }
            }
            Some(prev) => {
                let (x0, y0, x1, y1) = changed_rectangle(&prev, rgb, w, h);
                let mut sub = Vec::with_capacity((x1 - x0) * (y1 - y0));
                for y in y0..y1 {
                    let row = (y * w + x0) * 3..(y * w + x1) * 3;
                    for (now, was) in rgb[row.clone()].chunks_exact(3).zip(prev[row].chunks_exact(3)) {
                        sub.push(if now == was {
                            self.transparent
                        } else {
                            self.index_of([now[0], now[1], now[2]])
                        });
                    }
                }
                self.previous = Some(prev);
                Frame {
                    left: x0 as u16,
                    top: y0 as u16,
                    width: (x1 - x0) as u16,
                    height: (y1 - y0) as u16,
                    transparent: Some(self.transparent),
                    buffer: Cow::Owned(sub),
                    ..Frame::default()
                }
            }
        };
        frame.delay = delay_cs;
        frame.dispose = DisposalMethod::Keep;
        self.encoder
            .write_frame(&frame)
            .map_err(|e| gif_error(&self.path, e))?;
        match &mut self.previous {
            Some(prev) => prev.copy_from_slice(rgb),
            None => self.previous = Some(rgb.clone()),
        }
        Ok(())
    }

    /// Ends the GIF (its trailer) and puts the file in place.
    pub fn finish(self) -> Result<()> {
        let path = self.path;
        let buffered = self.encoder.into_inner().map_err(|e| Error::io(&path, e))?;
        let file = buffered
            .into_inner()
            .map_err(|e| Error::io(&path, e.into_error()))?;
        self.partial.commit(file)
    }
}

/// The rectangle `[x0, x1) × [y0, y1)` of pixels that differ between two
/// RGB frames of `w` × `h` (the top-left pixel when none does: a GIF frame
/// cannot be empty). Whole rows are compared as slices first.
fn changed_rectangle(prev: &[u8], now: &[u8], w: usize, h: usize) -> (usize, usize, usize, usize) {
    let row = |y: usize| y * w * 3..(y + 1) * w * 3;
    let differs = |y: usize| prev[row(y)] != now[row(y)];
    let Some(y0) = (0..h).find(|&y| differs(y)) else {
        return (0, 0, 1, 1);
    };
    let y1 = (y0..h).rev().find(|&y| differs(y)).map_or(y0 + 1, |y| y + 1);
    let (mut x0, mut x1) = (w, 0);
    for y in y0..y1 {
        let (a, b) = (&prev[row(y)], &now[row(y)]);
        // Only what lies outside the span known so far can widen it.
        if a[..3 * x0] != b[..3 * x0]
            && let Some(x) = (0..x0).find(|&x| a[3 * x..3 * x + 3] != b[3 * x..3 * x + 3])
        {
            x0 = x;
        }
        let right = x1.max(x0);
        if a[3 * right..] != b[3 * right..]
            && let Some(x) = (right..w)
                .rev()
                .find(|&x| a[3 * x..3 * x + 3] != b[3 * x..3 * x + 3])
        {
            x1 = x + 1;
        }
    }
    (x0, y0, x1.max(x0 + 1), y1)
}

/// An encoder error as one line: an I/O error in the operating system's
/// words, else the encoder's.
fn gif_error(path: &Path, e: gif::EncodingError) -> Error {
    match e {
        gif::EncodingError::Io(io) => Error::io(path, io),
        other => Error::Input(format!("{}: {other}", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::canvas::{BLACK, WHITE};

    #[test]
    fn palette_holds_the_colours_and_their_blends_and_leaves_the_transparent_slot() {
        let p = palette(&[WHITE, BLACK, [202, 152, 101]]);
        assert!(p.len() <= 255);
        assert_eq!(&p[..3], &[WHITE, BLACK, [202, 152, 101]]);
        assert!(
            p.iter()
                .any(|c| c[0] == c[1] && c[1] == c[2] && (126..=130).contains(&c[0])),
            "a mid grey"
        );
    }

    /// The screen after each frame of the GIF at `path`, RGB, compositing
    /// each sub-frame over the last (transparent pixels keep what was there).
    fn decode_screens(path: &Path) -> (Vec<Vec<u8>>, Vec<u16>) {
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let file = File::open(path).expect("gif exists");
        let mut decoder = options.read_info(file).expect("decodes");
        let (w, h) = (decoder.width() as usize, decoder.height() as usize);
        let mut screen = vec![0u8; w * h * 3];
        let (mut screens, mut delays) = (Vec::new(), Vec::new());
        while let Ok(Some(frame)) = decoder.read_next_frame() {
            delays.push(frame.delay);
            for y in 0..frame.height as usize {
                for x in 0..frame.width as usize {
                    let s = (y * frame.width as usize + x) * 4;
                    if frame.buffer[s + 3] == 0 {
                        continue;
                    }
                    let d = ((y + frame.top as usize) * w + x + frame.left as usize) * 3;
                    screen[d..d + 3].copy_from_slice(&frame.buffer[s..s + 3]);
                }
            }
            screens.push(screen.clone());
        }
        (screens, delays)
    }

    #[test]
    fn frames_decode_back_to_the_same_pixels() {
        let dir = std::env::temp_dir().join(format!("trainer-gif-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("t.gif");
        let mut w = GifWriter::create(&path, 20, 10, &[WHITE, BLACK]).expect("create");
        let mut c = Canvas::new(20, 10);
        w.add(&c, 2).ok();
        c.fill_rect(3.0, 3.0, 6.0, 6.0, BLACK);
        w.add(&c, 2).ok();
        w.add(&c, 4).ok(); // unchanged frame
        w.finish().expect("finish");
        let (screens, delays) = decode_screens(&path);
        assert_eq!(delays, vec![2, 2, 4]);
        let last = &screens[2];
        assert_eq!(&last[(4 * 20 + 4) * 3..(4 * 20 + 4) * 3 + 3], &BLACK);
        assert_eq!(&last[(8 * 20 + 8) * 3..(8 * 20 + 8) * 3 + 3], &WHITE);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn cartpole_frames_decode_pixel_for_pixel_to_the_full_frames_they_encode() {
        let dir = std::env::temp_dir().join(format!("trainer-gif-cp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let scene = crate::envs::EnvId::CartPole.scene().expect("scene");
        let mut bytes = Vec::new();
        for crisp in [false, true] {
            let path = dir.join(format!("cp-{crisp}.gif"));
            let palette = scene_palette(scene.colors, crisp);
            let mut writer =
                GifWriter::with_palette(&path, scene.width, scene.height, palette).expect("create");
            let mut canvas = Canvas::new(scene.width, scene.height).crisp(crisp);
            let mut expected = Vec::new();
            for i in 0..80 {
                let t = i as f64 * 0.05;
                // Small moves, a jump across the track, a repeated frame, a label that changes.
                let x = if i == 40 { -2.0 } else { 0.3 * t.sin() };
                let state = [x, 0.0, 0.15 * (2.0 * t).cos(), 0.0];
                (scene.draw)(&state, &mut canvas);
                canvas.text(8, 8, 2, &format!("STEP {}", i / 10), BLACK);
                // What the GIF must show: each pixel's palette colour (a crisp frame's own).
                let mapped: Vec<u8> = canvas
                    .pixels
                    .chunks_exact(3)
                    .flat_map(|p| {
                        let i = writer.index_of([p[0], p[1], p[2]]) as usize;
                        writer.palette[i]
                    })
                    .collect();
                assert!(
                    !crisp || mapped == canvas.pixels,
                    "frame {i}: a crisp frame is its palette's"
                );
                let repeats = if i == 20 { 2 } else { 1 };
                for _ in 0..repeats {
                    writer.add(&canvas, 2).expect("frame");
                    expected.push(mapped.clone());
                }
            }
            writer.finish().expect("finish");
            let (screens, _) = decode_screens(&path);
            assert_eq!(screens.len(), 81);
            for (i, (got, want)) in screens.iter().zip(&expected).enumerate() {
                let wrong = got
                    .chunks_exact(3)
                    .zip(want.chunks_exact(3))
                    .filter(|(a, b)| a != b)
                    .count();
                assert_eq!(
                    wrong, 0,
                    "crisp {crisp}, frame {i}: {wrong} pixels differ from the full frame"
                );
            }
            bytes.push(std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0));
        }
        // Crisp frames change fewer pixels and start from 3-bit codes (transparent is index 4).
        assert!(
            2 * bytes[1] < bytes[0],
            "crisp {} B against smooth {} B",
            bytes[1],
            bytes[0]
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
