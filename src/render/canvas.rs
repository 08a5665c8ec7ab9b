//! A small RGB software rasteriser: convex polygons (rectangles, rotated
//! boxes, thick lines), circles and a bitmap-font overlay, with anti-aliased
//! edges.
//!
//! Coordinates are pixels, x to the right and y down, pixel (i, j) covering
//! [i, i+1) × [j, j+1). Anti-aliasing is analytic: a pixel's coverage is its
//! centre's signed distance to the shape's boundary, clamped to one pixel,
//! so a shape costs one distance per edge per pixel of its bounding box —
//! cheap enough to draw every frame of a GIF.
//!
//! A [`Canvas::crisp`] canvas draws without anti-aliasing: a pixel takes
//! the shape's colour when at least half of it is covered, nothing else,
//! so a scene keeps to its own few colours and a small move changes only
//! the pixels an edge crosses (what lets a GIF of ten CartPole episodes
//! stay small); a line keeps at least one pixel's width. The pixel
//! observations are never crisp.
//!
//! A [`Canvas::scaled`] canvas draws a scene given in its full-size
//! coordinates straight at a small size (a pixel observation, 84 × 84 for
//! a 600 × 400 scene): points are scaled on the way in and each pixel takes
//! the exact area of the shape it covers (the pixel square clipped by the
//! polygon), which is what averaging a finely drawn big frame over each
//! small pixel gives (`pixels` tests it against that box filter).

use super::font;

/// An RGB colour.
pub type Rgb = [u8; 3];

pub const WHITE: Rgb = [255, 255, 255];
pub const BLACK: Rgb = [0, 0, 0];

/// A width × height RGB image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
    /// Drawing coordinates are multiplied by these (x, y) and shapes are
    /// covered exactly; `None`: coordinates are this canvas's pixels.
    scale: Option<(f64, f64)>,
    /// The scene point drawn at this canvas's top-left corner (a window's).
    origin: (f64, f64),
    /// Coverage rounded to none or all (see the module note).
    crisp: bool,
}

impl Canvas {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![255; width * height * 3],
            scale: None,
            origin: (0.0, 0.0),
            crisp: false,
        }
    }

    /// This canvas, drawing without anti-aliasing from now on where `crisp`
    /// (see the module note).
    pub fn crisp(self, crisp: bool) -> Self {
        Self { crisp, ..self }
    }

    /// A `width` × `height` canvas that takes coordinates of a
    /// `full_width` × `full_height` scene (see the module note).
    pub fn scaled(width: usize, height: usize, full_width: usize, full_height: usize) -> Self {
        let (w, h) = (full_width.max(1) as f64, full_height.max(1) as f64);
        Self::window(width, height, [0.0, 0.0, w, h])
    }

    /// A `width` × `height` canvas showing the part `[x0, y0, x1, y1]` of
    /// a scene (in the scene's coordinates), scaled to fill it exactly as
    /// [`Canvas::scaled`] scales the whole.
    pub fn window(width: usize, height: usize, [x0, y0, x1, y1]: [f64; 4]) -> Self {
        Self {
            scale: Some((
                width as f64 / (x1 - x0).max(1e-9),
                height as f64 / (y1 - y0).max(1e-9),
            )),
            origin: (x0, y0),
            ..Self::new(width, height)
        }
    }

    /// Fills the whole canvas with one colour.
    pub fn clear(&mut self, color: Rgb) {
        for px in self.pixels.chunks_exact_mut(3) {
            px.copy_from_slice(&color);
        }
    }

    /// The colour at (x, y).
    pub fn pixel(&self, x: usize, y: usize) -> Rgb {
        let i = (y * self.width + x) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    /// Mixes `color` into (x, y) with weight `alpha` in [0, 1].
    fn blend(&mut self, x: usize, y: usize, color: Rgb, alpha: f64) {
        let i = (y * self.width + x) * 3;
        if self.crisp && alpha < 0.5 {
            return;
        }
        if alpha >= 1.0 || self.crisp {
            self.pixels[i..i + 3].copy_from_slice(&color);
            return;
        }
        for (dst, &src) in self.pixels[i..i + 3].iter_mut().zip(&color) {
            let old = *dst as f64;
            *dst = (old + (src as f64 - old) * alpha).round() as u8;
        }
    }

    /// The pixel rows and columns a bounding box touches, clipped to the canvas.
    fn span(&self, lo: f64, hi: f64, size: usize) -> std::ops::Range<usize> {
        let a = (lo - 1.0).floor().max(0.0) as usize;
        let b = ((hi + 1.0).ceil().max(0.0) as usize).min(size);
        a.min(b)..b
    }

    /// Fills a convex polygon (vertices in either winding order).
    pub fn fill_convex(&mut self, points: &[(f64, f64)], color: Rgb) {
        if points.len() < 3 {
            return;
        }
        if let Some((sx, sy)) = self.scale {
            let (ox, oy) = self.origin;
            let scaled: Vec<(f64, f64)> = points
                .iter()
                .map(|&(x, y)| ((x - ox) * sx, (y - oy) * sy))
                .collect();
            return self.cover_convex(&scaled, color);
        }
        let edges = inward_edges(points);
        let (xs, ys) = points.iter().fold(
            ((f64::MAX, f64::MIN), (f64::MAX, f64::MIN)),
            |((x0, x1), (y0, y1)), &(x, y)| ((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y))),
        );
        for py in self.span(ys.0, ys.1, self.height) {
            let cy = py as f64 + 0.5;
            for px in self.span(xs.0, xs.1, self.width) {
                let cx = px as f64 + 0.5;
                let d = edges
                    .iter()
                    .map(|&(a, b, c)| a * cx + b * cy + c)
                    .fold(f64::MAX, f64::min);
                let alpha = (d + 0.5).clamp(0.0, 1.0);
                if alpha > 0.0 {
                    self.blend(px, py, color, alpha);
                }
            }
        }
    }

    /// Fills a convex polygon given in this canvas's pixels, each pixel
    /// blended by the exact area of it the polygon covers.
    fn cover_convex(&mut self, points: &[(f64, f64)], color: Rgb) {
        let edges = inward_edges(points);
        let (xs, ys) = points.iter().fold(
            ((f64::MAX, f64::MIN), (f64::MAX, f64::MIN)),
            |((x0, x1), (y0, y1)), &(x, y)| ((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y))),
        );
        // A pixel whose centre is this far inside every edge is covered whole.
        const HALF_DIAGONAL: f64 = std::f64::consts::FRAC_1_SQRT_2;
        for py in self.span(ys.0, ys.1, self.height) {
            for px in self.span(xs.0, xs.1, self.width) {
                let (cx, cy) = (px as f64 + 0.5, py as f64 + 0.5);
                let d = edges
                    .iter()
                    .map(|&(a, b, c)| a * cx + b * cy + c)
                    .fold(f64::MAX, f64::min);
                let alpha = if d >= HALF_DIAGONAL {
                    1.0
                } else if d <= -HALF_DIAGONAL {
                    0.0
                } else {
                    pixel_coverage(&edges, px as f64, py as f64)
                };
                if alpha > 0.0 {
                    self.blend(px, py, color, alpha);
                }
            }
        }
    }

    /// Fills the axis-aligned rectangle [x0, x1] × [y0, y1].
    pub fn fill_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, color: Rgb) {
        self.fill_convex(&[(x0, y0), (x1, y0), (x1, y1), (x0, y1)], color);
    }

    /// A line of the given width, with square ends at the end points.
    pub fn line(&mut self, from: (f64, f64), to: (f64, f64), width: f64, color: Rgb) {
        // Crisp at a smaller size, a line keeps one pixel's width: thinner,
        // it covers no pixel by half and vanishes (CartPole's track below 0.5).
        let width = match self.scale {
            Some((sx, sy)) if self.crisp => width.max(1.0 / sx.min(sy)),
            _ => width,
        };
        let (dx, dy) = (to.0 - from.0, to.1 - from.1);
        let len = (dx * dx + dy * dy).sqrt();
        if len == 0.0 {
            return;
        }
        let (nx, ny) = (-dy / len * width / 2.0, dx / len * width / 2.0);
        self.fill_convex(
            &[
                (from.0 + nx, from.1 + ny),
                (to.0 + nx, to.1 + ny),
                (to.0 - nx, to.1 - ny),
                (from.0 - nx, from.1 - ny),
            ],
            color,
        );
    }

    /// Fills a circle.
    pub fn fill_circle(&mut self, center: (f64, f64), radius: f64, color: Rgb) {
        let (cx, cy) = center;
        if self.scale.is_some() {
            // Scaled unevenly a circle is an ellipse: a 32-gon, covered exactly.
            let points: Vec<(f64, f64)> = (0..32)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 32.0;
                    (cx + radius * a.cos(), cy + radius * a.sin())
                })
                .collect();
            return self.fill_convex(&points, color);
        }
        for py in self.span(cy - radius, cy + radius, self.height) {
            for px in self.span(cx - radius, cx + radius, self.width) {
                let (dx, dy) = (px as f64 + 0.5 - cx, py as f64 + 0.5 - cy);
                let alpha = (radius - (dx * dx + dy * dy).sqrt() + 0.5).clamp(0.0, 1.0);
                if alpha > 0.0 {
                    self.blend(px, py, color, alpha);
                }
            }
        }
    }

    /// Writes `text` with its top-left corner at (x, y), each font pixel
    /// drawn as a `scale` × `scale` block. Characters the font lacks are
    /// left blank.
    pub fn text(&mut self, x: usize, y: usize, scale: usize, text: &str, color: Rgb) {
        for (i, ch) in text.chars().enumerate() {
            let Some(rows) = font::glyph(ch) else { continue };
            let left = x + i * (font::WIDTH + 1) * scale;
            for (r, bits) in rows.iter().enumerate() {
                for c in 0..font::WIDTH {
                    if bits & (1 << (font::WIDTH - 1 - c)) == 0 {
                        continue;
                    }
                    for sy in 0..scale {
                        for sx in 0..scale {
                            let (px, py) = (left + c * scale + sx, y + r * scale + sy);
                            if px < self.width && py < self.height {
                                self.blend(px, py, color, 1.0);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A convex polygon's edges as normalised lines `(a, b, c)`, inside where
/// a·x + b·y + c > 0 (the signed area decides which side that is).
fn inward_edges(points: &[(f64, f64)]) -> Vec<(f64, f64, f64)> {
    let area: f64 = (0..points.len())
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % points.len()]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum();
    let sign = if area >= 0.0 { 1.0 } else { -1.0 };
    (0..points.len())
        .filter_map(|i| {
            let (p, q) = (points[i], points[(i + 1) % points.len()]);
            let (dx, dy) = (q.0 - p.0, q.1 - p.1);
            let len = (dx * dx + dy * dy).sqrt();
            (len > 0.0).then(|| {
                let (a, b) = (-dy * sign / len, dx * sign / len);
                (a, b, -(a * p.0 + b * p.1))
            })
        })
        .collect()
}

/// The area of pixel [px, px + 1) × [py, py + 1) inside the convex polygon
/// of `edges`: the pixel square clipped by each edge (Sutherland–Hodgman),
/// then the shoelace formula.
fn pixel_coverage(edges: &[(f64, f64, f64)], px: f64, py: f64) -> f64 {
    let mut poly = vec![(px, py), (px + 1.0, py), (px + 1.0, py + 1.0), (px, py + 1.0)];
    let mut next = Vec::with_capacity(8);
    for &(a, b, c) in edges {
        let side = |p: (f64, f64)| a * p.0 + b * p.1 + c;
        if poly.iter().all(|&p| side(p) >= 0.0) {
            continue;
        }
        next.clear();
        for i in 0..poly.len() {
            let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
            let (dp, dq) = (side(p), side(q));
            if dp >= 0.0 {
                next.push(p);
            }
            if (dp >= 0.0) != (dq >= 0.0) {
                let t = dp / (dp - dq);
                next.push((p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1)));
            }
        }
        std::mem::swap(&mut poly, &mut next);
        if poly.len() < 3 {
            return 0.0;
        }
    }
    let twice: f64 = (0..poly.len())
        .map(|i| {
            let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
            p.0 * q.1 - q.0 * p.1
        })
        .sum();
    (twice / 2.0).abs().min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangle_covers_inside_fully_and_edges_partly() {
        let mut c = Canvas::new(10, 10);
        c.fill_rect(2.0, 2.0, 6.5, 6.0, BLACK);
        assert_eq!(c.pixel(3, 3), BLACK);
        assert_eq!(c.pixel(1, 3), WHITE);
        assert_eq!(c.pixel(7, 3), WHITE);
        // Column 6 is half covered (the edge at x = 6.5 halves it): grey.
        let grey = c.pixel(6, 3)[0];
        assert!((120..=135).contains(&grey), "{grey}");
    }

    #[test]
    fn a_crisp_canvas_gives_a_pixel_the_colour_when_half_of_it_is_covered() {
        let mut c = Canvas::new(10, 10).crisp(true);
        c.fill_rect(2.0, 2.0, 6.5, 6.0, BLACK);
        c.fill_rect(2.0, 7.0, 6.4, 9.0, BLACK);
        assert_eq!(c.pixel(6, 3), BLACK, "half covered");
        assert_eq!(c.pixel(6, 8), WHITE, "0.4 covered");
        // A whole scene, at full size and scaled down, keeps to the scene's colours.
        let scene = crate::envs::EnvId::CartPole.scene().expect("scene");
        for mut canvas in [
            Canvas::new(scene.width, scene.height).crisp(true),
            Canvas::scaled(240, 160, scene.width, scene.height).crisp(true),
        ] {
            (scene.draw)(&[0.3, 0.0, 0.17, 0.0], &mut canvas);
            let stray = canvas
                .pixels
                .chunks_exact(3)
                .find(|p| !scene.colors.contains(&[p[0], p[1], p[2]]));
            assert_eq!(stray, None, "{}x{}", canvas.width, canvas.height);
        }
        // One-pixel lines of a scene drawn crisp at 0.4 and 0.5 of its size stay.
        let mut small = Canvas::scaled(240, 160, 600, 400).crisp(true);
        small.line((0.0, 299.5), (600.0, 299.5), 1.0, BLACK);
        assert!(
            (118..122).any(|y| small.pixel(10, y) == BLACK),
            "the track at 0.4"
        );
        let mut half = Canvas::scaled(300, 200, 600, 400).crisp(true);
        half.line((565.5, 100.0), (565.5, 150.0), 1.0, BLACK);
        assert!(
            (281..285).any(|x| half.pixel(x, 60) == BLACK),
            "a flag pole at 0.5"
        );
    }

    #[test]
    fn winding_order_does_not_matter() {
        let mut a = Canvas::new(8, 8);
        let mut b = Canvas::new(8, 8);
        let square = [(1.0, 1.0), (6.0, 1.0), (6.0, 6.0), (1.0, 6.0)];
        a.fill_convex(&square, BLACK);
        let reversed: Vec<_> = square.iter().rev().copied().collect();
        b.fill_convex(&reversed, BLACK);
        assert_eq!(a, b);
    }

    #[test]
    fn circle_and_thick_line() {
        let mut c = Canvas::new(20, 20);
        c.fill_circle((10.0, 10.0), 4.0, [129, 132, 203]);
        assert_eq!(c.pixel(10, 10), [129, 132, 203]);
        assert_eq!(c.pixel(10, 15), WHITE);
        c.line((0.0, 2.0), (20.0, 2.0), 2.0, BLACK);
        assert_eq!(c.pixel(5, 1), BLACK);
        assert_eq!(c.pixel(5, 2), BLACK);
        assert_eq!(c.pixel(5, 4), WHITE);
    }

    #[test]
    fn shapes_outside_the_canvas_are_clipped() {
        let mut c = Canvas::new(5, 5);
        c.fill_rect(-10.0, -10.0, 100.0, 2.0, BLACK);
        c.fill_circle((-50.0, -50.0), 3.0, BLACK);
        assert_eq!(c.pixel(4, 0), BLACK);
        assert_eq!(c.pixel(4, 4), WHITE);
    }

    #[test]
    fn text_draws_digits() {
        let mut c = Canvas::new(40, 10);
        c.text(0, 0, 1, "1", BLACK);
        // The digit 1's vertical stroke is in column 2.
        assert_eq!(c.pixel(2, 3), BLACK);
        assert_eq!(c.pixel(4, 3), WHITE);
    }
}
