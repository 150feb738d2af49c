//! RGB-D visual SLAM for ViZDoom frames, ORB-SLAM2 style, scored against
//! the engine's ground truth: ORB features ([`orb`]), per-keypoint depth
//! from the engine's depth buffer ([`depth`]), a 4-DoF pose solver
//! ([`solve`]), frame tracking against a local map of keyframes and 3-D
//! points ([`track`]), relocalisation ([`reloc`]), action priors
//! ([`hint`]), loop closing ([`loop_closing`]), 2-D scan matching of the
//! depth buffer's horizon rows against a wall map with a Manhattan-world yaw
//! prior ([`scan`]), loop detection by the walls ([`wall_loop`]) and the
//! trajectory metrics against ground truth ([`metrics`]; the evaluation
//! that drives the engine is `slamdoom_eval::slam`).
//!
//! ```
//! use slamdoom_core::Pose;
//! use slamdoom_slam::{Frame, MotionHint, TrackState, Tracker, TrackerConfig};
//! let (w, h) = (320, 240);
//! // A synthetic frame: a wall 200 units ahead (depth byte 27) tiled with
//! // 16-pixel blocks of pseudo-random grey.
//! let rgb: Vec<u8> = (0..w * h).flat_map(|i| {
//!     let b = ((i % w) / 16 * 7919 + (i / w) / 16 * 104729) as u32;
//!     let v = (b.wrapping_mul(2654435761) >> 24) as u8;
//!     [v, v, v]
//! }).collect();
//! let depth = vec![27u8; w * h];
//! let frame = Frame { width: w, height: h, rgb: &rgb, depth: &depth, labels: None };
//! let mut t = Tracker::new(TrackerConfig::default(), w, h, Pose::default());
//! assert_eq!(t.track(&frame, None)?.state, TrackState::Ok); // the first frame starts the map
//! let out = t.track(&frame, Some(MotionHint::turn(0.0)))?;
//! assert_eq!(out.state, TrackState::Ok);
//! assert!(out.pose.x.abs() < 1.0 && out.pose.y.abs() < 1.0);
//! # Ok::<(), slamdoom_slam::Error>(())
//! ```
//!
//! Design decision: the pose has 4 degrees of freedom (x, y, z, yaw).
//! Doom has no roll and the agents never pitch, so the solver is a closed
//! form (2-D Kabsch on the plane plus a height offset) inside RANSAC on
//! 3-D–3-D correspondences, and the commanded action gives a near-exact
//! yaw prior: frame-to-frame 6-DoF PnP failed on about half of the turning
//! steps (`docs/vizdoom-facts.md`), and each failed turn loses its yaw for good.
//! The prior is exact (the engine turns by the commanded angle on every
//! step), so by default the yaw is held at it (`TrackerConfig::hint_yaw`)
//! and only the position is solved for, with Doom's physics for the held
//! keys as the prediction (`TrackerConfig::doom_physics`).
//!
//! Second design decision: Doom priors beyond ORB-SLAM2 ([`scan`]). A frame
//! the features cannot place (a bare or far wall) is placed by aligning its
//! horizon-row scan to the wall map, and (without a held yaw) the yaw is
//! pulled towards the level's Manhattan frame when the scan's walls show
//! it. Measured on
//! deathmatch, seeds 1-3, 2,000 steps: ATE 50.6 / 213.3 / 155.9 without
//! either, 46.3 / 30.3 / 22.3 with both; tracked 0.60 / 0.86 / 0.85 →
//! 0.86 / 0.96 / 0.98 (`results/slam.md`). Both are on by default
//! (`TrackerConfig::scan`).
//!
//! Relocalisation ([`reloc`]) matches a frame against a thinned database
//! of earlier keyframes (exhaustively, not by bag of words: the module
//! says why) after [`Tracker::kidnapped`].
//!
//! Loop closing ([`loop_closing`]) keeps a 4-DoF pose graph of the
//! keyframes; a keyframe that matches one far back along the path within a
//! plausible drift adds a loop edge, and the optimised graph moves the
//! pose, the local map, the database and the wall map.
//!
//! Loops are also closed by the walls ([`wall_loop`], on by default): the
//! recent horizon-row scans matched against an earlier visit's by an
//! exhaustive correlative search.
//!
//! Loop queries and wall-loop tries run on threads of their own
//! (`TrackerConfig::loop_thread`, ORB-SLAM2's loop-closing thread),
//! overlapping the caller's engine step and the next frame's feature
//! extraction; the next frame applies the results at a fixed point, so a
//! run gives the same poses as one with them inline. Mapping is inline and
//! small.
//!
//! Doom's physics, the motion prior, runs against the walls and solid
//! things the last frame saw ([`collide`], on by default for lost frames): a
//! player that walked into a wall is dead-reckoned to it, not through it.
//!
//! Wall keypoints read a sub-byte depth ([`depth::wall_plane_depth`]):
//! the buffer steps 7.14 units a byte, and inverse depth along a row of a
//! vertical wall is a line.
//!
//! Not in this slice: local bundle adjustment, a bag-of-words index, and
//! a local-mapping thread.
#![deny(missing_docs)]

pub mod collide;
pub mod depth;
mod error;
pub mod free_path;
pub mod hint;
pub mod loop_closing;
pub mod metrics;
mod optional;
pub mod orb;
pub mod orb_bench;
pub mod reloc;
pub mod scan;
pub mod solve;
pub mod track;
pub mod wall_loop;

pub use error::{Error, Result};
pub use hint::{MotionHint, TurnModel};
pub use track::{Frame, LoopEvent, TrackOutput, TrackState, Tracker, TrackerConfig};
