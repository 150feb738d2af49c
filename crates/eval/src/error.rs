//! The crate's error type.

use std::path::PathBuf;

/// What can go wrong running an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The engine failed.
    #[error("engine: {0}")]
    Engine(#[from] slamdoom_doom::Error),
    /// The tracker failed.
    #[error(transparent)]
    Slam(#[from] slamdoom_slam::Error),
    /// The fusion failed.
    #[error(transparent)]
    Fusion(#[from] slamdoom_fusion::Error),
    /// The detector's dataset could not be written.
    #[error(transparent)]
    Detect(#[from] slamdoom_detect::Error),
    /// The action set lacks the explore policy's moves.
    #[error("the action set has no forward/turn_left/turn_right for the explore policy")]
    NoExploreActions,
    /// The level's geometry never arrived (sectors disabled?).
    #[error("the level has no sector lines to evaluate against (were sectors enabled?)")]
    NoGeometry,
    /// A setting of the evaluation is out of range.
    #[error("invalid evaluation configuration: {0}")]
    Config(String),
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
pub type Result<T, E = Error> = std::result::Result<T, E>;
