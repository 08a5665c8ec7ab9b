//! One writer per folder. A run, a group, a sweep, an export or an eval
//! that writes into a folder holds an advisory lock on the folder's
//! `.trainer.lock` (`flock(2)`, exclusive, never waited for) for as long as
//! it writes there; a second writer is refused in one line that names the
//! holder's pid. A single run inside a group folder also holds the group's
//! lock, shared (`group::lock_run_folder`): the seeds of one group can run
//! as separate processes at once (Ray tasks, a SLURM array), but none of
//! them beside a command that holds the whole group (`--resume GROUP`).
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
    file: File,
    pub dir: PathBuf,
}

/// Whether a lock keeps every other holder out, or only exclusive ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hold {
    Exclusive,
    Shared,
}

impl Hold {
    fn flag(self) -> libc::c_int {
        match self {
            Hold::Exclusive => libc::LOCK_EX,
            Hold::Shared => libc::LOCK_SH,
        }
    }
}

impl FolderLock {
    /// Locks `dir` (created if missing) for this process alone, or says
    /// which process holds it.
    pub fn acquire(dir: &Path) -> Result<Self> {
        Self::take(dir, Hold::Exclusive)
    }

    /// Locks `dir` beside other shared holders (refused while an
    /// exclusive one holds it).
    pub fn acquire_shared(dir: &Path) -> Result<Self> {
        Self::take(dir, Hold::Shared)
    }

    /// Turns a held lock into `hold`, or says who stands in the way.
    /// `flock` converts in place but not atomically: between the two,
    /// another process may take the folder, and then this is refused and
    /// this process holds nothing.
    pub fn convert(&mut self, hold: Hold) -> Result<()> {
        lock_or_name_holder(&mut self.file, &self.dir, hold)?;
        write_pid(&mut self.file, &self.dir)
    }

    fn take(dir: &Path, hold: Hold) -> Result<Self> {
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
        lock_or_name_holder(&mut file, dir, hold)?;
        write_pid(&mut file, dir)?;
        Ok(Self {
            file,
            dir: dir.to_path_buf(),
        })
    }
}

/// `flock(hold)` on `file`, never waited for; refused in one line that
/// names the process whose pid the lock file holds.
fn lock_or_name_holder(file: &mut File, dir: &Path, hold: Hold) -> Result<()> {
    let path = dir.join(LOCK_FILE);
    // SAFETY: flock on a descriptor the caller owns.
    let rc = unsafe { libc::flock(file.as_raw_fd(), hold.flag() | libc::LOCK_NB) };
    if rc == 0 {
        return Ok(());
    }
    let err = std::io::Error::last_os_error();
    if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
        return Err(Error::io(&path, err));
    }
    let mut holder = String::new();
    let _ = file.rewind().and_then(|()| file.read_to_string(&mut holder));
    let holder = holder.trim();
    let who = if holder.is_empty() {
        "another trainer process".to_string()
    } else {
        format!("trainer process {holder}")
    };
    Err(Error::Input(format!(
        "{} is being written by {who}; wait for it to finish (or stop it), or choose another folder",
        dir.display()
    )))
}

/// This process's pid into the lock file, for the next refusal to name.
fn write_pid(file: &mut File, dir: &Path) -> Result<()> {
    let pid = std::process::id();
    let written = file
        .set_len(0)
        .and_then(|()| file.rewind())
        .and_then(|()| writeln!(file, "{pid}"));
    written.map_err(|e| Error::io(dir.join(LOCK_FILE), e))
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

    #[test]
    fn shared_holders_sit_together_and_keep_an_exclusive_one_out() {
        let dir = std::env::temp_dir().join(format!("trainer-lock-shared-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let a = FolderLock::acquire_shared(&dir).expect("first shared");
        let b = FolderLock::acquire_shared(&dir).expect("second shared beside it");
        assert!(
            FolderLock::acquire(&dir).is_err(),
            "exclusive refused while shared are held"
        );
        drop(a);
        let mut b = b;
        b.convert(Hold::Exclusive)
            .expect("the last shared holder takes it whole");
        assert!(
            FolderLock::acquire_shared(&dir).is_err(),
            "shared refused while exclusive is held"
        );
        b.convert(Hold::Shared).expect("back to shared");
        assert!(FolderLock::acquire_shared(&dir).is_ok());
        std::fs::remove_dir_all(&dir).ok();
    }
}
