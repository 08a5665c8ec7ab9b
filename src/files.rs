//! Files written whole or not at all: the bytes go to a temporary file
//! beside the target (`.name.tmp`), which a rename then puts in place, and a
//! failed write removes the temporary. A run killed mid-write, or a full
//! disk, never leaves a torn checkpoint, plot, GIF or eval.json; the error
//! is the operating system's, in plain words with the path ("No space left
//! on device (os error 28)"). Only SIGKILL can leave a `.name.tmp` behind,
//! and the next write of `name` replaces it.
//!
//! A rename puts a regular file where the target was, whatever it was, so
//! the target is looked at first: a symbolic link is written through (the
//! file it names is the one replaced, the link stays), and a target that
//! exists but is not a regular file (a device such as `/dev/full`, a FIFO,
//! a folder, a socket) is refused in one line, never replaced.

use std::fs::File;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Where a write to `path` lands: `path` itself, or for a symbolic link
/// the file it finally names (which need not exist yet). Refused: a target
/// that exists and is not a regular file, and a link that loops.
pub fn resolve_target(path: &Path) -> Result<PathBuf> {
    let mut target = path.to_path_buf();
    for _ in 0..40 {
        let meta = match std::fs::symlink_metadata(&target) {
            Ok(meta) => meta,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(target),
            Err(e) => return Err(Error::io(path, e)),
        };
        let kind = meta.file_type();
        if kind.is_file() {
            return Ok(target);
        }
        if !kind.is_symlink() {
            let what = describe(&kind);
            return Err(Error::Input(format!(
                "{} is {what}, not a regular file; refusing to replace it (give the path of a file to write)",
                path.display()
            )));
        }
        let link = std::fs::read_link(&target).map_err(|e| Error::io(path, e))?;
        target = match target.parent() {
            Some(dir) if link.is_relative() => dir.join(link),
            _ => link,
        };
    }
    Err(Error::Input(format!(
        "{}: too many levels of symbolic links",
        path.display()
    )))
}

/// "a folder", "a character device", ... for a file type that is not a regular file.
fn describe(kind: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if kind.is_dir() {
        "a folder"
    } else if kind.is_char_device() {
        "a character device"
    } else if kind.is_block_device() {
        "a block device"
    } else if kind.is_fifo() {
        "a FIFO"
    } else if kind.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// `dir/.name.tmp` for `dir/name`.
fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    path.with_file_name(format!(".{name}.tmp"))
}

/// Creates the folder `path` goes into, if need be.
pub fn make_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))
        }
        _ => Ok(()),
    }
}

/// Writes `bytes` to `path`, replacing what was there only once all of
/// them are written.
pub fn write_whole(path: &Path, bytes: &[u8]) -> Result<()> {
    let (partial, mut file) = Partial::create(path)?;
    std::io::Write::write_all(&mut file, bytes).map_err(|e| Error::io(path, e))?;
    partial.commit(file)
}

/// A file being written under its temporary name: [`Partial::create`]
/// hands out the file to write to, [`Partial::commit`] puts it in place,
/// and a `Partial` dropped uncommitted (a write failed) removes it.
pub struct Partial {
    tmp: PathBuf,
    path: PathBuf,
    committed: bool,
}

impl Partial {
    pub fn create(path: &Path) -> Result<(Self, File)> {
        let target = resolve_target(path)?;
        make_parent(&target)?;
        let tmp = temp_path(&target);
        // The temporary's name is ours: whatever is there (a temporary a
        // SIGKILL left, or a link someone put in its place) is replaced,
        // never written through.
        match std::fs::symlink_metadata(&tmp) {
            Ok(meta) if meta.is_dir() => std::fs::remove_dir(&tmp).map_err(|e| Error::io(&tmp, e))?,
            Ok(_) => std::fs::remove_file(&tmp).map_err(|e| Error::io(&tmp, e))?,
            Err(_) => {}
        }
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| Error::io(path, e))?;
        let partial = Self {
            tmp,
            path: target,
            committed: false,
        };
        Ok((partial, file))
    }

    /// Puts the written `file` (the one `create` handed out) in place.
    pub fn commit(mut self, file: File) -> Result<()> {
        file.sync_all().map_err(|e| Error::io(&self.path, e))?;
        drop(file);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| Error::io(&self.path, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Partial {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_whole_write_replaces_the_file_and_a_failed_one_leaves_it_and_no_temporary() {
        let dir = std::env::temp_dir().join(format!("trainer-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("eval.json");
        write_whole(&path, b"first").expect("write");
        write_whole(&path, b"second").expect("write");
        assert_eq!(std::fs::read(&path).ok().as_deref(), Some(&b"second"[..]));

        let (partial, mut file) = Partial::create(&path).expect("create");
        std::io::Write::write_all(&mut file, b"half").ok();
        drop((partial, file)); // a write that failed half-way
        assert_eq!(std::fs::read(&path).ok().as_deref(), Some(&b"second"[..]));
        let names: Vec<String> = std::fs::read_dir(&dir)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert_eq!(names, vec!["eval.json".to_string()], "no temporary left");

        // A target that cannot be written: a plain one-line error naming it.
        let blocked = dir.join("blocked");
        std::fs::create_dir_all(blocked.join("x")).ok();
        let err = write_whole(&blocked.join("x"), b"data")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.starts_with(&blocked.join("x").display().to_string()) && !err.contains('\n'),
            "{err}"
        );
        assert!(!blocked.join(".x.tmp").exists(), "temporary removed");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_target_that_is_not_a_regular_file_is_refused_and_a_link_is_written_through() {
        let dir = std::env::temp_dir().join(format!("trainer-files-kinds-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(dir.join("folder")).ok();
        let fifo = dir.join("fifo");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).expect("path");
        // SAFETY: mkfifo with a NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        std::os::unix::fs::symlink("fifo", dir.join("to_fifo")).ok();
        for (name, kind) in [("folder", "a folder"), ("fifo", "a FIFO"), ("to_fifo", "a FIFO")] {
            let err = write_whole(&dir.join(name), b"x")
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(
                err.contains(&format!("is {kind}, not a regular file")) && !err.contains('\n'),
                "{err}"
            );
        }
        assert!(dir.join("folder").is_dir(), "the folder is still there");
        let fifo_kind = std::fs::symlink_metadata(&fifo).map(|m| m.file_type());
        assert!(
            fifo_kind.is_ok_and(|k| std::os::unix::fs::FileTypeExt::is_fifo(&k)),
            "the FIFO is still a FIFO"
        );
        // A link to a file (or to a file not there yet): the file is written, the link stays.
        std::fs::write(dir.join("real.gif"), b"old").ok();
        std::os::unix::fs::symlink("real.gif", dir.join("link.gif")).ok();
        std::os::unix::fs::symlink(dir.join("later.gif"), dir.join("dangling.gif")).ok();
        write_whole(&dir.join("link.gif"), b"new").expect("through the link");
        write_whole(&dir.join("dangling.gif"), b"made").expect("through the link");
        assert!(std::fs::symlink_metadata(dir.join("link.gif")).is_ok_and(|m| m.file_type().is_symlink()));
        assert_eq!(
            std::fs::read(dir.join("real.gif")).ok().as_deref(),
            Some(&b"new"[..])
        );
        assert_eq!(
            std::fs::read(dir.join("later.gif")).ok().as_deref(),
            Some(&b"made"[..])
        );
        // A temporary a SIGKILL left behind is replaced by the next write.
        std::fs::write(dir.join(".real.gif.tmp"), b"torn").ok();
        write_whole(&dir.join("real.gif"), b"again").expect("write");
        assert!(!dir.join(".real.gif.tmp").exists(), "the stale temporary is gone");
        std::fs::remove_dir_all(&dir).ok();
    }
}
