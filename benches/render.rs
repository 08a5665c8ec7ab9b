//! Rendering speed: microseconds to draw one CartPole frame with our
//! rasteriser, and to palette-map and GIF-encode it, crisp and anti-aliased,
//! with the GIF's size. `cargo bench --bench render`.

use std::time::Instant;

use trainer::render::{
    Canvas,
    gif::{self, GifWriter},
};

fn main() {
    let scene = trainer::envs::EnvId::CartPole
        .scene()
        .expect("cartpole has a scene");
    let mut canvas = Canvas::new(scene.width, scene.height);
    let states: Vec<[f64; 4]> = (0..2000)
        .map(|i| {
            let t = i as f64 * 0.01;
            [1.5 * t.sin(), 0.0, 0.2 * (3.0 * t).cos(), 0.0]
        })
        .collect();

    let mut draw_us = Vec::new();
    for round in 0..5 {
        let start = Instant::now();
        for s in &states {
            (scene.draw)(s, &mut canvas);
        }
        let us = start.elapsed().as_secs_f64() * 1e6 / states.len() as f64;
        if round > 0 {
            draw_us.push(us);
        }
    }
    draw_us.sort_by(f64::total_cmp);

    println!(
        "cartpole draw 600x400: median {:.1} us/frame (4 rounds of {} frames)",
        draw_us[draw_us.len() / 2],
        states.len()
    );
    // A GIF of the frames as `trainer eval --gif` writes it, crisp (the
    // default) and anti-aliased (`--gif-edges smooth`).
    for crisp in [true, false] {
        let path = std::env::temp_dir().join(format!("trainer-bench-{}.gif", std::process::id()));
        let palette = gif::scene_palette(scene.colors, crisp);
        let mut writer = GifWriter::with_palette(&path, scene.width, scene.height, palette).expect("gif");
        let mut canvas = Canvas::new(scene.width, scene.height).crisp(crisp);
        let start = Instant::now();
        for s in &states {
            (scene.draw)(s, &mut canvas);
            writer.add(&canvas, 2).expect("frame");
        }
        let both_us = start.elapsed().as_secs_f64() * 1e6 / states.len() as f64;
        writer.finish().expect("gif finished");
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        std::fs::remove_file(&path).ok();
        println!(
            "cartpole draw + gif encode ({}): {both_us:.1} us/frame; {} frames = {:.2} MB",
            if crisp { "crisp" } else { "smooth" },
            states.len(),
            bytes as f64 / 1e6
        );
    }
}
