//! Depth fusion for the reconstructed semantic map (Bhatti et al. 2016):
//! ViZDoom depth frames at known poses become a hashed voxel map, which is
//! projected to top-down walls.
//!
//! 1. [`depth`]: each pixel is classified ([`classify`]: wall, floor or
//!    ceiling, from whether its depth byte is constant along its image
//!    column), converted to z-depth with the engine's surface-dependent
//!    formula ([`DepthModel`]), masked ([`Mask`]: oracle labels or
//!    detection boxes; the weapon, saturated walls and decals always), and
//!    back-projected through K ([`slamdoom_core::Intrinsics::vizdoom`],
//!    non-square pixels) and the pose.
//! 2. [`voxel`]: a [`VoxelMap`] of 8x8x8-voxel blocks in a hash table,
//!    allocated only where points land, log-odds occupancy, optional
//!    free-space carving; frames are integrated in parallel with rayon.
//! 3. [`project`](mod@project): occupied voxels between 40 and 56 units above the
//!    locally observed floor make the cells of a [`WallGrid`], which also
//!    turns into `slamdoom_semmap::Segment`s for a `SemanticMap`.
//!    [`WallTiles`] keeps the same projection up to date frame by frame,
//!    redoing only the tiles a frame touched (what a per-step map needs).
//! 4. [`score`](mod@score): scores a wall grid against the oracle's walls
//!    (precision, recall, IoU, chamfer); `slamdoom_eval::fusion` drives the
//!    engine with the explore policy, fuses with the ground-truth pose and
//!    scores with it.
//!
//! ```
//! use slamdoom_core::Pose;
//! use slamdoom_fusion::{DepthFrame, Fusion, FusionConfig, Mask};
//!
//! // A synthetic 320x240 frame from the origin, looking east at a wall 200
//! // units ahead (depth byte 27: z = 7.1431 * 27 + 8.741 = 201.6) above a floor 41
//! // units below the eye (floor depth bytes grow toward the horizon).
//! let (w, h) = (320, 240);
//! let mut depth = vec![27u8; w * h];
//! for v in 120..h {
//!     let z = 41.0 * 192.0 / (v as f64 - 119.5); // floor z-depth at row v
//!     if z < 201.6 {
//!         // The floor, below the wall's foot.
//!         let d = ((z - 14.794) / 7.1431).round() as u8;
//!         depth[v * w..(v + 1) * w].iter_mut().for_each(|p| *p = d);
//!     }
//! }
//! let frame = DepthFrame { depth: &depth, width: w, height: h, pose: Pose::default() };
//! let mut fusion = Fusion::new(FusionConfig::default())?;
//! for _ in 0..3 {
//!     // A voxel is occupied once three frames have hit it.
//!     let stats = fusion.integrate(&frame, Mask::None)?;
//!     assert!(stats.pixels.walls > 0 && stats.pixels.floors > 0);
//! }
//! let grid = fusion.project()?;
//! let (c, r) = grid.cell_of(201.6, 0.0).expect("on the grid");
//! assert!(grid.wall(c, r));
//! let segments = grid.to_segments(); // for SemanticMap::walls
//! assert!(!segments.is_empty());
//! # Ok::<(), slamdoom_fusion::Error>(())
//! ```
//!
//! Design decision: walls are decided by height above the floor that the
//! map itself observed around each voxel column (the band a player's body
//! occupies), not by the level's sector heights and not by a per-pixel
//! surface label. A reconstruction knows neither the sectors nor the
//! surfaces; the per-pixel rule only picks the depth formula (the two
//! differ by under 6 units), and the band drops floors, ceilings, the sky
//! (which carries the ceiling's depth), lintels and climbable steps, all
//! with one test that needs no ground truth.
#![deny(missing_docs)]

pub mod depth;
mod error;
mod fusion;
pub mod hash;
pub mod incremental;
pub mod project;
pub mod score;
pub mod voxel;

pub use depth::{
    BackProjectConfig, DECAL_DEPTH, DepthFrame, DepthModel, Mask, PixelCounts, Surface, SurfacePoint, back_project,
    classify, mark_decals,
};
pub use error::{Error, Result};
pub use fusion::{FrameStats, Fusion, FusionConfig};
pub use incremental::WallTiles;
pub use project::{ProjectConfig, WallGrid, project};
pub use voxel::{Block, BlockKey, VoxelConfig, VoxelMap};
