//! `trainer eval` on a real run folder: the report, the GIF (decoded back:
//! frame count, size, delays) and one-line errors for bad run folders.

mod common;

use std::path::Path;

fn train_short(dir: &Path) {
    let out = common::trainer()
        .args(["train", "--quiet", "--force", "--run-dir"])
        .arg(dir)
        .args(["--set", "total_timesteps=1500", "--set", "eval_frequency=0"])
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn eval_writes_a_gif_with_the_expected_frames_size_and_delays() {
    let dir = common::temp_dir("eval-gif");
    let run = dir.join("run");
    train_short(&run);
    let gif_path = dir.join("CARTPOLE_DDQN.gif");
    let out = common::trainer()
        .args([
            "eval",
            "--json",
            "--episodes",
            "3",
            "--max-steps",
            "40",
            "--gif-every",
            "2",
            "--run",
        ])
        .arg(&run)
        .arg("--gif")
        .arg(&gif_path)
        .output()
        .expect("eval runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json report");
    let returns: Vec<f64> = report["returns"]
        .as_array()
        .expect("returns")
        .iter()
        .filter_map(|v| v.as_f64())
        .collect();
    assert_eq!(returns.len(), 3);
    // CartPole pays 1 a step, so a return is an episode's length; frames are
    // kept at t = 0, 2, 4, ... of each episode.
    let expected: usize = returns.iter().map(|&r| r as usize / 2 + 1).sum();

    let file = std::fs::File::open(&gif_path).expect("gif written");
    let mut decoder = gif::DecodeOptions::new().read_info(file).expect("gif decodes");
    assert_eq!((decoder.width(), decoder.height()), (600, 400));
    let mut delays = Vec::new();
    while let Ok(Some(frame)) = decoder.read_next_frame() {
        delays.push(frame.delay);
    }
    assert_eq!(delays.len(), expected, "frames for returns {returns:?}");
    assert!(
        delays.iter().all(|&d| d == 4),
        "every other frame at 50 fps = 4 cs: {delays:?}"
    );
    assert_eq!(report["gif"]["frames"].as_u64(), Some(expected as u64));
    assert!(
        run.join("CARTPOLE_DDQN.gif").is_file(),
        "a copy lands in the run folder"
    );
    // Three episodes do not replace training's 100-episode final score
    // (the one a group report reads); as many episodes do.
    let recorded = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).unwrap_or_default())
            .expect("eval.json")
    };
    assert_eq!(recorded()["returns"].as_array().map(Vec::len), Some(100));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains(
            "eval: not recorded: eval.json keeps its 100-episode score of the final weights (this evaluation had 3"
        ),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = common::trainer()
        .args([
            "eval",
            "--json",
            "--episodes",
            "100",
            "--max-steps",
            "40",
            "--run",
        ])
        .arg(&run)
        .output()
        .expect("eval runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json report");
    assert_eq!(recorded()["returns"], report["returns"]);
    std::fs::remove_dir_all(&dir).ok();
}

/// `--gif-scale 0.5` draws the scene at half its size on each side (the
/// same frames, crisp: a pixel the colour of the shape covering half of it)
/// into a smaller file; a scale outside [0.25, 1] is a one-line error.
#[test]
fn a_scaled_gif_is_smaller_and_a_bad_scale_is_refused() {
    let dir = common::temp_dir("eval-gif-scale");
    let run = dir.join("run");
    train_short(&run);
    let record = |scale: &str, name: &str| {
        let path = dir.join(name);
        let out = common::trainer()
            .args([
                "eval",
                "--episodes",
                "2",
                "--max-steps",
                "60",
                "--gif-scale",
                scale,
                "--run",
            ])
            .arg(&run)
            .arg("--gif")
            .arg(&path)
            .output()
            .expect("eval runs");
        (out, path)
    };
    let (full, full_path) = record("1", "full.gif");
    let (half, half_path) = record("0.5", "half.gif");
    for out in [&full, &half] {
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let frames = |path: &Path| {
        let mut decoder = gif::DecodeOptions::new()
            .read_info(std::fs::File::open(path).expect("gif written"))
            .expect("gif decodes");
        let size = (decoder.width(), decoder.height());
        let mut n = 0;
        while let Ok(Some(_)) = decoder.read_next_frame() {
            n += 1;
        }
        (size, n)
    };
    let ((full_size, full_frames), (half_size, half_frames)) = (frames(&full_path), frames(&half_path));
    assert_eq!((full_size, half_size), ((600, 400), (300, 200)));
    assert_eq!(full_frames, half_frames, "the same frames, none dropped");
    let bytes = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    assert!(
        bytes(&half_path) * 10 < bytes(&full_path) * 7,
        "{} vs {} bytes",
        bytes(&half_path),
        bytes(&full_path)
    );
    let (bad, bad_path) = record("3", "bad.gif");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(
        err.contains("'3'") && err.contains("--gif-scale") && err.contains("from 0.25 to 1"),
        "{err}"
    );
    assert!(!bad_path.exists(), "nothing written");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_run_folders_and_checkpoints_are_one_line_errors() {
    let dir = common::temp_dir("eval-bad");
    let run = dir.join("run");
    train_short(&run);
    let run_s = run.to_string_lossy().into_owned();

    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).ok();
    let empty_s = empty.to_string_lossy().into_owned();

    let no_ckpt = dir.join("no-ckpt");
    std::fs::create_dir_all(&no_ckpt).ok();
    std::fs::copy(run.join("config.toml"), no_ckpt.join("config.toml")).ok();
    let no_ckpt_s = no_ckpt.to_string_lossy().into_owned();

    let wide = dir.join("wide");
    std::fs::create_dir_all(wide.join("checkpoints")).ok();
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap_or_default();
    std::fs::write(
        wide.join("config.toml"),
        config.replace("hidden = [16, 64, 16]", "hidden = [32, 64, 16]"),
    )
    .ok();
    std::fs::copy(
        run.join("checkpoints/best.safetensors"),
        wide.join("checkpoints/best.safetensors"),
    )
    .ok();
    let wide_s = wide.to_string_lossy().into_owned();

    let corrupt = dir.join("corrupt");
    std::fs::create_dir_all(corrupt.join("checkpoints")).ok();
    std::fs::copy(run.join("config.toml"), corrupt.join("config.toml")).ok();
    std::fs::write(
        corrupt.join("checkpoints/best.safetensors"),
        b"\x08\0\0\0\0\0\0\0not json",
    )
    .ok();
    let corrupt_s = corrupt.to_string_lossy().into_owned();

    let missing = dir.join("nope").to_string_lossy().into_owned();
    let file = run.join("config.toml").to_string_lossy().into_owned();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["eval", "--run", &missing], "does not exist"),
        (vec!["eval", "--run", &file], "is a file; give the run folder"),
        (vec!["eval", "--run", &empty_s], "has no config.toml"),
        (vec!["eval", "--run", &no_ckpt_s], "has no checkpoint"),
        (
            vec!["eval", "--run", &wide_s],
            "'layer0.bias' has shape [16], but the config's network 4 → [32, 64, 16] → 2 needs [32]",
        ),
        (vec!["eval", "--run", &corrupt_s], "checkpoint "),
        (
            vec!["eval", "--run", &run_s, "--episodes", "0"],
            "invalid value '0' for '--episodes <EPISODES>'",
        ),
        (
            vec!["eval", "--run", &run_s, "--checkpoint", "worst"],
            "invalid value 'worst'",
        ),
    ];
    for (args, want) in cases {
        let out = common::trainer().args(&args).output().expect("trainer runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: got '{err}', want '{want}'");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A run folder eval cannot write to (here: `eval.json` is a folder, which
/// is never replaced) still gets its returns printed, then a one-line
/// error that says they were not recorded (exit 2: the folder is bad input).
#[test]
fn eval_prints_the_returns_when_it_cannot_record_them() {
    let dir = common::temp_dir("eval-unwritable");
    let run = dir.join("run");
    train_short(&run);
    std::fs::remove_file(run.join("eval.json")).ok();
    std::fs::create_dir_all(run.join("eval.json")).ok();
    let out = common::trainer()
        .args(["eval", "--episodes", "2", "--run"])
        .arg(&run)
        .output()
        .expect("eval runs");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(
        stdout.contains("episode   2: return") && stdout.contains("mean"),
        "{stdout}"
    );
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.starts_with("error: the evaluation above was printed but not recorded in the run folder: ")
            && stderr.contains("eval.json is a folder, not a regular file"),
        "{stderr}"
    );
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_pixel_runs_gif_shows_the_frames_the_network_receives_beside_the_scene() {
    let dir = common::temp_dir("eval-view");
    let run = dir.join("run");
    let out = common::trainer()
        .args([
            "train",
            "--quiet",
            "--force",
            "--env",
            "catch-pixels",
            "--run-dir",
        ])
        .arg(&run)
        .args([
            "--set",
            "total_timesteps=300",
            "--set",
            "learning_starts=100",
            "--set",
            "eval_frequency=0",
            "--set",
            "eval_stop_at=inf",
        ])
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let gif_path = dir.join("view.gif");
    let out = common::trainer()
        .args(["eval", "--episodes", "1", "--run"])
        .arg(&run)
        .arg("--gif")
        .arg(&gif_path)
        .output()
        .expect("eval runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(&gif_path).expect("gif"))
        .expect("decodes");
    // The 100 × 200 board, then the 44 × 44 frame at 4 × 4 px a pixel in
    // an 8 px grey margin: 100 + 8 + 176 + 8 wide.
    assert_eq!((decoder.width(), decoder.height()), (292, 200));
    let frame = decoder
        .read_next_frame()
        .expect("a frame")
        .expect("the first frame");
    let rgb = |x: usize, y: usize| {
        let at = (y * 292 + x) * 4;
        [frame.buffer[at], frame.buffer[at + 1], frame.buffer[at + 2]]
    };
    // At the reset the paddle fills the middle fifth of the frame's bottom
    // 4.4 rows (columns 17.6-26.4, rows 39.6-44), and the frame is black
    // elsewhere but for the ball in the top row.
    let panel = |fx: usize, fy: usize| rgb(108 + fx * 4 + 1, 8 + fy * 4 + 1);
    assert_eq!(panel(22, 42), [255, 255, 255], "the paddle in the agent's frame");
    assert_eq!(panel(20, 20), [0, 0, 0], "an empty row");
    assert_eq!(rgb(102, 100), [96, 96, 96], "the panel's ground");
    assert_eq!(rgb(50, 190), [255, 255, 255], "the paddle in the scene");
    std::fs::remove_dir_all(&dir).ok();
}
