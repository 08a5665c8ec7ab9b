//! One writer per folder. A run, a group, a sweep, an export or an eval
//! that writes into a folder holds an advisory lock on the folder's
//! `.trainer.lock` (`flock(2)`, exclusive, never waited for) for as long as
//! it writes there; a second writer is refused in one line that names the
//! holder's pid. A single run inside a group folder also holds the group's
//! lock (`group::lock_run_folder`), so `--resume GROUP/seed` cannot run
//! beside `--resume GROUP`.
//!
//! The kernel drops a `flock` when the process holding it ends, however it
//! ends (SIGKILL included), so a lock file left by a killed process is
//! stale by construction: the next writer takes it without asking. The
//! file itself stays; every reader of a folder passes over it.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The lock file's name in every folder a command writes.
pub const LOCK_FILE: &str = ".trainer.lock";

/// A held lock; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    pub dir: PathBuf,
}

impl FolderLock {
    /// Locks `dir` (created if missing) for this process, or says which
    /// process holds it.
    pub fn acquire(dir: &Path) -> Result<Self> {
        if dir.exists() && !dir.is_dir() {
            return Err(Error::Input(format!(
                "{} exists and is not a folder",
                dir.display()
            )));
        }
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        // SAFETY: flock on a descriptor this function owns.
        let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if rc != 0 {
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(Error::io(&path, err));
            }
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = holder.trim();
            let who = if holder.is_empty() {
                "another trainer process".to_string()
            } else {
                format!("trainer process {holder}")
            };
            return Err(Error::Input(format!(
                "{} is being written by {who}; wait for it to finish (or stop it), or choose another folder",
                dir.display()
            )));
        }
        let pid = std::process::id();
        let written = file
            .set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{pid}"));
        written.map_err(|e| Error::io(&path, e))?;
        Ok(Self {
            _file: file,
            dir: dir.to_path_buf(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_with_the_pid_and_a_released_lock_is_taken_again() {
        let dir = std::env::temp_dir().join(format!("trainer-lock-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let first = FolderLock::acquire(&dir).expect("first");
        let err = FolderLock::acquire(&dir)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains(&format!("trainer process {}", std::process::id())) && !err.contains('\n'),
            "{err}"
        );
        drop(first);
        assert!(FolderLock::acquire(&dir).is_ok(), "released with its holder");
        // A lock file whose holder is gone (a stale one, as a killed run leaves).
        std::fs::write(dir.join(LOCK_FILE), "999999999\n").ok();
        assert!(
            FolderLock::acquire(&dir).is_ok(),
            "a stale lock file does not block"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
