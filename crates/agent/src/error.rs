//! The agent crate's error type.

use std::path::PathBuf;

/// Errors of the learner, replay and checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// libtorch failed.
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    /// The loss became NaN or infinite.
    #[error("the loss became {loss} at update {update}: stopping (the last checkpoint is kept)")]
    NonFinite {
        /// Update index.
        update: u64,
        /// The value seen.
        loss: f64,
    },
    /// No checkpoint where one was expected.
    #[error("no checkpoint at {0}")]
    MissingCheckpoint(PathBuf),
    /// A checkpoint does not fit this network.
    #[error("checkpoint does not match: {0}")]
    Checkpoint(String),
    /// A replay checkpoint is damaged or does not fit this memory.
    #[error("replay checkpoint: {0}")]
    Replay(String),
    /// A file operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;
