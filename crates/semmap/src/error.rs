//! The crate's error type.

use std::path::PathBuf;

/// What can go wrong building or drawing a semantic map.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range.
    #[error("invalid semantic-map configuration: {0}")]
    Config(String),
    /// A source that processes frames failed on one (a missing buffer, a
    /// failing model).
    #[error("the map source failed: {0}")]
    Source(String),
    /// The episode's level has no lines to build walls and bounds from.
    #[error("the level has no sector lines (were sectors enabled in the env's Buffers?)")]
    NoGeometry,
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
