//! The detector crate's error type.

use std::path::{Path, PathBuf};

/// Errors of dataset handling, training and evaluation.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// libtorch failed.
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    /// A dataset is missing, malformed or does not fit.
    #[error("dataset: {0}")]
    Dataset(String),
    /// A checkpoint is missing or does not fit.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A setting is out of range.
    #[error("config: {0}")]
    Config(String),
    /// Training diverged.
    #[error("the loss became {loss} at iteration {iter}: stopping (the last checkpoint is kept)")]
    NonFinite {
        /// Iteration.
        iter: u64,
        /// The value seen.
        loss: f64,
    },
    /// A file operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// An image could not be read or written.
    #[error("{path}: {source}")]
    Image {
        /// The file.
        path: PathBuf,
        /// The codec error.
        source: image::ImageError,
    },
}

impl Error {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io { path: path.to_path_buf(), source }
    }
    pub(crate) fn image(path: &Path, source: image::ImageError) -> Self {
        Error::Image { path: path.to_path_buf(), source }
    }
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
