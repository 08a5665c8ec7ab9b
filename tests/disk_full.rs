//! A full disk, for real: a small tmpfs as the run folder. A disk too small
//! for the run's resume state is refused before anything is written; on
//! one that fills up as the run writes, every failure is
//! one line in the operating system's words, no temporary file stays
//! behind, the event file holds whole records only, and `eval --gif` leaves
//! no truncated GIF. Mounting needs root (CAP_SYS_ADMIN); where the mount
//! is refused the test says so on stderr and checks nothing.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

/// A mounted tmpfs of `kib` KiB, unmounted when dropped.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(name: &str, kib: u32) -> Option<Self> {
        let dir = common::temp_dir(name);
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(&dir)
            .output()
            .is_ok_and(|o| o.status.success());
        ok.then_some(Self(dir))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Every file under `dir` whose name marks a temporary.
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_dir() {
            out.extend(temporaries(&path));
        } else if entry.file_name().to_string_lossy().contains(".tmp") {
            out.push(path);
        }
    }
    out
}

#[test]
fn a_full_disk_is_a_one_line_error_that_leaves_whole_files_only() {
    // A disk too small for the run's resume state is refused before anything is written.
    let Some(disk) = SmallDisk::mount("full-refused", 40) else {
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    };
    let run = disk.0.join("run");
    let out = common::trainer()
        .args(["train", "--quiet", "--run-dir"])
        .arg(&run)
        .args(["--set", "total_timesteps=30000"])
        .output()
        .expect("trainer runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("the run's resume state needs about") && err.contains("set save_replay = false"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!run.exists(), "nothing written");
    drop(disk);

    // Disks that hold the resume state but fill up as the run writes its other files.
    for kib in [100, 120] {
        let Some(disk) = SmallDisk::mount(&format!("full-{kib}"), kib) else {
            return;
        };
        let run = disk.0.join("run");
        let out = common::trainer()
            .args(["train", "--quiet", "--run-dir"])
            .arg(&run)
            .args([
                "--set",
                "total_timesteps=30000",
                "--set",
                "checkpoint_frequency=2000",
                "--set",
                "save_replay=false",
            ])
            .output()
            .expect("trainer runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{kib} KiB: {err}");
        assert!(
            err.ends_with(": No space left on device (os error 28)\n"),
            "{kib} KiB: {err}"
        );
        assert_eq!(err.matches("os error 28").count(), 1, "the cause once: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert_eq!(temporaries(&run), Vec::<PathBuf>::new(), "{kib} KiB");
        // TensorBoard's reader takes the event file whole.
        let tb = common::read_tensorboard(&run);
        assert!(
            !common::points(&tb, "charts/episodic_return").is_empty(),
            "{kib} KiB"
        );
    }

    let trained = common::temp_dir("full-eval-run");
    let out = common::trainer()
        .args(["train", "--quiet", "--force", "--run-dir"])
        .arg(&trained)
        .args(["--set", "total_timesteps=1500"])
        .output()
        .expect("trainer runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let Some(disk) = SmallDisk::mount("full-gif", 60) else {
        return;
    };
    let gif = disk.0.join("CARTPOLE.gif");
    let out = common::trainer()
        // Smooth edges: a crisp GIF of these short episodes fits the 60 KiB.
        .args(["eval", "--episodes", "2", "--gif-edges", "smooth", "--run"])
        .arg(&trained)
        .arg("--gif")
        .arg(&gif)
        .output()
        .expect("eval runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("CARTPOLE.gif: No space left on device (os error 28)"),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(&disk.0)
        .into_iter()
        .flatten()
        .flatten()
        .collect();
    assert!(
        left.is_empty(),
        "no GIF, whole or cut, and no temporary: {left:?}"
    );
    std::fs::remove_dir_all(&trained).ok();
}
