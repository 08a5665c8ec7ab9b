//! Files written whole or not at all: the bytes go to a temporary file
//! beside the target (`.name.tmp`), which a rename then puts in place, and a
//! failed write removes the temporary. A run killed mid-write, or a full
//! disk, never leaves a torn checkpoint, plot, GIF or eval.json, nor a
//! temporary behind; the error is the operating system's, in plain words
//! with the path ("No space left on device (os error 28)").

use std::fs::File;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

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
        make_parent(path)?;
        let tmp = temp_path(path);
        let file = File::create(&tmp).map_err(|e| Error::io(path, e))?;
        let partial = Self {
            tmp,
            path: path.to_path_buf(),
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
}
