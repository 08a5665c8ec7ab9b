//! `rewards.png`: episode returns, their rolling mean over the solved window
//! and a red dashed line at the solved threshold, drawn with plotters.
//!
//! Text needs a font, and a fresh machine may have none installed, so the
//! DejaVu Sans file in `assets/fonts/` is compiled in and registered with
//! plotters once. Pictures are drawn in memory, encoded as PNG and written
//! whole or not at all ([`write_png`], `crate::files`), so a reader never
//! sees half a PNG and a full disk leaves no temporary behind.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::error::{Error, Result};
use crate::files;

/// What a drawing step fails with.
pub type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// Draws a `width` × `height` picture with `draw` in memory and writes it
/// to `path` as a PNG; `what` names it in an error ("the heatmap").
pub fn write_png(
    path: &Path,
    (width, height): (u32, u32),
    what: &str,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> DrawResult,
) -> Result<()> {
    let mut pixels = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
        draw(&root)
            .and_then(|()| root.present().map_err(|e| e.into()))
            .map_err(|e| Error::Input(format!("{}: cannot draw {what}: {e}", path.display())))?;
    }
    let mut png = Vec::new();
    use image::ImageEncoder as _;
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&pixels, width, height, image::ColorType::Rgb8)
        .map_err(|e| Error::Input(format!("{}: cannot encode {what} as PNG: {e}", path.display())))?;
    files::write_whole(path, &png)
}

pub const WIDTH: u32 = 960;
pub const HEIGHT: u32 = 540;
/// The threshold line's colour: pure red, which no other element uses.
pub const THRESHOLD_RGB: (u8, u8, u8) = (255, 0, 0);

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
static FONT_REGISTERED: OnceLock<bool> = OnceLock::new();

pub(crate) fn register_font() -> bool {
    *FONT_REGISTERED
        .get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok())
}

/// A threshold worth drawing: an env registered without one is never
/// solved (`solved_threshold` = f64::MAX), and no axis should stretch to it.
pub fn drawn_threshold(threshold: f64) -> Option<f64> {
    (threshold.abs() < 1e12).then_some(threshold)
}

/// The y-axis range for some returns and a threshold: every return, the
/// threshold (when drawn) and zero visible, with 5 % headroom above and below.
pub fn y_range(returns: &[f64], threshold: f64) -> (f64, f64) {
    let threshold = drawn_threshold(threshold).unwrap_or(0.0);
    let lo = returns.iter().copied().fold(threshold.min(0.0), f64::min);
    let hi = returns.iter().copied().fold(threshold.max(0.0), f64::max);
    let pad = ((hi - lo) * 0.05).max(1.0);
    (lo - pad, hi + pad)
}

/// Draws the plot into `path` (a `.png`), replacing it atomically.
pub fn write_rewards_png(
    path: &Path,
    title: &str,
    returns: &[f64],
    window: usize,
    threshold: f64,
) -> Result<()> {
    write_png(path, (WIDTH, HEIGHT), "the rewards plot", |root| {
        draw(root, title, returns, window, threshold)
    })
}

/// A line chart over f64 axes, as `rewards.png` and a group's `curves.png` draw it.
pub type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The text of a chart's axes: the title and the two descriptions.
pub struct Labels<'t> {
    pub title: &'t str,
    pub x: &'t str,
    pub y: &'t str,
}

/// A white chart on `root` over `x` × `y`, with its title and axes (text
/// only when the font registered) and a black frame.
pub fn line_chart<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    labels: &Labels,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> std::result::Result<Chart<'a, 'b>, Box<dyn std::error::Error>> {
    let text = register_font();
    root.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(root);
    builder.margin(20);
    if text {
        builder
            .caption(labels.title, ("sans-serif", 22))
            .x_label_area_size(40)
            .y_label_area_size(60);
    }
    let mut chart = builder.build_cartesian_2d(x.clone(), y.clone())?;
    if text {
        // Whole numbers, unless the axis spans a few units (a fraction).
        let digits = |r: &std::ops::Range<f64>| if r.end - r.start < 5.0 { 1 } else { 0 };
        let (dx, dy) = (digits(&x), digits(&y));
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(labels.x)
            .y_desc(labels.y)
            .label_style(("sans-serif", 14))
            .x_label_formatter(&|x| format!("{x:.dx$}"))
            .y_label_formatter(&|y| format!("{y:.dy$}"))
            .draw()?;
    }
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x.start, y.start), (x.end, y.end)],
        BLACK,
    )))?;
    Ok(chart)
}

/// A line with its legend entry (the entry only when the font registered).
pub fn labelled_line(
    chart: &mut Chart,
    points: impl IntoIterator<Item = (f64, f64)>,
    style: ShapeStyle,
    label: &str,
) -> DrawResult {
    let series = chart.draw_series(LineSeries::new(points, style))?;
    if register_font() {
        series
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
    }
    Ok(())
}

/// The red dashed line at `threshold` across `x` (none for a threshold
/// not worth drawing), then the legend box.
pub fn finish_chart<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    x: std::ops::Range<f64>,
    threshold: f64,
) -> DrawResult {
    let red = RGBColor(THRESHOLD_RGB.0, THRESHOLD_RGB.1, THRESHOLD_RGB.2);
    if let Some(threshold) = drawn_threshold(threshold) {
        let series = chart.draw_series(DashedLineSeries::new(
            [(x.start, threshold), (x.end, threshold)],
            12,
            8,
            red.stroke_width(2),
        ))?;
        if register_font() {
            series
                .label(format!("solved at {threshold}"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], red.stroke_width(2)));
        }
    }
    if register_font() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    Ok(())
}

fn draw(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    returns: &[f64],
    window: usize,
    threshold: f64,
) -> DrawResult {
    let episodes = returns.len().max(2) as f64;
    let (y0, y1) = y_range(returns, threshold);
    let labels = Labels {
        title,
        x: "episode",
        y: "return",
    };
    let mut chart = line_chart(root, &labels, 1.0..episodes, y0..y1)?;
    let points = |v: &[f64]| {
        v.iter()
            .enumerate()
            .map(|(i, &r)| (i as f64 + 1.0, r))
            .collect::<Vec<_>>()
    };
    let light = RGBColor(120, 160, 230).stroke_width(1);
    labelled_line(&mut chart, points(returns), light, "episode return")?;
    let mean = super::window::RollingWindow::means(returns, window);
    let dark = RGBColor(0, 0, 140).stroke_width(2);
    labelled_line(&mut chart, points(&mean), dark, &format!("mean of last {window}"))?;
    finish_chart(&mut chart, 1.0..episodes, threshold)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn y_range_shows_returns_and_threshold() {
        assert_eq!(y_range(&[10.0, 30.0], 200.0), (-10.0, 210.0));
        let (lo, hi) = y_range(&[-200.0, -150.0], -110.0);
        assert!(lo < -200.0 && hi > 0.0);
    }

    /// Decodes the PNG and finds the frame and the dashed red line in the pixels.
    #[test]
    fn png_has_its_size_and_a_dashed_red_threshold_line_at_the_right_height() {
        let dir = std::env::temp_dir().join(format!("trainer-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("rewards.png");
        let returns: Vec<f64> = (0..300).map(|i| (i as f64 * 1.7) % 500.0).collect();
        write_rewards_png(&path, "cartpole ddqn seed 0", &returns, 40, 475.0).expect("plot written");
        let img = image::open(&path).expect("decodes").to_rgb8();
        assert_eq!(img.dimensions(), (WIDTH, HEIGHT));

        let is = |p: &image::Rgb<u8>, c: (u8, u8, u8)| p.0 == [c.0, c.1, c.2];
        let count_in_row = |y: u32, c| (0..WIDTH).filter(|&x| is(img.get_pixel(x, y), c)).count();
        // The frame: the first and last rows that are mostly black.
        let framed: Vec<u32> = (0..HEIGHT)
            .filter(|&y| count_in_row(y, (0, 0, 0)) > WIDTH as usize / 2)
            .collect();
        let (top, bottom) = (framed[0], framed[framed.len() - 1]);
        assert!(bottom - top > HEIGHT / 2, "frame {top}..{bottom}");
        // The red row, and it is dashed: many separate runs of red.
        let red_row = (0..HEIGHT)
            .max_by_key(|&y| count_in_row(y, THRESHOLD_RGB))
            .unwrap_or(0);
        let runs = (1..WIDTH)
            .filter(|&x| {
                is(img.get_pixel(x, red_row), THRESHOLD_RGB)
                    && !is(img.get_pixel(x - 1, red_row), THRESHOLD_RGB)
            })
            .count();
        assert!(runs >= 20, "{runs} red dashes");
        let (lo, hi) = y_range(&returns, 475.0);
        let want = top as f64 + (hi - 475.0) / (hi - lo) * (bottom - top) as f64;
        assert!(
            (red_row as f64 - want).abs() <= 2.0,
            "red line at row {red_row}, expected {want:.1}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_threshold_no_env_can_reach_is_left_out_of_the_plot() {
        // ALE registers no reward_threshold: solved_threshold is f64::MAX, and
        // an axis stretched to it once hung plotters' tick search.
        assert_eq!(y_range(&[-21.0, -19.0], f64::MAX), y_range(&[-21.0, -19.0], 0.0));
        let path = std::env::temp_dir().join(format!("trainer-plot-max-{}.png", std::process::id()));
        write_rewards_png(&path, "pong", &[-21.0, -20.0, -19.0], 2, f64::MAX).expect("plot");
        assert!(path.is_file());
        std::fs::remove_file(&path).ok();
    }
}
