//! The library's error type. Every variant prints as one line that names the
//! bad value; `exit_code` sorts them into bad input (2) and failures while
//! running (1), the split ripgrep and the conventions use.

use std::path::PathBuf;

use crate::config::ConfigError;
use crate::env::EnvError;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A config value no run can take, found after loading (a device
    /// libtorch does not have, say).
    #[error(transparent)]
    Invalid(#[from] crate::config::Invalid),
    /// Bad input that is not a config or env value: a flag, a file's contents, a run folder.
    #[error("{0}")]
    Input(String),
    // The cause is part of the message and not also a `source`, so that
    // the one-line chain (`{:#}`) does not print it twice.
    #[error("{}: {cause}", path.display())]
    Io { path: PathBuf, cause: std::io::Error },
    /// libtorch's message, first line only (the rest is a C++ backtrace).
    #[error("libtorch: {}", .0.to_string().lines().next().unwrap_or_default())]
    Torch(tch::TchError),
    /// A failure while running, in words: training diverged, seeds of a
    /// group failed.
    #[error("{0}")]
    Failed(String),
}

impl From<tch::TchError> for Error {
    fn from(e: tch::TchError) -> Self {
        Error::Torch(e)
    }
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, cause: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            cause,
        }
    }

    /// 2 for bad usage or input, 1 for a failure while running.
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Config(_) | Error::Env(_) | Error::Invalid(_) | Error::Input(_) => 2,
            Error::Io { .. } | Error::Torch(_) | Error::Failed(_) => 1,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
