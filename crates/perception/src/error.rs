//! The perception crate's errors.

use std::path::PathBuf;

/// What can go wrong building or running the reconstructed map.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range.
    #[error("invalid perception configuration: {0}")]
    Config(String),
    /// The observation lacks a buffer the source needs.
    #[error("the reconstructed map needs the {0} buffer on every observation (enable it in the env's Buffers)")]
    MissingBuffer(&'static str),
    /// The detector checkpoint could not be loaded or run.
    #[error("detector {path}: {source}")]
    Detector {
        /// Its checkpoint directory.
        path: PathBuf,
        /// What the detector said.
        #[source]
        source: slamdoom_detect::Error,
    },
    /// The tracker refused a frame.
    #[error(transparent)]
    Slam(#[from] slamdoom_slam::Error),
    /// The fusion refused a frame or its settings.
    #[error(transparent)]
    Fusion(#[from] slamdoom_fusion::Error),
    /// The semantic map layer refused something.
    #[error(transparent)]
    Map(#[from] slamdoom_semmap::Error),
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
