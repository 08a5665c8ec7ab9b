//! Hostile input, round 3: nothing outside a run folder is touched (group
//! members that point elsewhere, targets that are devices, FIFOs, folders
//! or links), one writer per run folder (a second refused, a killed one's
//! lock stale), and keys that would be accepted and ignored refused in
//! one line. Device nodes are stood in for by FIFOs, folders and links in
//! a temp folder, so the tests need no root.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

fn run(args: &[&str]) -> Output {
    common::trainer().args(args).output().expect("trainer runs")
}

fn text(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Exit 2, one line on stderr holding `want`, no panic.
fn refused(out: &Output, want: &str, what: &str) {
    let err = text(out);
    assert_eq!(out.status.code(), Some(2), "{what}: {err}");
    assert!(err.contains(want), "{what}: got '{err}', want '{want}'");
    assert_eq!(err.trim_end().lines().count(), 1, "{what}: not one line: {err}");
    assert!(!err.contains("panicked"), "{what}: {err}");
}

fn mkfifo(path: &Path) {
    let status = std::process::Command::new("mkfifo").arg(path).status();
    assert!(status.is_ok_and(|s| s.success()), "mkfifo {}", path.display());
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// Every file under `dir` with its bytes, to show that nothing changed.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let path = entry.path();
            match std::fs::symlink_metadata(&path) {
                Ok(m) if m.is_dir() => stack.push(path),
                Ok(m) if m.is_file() => out.push((path.clone(), std::fs::read(&path).unwrap_or_default())),
                _ => out.push((path, Vec::new())),
            }
        }
    }
    out.sort();
    out
}

/// A small finished DDQN run in `dir`.
fn tiny_run(dir: &Path, extra: &[&str]) {
    let mut args = vec!["train", "--quiet", "--run-dir"];
    let d = s(dir);
    args.push(&d);
    args.extend(["--set", "total_timesteps=400", "--set", "eval_frequency=0"]);
    args.extend(extra);
    let out = run(&args);
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn a_group_never_reaches_outside_itself() {
    let dir = common::temp_dir("hard-group");
    let victim = dir.join("victim");
    std::fs::create_dir_all(victim.join("checkpoints")).ok();
    std::fs::write(victim.join("metrics.csv"), "precious\n").ok();
    std::fs::write(victim.join("checkpoints/latest.safetensors"), "precious").ok();
    let before = snapshot(&victim);
    let absolute = s(&victim);
    for (name, member) in [
        ("up", "../victim"),
        ("abs", absolute.as_str()),
        ("nested", "a/../../victim"),
    ] {
        let group = dir.join(name);
        std::fs::create_dir_all(&group).ok();
        let json =
            serde_json::json!({ "seeds": [{ "seed": 0, "dir": member }, { "seed": 1, "dir": "ok__1" }] });
        std::fs::write(group.join("group.json"), json.to_string()).ok();
        for args in [
            vec![
                "train",
                "--quiet",
                "--seeds",
                "0-1",
                "--force",
                "--run-dir",
                &s(&group),
            ],
            vec!["train", "--quiet", "--resume", &s(&group)],
            vec!["compare", &s(&group)],
        ] {
            refused(
                &run(&args),
                "is not a plain name inside the group",
                &format!("{name} {args:?}"),
            );
        }
    }
    // A member folder that is a link to somewhere else.
    let linked = dir.join("linked");
    std::fs::create_dir_all(&linked).ok();
    std::os::unix::fs::symlink(&victim, linked.join("cartpole__ddqn__0__1")).ok();
    let json = serde_json::json!({ "seeds": [{ "seed": 0, "dir": "cartpole__ddqn__0__1" }] });
    std::fs::write(linked.join("group.json"), json.to_string()).ok();
    let out = run(&[
        "train",
        "--quiet",
        "--seeds",
        "0",
        "--force",
        "--run-dir",
        &s(&linked),
    ]);
    refused(&out, "is not a folder (a link or a file)", "a linked member");
    assert_eq!(snapshot(&victim), before, "nothing outside the groups changed");

    // --force on a real group removes the run files it made, not a user's own.
    let group = dir.join("real");
    let small = ["--set", "total_timesteps=300", "--set", "eval_frequency=0"];
    let mut args = vec!["train", "--quiet", "--seeds", "0-1", "--run-dir"];
    let g = s(&group);
    args.push(&g);
    args.extend(small);
    assert!(run(&args).status.success());
    let member = std::fs::read_dir(&group)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.is_dir())
        .expect("a member folder");
    std::fs::write(member.join("notes.txt"), "mine").ok();
    args.push("--force");
    let out = run(&args);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        std::fs::read_to_string(member.join("notes.txt")).ok().as_deref(),
        Some("mine")
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_target_that_is_not_a_regular_file_is_refused_and_a_link_is_written_through() {
    let dir = common::temp_dir("hard-targets");
    let runs = dir.join("r");
    tiny_run(&runs, &[]);
    let fifo = dir.join("fifo");
    mkfifo(&fifo);
    let folder = dir.join("folder.gif");
    std::fs::create_dir_all(&folder).ok();
    let to_fifo = dir.join("to_fifo.gif");
    std::os::unix::fs::symlink(&fifo, &to_fifo).ok();
    let r = s(&runs);
    for target in [&fifo, &folder, &to_fifo] {
        let t = s(target);
        let out = run(&["eval", "--run", &r, "--episodes", "1", "--gif", &t]);
        refused(&out, "not a regular file; refusing to replace it", &t);
    }
    assert!(
        std::fs::symlink_metadata(&fifo)
            .is_ok_and(|m| std::os::unix::fs::FileTypeExt::is_fifo(&m.file_type()))
    );
    assert!(folder.is_dir());
    // A group's comparison plot onto a FIFO.
    let group = dir.join("g");
    let out = run(&[
        "train",
        "--quiet",
        "--seeds",
        "0",
        "--run-dir",
        &s(&group),
        "--set",
        "total_timesteps=300",
        "--set",
        "eval_frequency=0",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    refused(
        &run(&["compare", &s(&group), "--out", &s(&fifo)]),
        "is a FIFO, not a regular file",
        "compare",
    );
    // export --out onto something that is not a folder.
    refused(
        &run(&["export", "--run", &r, "--out", &s(&fifo)]),
        "exists and is not a folder",
        "export",
    );
    // A link to a file: the file is written, the link stays a link.
    let real = dir.join("real.gif");
    std::fs::write(&real, b"old").ok();
    let link = dir.join("link.gif");
    std::os::unix::fs::symlink(&real, &link).ok();
    let out = run(&["eval", "--run", &r, "--episodes", "1", "--gif", &s(&link)]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(std::fs::symlink_metadata(&link).is_ok_and(|m| m.file_type().is_symlink()));
    assert!(
        std::fs::read(&real).is_ok_and(|b| b.starts_with(b"GIF89a")),
        "written through the link"
    );
    // A temporary a SIGKILL left beside a GIF goes with the next write.
    std::fs::write(dir.join(".real.gif.tmp"), b"torn").ok();
    let out = run(&["eval", "--run", &r, "--episodes", "1", "--gif", &s(&real)]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!dir.join(".real.gif.tmp").exists());
    std::fs::remove_dir_all(&dir).ok();
}

fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn start(dir: &Path, extra: &[&str]) -> Child {
    common::trainer()
        .args(["train", "--quiet", "--run-dir"])
        .arg(dir)
        .args(["--set", "total_timesteps=1000000", "--set", "eval_frequency=0"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("trainer starts")
}

#[test]
fn one_writer_per_run_folder_and_a_killed_writers_lock_is_stale() {
    let dir = common::temp_dir("hard-lock");
    let d = dir.join("run");
    let first = start(&d, &["--set", "checkpoint_frequency=2000"]);
    wait_for("a checkpoint", Duration::from_secs(60), || {
        d.join("checkpoints/resume.safetensors").is_file()
    });
    let pid = first.id().to_string();
    for args in [
        vec!["train", "--quiet", "--resume", &s(&d)],
        vec!["train", "--quiet", "--force", "--run-dir", &s(&d)],
        vec!["eval", "--run", &s(&d), "--episodes", "1"],
    ] {
        refused(
            &run(&args),
            &format!("is being written by trainer process {pid}"),
            &format!("{args:?}"),
        );
    }
    let signalled = std::process::Command::new("kill").args(["-INT", &pid]).status();
    assert!(signalled.is_ok_and(|s| s.success()));
    let out = first.wait_with_output().expect("the first run exits");
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The first writer finished intact: its folder resumes.
    let out = run(&[
        "train",
        "--quiet",
        "--resume",
        &s(&d),
        "--set",
        "total_timesteps=3000",
    ]);
    assert!(out.status.success(), "{}", text(&out));

    // A holder killed with SIGKILL before its first checkpoint: its lock
    // does not block, and --resume starts the run again.
    let k = dir.join("killed");
    let mut killed = start(&k, &["--set", "checkpoint_frequency=900000"]);
    wait_for("episodes", Duration::from_secs(60), || {
        common::metrics_rows(&k).len() >= 5
    });
    killed.kill().ok();
    killed.wait().ok();
    let out = run(&["train", "--resume", &s(&k), "--set", "total_timesteps=500"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("training it again from step 0"),
        "{}",
        text(&out)
    );
    // And the same folder is taken again without --force.
    let mut again = start(&dir.join("killed2"), &["--set", "checkpoint_frequency=900000"]);
    let k2 = dir.join("killed2");
    wait_for("episodes", Duration::from_secs(60), || {
        common::metrics_rows(&k2).len() >= 5
    });
    again.kill().ok();
    again.wait().ok();
    let out = run(&[
        "train",
        "--quiet",
        "--run-dir",
        &s(&k2),
        "--set",
        "total_timesteps=500",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_torn_last_row_and_absurd_weights_or_counters_are_handled() {
    let dir = common::temp_dir("hard-torn");
    let d = dir.join("run");
    let mut child = start(&d, &["--set", "checkpoint_frequency=1000"]);
    wait_for("a checkpoint", Duration::from_secs(60), || {
        d.join("checkpoints/resume.safetensors").is_file()
    });
    std::thread::sleep(Duration::from_millis(300));
    child.kill().ok();
    child.wait().ok();
    // A kill mid-row: the last line has no newline.
    let mut csv = std::fs::read_to_string(d.join("metrics.csv")).unwrap_or_default();
    csv.push_str("999,12");
    std::fs::write(d.join("metrics.csv"), &csv).ok();
    let out = run(&[
        "train",
        "--quiet",
        "--resume",
        &s(&d),
        "--set",
        "total_timesteps=4000",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let csv = std::fs::read_to_string(d.join("metrics.csv")).unwrap_or_default();
    assert!(!csv.contains("999,12"), "the torn row is gone");

    // NaN weights: refused by eval and export alike.
    let latest = d.join("checkpoints/latest.safetensors");
    let mut bytes = std::fs::read(&latest).unwrap_or_default();
    let header = u64::from_le_bytes(bytes[..8].try_into().unwrap_or([0; 8])) as usize;
    for b in &mut bytes[8 + header..] {
        *b = 0xff; // every f32 a NaN
    }
    std::fs::write(&latest, &bytes).ok();
    let r = s(&d);
    refused(
        &run(&["eval", "--run", &r, "--checkpoint", "latest", "--episodes", "1"]),
        "holds NaN or infinite weights",
        "eval",
    );
    refused(
        &run(&["export", "--run", &r, "--checkpoint", "latest"]),
        "holds NaN or infinite weights",
        "export",
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn keys_that_would_be_ignored_and_values_nothing_can_hold_are_refused_in_one_line() {
    let dir = common::temp_dir("hard-keys");
    let rainbow = dir.join("rainbow");
    tiny_run(&rainbow, &["--algo", "rainbow"]);
    let ddqn = dir.join("ddqn");
    tiny_run(&ddqn, &[]);
    let (rb, dd) = (s(&rainbow), s(&ddqn));
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--set", "priority_alpha=0.7"],
            "priority_alpha is used only with replay = 'prioritized'",
        ),
        (
            vec!["--set", "priority_beta=0.5"],
            "priority_beta is used only with replay = 'prioritized'",
        ),
        (
            vec!["--set", "priority_eps=0.01"],
            "priority_eps is used only with replay = 'prioritized'",
        ),
        (
            vec!["--set", "noisy_sigma=0.3"],
            "noisy_sigma is used only with noisy = true",
        ),
        (
            vec!["--set", "v_min=-5"],
            "v_min is used only with distributional = true",
        ),
        (
            vec!["--set", "v_max=5"],
            "v_max is used only with distributional = true",
        ),
        (
            vec!["--set", "distributional=true", "--set", "loss=huber"],
            "loss is unused under distributional = true",
        ),
        (
            vec!["--set", "learning_starts=5000", "--set", "total_timesteps=1000"],
            "learning_starts = 5000 is not below total_timesteps = 1000",
        ),
        (
            vec!["--set", "start_e=0.1", "--set", "end_e=0.9"],
            "end_e = 0.9 is above start_e = 0.1",
        ),
        (
            vec![
                "--set",
                "gradient_steps=1000000000",
                "--set",
                "total_timesteps=100",
            ],
            "gradient_steps = 1000000000 is outside [1, 1000]",
        ),
        (
            vec!["--set", "noisy=true", "--set", "noisy_sigma=1e300"],
            "noisy_sigma = 1e300 is outside [0, 100]",
        ),
        (
            vec!["--set", "noisy=true", "--set", "noisy_sigma=1e30"],
            "noisy_sigma = 1e30 is outside [0, 100]",
        ),
        (
            vec![
                "--set",
                "distributional=true",
                "--set",
                "v_min=-1e308",
                "--set",
                "v_max=1e308",
            ],
            "v_min = -1e308 is outside [-1000000000, 1000000000]",
        ),
        (
            vec!["--set", "distributional=true", "--set", "v_min=200"],
            "v_min = 200 must be below v_max = 100",
        ),
        (vec!["--set", "gamma="], "gamma has no value; write gamma=VALUE"),
        (
            vec![
                "--env",
                "cartpole-pixels",
                "--set",
                "frame_crop=[99999999999999999999, 0, 10, 10]",
            ],
            "write a list in brackets, each number within 64 bits",
        ),
        (
            vec!["--set", "update=direct", "--set", "dueling=true"],
            "update = \"direct\" runs a plain MLP or MinAtar's net on the CPU",
        ),
        (
            vec!["--resume", &rb, "--set", "noisy=false"],
            "--resume: noisy is true in",
        ),
        (
            vec!["--resume", &dd, "--set", "algo=rainbow"],
            "--resume: algo is \"ddqn\" in",
        ),
        (
            vec!["--resume", &dd, "--algo", "rainbow"],
            "'--resume <DIR>' cannot be used with '--algo <ALGO>'",
        ),
        (
            vec!["--resume", &dd, "--set", "algo=qlearning"],
            "--resume: algo is \"ddqn\" in",
        ),
    ];
    for (extra, want) in cases {
        let mut args = vec!["train", "--quiet"];
        args.extend(extra.iter().copied());
        refused(&run(&args), want, &format!("{extra:?}"));
    }
    refused(
        &run(&["eval", "--run", &dd, "--gif-scale", "0.5"]),
        "the following required arguments were not provided",
        "--gif-scale without --gif",
    );
    refused(
        &run(&["eval", "--run", &dd, "--gif-episodes", "2"]),
        "the following required arguments were not provided",
        "--gif-episodes without --gif",
    );
    refused(
        &run(&["train", "--no-batch"]),
        "unexpected argument '--no-batch'",
        "--no-batch",
    );

    // A window longer than any run: it runs, it does not allocate the window up front.
    let big = dir.join("big-window");
    tiny_run(&big, &["--set", "solved_window=1000000000000"]);
    // --algo rainbow over a DDQN run's config.toml trains Rainbow, and says so in its config.
    let again = dir.join("rainbow-from-ddqn");
    let config = s(&ddqn.join("config.toml"));
    tiny_run(&again, &["--config", &config, "--algo", "rainbow"]);
    let written = std::fs::read_to_string(again.join("config.toml")).unwrap_or_default();
    for on in [
        "dueling = true",
        "noisy = true",
        "distributional = true",
        "replay = \"prioritized\"",
        "n_step = 3",
    ] {
        assert!(written.contains(on), "{on} in:\n{written}");
    }
    // A run's own config.toml holds only the keys it uses, so it reruns as it is.
    let written = std::fs::read_to_string(ddqn.join("config.toml")).unwrap_or_default();
    assert!(
        !written.contains("priority_alpha") && !written.contains("v_min"),
        "{written}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
