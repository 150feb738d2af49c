//! The crate's error type.

use std::path::PathBuf;

/// What can go wrong fusing depth or evaluating a fused map.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range.
    #[error("invalid fusion configuration: {0}")]
    Config(String),
    /// A buffer does not have the size its frame says.
    #[error("{what} has {got} bytes, expected {expected} for the frame size")]
    BufferSize {
        /// Which buffer.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length the frame size implies.
        expected: usize,
    },
    /// The observation lacks a buffer the operation needs.
    #[error("the observation has no {0} (enable it in the env's Buffers)")]
    MissingBuffer(&'static str),
    /// The level's geometry never arrived (sectors disabled?).
    #[error("the level has no sector lines to evaluate against (were sectors enabled?)")]
    NoGeometry,
    /// The engine failed.
    #[error("engine: {0}")]
    Env(#[from] slamdoom_doom::Error),
    /// Writing an image failed.
    #[error("writing {path}: {source}")]
    Image {
        /// The file being written.
        path: PathBuf,
        /// What the image encoder or the file system said.
        #[source]
        source: image::ImageError,
    },
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
