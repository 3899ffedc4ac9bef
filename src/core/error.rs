//! Library errors. Every variant names the file, frame or argument at fault and what was expected.

use std::path::PathBuf;

/// Errors of the lernr library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A trajectory folder or its `trajectory.json` is malformed.
    #[error("trajectory {}: {msg}", path.display())]
    Trajectory { path: PathBuf, msg: String },
    /// One frame of a trajectory is unusable.
    #[error("frame {index} ({}): {msg}", path.display())]
    Frame {
        index: usize,
        path: PathBuf,
        msg: String,
    },
    /// A weights file (PyTorch checkpoint or safetensors) is missing tensors or has the wrong shapes.
    #[error("weights {}: {msg}", path.display())]
    Weights { path: PathBuf, msg: String },
    /// A map file is malformed, truncated or of an unknown version.
    #[error("map file {}: {msg}", path.display())]
    MapFile { path: PathBuf, msg: String },
    /// A simulator asset (catalogue, OBJ model, texture) is missing or malformed.
    #[error("assets {}: {msg}", path.display())]
    Assets { path: PathBuf, msg: String },
    /// A pose is not a finite rigid transform, or a pose argument could not be parsed.
    #[error("invalid pose: {0}")]
    Pose(String),
    /// A caller-supplied argument is out of range.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// An error inside a tensor operation.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Result with the library's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
