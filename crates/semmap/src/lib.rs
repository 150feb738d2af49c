//! Top-down semantic maps for the agent (Bhatti et al. 2016): walls, the
//! agent's pose and the objects it sees, in the world frame
//! ([`SemanticMap`]), built each step by a [`MapSource`] chosen by config
//! ([`MapSourceKind`], [`new_source`]) and drawn by a [`Renderer`]: an 84x84
//! grey image for the Q-network, an RGB image in the paper's colours for
//! people.
//!
//! Sources here use ground truth: [`OracleSource`] (walls from the sector
//! lines, the engine's pose, the objects visible in the frame; or walls and
//! agent only), and [`NoisySource`] (the oracle with Gaussian noise on the
//! player and objects, the objects, or the walls: the paper's NOSM rows).
//! The reconstructed source of the `perception` crate implements the same
//! trait.
//!
//! ```
//! use std::sync::Arc;
//! use slamdoom_core::{Line, Observation, Pose, Sector};
//! use slamdoom_semmap::{new_source, EpisodeInfo, MapSourceKind, RenderConfig, Renderer};
//!
//! // A 512-unit square room (real levels come from `Observation::sectors`).
//! let l = |x1, y1, x2, y2| Line { x1, y1, x2, y2, blocking: true };
//! let room = Sector {
//!     floor: 0.0,
//!     ceiling: 128.0,
//!     lines: vec![l(0., 0., 512., 0.), l(512., 0., 512., 512.), l(512., 512., 0., 512.), l(0., 512., 0., 0.)],
//! };
//! let mut source = new_source(&MapSourceKind::Oracle, 1)?;
//! source.reset(&EpisodeInfo::new(Arc::new(vec![room])))?;
//! let obs = Observation { pose: Pose { x: 256.0, y: 256.0, z: 0.0, yaw: 0.0 }, ..Observation::default() };
//! let map = source.update(&obs)?;
//! assert_eq!(map.walls.len(), 4);
//!
//! let mut renderer = Renderer::new(RenderConfig::agent())?;
//! let grey = renderer.render_gray(map); // 84 * 84 bytes for the network
//! assert_eq!(grey.len(), 84 * 84);
//! let colour = Renderer::new(RenderConfig::people())?.render_rgb(map); // 256x256 RGB
//! assert_eq!(colour.data.len(), 256 * 256 * 3);
//! # Ok::<(), slamdoom_semmap::Error>(())
//! ```
//!
//! Design decision: the map is kept in world coordinates and rasterised
//! only at the end, by one renderer for both audiences (grey levels for the
//! agent, colours for people, the same geometry). Sources never think in
//! pixels, so a reconstructed map, a noisy one and the oracle differ only
//! in what they put in the [`SemanticMap`], and the fixed world-to-pixel
//! window is computed once per level from the level's extent.
#![deny(missing_docs)]

mod error;
pub mod map;
mod raster;
pub mod render;
pub mod source;
pub mod walls;

pub use error::{Error, Result};
pub use map::{Extent, MapObject, Segment, SemanticMap};
pub use render::{Layer, RenderConfig, Renderer, RgbImage, Transform};
pub use source::{
    EpisodeInfo, MapSource, MapSourceKind, NoiseTarget, NoisySource, OracleSource, new_source, visible_objects,
};
pub use walls::{level_extent, walls_from_sectors};
