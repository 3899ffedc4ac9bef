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
    /// A recording in another dataset's layout (TUM RGB-D, Replica, ScanNet) is missing a file or has a line
    /// that cannot be read; `line` is 1-based.
    #[error("{}{}: {msg}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Dataset {
        path: PathBuf,
        line: Option<usize>,
        msg: String,
    },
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
    /// A setting (a config struct's field, a grid, intrinsics, a search window) is out of range or
    /// inconsistent with another.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Data handed to a function has the wrong size or content (a frame buffer, an empty text, embeddings of
    /// another width).
    #[error("invalid input: {0}")]
    Input(String),
    /// A picture could not be decoded or encoded.
    #[error("image {}: {msg}", path.display())]
    Image { path: PathBuf, msg: String },
    /// A map and a model do not belong together (other RNR weights, another vision-language model).
    #[error("the map and the model do not match: {0}")]
    ModelMismatch(String),
    /// A query needs vision-language channels the map does not have.
    #[error(
        "the map has no vision-language channels: lernr build adds them unless --no-vl is given"
    )]
    NoVlChannels,
    /// A search needs a start, and the map has no frame to start from.
    #[error(
        "the map has no frames, so there is no robot position to start from: rebuild it from a trajectory, or \
         give the start (lernr go --from)"
    )]
    MapHasNoFrames,
    /// No RNR-Map weights were given and none were found where lernr looks.
    #[error(
        "no RNR-Map weights found: pass --weights, set {env}, or run scripts/setup.sh to place \
         autoenc_large.ckpt in models/rnr/ (download it from the pretrained/ folder of github.com/rllab-snu/RNR-Map)"
    )]
    WeightsNotFound { env: &'static str },
    /// A path cannot be planned (start outside the map, no traversable cell, goal unreachable).
    #[error("no path: {0}")]
    Unreachable(String),
    /// A text could not be tokenized or token ids decoded.
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    /// The language model (local or an OpenAI-compatible server) failed.
    #[error("LLM: {0}")]
    Llm(String),
    /// Training could not run (no labelled data, a broken variable store).
    #[error("training: {0}")]
    Training(String),
    /// A value could not be written as JSON.
    #[error("cannot serialise {0}")]
    Serialization(String),
    /// Another error, with what lernr was doing when it happened ("planning to \"bed\" candidate 2").
    #[error("{context}")]
    Context {
        context: String,
        #[source]
        source: Box<Error>,
    },
    /// The map viewer's server could not start or stopped (`lernr serve`).
    #[error("server: {0}")]
    Server(String),
    /// An error inside a tensor operation.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Result with the library's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// This error, saying what lernr was doing when it happened.
    pub fn context(self, context: impl Into<String>) -> Self {
        Error::Context {
            context: context.into(),
            source: Box::new(self),
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
