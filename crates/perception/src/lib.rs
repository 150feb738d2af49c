//! The reconstructed semantic map (Bhatti et al. 2016's RSM): the agent's
//! own detector, RGB-D SLAM and depth fusion composed into a
//! [`MapSource`], with no game ground truth.
//!
//! Per frame ([`ReconstructedSource`]):
//! 1. the detector ([`slamdoom_detect`]) finds objects in the RGB-D frame;
//! 2. a labels buffer is made from the depth (walls keep their byte down a
//!    column, flats do not) and the boxes ([`labels`]), and the tracker
//!    ([`slamdoom_slam`]) follows the camera with it: object pixels are
//!    masked by the boxes, never by the engine's labels;
//! 3. the fusion ([`slamdoom_fusion`]) integrates the box-masked depth at
//!    the tracked pose, and [`slamdoom_fusion::WallTiles`] re-projects only
//!    the tiles the frame touched;
//! 4. each box is placed in the world from the depth inside it
//!    ([`place`]) and the tracked pose.
//!
//! [`score`] holds what evaluation compares the map with (aligned by the
//! first pose), [`EpisodeScorer`] scores an episode with it (evaluation
//! and training both), and [`new_source`] builds any map source a config names,
//! the ground-truth ones included.
//!
//! ```no_run
//! use slamdoom_perception::{PerceptionConfig, new_source};
//! use slamdoom_semmap::MapSourceKind;
//! // Needs a trained detector in models/detector (`slamdoom detect train`).
//! let source = new_source(&MapSourceKind::Reconstructed, &PerceptionConfig::default(), 4, 1)?;
//! # Ok::<(), slamdoom_perception::Error>(())
//! ```
//!
//! Design decisions: the map's frame is the tracker's own, so the source
//! is rendered egocentric (the agent in the middle, facing up), which
//! means the same for every source; one map per episode, as the paper
//! (a death ends the episode). The tracker's Manhattan prior learns its
//! axes from the first walls seen rather than assuming the world's.
#![deny(missing_docs)]

pub mod config;
mod error;
pub mod height;
pub mod labels;
pub mod place;
pub mod score;
pub mod scorer;
mod source;

pub use config::PerceptionConfig;
pub use error::{Error, Result};
pub use scorer::{EpisodeScorer, EpisodeScores};
pub use source::{FrameReport, ReconstructedSource, StageTimes, tracker_config};

use slamdoom_semmap::{MapSource, MapSourceKind};

/// Builds the map source a config names: the reconstructed ones from
/// `cfg` (their detector, fusion), the others as
/// [`slamdoom_semmap::new_source`] does. `frame_skip` is the env's;
/// `seed` fixes any randomness.
pub fn new_source(
    kind: &MapSourceKind,
    cfg: &PerceptionConfig,
    frame_skip: u32,
    seed: u64,
) -> Result<Box<dyn MapSource>> {
    Ok(match ReconstructedSource::of_kind(kind, cfg, frame_skip, seed)? {
        Some(src) => Box::new(src),
        None => slamdoom_semmap::new_source(kind, seed)?,
    })
}
