//! Tracking: each frame's pose against a local map of 3-D points.
//!
//! Per frame (ORB-SLAM2's `Tracking::Track`, cut to what this slice needs):
//! 1. ORB features; a depth for each (walls; floors and ceilings by a
//!    line fitted along the column; objects rejected).
//! 2. Predict the pose: constant velocity in the world frame for the
//!    position (slowed by Doom's friction when the action holds no move
//!    key; optionally Doom's player physics from the action's thrust,
//!    [`crate::hint::simulate`], off by default), the action's yaw change
//!    ([`MotionHint`]) for the heading (constant velocities without a
//!    hint).
//! 3. Project the local map into the prediction and search each point's
//!    window for the closest descriptor (ratio test, depth gate, predicted
//!    pyramid level); keep one point per keypoint (mutual consistency).
//!    Too few matches: search again with a wide window.
//! 4. 4-DoF RANSAC + Gauss-Newton ([`crate::solve`]), the yaw prior as a
//!    soft term; then a second, tight projection search around the solved
//!    pose and a final refinement on all its inliers.
//! 5. Scan matching ([`crate::scan`], optional): a frame the features could
//!    not place is aligned by its horizon-row scan to the wall map, from
//!    the prediction; then the yaw is pulled towards the level's Manhattan
//!    frame when the scan's walls show it clearly; the scan joins the wall
//!    map at the final pose.
//! 6. Neither placed it: the frame is lost; the pose is the prediction and
//!    the next frame tries again. After a few lost frames the local map is
//!    rebuilt from the current frame at the dead-reckoned pose.
//! 7. Keyframes: when the inliers fall under a fraction of the last
//!    keyframe's, or under an absolute count, the frame becomes a keyframe
//!    and its unmatched depth keypoints become map points. The local map
//!    is the points of the last few keyframes; points found in under a
//!    quarter of the frames that should have seen them are culled.
//! 8. Loop closing ([`crate::loop_closing`], optional): every keyframe is
//!    a node of a 4-DoF pose graph; now and then a keyframe is solved
//!    against database keyframes far back along the path, and a match
//!    within a plausible drift adds a loop edge, optimises the graph and
//!    moves the pose, the local map, the database and the wall map with
//!    it. Loops are also found by the walls ([`crate::wall_loop`]). The
//!    query and the wall-loop try run on threads of their own by default
//!    ([`TrackerConfig::loop_thread`]), while the caller steps the engine
//!    and the next frame's features are extracted; the next frame applies
//!    their results before it is tracked, so runs are the same as inline.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use slamdoom_core::pose::wrap_angle;
use slamdoom_core::rng::Rng;
use slamdoom_core::{Intrinsics, Observation, Pose};

use crate::collide::simulate_colliding;
use crate::depth::{DepthModel, KeypointDepth, Surface, flat_plane_depth, wall_plane_depth};
use crate::free_path::{PathCheck, blocking_points, free_path};
use crate::hint::MotionHint;
use crate::loop_closing::{LoopConfig, PoseGraph, compose, move_point, relative};
use crate::orb::{Descriptor, OrbConfig, OrbExtractor, hamming};
use crate::reloc::{KeyFrameDb, QueryPoint, RelocConfig, Relocalised};
use crate::scan::{ScanConfig, ScanMap};
use crate::solve::{
    Correspondence, NoiseModel, RansacConfig, YawPrior, body_to_world, camera_to_body, chi2, ransac, refine,
    world_to_body,
};
use crate::wall_loop::{Visit, WallLoopConfig, WallLoopFound, WallLoopTry};
use crate::{Error, Result};

/// One frame as the tracker reads it: borrowed engine buffers.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB24, row-major.
    pub rgb: &'a [u8],
    /// Depth buffer (u8, see [`DepthModel`]).
    pub depth: &'a [u8],
    /// Labels buffer (0 = background); pixels on objects get no depth.
    pub labels: Option<&'a [u8]>,
}

impl<'a> Frame<'a> {
    /// The frame of an observation; the depth buffer is required, the
    /// labels buffer is used when present.
    pub fn from_observation(obs: &'a Observation) -> Result<Self> {
        let depth = obs.depth.as_deref().ok_or(Error::MissingBuffer("depth"))?;
        let f =
            Self { width: obs.width, height: obs.height, rgb: &obs.rgb, depth, labels: obs.labels_buffer.as_deref() };
        f.check()?;
        Ok(f)
    }

    fn check(&self) -> Result<()> {
        let n = self.width * self.height;
        let ok = self.rgb.len() == 3 * n && self.depth.len() == n && self.labels.is_none_or(|l| l.len() == n);
        if ok && n > 0 { Ok(()) } else { Err(Error::BadFrame { width: self.width, height: self.height }) }
    }
}

/// Tracker settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerConfig {
    /// Feature extraction.
    pub orb: OrbConfig,
    /// Noise model of the inlier test.
    pub noise: NoiseModel,
    /// RANSAC.
    pub ransac: RansacConfig,
    /// Search window around the predicted projection, level-0 pixels
    /// (scaled by the level's scale; ORB-SLAM2's motion-model search: 15).
    pub radius: f64,
    /// Window of the retry when the first search finds too few matches.
    pub wide_radius: f64,
    /// Window of the second search around the solved pose.
    pub local_radius: f64,
    /// Largest Hamming distance of a match (ORB-SLAM2's TH_HIGH: 100,
    /// TH_LOW: 50).
    pub max_hamming: u32,
    /// Best-to-second-best ratio test.
    pub ratio: f32,
    /// Inliers needed to call a frame tracked.
    pub min_inliers: usize,
    /// Keyframes whose points form the local map.
    pub keyframe_window: usize,
    /// A keyframe is inserted when inliers fall under this fraction of the
    /// last keyframe's.
    pub keyframe_ratio: f64,
    /// ... or under this count.
    pub keyframe_min_inliers: usize,
    /// New map points per keyframe (closest first).
    pub new_points: usize,
    /// Standard deviation of the action's yaw prior, degrees.
    pub yaw_prior_sigma_deg: f64,
    /// Consecutive lost frames after which the local map is rebuilt.
    pub reinit_after: u32,
    /// RANSAC seed.
    pub seed: u64,
    /// Scan matching of the horizon rows against a wall map after the
    /// feature step ([`crate::scan`]); `None`: features only.
    pub scan: Option<ScanConfig>,
    /// Relocalisation against a database of earlier keyframes
    /// ([`crate::reloc`]) after [`Tracker::kidnapped`] (and for lost frames
    /// with `reloc_lost`); `None`: off.
    pub reloc: Option<RelocConfig>,
    /// Relocalise lost frames too, accepting a pose only this close (map
    /// units) to the dead-reckoned one (the level repeats its rooms).
    /// Default `None`: measured on deathmatch seed 1 with a 150-unit gate,
    /// 3 lost frames snapped to a look-alike place and the ATE went from
    /// 46.3 to 103.2.
    pub reloc_lost: Option<f64>,
    /// Loop closing against the keyframe database with a pose graph
    /// ([`crate::loop_closing`]); needs `reloc` (the database). `None`: off.
    pub loops: Option<LoopConfig>,
    /// Loop detection by the walls ([`crate::wall_loop`]): the recent
    /// scans matched against an earlier visit's, a match adding a loop edge
    /// to the same pose graph; needs `scan` and `loops`. `None`: off.
    /// Default on: on deathmatch (2,000 steps) it closes 0-39 loops a run
    /// (the features close 0-5), and over seeds 1-60 the mean ATE went
    /// from 61.5 to 57.8 and the median from 34.3 to 24.8, better in 32
    /// runs and worse in 19 (`results/slam-wall-loops-seeds1-60.json`).
    /// Not on every set: seeds 1-20 (on which earlier changes were tuned)
    /// went 61.2 / 30.0 → 82.7 / 42.7, seeds 21-40 81.0 / 54.1 → 62.0 /
    /// 26.6, seeds 41-60 42.3 / 21.7 → 28.6 / 16.1. The failures it does
    /// not mend (aliased corridors, runaway dead reckoning) jump further
    /// than its 64-unit search reaches. Cost: a try (one call in ten) took
    /// 12.8 / 15.0 ms median and 99 / 110 ms at most on seed 1, on a machine
    /// whose ORB extraction ran 8-11 ms; track p95 20.4 / 26.0 ms against
    /// 16.5 / 19.9 without (`results/slam-wall-loops-timing.json`) when
    /// the try ran inside `track`. With [`TrackerConfig::loop_thread`] it
    /// runs on a thread of its own: track p95 19.1 / 18.1 against 27.4 /
    /// 25.7 inline (`results/slam-wall-loop-thread-timing.json`).
    pub wall_loops: Option<WallLoopConfig>,
    /// Map reuse: keyframes far back along the path whose stored pose lies
    /// near a new keyframe's lend their points to the local map (ORB-SLAM2
    /// tracks against every keyframe that shares its view, not only the
    /// last few); needs `reloc` (the database). `None`, the default: off.
    /// Measured (`results/slam-recall-seeds1-40.json`): radii of 50-120
    /// units lowered the seeds-1-20 mean ATE (79.4 → 56.7-68.2), but 50
    /// units raised it on seeds 21-40 (92.0 → 131.5): no gain over 40
    /// seeds (94.1 vs 85.7).
    pub recall: Option<RecallConfig>,
    /// Predict translation with Doom's player physics from the action's
    /// thrust ([`crate::hint::simulate`]) instead of a constant velocity.
    /// Default on, with [`TrackerConfig::hint_yaw`] (measured together;
    /// see there): a constant velocity carries a scan's wrong jump into the
    /// next prediction (seed 4, step 235: 90 units through a wall, then
    /// 96, 61 and 44 more), the physics' thrust does not. Measured alone,
    /// long before the scan's gates and the colliding physics (seeds 1-5,
    /// 2,000 steps), it had raised the ATE (44.9 / 30.3 / 20.4 / 48.8 /
    /// 7.6 → 20.6 / 89.2 / 29.8 / 197.9 / 4.8): the explore policy keeps
    /// walking into walls and monsters that stop it.
    pub doom_physics: bool,
    /// A frame neither the features nor the scan placed is dead-reckoned
    /// by Doom's physics for the held keys ([`crate::hint::simulate`],
    /// from the momentum the placed frames measured) instead of at the
    /// last velocity, which a bad step or a stop keeps going (a player
    /// standing still was dead-reckoned 20-40 units a frame on seed 21).
    /// Default on: over the 884 lost frames of deathmatch seeds 1-10 the
    /// physics' step was the closer to the engine's by over 2 units in 114
    /// and the last velocity's in 33 (mean step error 3.05 → 2.28 units),
    /// and over seeds 1-60 (2,000 steps) the mean ATE went 57.8 → 43.0 and
    /// the median 24.8 → 17.9, better in 33 runs and worse in 21, lower on
    /// each third (`results/slam-lost-physics-seeds1-60.json`).
    pub lost_physics: bool,
    /// Cross-check a solved step against Doom's physics for the held keys
    /// and solve the physics' prediction too when they disagree (see
    /// [`AliasCheck`]). The inlier-judged check was off: measured on deathmatch seeds
    /// 1-20 (2,000 steps) it fixes the failure it targets — seed 6 walked a
    /// brick corridor whose texture period matched its 33-unit steps and
    /// was tracked standing still for 15 frames, ATE 444 → 94 — but the
    /// mean ATE over the 20 seeds went 79.4 → 76.6 (keep ratio 0.9) and
    /// 84.5 (1.0): it misjudges knockback (a player thrown backwards while
    /// walking forwards), and the runs being chaotic, other seeds lose as
    /// much (seed 19: 113 → 387). That version solved the physics' pose
    /// afresh, and RANSAC slid it back to the aliased one; it now judges
    /// both poses where they are ([`AliasCheck::fixed`]), which mends the
    /// case (engine test: seed 40, a player walking one texture period a
    /// step, 417 units off without, 22.5 with; 263 and 8.3 since the
    /// turn model drops the episode's first tics), but over seeds 1-60 (wall
    /// loops on) the mean ATE went 57.8 → 50.7 and the median 24.8 → 28.5
    /// (keep 0.6, better in 27 runs, worse in 28) or 46.8 / 27.6 (keep
    /// 0.3 with the wall veto, better in 18, worse in 36). Scored per
    /// decision against the engine's pose (seeds 1-12, 168 frames checked)
    /// the physics' pose was the closer one in 21 of the 88 it took and
    /// the solved one in 31: the inlier ratio does not tell them apart
    /// (`results/slam-alias-fixed-seeds1-60.json`). Judged by physics
    /// instead ([`AliasCheck::free_path`]: only a step short of the
    /// physics' across a path nothing blocks), it is on by default: over
    /// seeds 1-60 the mean ATE went 39.0 → 28.7 (seed 6's brick corridor
    /// 374.4 → 29.0, seed 12 166.5 → 15.4), the median 13.9 → 14.2, better
    /// in 23 runs and worse in 17, RPE 2.321 → 2.295, bad steps 1,681 →
    /// 1,705 (`results/slam-alias-free-path-seeds1-60.json`), and with the
    /// scan's turn gate ([`crate::scan::ScanConfig::max_turn_deg`]) mean
    /// 26.5, median 14.2, better 23, worse 15, RPE 2.302, bad steps 1,706,
    /// 14 runs of 60 at ATE ≤ 8 against 12
    /// (`results/slam-free-path-turn-gate-seeds1-60.json`).
    pub alias_check: Option<AliasCheck>,
    /// Zero-velocity updates (see [`StillCheck`]): a frame whose walls read
    /// the same depth and texture as the last frame's, with no turn key
    /// held, is where the last one was. Default `None` (off): it is right
    /// when it fires (engine test), but fires 0-19 times in 2,000 steps and
    /// on deathmatch seeds 1-20 (wall loops on) the mean ATE went 82.7 →
    /// 102.4, median 42.7 → 32.5, better in 7 runs and worse in 11: one
    /// changed frame reshuffles a whole run.
    pub still: Option<StillCheck>,
    /// Run each loop query and each wall-loop try on a thread of its own
    /// while the caller steps the engine and the next frame's features are
    /// extracted (ORB-SLAM2's loop-closing thread). Their results are
    /// applied at a fixed point of the next [`Tracker::track`] call, before
    /// anything reads the pose or the map (the wall loop first), so a run
    /// gives the same poses as with both inline (`false`: run at the end
    /// of the call, on the state as it was, then applied in the same
    /// order); only the frame whose output reports the loop moves one
    /// later.
    pub loop_thread: bool,
    /// Read a wall keypoint's depth from a line fitted to the inverse
    /// depth of its row's wall pixels around it
    /// ([`crate::depth::wall_plane_depth`]: sub-byte depth on slanted
    /// walls) instead of its own byte. Default on: wall pixels
    /// back-projected at the engine's pose land a median 1.87 units from
    /// the level's walls instead of 2.21 (p90 5.10 instead of 6.16;
    /// `examples/depth_check.rs`), and on deathmatch seeds 1-40 (2,000
    /// steps) bad steps fell from 2,239 to 2,072 and the mean ATE from
    /// 85.7 to 76.7 (`results/slam-plane-depth-seeds1-40.json`).
    pub plane_depth: bool,
    /// Share of the momentum correction ([`crate::hint::momentum_gain`])
    /// taken from a frame the scan alone placed (its pose is noisier than
    /// a feature pose).
    pub scan_momentum_share: f64,
    /// Blend a feature-tracked position with Doom's physics prediction for
    /// the held keys ([`crate::hint::simulate`] from the measured
    /// momentum): the two err apart, and the blend's step is closer to the
    /// engine's than either's. Default on: over deathmatch seeds 1-60 the
    /// mean / median ATE went 45.2 / 18.6 → 37.9 / 16.9 (see
    /// [`PhysicsBlend`]). `None`: the features' position.
    pub physics_blend: Option<PhysicsBlend>,
    /// Give floor and ceiling keypoints a depth from a line fitted to the
    /// inverse depth of their column ([`crate::depth::flat_plane_depth`];
    /// needs the labels buffer). Off: only wall keypoints have a depth.
    /// Default on: keypoints with a depth 412 → 500 (median over runs),
    /// and over deathmatch seeds 1-60 (2,000 steps) bad steps 2,051 →
    /// 1,681, RPE 2.49 → 2.32 units, median ATE 15.9 → 13.9, but mean ATE
    /// 36.0 → 39.0 (better in 31 runs, worse in 28;
    /// `results/slam-floor-depth-seeds1-60.json`).
    pub floor_depth: bool,
    /// Run Doom's physics against the walls and solid things the last
    /// frame saw ([`crate::collide`]) instead of through them (see
    /// [`Collide`]). `None`: the free simulation. Default on, for a lost
    /// frame's dead reckoning only ([`Collide::everywhere`] false): over
    /// deathmatch seeds 1-60 (2,000 steps) the mean / median ATE went
    /// 26.5 / 14.2 (free) → 21.3 / 13.3, against 23.2 / 13.8 with the
    /// colliding step for every use of the physics, and 13 runs of 60 end
    /// within ATE 8 (free 14, everywhere 9;
    /// `results/slam-collide-lost-only-seeds1-60.json`,
    /// `results/slam-collide-seeds1-60.json`). Engine test
    /// `colliding_physics_dead_reckons_nearer_the_engine`.
    pub collide: Option<Collide>,
    /// Drop a feature pose that few inliers hold when it lands far from
    /// the physics' (see [`PhysicsVeto`]); the frame then goes on as one
    /// the features lost (the scan, then dead reckoning). Default `None`
    /// (off): per step it is right (verbose runs of deathmatch seeds 1, 7,
    /// 11, 21 and 28, collide on: of 27 such steps the physics was the
    /// nearer to the engine in 19), and over seeds 1-60 the RPE went 2.245
    /// → 2.155, bad steps 1,585 → 1,505, mean ATE 23.2 → 22.5, runs within
    /// 8 9 → 11, but the median 13.8 → 13.9 and it was better in 25 runs,
    /// worse in 28 (`results/slam-physics-veto-seeds1-60.json`): no clear
    /// gain on whole runs.
    pub physics_veto: Option<PhysicsVeto>,
    /// With a hint, the yaw is the turn model's: the last frame's yaw plus
    /// the action's turn ([`crate::hint::TurnModel`]), held fixed in the
    /// feature solve, the scan alignment and the loop searches, with no
    /// Manhattan correction, and kept by the pose-graph optimisation
    /// (positions only). Doom turns the player by exactly the commanded
    /// angle: the engine's yaw change differed from the model's by over
    /// 0.06° in none of the 120,000 steps of deathmatch seeds 1-60
    /// (`yaw_hint_misses` 0), so the anchored yaw stays right while every
    /// measured correction adds its own error. Default on, with
    /// [`TrackerConfig::doom_physics`]: over deathmatch seeds 1-60 (2,000
    /// steps) the yaw RMSE went 0.877° → 0.000°, mean / median ATE 21.3 /
    /// 13.3 → 18.9 / 10.5, runs within ATE 8 13 → 26, RPE 2.256 → 1.965,
    /// bad steps 1,706 → 1,123, better in 41 runs, worse in 19 (the worst
    /// run 96.7 → 127.7; `results/slam-hint-yaw-physics-seeds1-60.json`).
    /// The yaw alone held (the flags' equivalent, seeds 1-20) gave a
    /// median 12.7 → 10.0 but mean 17.2 → 57.8: scan jumps then ran away
    /// at constant velocity.
    pub hint_yaw: bool,
    /// A frame the features lost is placed by the scan only within the
    /// physics' reach of the last pose the features tracked (see
    /// [`ScanReach`]). `None`: any accepted alignment places it. Default
    /// on, with [`TrackerConfig::check_rebuilt_map`]: over deathmatch
    /// seeds 1-60 (2,000 steps) the mean / median ATE went 18.9 / 10.5 →
    /// 13.3 / 7.8 with the reach alone and → 10.2 / 6.3 with both, runs
    /// within ATE 8 26 → 31 → 38, runs over 40 6 → 4 → 1, bad steps 1,123
    /// → 825 → 768, both better than without in 38 runs, worse in 11
    /// (`results/slam-scan-reach-rebuilt-seeds1-60.json`). What it stops:
    /// a scan of a player stopped at a wall slid along it (seed 12, step
    /// 183: 20 units while the player moved 0.9), and a player turning on
    /// the spot in a corner walked off by scans 25 units a frame (seed 42,
    /// step 1342: 116.2 → 14.5 for the run). Engine test
    /// `scan_reach_drops_a_slide_along_a_wall`.
    pub scan_reach: Option<ScanReach>,
    /// A local map rebuilt at a dead-reckoned pose ([`TrackerConfig::reinit_after`]
    /// lost frames) is provisional: the scan checks the frames tracked
    /// against it, an accepted alignment moves it (pose, keyframes, points)
    /// by the scan's correction, and its frames' scans stay out of the wall
    /// map until then. `false`: the rebuilt map is taken as placed, and
    /// where the scan sets the next lost frame right the frame after it
    /// tracks the rebuilt map back to the wrong place (seed 34, steps
    /// 143-160: 4.0 units off, then 33.6, then 117 by step 160; checked:
    /// 6.5 at step 160, 127.7 → 24.3 for the run). Default on (see
    /// [`TrackerConfig::scan_reach`] for the 60 seeds). Engine test
    /// `a_rebuilt_map_moves_with_the_scan_correction`.
    pub check_rebuilt_map: bool,
    /// With [`TrackerConfig::check_rebuilt_map`]: when the alignment does
    /// not place a frame of a rebuilt map, the wall map is searched this far
    /// around it (map units; [`crate::wall_loop::search`]). 0: no search
    /// (the default). At 64 over deathmatch seeds 1-60 (2,000 steps) it
    /// changed one run by over half a unit (seed 28: 4.7 → 3.7; mean ATE
    /// 7.39 → 7.36), and two of 20 on the defaults before 30-point scans
    /// (`results/slam-scan-min-matches-30-seeds1-60.json`): too little to
    /// pay for an exhaustive search.
    pub rebuilt_search: f64,
}

/// How far the scan may place a frame the features lost
/// ([`TrackerConfig::scan_reach`]). Doom's physics, run free from the
/// estimated momentum with the held keys, is how far the player can have
/// gone: walls and things only shorten a step. So an alignment that puts
/// the player further from the last feature-tracked pose than the free
/// steps since then add up to (plus `margin` and `per_step` a frame) slid
/// along a degenerate or wrongly mapped wall, and the frame is dead-reckoned
/// instead.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanReach {
    /// Map units allowed beyond the physics' reach (the anchor's own
    /// error, the scan's noise).
    pub margin: f64,
    /// Map units added per frame since the anchor (momentum error,
    /// pushes).
    pub per_step: f64,
}

impl Default for ScanReach {
    fn default() -> Self {
        Self { margin: 8.0, per_step: 1.0 }
    }
}

/// When a weak feature pose gives way to the physics
/// ([`TrackerConfig::physics_veto`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicsVeto {
    /// The feature step must land at least this far from the physics'
    /// step, map units.
    pub gap: f64,
    /// ... and hold fewer inliers than this.
    pub max_inliers: usize,
}

impl Default for PhysicsVeto {
    fn default() -> Self {
        Self { gap: 12.0, max_inliers: 40 }
    }
}

/// Where the physics' step is run against the last frame's blocking points
/// ([`TrackerConfig::collide`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Collide {
    /// Every use of the physics (the prediction, the blend, the alias
    /// check, the momentum) takes the colliding step; `false` (the
    /// default): only a lost frame's dead reckoning does.
    pub everywhere: bool,
    /// Map units off the player's box in the collision test: wall depth
    /// steps 7.14 units a byte, so a wall read half a byte too near would
    /// stop a player walking past it. Default 3.5: dead-reckoning runs of 3
    /// steps from the engine's pose (engine test, seed 3) ended nearer the
    /// engine than the free simulation in 32 of the 32 runs where the two
    /// differed, mean end error 12.35 → 4.77 (shrink 1: 34 of 45, 11.76 →
    /// 7.76; 2: 34 of 39, 6.04; 5: 25 of 27, 7.46).
    pub shrink: f64,
    /// The last frame's blocking points are collected this far from the
    /// camera, map units (a step is at most ~67 units).
    pub reach: f64,
}

impl Default for Collide {
    fn default() -> Self {
        Self { everywhere: false, shrink: 3.5, reach: 128.0 }
    }
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            orb: OrbConfig::default(),
            noise: NoiseModel::default(),
            ransac: RansacConfig::default(),
            radius: 15.0,
            wide_radius: 45.0,
            local_radius: 5.0,
            max_hamming: 60,
            ratio: 0.9,
            min_inliers: 20,
            keyframe_window: 8,
            keyframe_ratio: 0.75,
            keyframe_min_inliers: 120,
            new_points: 500,
            yaw_prior_sigma_deg: 1.0,
            reinit_after: 3,
            seed: 1,
            scan: Some(ScanConfig::default()),
            reloc: Some(RelocConfig::default()),
            reloc_lost: None,
            loops: Some(LoopConfig::default()),
            wall_loops: Some(WallLoopConfig::default()),
            recall: None,
            doom_physics: true,
            lost_physics: true,
            alias_check: Some(AliasCheck::default()),
            still: None,
            loop_thread: true,
            plane_depth: true,
            scan_momentum_share: 0.5,
            physics_blend: Some(PhysicsBlend::default()),
            floor_depth: true,
            collide: Some(Collide::default()),
            physics_veto: None,
            hint_yaw: true,
            scan_reach: Some(ScanReach::default()),
            check_rebuilt_map: true,
            rebuilt_search: 0.0,
        }
    }
}

/// Which stored keyframes lend their points to the local map
/// ([`TrackerConfig::recall`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecallConfig {
    /// Largest distance between the new keyframe and a stored one, units.
    pub max_distance: f64,
    /// Largest heading difference, degrees.
    pub max_turn_deg: f64,
    /// Only keyframes at least this many keyframes back (the local map
    /// already holds the recent ones).
    pub min_node_gap: usize,
}

impl Default for RecallConfig {
    fn default() -> Self {
        Self { max_distance: 120.0, max_turn_deg: 45.0, min_node_gap: 12 }
    }
}

/// When a solved step is checked against Doom's physics (repeated
/// textures alias a walking player to a standing one).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AliasCheck {
    /// Only steps the physics expects to move at least this far (units).
    pub min_step: f64,
    /// The solved and simulated displacements differ by at least this
    /// (units) ...
    pub min_gap: f64,
    /// ... and by this fraction of the simulated step.
    pub gap_fraction: f64,
    /// The physics' solution is taken when its inliers reach this ratio of
    /// the constant-velocity solution's.
    pub keep_ratio: f64,
    /// Judge both poses where they are, by the matches in the tight window
    /// around each and one refinement ([`Tracker::fit_at`]), instead of
    /// solving the physics' prediction afresh (RANSAC in the wide windows
    /// slid it back to the aliased pose: deathmatch seed 40, step 1122).
    pub fixed: bool,
    /// With `fixed`, the physics' pose is taken only when the frame's
    /// horizon-row scan lays at least as many points on the wall map there
    /// as at the solved pose.
    pub wall_veto: bool,
    /// Judge by physics instead of by inliers (`Some(margin)`, map units):
    /// the check runs only where the solved step falls short of the
    /// physics' along its direction, and the physics' pose is taken only
    /// when nothing that could have stopped the player lies across the
    /// rest of the path in the frame ([`crate::free_path`], the player's
    /// radius plus `margin` either side). A stop needs an obstacle; a
    /// free path makes the features' stop an alias of a repeated texture.
    pub free_path: Option<f64>,
}

impl Default for AliasCheck {
    fn default() -> Self {
        Self {
            min_step: 12.0,
            min_gap: 10.0,
            gap_fraction: 0.5,
            keep_ratio: 0.3,
            fixed: true,
            wall_veto: true,
            free_path: Some(4.0),
        }
    }
}

/// How a placed frame's position and Doom's physics prediction for the
/// held keys are blended ([`TrackerConfig::physics_blend`]). A
/// feature-tracked position becomes `(1 - weight) * features + weight *
/// physics`, unless the two lie more than `gate` units apart (a player
/// stopped by a wall or thrown by a blast: the features' position); a
/// position the scan alone placed takes `scan_weight` of the physics'.
/// The momentum is still updated from the measured position, so that the
/// physics follows what was measured. Scored per frame against the
/// engine's step (deathmatch seeds 3 and 14, each frame's step from the
/// previous estimate; `results/slam-physics-blend-seeds1-60.json`):
/// - 3,543 feature-tracked frames: the features' step was a mean 1.49
///   units off (median 0.91), the physics' 1.42 (0.68), the blend at
///   weight 0.5 1.09 (0.62) with the 10-unit gate (which takes the
///   features' position on 2.7% of the frames) and 1.06 without;
/// - 260 frames the scan alone placed: the scan's step 5.26 off (median
///   3.54), the physics' 2.11 (1.22), the blend at 0.7 2.44 (1.59). But
///   a scan step also takes out drift against the wall map, which a step
///   error counts against it: after the step the scan's position was a
///   mean 17.38 units from the engine's (17.89 before it), the physics'
///   18.38, the blend's 17.87. Over seeds 1-18 blending those frames at
///   0.7 raised the mean / median ATE from 30.7 / 16.9 to 38.6 / 26.4
///   (better in 6 runs, worse in 11), while the per-step error fell (RPE
///   2.60 → 2.21): `scan_weight` is 0 by default.
///
/// Over seeds 1-60 (2,000 steps) the blend of feature-tracked frames
/// lowered the mean / median ATE from 45.2 / 18.6 to 37.9 / 16.9 (better
/// in 32 runs, worse in 28), the RPE from 2.79 to 2.57 units and the bad
/// steps from 2,605 to 2,193.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicsBlend {
    /// Share of the physics' position in a feature-tracked frame's.
    pub weight: f64,
    /// Largest distance between the two that is blended, map units.
    pub gate: f64,
    /// Share of the physics' position in a frame the scan alone placed
    /// (no gate; 0: the scan's position).
    pub scan_weight: f64,
}

impl Default for PhysicsBlend {
    fn default() -> Self {
        Self { weight: 0.5, gate: 10.0, scan_weight: 0.0 }
    }
}

/// When a frame counts as not moved (a zero-velocity update, as pedestrian
/// dead reckoning takes one at each footfall): with no turn key held, the
/// background pixels of the rows around the horizon (walls at eye height,
/// whose z-depth view bob does not change) keep their depth byte from the
/// last frame, and their texture has not shifted: each pixel keeps its
/// order against its right-hand neighbour (a census bit, blind to the
/// muzzle flash's change of light). Depth alone is blind to a player
/// sliding along the wall it faces (the engine test saw 3.6 units a step).
/// A player held by a wall or by monsters keeps pressing its move keys, and
/// constant velocity or a feature solution among monsters walks it on;
/// here it stays put and its velocity is zeroed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StillCheck {
    /// Rows above and below the horizon row compared.
    pub half_band: usize,
    /// Background pixels (no object, unsaturated in both frames) needed.
    pub min_pixels: usize,
    /// Fraction of them that must keep their byte. A byte is 7.14 units: a
    /// step of 1 unit towards a wall changes about one byte in seven.
    pub min_same: f64,
    /// Fraction of them that must keep their census bit.
    pub min_same_texture: f64,
}

impl Default for StillCheck {
    fn default() -> Self {
        Self { half_band: 16, min_pixels: 2000, min_same: 0.97, min_same_texture: 0.95 }
    }
}

/// The tracking state (ORB-SLAM2's `eTrackingState`, minus relocalisation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackState {
    /// No frame yet.
    NotInitialised,
    /// The last frame was tracked against the map.
    Ok,
    /// The last `frames` frames were not tracked; the pose is dead-reckoned.
    Lost {
        /// Consecutive lost frames.
        frames: u32,
    },
    /// The pose is unknown (after [`Tracker::kidnapped`]) until a frame is
    /// relocalised; the reported pose is the last known one.
    Unknown,
}

/// What [`Tracker::track`] says about one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackOutput {
    /// The estimated pose (feet position, yaw).
    pub pose: Pose,
    /// The state after this frame.
    pub state: TrackState,
    /// Keypoints extracted.
    pub features: usize,
    /// Keypoints with a usable depth.
    pub with_depth: usize,
    /// Map points matched by the final search.
    pub matches: usize,
    /// Inliers of the final pose.
    pub inliers: usize,
    /// Whether this frame became a keyframe.
    pub keyframe: bool,
    /// Whether the local map was rebuilt after losing track.
    pub reinitialised: bool,
    /// Points in the frame's scan (0 without scan matching).
    pub scan_points: usize,
    /// Scan points matched to the wall map.
    pub scan_matches: usize,
    /// Whether the scan alignment was accepted (and gave the pose).
    pub scan_accepted: bool,
    /// The Manhattan yaw error measured and partly corrected, degrees.
    pub manhattan_deg: Option<f64>,
    /// A streak of scans showed the yaw off by more than the Manhattan
    /// prior's gate, and the yaw was set right (`manhattan_deg` says by how
    /// much) and the local map turned with it.
    pub yaw_reset: bool,
    /// Whether the pose came from relocalisation against the keyframe
    /// database.
    pub relocalised: bool,
    /// Whether a loop closed in this call (and moved the map). With
    /// [`TrackerConfig::loop_thread`] the loop is the one the previous
    /// frame's query found, applied before this frame was tracked.
    pub loop_closed: bool,
    /// The position correction of that loop, map units (0 without one).
    pub loop_correction: f64,
    /// A loop detection within the gates, waiting for its confirmation:
    /// its position correction, map units.
    pub loop_pending: Option<f64>,
    /// A loop detection the walls refused ([`LoopConfig::wall_check`],
    /// [`LoopConfig::visit_ratio`]):
    /// its position correction, map units.
    pub loop_refused: Option<f64>,
    /// A loop found by the walls ([`TrackerConfig::wall_loops`]) closed in
    /// this call: its position correction, map units. With
    /// [`TrackerConfig::loop_thread`] it is the one the previous frame's
    /// try found, applied before this frame was tracked.
    pub wall_loop: Option<f64>,
    /// A wall-loop detection waiting for its confirmation: its position
    /// correction, map units.
    pub wall_loop_pending: Option<f64>,
    /// Milliseconds of the wall-loop try applied in this call (on its
    /// thread or inline) and of applying it (the optimisation when a loop
    /// closed); `None` when none was applied. A try needs an earlier visit
    /// near the pose. As for `loop_ms`, only the applying and any wait for
    /// the thread count in `total_ms`.
    pub wall_loop_ms: Option<f64>,
    /// Milliseconds of the loop query applied in this call (on its thread
    /// or inline) and of applying it (the optimisation when a loop
    /// closed); `None` when none was applied. Only the applying and any
    /// wait for the thread count in `total_ms`.
    pub loop_ms: Option<f64>,
    /// The physics cross-check ([`AliasCheck`]) ran: whether the physics'
    /// solution replaced the constant-velocity one.
    pub alias: Option<bool>,
    /// The frame counted as not moved ([`StillCheck`]): the pose was kept
    /// and the velocity zeroed.
    pub still: bool,
    /// The features' position was blended with the physics'
    /// ([`TrackerConfig::physics_blend`]).
    pub physics_blended: bool,
    /// The physics' displacement for this step (world x, y; the colliding
    /// one with [`Collide::everywhere`]), when there was a hint with tics.
    pub physics_step: Option<[f64; 2]>,
    /// The colliding physics ([`TrackerConfig::collide`]) stopped some tic
    /// of this step's move at a blocking point.
    pub collided: bool,
    /// Blocking points of the last frame the colliding physics ran
    /// against (0: it did not run).
    pub blockers: usize,
    /// A weak feature pose far from the physics' was dropped
    /// ([`TrackerConfig::physics_veto`]).
    pub vetoed: bool,
    /// Whether an accepted scan alignment was dropped for lying beyond
    /// the physics' reach ([`TrackerConfig::scan_reach`]).
    pub out_of_reach: bool,
    /// The correction (map units) an accepted scan made to a local map
    /// rebuilt at a dead-reckoned pose ([`TrackerConfig::check_rebuilt_map`]).
    pub rebuilt_moved: Option<f64>,
    /// Whether the wall-map search placed a frame of a rebuilt map
    /// ([`TrackerConfig::rebuilt_search`]).
    pub rebuilt_searched: bool,
    /// Milliseconds spent extracting features.
    pub extract_ms: f64,
    /// Milliseconds for the whole call.
    pub total_ms: f64,
}

/// Typed id of a keyframe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct KeyFrameId(pub u32);

/// A keyframe: its pose and how many inliers it was tracked with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyFrame {
    /// Id, increasing.
    pub id: KeyFrameId,
    /// Pose at insertion.
    pub pose: Pose,
    /// Inliers when inserted (for a keyframe that started a map: the
    /// inliers of the first frame tracked after it).
    pub inliers: usize,
}

/// A point of the local map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapPoint {
    /// World position (x, y, z), map units.
    pub pos: [f64; 3],
    /// Descriptor at creation.
    pub desc: Descriptor,
    /// Descriptor of its last match.
    pub desc_last: Descriptor,
    /// Pyramid level at creation.
    pub level: u8,
    /// Distance (z-depth) at creation.
    pub dist: f64,
    /// The keyframe that created it.
    pub keyframe: KeyFrameId,
    /// Frames whose pose projected it into the image.
    pub visible: u32,
    /// Frames that matched it as an inlier.
    pub found: u32,
}

/// A keypoint of the current frame with a 3-D point.
#[derive(Clone, Copy, Debug)]
struct Cur {
    body: [f64; 3],
    pixel: [f64; 2],
    level: u8,
    desc: Descriptor,
}

/// A loop query with everything it reads: it runs inline or on a thread
/// of its own ([`TrackerConfig::loop_thread`]).
struct LoopQuery {
    db: Arc<KeyFrameDb>,
    k: Intrinsics,
    noise: NoiseModel,
    chi2: f64,
    points: Vec<QueryPoint>,
    /// The tracker's loop generator, handed back with the result.
    rng: Rng,
    min_inliers: usize,
    prior: YawPrior,
    /// Which pose-graph nodes may close a loop (by node index).
    allowed: Vec<bool>,
    /// The pose the frame was tracked at.
    here: Pose,
    /// The frame's node.
    node: usize,
}

impl LoopQuery {
    /// Runs the query: what it found, the generator, milliseconds taken.
    fn run(mut self) -> LoopResult {
        let t = Instant::now();
        let allowed = &self.allowed;
        let found = self.db.query_where(
            &self.k,
            &self.noise,
            self.chi2,
            &self.points,
            &mut self.rng,
            self.min_inliers,
            Some(self.prior),
            |n| allowed.get(n).copied().unwrap_or(false),
        );
        (found, self.rng, t.elapsed().as_secs_f64() * 1e3)
    }

    /// Starts the query on a thread of its own (with `thread`, when one
    /// can be started) or runs it here.
    fn start(self, thread: bool) -> Job<LoopResult> {
        let (here, node) = (self.here, self.node);
        Job { handle: Background::start("slam-loop", thread, self, LoopQuery::run), here, node }
    }
}

/// What a loop query returns: what it found, the loop generator, and the
/// milliseconds it took.
type LoopResult = (Option<Relocalised>, Rng, f64);

/// Work started at one frame and applied at the next: on a thread of its
/// own, or done at once when no thread could be started.
enum Background<R> {
    /// On its thread.
    Thread(JoinHandle<Option<R>>),
    /// It ran inline; `None` if it could not.
    Done(Option<R>),
}

impl<R: Send + 'static> Background<R> {
    /// Runs `run(work)` on a thread named `name` (`thread`), or here:
    /// without `thread`, or when no thread can be started (the work is
    /// handed to the thread through a slot, so that a failed start still
    /// has it).
    fn start<W: Send + 'static>(name: &str, thread: bool, work: W, run: fn(W) -> R) -> Self {
        if !thread {
            return Background::Done(Some(run(work)));
        }
        let slot = Arc::new(Mutex::new(Some(work)));
        let theirs = Arc::clone(&slot);
        let job = move || theirs.lock().ok().and_then(|mut w| w.take()).map(run);
        match std::thread::Builder::new().name(name.into()).spawn(job) {
            Ok(h) => Background::Thread(h),
            Err(_) => Background::Done(slot.lock().ok().and_then(|mut w| w.take()).map(run)),
        }
    }

    /// Waits for the result; `None` if the work panicked or never ran.
    fn join(self) -> Option<R> {
        match self {
            Background::Thread(h) => h.join().ok().flatten(),
            Background::Done(r) => r,
        }
    }
}

/// A loop query or wall-loop try started at one frame (tracked at
/// `here`, the pose-graph node `node`) and applied at the next.
struct Job<R> {
    handle: Background<R>,
    here: Pose,
    node: usize,
}

/// What a wall-loop try returns: its best match and the milliseconds it
/// took.
type WallLoopResult = (Option<WallLoopFound>, f64);

/// The Manhattan direction a tracker starts with: the level's when the
/// config knows it, else none until a frame measures one.
fn manhattan_frame(cfg: &TrackerConfig) -> Option<f64> {
    cfg.scan.filter(|sc| sc.manhattan).and_then(|sc| sc.manhattan_frame_deg).map(f64::to_radians)
}

/// Runs a wall-loop try, timed.
fn run_wall_loop(t: WallLoopTry) -> WallLoopResult {
    let t0 = Instant::now();
    let found = t.run();
    (found, t0.elapsed().as_secs_f64() * 1e3)
}

/// A loop query once applied.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopEvent {
    /// The position correction of the loop it closed (map units).
    pub closed: Option<f64>,
    /// The correction of a detection waiting for its confirmation.
    pub pending: Option<f64>,
    /// The correction of a detection the walls refused
    /// ([`LoopConfig::wall_check`], [`LoopConfig::visit_ratio`]).
    pub refused: Option<f64>,
    /// Milliseconds of the query (on its thread or inline) and of applying
    /// it.
    pub ms: f64,
}

/// The loop query and the wall-loop try that were still on their threads,
/// once applied ([`Tracker::settle_loop`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settled {
    /// The loop query's outcome, if one was in flight.
    pub features: Option<LoopEvent>,
    /// The wall-loop try's outcome, if one was in flight.
    pub walls: Option<LoopEvent>,
}

impl TrackOutput {
    fn report_loop(&mut self, o: &LoopEvent) {
        self.loop_closed = o.closed.is_some();
        self.loop_correction = o.closed.unwrap_or(0.0);
        self.loop_pending = o.pending;
        self.loop_refused = o.refused;
        self.loop_ms = Some(o.ms);
    }

    fn report_wall_loop(&mut self, o: &LoopEvent) {
        self.wall_loop = o.closed;
        self.wall_loop_pending = o.pending;
        self.wall_loop_ms = Some(o.ms);
    }

    fn report(&mut self, settled: &Settled) {
        if let Some(w) = &settled.walls {
            self.report_wall_loop(w);
        }
        if let Some(f) = &settled.features {
            self.report_loop(f);
        }
    }
}

/// The RGB-D tracker. See the module documentation for the steps.
pub struct Tracker {
    cfg: TrackerConfig,
    k: Intrinsics,
    depth: DepthModel,
    orb: OrbExtractor,
    rng: Rng,
    state: TrackState,
    pose: Pose,
    /// World-frame velocity (dx, dy, dz) and yaw rate per frame.
    velocity: [f64; 4],
    /// The player's momentum estimate (world x, y, map units per tic after
    /// friction) for the physics prediction.
    momentum: [f64; 2],
    points: Vec<MapPoint>,
    keyframes: Vec<KeyFrame>,
    next_kf: u32,
    gray: Vec<u8>,
    grid: Vec<Vec<u32>>,
    walls: ScanMap,
    /// Shared with a loop query in flight ([`TrackerConfig::loop_thread`]),
    /// which holds it only until the next frame joins the query, so that
    /// changes ([`Arc::make_mut`]) never copy it.
    db: Arc<KeyFrameDb>,
    /// The level's Manhattan direction in the world (mod 90°, radians):
    /// `ScanConfig::manhattan_frame_deg`, or else from the first frame that
    /// showed one clearly.
    manhattan: Option<f64>,
    /// Scans in a row whose walls read a yaw error above
    /// `ScanConfig::manhattan_max_deg`: their mean error and count.
    manhattan_streak: Option<(f64, u32)>,
    /// Pose graph of the keyframes (one node per keyframe).
    graph: PoseGraph,
    /// The keyframe id of node 0 (every keyframe since the last reset is a
    /// node, in order).
    node_base: u32,
    /// The next node starts a new chain (after a reset, kidnap or anchor).
    chain_broken: bool,
    /// Every scan in the wall map as (node, pose relative to it, points),
    /// to rebuild the map after a loop moves the nodes (loop closing only).
    scans: Vec<(usize, Pose, Vec<[f64; 2]>)>,
    /// Frames since the last loop query.
    since_loop_query: u32,
    /// The last frame's depth, labels (empty: none yet, or no labels) and
    /// grey image, for [`StillCheck`].
    last_depth: Vec<u8>,
    last_labels: Vec<u8>,
    last_gray: Vec<u8>,
    /// The last frame's points that stop a player, in its body frame
    /// ([`TrackerConfig::collide`]; empty without).
    blockers: Vec<[f64; 2]>,
    /// Frames since the last wall-loop try.
    since_wall_loop: u32,
    /// A wall-loop detection waiting for its confirmation: its correction
    /// (dx, dy, dyaw) and the tries since.
    pending_wall_loop: crate::loop_closing::Pending,
    /// A loop detection waiting for its confirmation: its correction
    /// (dx, dy, dyaw) and the queries since.
    pending_loop: crate::loop_closing::Pending,
    /// Loop queries draw from their own generator, so that a run whose
    /// loops are all rejected tracks exactly as one without loop closing.
    loop_rng: Rng,
    /// The loop query running on its thread, if one was started.
    loop_job: Option<Job<LoopResult>>,
    /// The wall-loop try running on its thread, if one was started.
    wall_job: Option<Job<WallLoopResult>>,
    /// Stored keyframes whose points are in the local map (map reuse), with
    /// the keyframe that recalled them.
    recalled: Vec<(usize, KeyFrameId)>,
    /// The correction of the loop detection the walls refused in the
    /// current [`Tracker::close_loop`] call.
    loop_refused: Option<f64>,
    /// The last feature-tracked position and the physics' reach since it
    /// ([`TrackerConfig::scan_reach`]); `None` where unknown (kidnapped).
    reach: Option<([f64; 2], f64)>,
    /// The local map was rebuilt at a dead-reckoned pose and no scan has
    /// checked it yet ([`TrackerConfig::check_rebuilt_map`]).
    provisional: bool,
}

/// Side of the grid cells used to find keypoints near a projection.
const GRID: usize = 8;

/// Standard deviation (degrees) of the yaw prior that holds the turn
/// model's yaw ([`TrackerConfig::hint_yaw`]) in the solvers, which take
/// the yaw as a soft term; the pose's yaw is then set to it exactly.
const HELD_YAW_SIGMA_DEG: f64 = 0.01;

impl Tracker {
    /// A tracker for frames of the given size, whose first frame will be at
    /// `start` (the evaluation anchors it to ground truth).
    pub fn new(cfg: TrackerConfig, width: usize, height: usize, start: Pose) -> Self {
        Self {
            orb: OrbExtractor::new(cfg.orb),
            rng: Rng::new(cfg.seed),
            k: Intrinsics::vizdoom(width, height),
            depth: DepthModel::for_rows(height),
            cfg,
            state: TrackState::NotInitialised,
            pose: start,
            velocity: [0.0; 4],
            momentum: [0.0; 2],
            points: Vec::new(),
            keyframes: Vec::new(),
            next_kf: 0,
            gray: Vec::new(),
            grid: Vec::new(),
            walls: ScanMap::new(cfg.scan.unwrap_or_default()),
            db: Arc::new(KeyFrameDb::new(cfg.reloc.unwrap_or_default())),
            manhattan: manhattan_frame(&cfg),
            manhattan_streak: None,
            graph: PoseGraph::new(),
            node_base: 0,
            chain_broken: true,
            scans: Vec::new(),
            since_loop_query: 0,
            since_wall_loop: 0,
            last_depth: Vec::new(),
            last_labels: Vec::new(),
            last_gray: Vec::new(),
            blockers: Vec::new(),
            pending_wall_loop: None,
            pending_loop: None,
            loop_rng: Rng::new(cfg.seed ^ 0x100F),
            loop_job: None,
            wall_job: None,
            recalled: Vec::new(),
            loop_refused: None,
            reach: Some(([start.x, start.y], 0.0)),
            provisional: false,
        }
    }

    /// Starts over at `pose` (a new episode): the map is dropped.
    pub fn reset(&mut self, pose: Pose) {
        self.join_background();
        self.state = TrackState::NotInitialised;
        self.pose = pose;
        self.velocity = [0.0; 4];
        self.momentum = [0.0; 2];
        self.points.clear();
        self.keyframes.clear();
        self.walls.clear();
        Arc::make_mut(&mut self.db).clear();
        self.manhattan = manhattan_frame(&self.cfg);
        self.manhattan_streak = None;
        self.graph.clear();
        self.node_base = self.next_kf;
        self.scans.clear();
        self.pending_wall_loop = None;
        self.chain_broken = true;
        self.pending_loop = None;
        self.recalled.clear();
        self.reach = Some(([pose.x, pose.y], 0.0));
        self.provisional = false;
    }

    /// The next frame is somewhere unknown (a new episode at another spot,
    /// the player carried off): the local map and the motion are dropped,
    /// the maps of the places seen (keyframe database, wall map) are kept,
    /// and frames are relocalised against them until one succeeds. Without
    /// relocalisation the state stays [`TrackState::Unknown`]: the caller
    /// anchors with [`Tracker::reset`].
    pub fn kidnapped(&mut self) {
        // A loop query in flight is applied first, as it would have been
        // inline at the frame that started it.
        self.join_background();
        self.state = TrackState::Unknown;
        self.velocity = [0.0; 4];
        self.momentum = [0.0; 2];
        self.points.clear();
        self.keyframes.clear();
        self.chain_broken = true;
        self.pending_loop = None;
        self.pending_wall_loop = None;
        self.recalled.clear();
        self.blockers.clear();
        self.reach = None;
        self.provisional = false;
    }

    /// The next frame is at the known `pose` (a new episode anchored to
    /// ground truth): like [`Tracker::kidnapped`] the local map and motion
    /// are dropped and the maps of the places seen are kept, but tracking
    /// restarts at `pose` with no relocalisation.
    pub fn anchor(&mut self, pose: Pose) {
        self.kidnapped();
        self.state = TrackState::NotInitialised;
        self.pose = pose;
        self.reach = Some(([pose.x, pose.y], 0.0));
    }

    /// Whether the frame's walls around the horizon keep the last frame's
    /// depth bytes and texture ([`StillCheck`]); needs the frame's grey
    /// image in `self.gray`.
    fn is_still(&self, frame: &Frame<'_>, sc: &StillCheck) -> bool {
        let (w, h) = (frame.width, frame.height);
        if self.last_depth.len() != frame.depth.len()
            || self.last_gray.len() != self.gray.len()
            || frame.labels.is_some() == self.last_labels.is_empty()
        {
            return false;
        }
        let cy = (self.k.cy.round().max(0.0) as usize).min(h.saturating_sub(1));
        let (v0, v1) = (cy.saturating_sub(sc.half_band), (cy + sc.half_band).min(h.saturating_sub(1)));
        let (mut n, mut same, mut same_texture) = (0usize, 0usize, 0usize);
        for i in v0 * w..(v1 + 1) * w {
            if i % w == w - 1 {
                continue;
            }
            let (a, b) = (self.last_depth[i], frame.depth[i]);
            let object = frame.labels.is_some_and(|l| l[i] != 0) || self.last_labels.get(i).is_some_and(|&l| l != 0);
            if object || a == 0 || b == 0 || a >= crate::depth::SATURATED || b >= crate::depth::SATURATED {
                continue;
            }
            n += 1;
            same += usize::from(a == b);
            let census = |g: &[u8]| g[i] < g[i + 1];
            same_texture += usize::from(census(&self.last_gray) == census(&self.gray));
        }
        n >= sc.min_pixels
            && same as f64 >= sc.min_same * n as f64
            && same_texture as f64 >= sc.min_same_texture * n as f64
    }

    /// Keyframes in the relocalisation database.
    pub fn database_len(&self) -> usize {
        self.db.len()
    }

    fn relocalise(&mut self, cur: &[Cur]) -> Option<crate::reloc::Relocalised> {
        self.cfg.reloc?;
        let q = self.query_points(cur);
        self.db.query(&self.k, &self.cfg.noise, self.cfg.ransac.chi2, &q, &mut self.rng)
    }

    /// The current keypoints as the database's queries take them.
    fn query_points(&self, cur: &[Cur]) -> Vec<QueryPoint> {
        let s = self.cfg.orb.scale_factor as f64;
        cur.iter()
            .map(|c| QueryPoint { body: c.body, pixel: c.pixel, sigma_px: s.powi(c.level as i32), desc: c.desc })
            .collect()
    }

    /// The keyframes' pose graph (loops included).
    pub fn pose_graph(&self) -> &PoseGraph {
        &self.graph
    }

    /// The wall map of the scan matcher (empty without scan matching).
    pub fn wall_map(&self) -> &ScanMap {
        &self.walls
    }

    /// The current state.
    pub fn state(&self) -> TrackState {
        self.state
    }

    /// The current pose estimate.
    pub fn pose(&self) -> Pose {
        self.pose
    }

    /// The local map's points.
    pub fn map_points(&self) -> &[MapPoint] {
        &self.points
    }

    /// The keyframes of the local map (oldest first).
    pub fn keyframes(&self) -> &[KeyFrame] {
        &self.keyframes
    }

    /// Tracks one frame. `hint` is the motion prior of the action that led
    /// to it (`None`: constant velocity only).
    pub fn track(&mut self, frame: &Frame<'_>, hint: Option<MotionHint>) -> Result<TrackOutput> {
        frame.check()?;
        if (frame.width, frame.height) != (self.k.width, self.k.height) {
            return Err(Error::BadFrame { width: frame.width, height: frame.height });
        }
        let t0 = Instant::now();
        // This frame's yaw is the turn model's.
        let held_yaw = self.cfg.hint_yaw && hint.is_some();
        // This frame's blocking points for the next step's physics; the
        // last frame's for this one.
        let prev_blockers = match (self.cfg.collide, frame.labels) {
            (Some(c), Some(labels)) => std::mem::replace(
                &mut self.blockers,
                blocking_points(frame.depth, labels, &self.k, &self.depth, c.reach),
            ),
            _ => std::mem::take(&mut self.blockers),
        };
        slamdoom_core::image::rgb_to_gray(frame.rgb, &mut self.gray);
        let still = match (self.cfg.still, hint) {
            (Some(sc), Some(h)) if h.dyaw.abs() < 1e-9 => self.is_still(frame, &sc),
            _ => false,
        };
        if self.cfg.still.is_some() {
            self.last_depth.clear();
            self.last_depth.extend_from_slice(frame.depth);
            self.last_labels.clear();
            self.last_labels.extend_from_slice(frame.labels.unwrap_or(&[]));
            self.last_gray.clear();
            self.last_gray.extend_from_slice(&self.gray);
        }
        let feats = self.orb.extract(&self.gray, frame.width, frame.height);
        let extract_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut cur = Vec::with_capacity(feats.keypoints.len());
        for (kp, d) in feats.keypoints.iter().zip(&feats.descriptors) {
            let (u, v) = (kp.x.round() as usize, kp.y.round() as usize);
            let z = match self.depth.at(frame.depth, frame.labels, frame.width, u, v) {
                Some((z, Surface::Wall)) if self.cfg.plane_depth => Some(
                    wall_plane_depth(&self.depth, frame.depth, frame.labels, frame.width, kp.x as f64, v).unwrap_or(z),
                ),
                Some((z, _)) => Some(z),
                None if self.cfg.floor_depth => frame.labels.and_then(|labels| {
                    flat_plane_depth(&self.depth, frame.depth, labels, frame.width, u, kp.y as f64, self.k.cy)
                }),
                None => None,
            };
            if let Some(z) = z {
                let body = camera_to_body(self.k.back_project(kp.x as f64, kp.y as f64, z));
                cur.push(Cur { body, pixel: [kp.x as f64, kp.y as f64], level: kp.level, desc: *d });
            }
        }
        let mut out = TrackOutput {
            pose: self.pose,
            state: self.state,
            features: feats.keypoints.len(),
            with_depth: cur.len(),
            matches: 0,
            inliers: 0,
            keyframe: false,
            reinitialised: false,
            scan_points: 0,
            scan_matches: 0,
            scan_accepted: false,
            manhattan_deg: None,
            yaw_reset: false,
            relocalised: false,
            loop_closed: false,
            loop_correction: 0.0,
            loop_pending: None,
            loop_refused: None,
            loop_ms: None,
            wall_loop: None,
            wall_loop_pending: None,
            wall_loop_ms: None,
            alias: None,
            still: false,
            physics_blended: false,
            collided: false,
            blockers: 0,
            vetoed: false,
            out_of_reach: false,
            rebuilt_moved: None,
            rebuilt_searched: false,
            physics_step: None,
            extract_ms,
            total_ms: 0.0,
        };
        // The last frame's loop query, before anything reads the pose or
        // the map (the features above need neither).
        let settled = self.join_background();
        out.report(&settled);
        let scan = self.cfg.scan.map(|sc| crate::scan::extract(frame, &self.k, &self.depth, &sc)).unwrap_or_default();
        out.scan_points = scan.len();
        if self.state == TrackState::NotInitialised {
            self.insert_keyframe(&cur, &[], 0, true);
            self.insert_scan(scan, self.pose);
            self.state = TrackState::Ok;
            out.state = self.state;
            out.keyframe = true;
            out.total_ms = t0.elapsed().as_secs_f64() * 1e3;
            return Ok(out);
        }
        if self.state == TrackState::Unknown {
            if let Some(r) = self.relocalise(&cur) {
                self.pose = Pose { z: r.pose.z, ..r.pose };
                self.reach = Some(([r.pose.x, r.pose.y], 0.0));
                self.state = TrackState::Ok;
                self.insert_keyframe(&cur, &[], 0, false);
                out.keyframe = true;
                out.relocalised = true;
                out.inliers = r.inliers;
            }
            out.pose = self.pose;
            out.state = self.state;
            out.total_ms = t0.elapsed().as_secs_f64() * 1e3;
            return Ok(out);
        }
        if still {
            // Where the last frame was: the map needs nothing from it.
            self.velocity = [0.0; 4];
            self.momentum = [0.0; 2];
            out.still = true;
            out.pose = self.pose;
            out.state = self.state;
            out.total_ms = t0.elapsed().as_secs_f64() * 1e3;
            return Ok(out);
        }
        self.build_grid(&cur);
        let prev = self.pose;
        let dyaw = hint.map_or(self.velocity[3], |h| h.dyaw);
        let speed = hint.map_or(1.0, |h| h.speed);
        // Doom's physics: (simulated displacement, momentum after the
        // step), kept up to date whenever there is a hint; the prediction
        // with `doom_physics`, a second hypothesis with `alias_check`.
        let sim = hint.filter(|h| h.tics > 0).map(|h| crate::hint::simulate(self.momentum, prev.yaw, &h));
        // The physics' reach since the last feature-tracked pose: the free
        // step (walls only shorten it), or without a hint the velocity's.
        if let (Some(r), Some((_, reach))) = (self.cfg.scan_reach, self.reach.as_mut()) {
            let step = sim.map_or(self.velocity[0].hypot(self.velocity[1]), |(d, _)| d[0].hypot(d[1]));
            *reach += step + r.per_step;
        }
        // The same against the last frame's walls and solid things.
        let collided = match (self.cfg.collide, hint) {
            (Some(c), Some(h)) if h.tics > 0 && !prev_blockers.is_empty() => {
                let (cs, sn) = (prev.yaw.cos(), prev.yaw.sin());
                let world: Vec<[f64; 2]> =
                    prev_blockers.iter().map(|b| [cs * b[0] - sn * b[1], sn * b[0] + cs * b[1]]).collect();
                let r = simulate_colliding(self.momentum, prev.yaw, &h, &world, c.shrink);
                out.collided = r.blocked;
                out.blockers = world.len();
                Some((c, (r.displacement, r.momentum)))
            }
            _ => None,
        };
        let sim = match collided {
            Some((c, r)) if c.everywhere => Some(r),
            _ => sim,
        };
        // Dead reckoning of a lost frame.
        let lost_sim = collided.map(|(_, r)| r).or(sim);
        out.physics_step = sim.map(|(d, _)| d);
        let physics = sim.filter(|_| self.cfg.doom_physics);
        let (dx, dy) = match physics {
            Some((d, _)) => (d[0], d[1]),
            None => (speed * self.velocity[0], speed * self.velocity[1]),
        };
        let pred =
            Pose { x: prev.x + dx, y: prev.y + dy, z: prev.z + self.velocity[2], yaw: wrap_angle(prev.yaw + dyaw) };
        // The momentum after the step given the measured end pose.
        let tics = hint.map_or(0, |h| h.tics);
        let momentum_from = |pose: &Pose, share: f64| {
            sim.map(|(d, v)| {
                let g = share * crate::hint::momentum_gain(tics);
                [v[0] + g * (pose.x - prev.x - d[0]), v[1] + g * (pose.y - prev.y - d[1])]
            })
        };
        let yaw_sigma = if held_yaw { HELD_YAW_SIGMA_DEG } else { self.cfg.yaw_prior_sigma_deg };
        let prior = hint.map(|_| YawPrior { yaw: pred.yaw, sigma: yaw_sigma.to_radians() });
        let mut solved = self.solve_from(&cur, &pred, prior, held_yaw);
        // Repeated textures: a corridor's bricks repeat every 32 or 64
        // units, and a player walking 33 units a step matches them as if it
        // stood still. Once the velocity has collapsed so, constant velocity
        // keeps predicting it. When the solved step and Doom's physics for
        // the held keys disagree, the physics' prediction is solved too and
        // wins unless it explains clearly fewer matches (a player blocked
        // by a wall does not match at the physics' pose).
        if let (Some(ac), Some((d, _)), Some((sp, sn))) = (self.cfg.alias_check, sim, solved) {
            let (ex, ey) = (sp.x - prev.x - d[0], sp.y - prev.y - d[1]);
            let step = d[0].hypot(d[1]);
            let gap = ac.min_gap.max(ac.gap_fraction * step);
            // With `free_path`: only a step short of the physics' along
            // its direction, across a path nothing blocks.
            // (A closure: the frame is read only when the step qualifies.)
            let physical = || {
                ac.free_path.is_none_or(|margin| {
                    let along = ((sp.x - prev.x) * d[0] + (sp.y - prev.y) * d[1]) / step.max(1e-9);
                    let (c, s) = (sp.yaw.cos(), sp.yaw.sin());
                    let body = [c * d[0] + s * d[1], -s * d[0] + c * d[1]];
                    along <= step - gap
                        && free_path(
                            frame.depth,
                            frame.labels,
                            &self.k,
                            &self.depth,
                            body,
                            step - along.max(0.0),
                            margin,
                        ) == PathCheck::Free
                })
            };
            if step >= ac.min_step && ex.hypot(ey) >= gap && physical() {
                let alt = Pose { x: prev.x + d[0], y: prev.y + d[1], ..pred };
                out.alias = Some(false);
                if ac.fixed {
                    // Both poses held where they are: matches in the tight
                    // window only, so that neither slides to the other.
                    let alt = Pose { yaw: sp.yaw, z: sp.z, ..alt };
                    let (an, ap) = self.fit_at(&cur, &alt, prior);
                    let (n, _) = self.fit_at(&cur, &sp, prior);
                    // The walls veto a physics' pose they fit worse (a
                    // player stopped by a wall, thrown back by a blast).
                    let walls_agree =
                        !ac.wall_veto || self.walls.on_walls(&scan, &ap) >= self.walls.on_walls(&scan, &sp);
                    if an >= self.cfg.min_inliers && an as f64 >= ac.keep_ratio * n as f64 && walls_agree {
                        solved = Some((ap, an));
                        out.alias = Some(true);
                    }
                } else if let Some((ap, an)) = self.solve_from(&cur, &alt, prior, held_yaw)
                    && an as f64 >= ac.keep_ratio * sn as f64
                {
                    solved = Some((ap, an));
                    out.alias = Some(true);
                }
            }
        }
        if let (Some(pv), Some((d, _)), Some((sp, sn))) = (self.cfg.physics_veto, sim, solved)
            && sn < pv.max_inliers
            && (sp.x - prev.x - d[0]).hypot(sp.y - prev.y - d[1]) > pv.gap
        {
            solved = None;
            out.vetoed = true;
        }
        let solved = solved.map(|(p, _)| p);
        let mut matched = vec![false; cur.len()];
        let tracked = match solved {
            Some(p) => {
                // Tight search around the solved pose, refine on its inliers.
                let m = self.search(&cur, &p, self.cfg.local_radius, true);
                let cs = self.correspondences(&cur, &m);
                let th = self.cfg.ransac.chi2;
                let mut pose = p;
                let mut inl: Vec<bool> = cs.iter().map(|c| chi2(&self.k, &self.cfg.noise, &pose, c) < th).collect();
                for _ in 0..2 {
                    pose = refine(&self.k, &self.cfg.noise, &cs, &inl, pose, prior, 5);
                    inl = cs.iter().map(|c| chi2(&self.k, &self.cfg.noise, &pose, c) < th).collect();
                }
                let n = inl.iter().filter(|&&b| b).count();
                out.matches = m.len();
                out.inliers = n;
                if n >= self.cfg.min_inliers {
                    for (&(ci, pi), &ok) in m.iter().zip(&inl) {
                        if ok {
                            matched[ci] = true;
                            let mp = &mut self.points[pi];
                            mp.found += 1;
                            mp.desc_last = cur[ci].desc;
                        }
                    }
                    Some(pose)
                } else {
                    None
                }
            }
            None => None,
        };
        // The features' position, which the momentum follows, before the
        // blend with the physics.
        let mut measured = tracked;
        // The position the physics predicts for this frame.
        let blend_with = sim.and_then(|(d, _)| self.cfg.physics_blend.map(|pb| (pb, [prev.x + d[0], prev.y + d[1]])));
        let blend =
            |p: Pose, at: [f64; 2], w: f64| Pose { x: p.x + w * (at[0] - p.x), y: p.y + w * (at[1] - p.y), ..p };
        let mut tracked = match (tracked, blend_with) {
            (Some(p), Some((pb, at))) if (p.x - at[0]).hypot(p.y - at[1]) <= pb.gate => {
                out.physics_blended = true;
                Some(blend(p, at, pb.weight))
            }
            _ => tracked,
        };
        // Scan matching from the feature pose (or the prediction).
        let orb_tracked = tracked.is_some();
        // The correction a rebuilt map took (world x, y).
        let mut shift = [0.0; 2];
        // A rebuilt map's frames are checked by the scan.
        let check = orb_tracked && self.provisional;
        if let Some(sc) = self.cfg.scan
            && !scan.is_empty()
            && (!orb_tracked || sc.refine_tracked || check)
        {
            let start = tracked.unwrap_or(pred);
            let mut prior = if orb_tracked && !check { sc.tracked_prior } else { sc.predicted_prior };
            if held_yaw {
                prior.1 = HELD_YAW_SIGMA_DEG;
            }
            let mut al = self.walls.align(&scan, &start, prior);
            if !al.accepted && !orb_tracked && sc.retry_from_last {
                // The velocity may have run away: try the last position too.
                let last = Pose { x: prev.x, y: prev.y, ..start };
                let again = self.walls.align(&scan, &last, prior);
                if again.accepted {
                    al = again;
                }
            }
            // A rebuilt map may be placed further off than the alignment
            // reaches: an exhaustive search of the wall map around the start.
            if !al.accepted && self.provisional && self.cfg.rebuilt_search > 0.0 {
                let (yaw_deg, step) = if held_yaw { (0.0, HELD_YAW_SIGMA_DEG) } else { (3.0, 1.0) };
                let wc = WallLoopConfig {
                    search: self.cfg.rebuilt_search,
                    search_yaw_deg: yaw_deg,
                    yaw_step_deg: step,
                    min_points: sc.min_matches,
                    ..WallLoopConfig::default()
                };
                if let Some(m) = crate::wall_loop::search(&self.walls, &scan, &start, &wc) {
                    out.rebuilt_searched = true;
                    al.pose = m.pose;
                    al.accepted = true;
                }
            }
            // Beyond the physics' reach of the last feature-tracked pose:
            // slid along a degenerate or wrongly mapped wall.
            if al.accepted
                && (!orb_tracked || check)
                && let (Some(r), Some((at, reach))) = (self.cfg.scan_reach, self.reach)
                && (al.pose.x - at[0]).hypot(al.pose.y - at[1]) > reach + r.margin
            {
                al.accepted = false;
                out.out_of_reach = true;
            }
            out.scan_matches = al.matches;
            out.scan_accepted = al.accepted;
            if al.accepted {
                let g = if orb_tracked && !check { sc.tracked_gain } else { 1.0 };
                let placed = Pose {
                    x: start.x + g * (al.pose.x - start.x),
                    y: start.y + g * (al.pose.y - start.y),
                    z: start.z,
                    yaw: wrap_angle(start.yaw + g * wrap_angle(al.pose.yaw - start.yaw)),
                };
                if self.provisional {
                    // The rebuilt map was placed where the start is: it
                    // moves with the correction.
                    self.move_local_map(&start, &placed);
                    self.provisional = false;
                    shift = [placed.x - start.x, placed.y - start.y];
                    out.rebuilt_moved = Some((placed.x - start.x).hypot(placed.y - start.y));
                }
                if check {
                    // The features' pose against the moved map is the
                    // scan's.
                    tracked = Some(placed);
                    measured = Some(placed);
                } else {
                    tracked = Some(match blend_with {
                        Some((pb, at)) if !orb_tracked && pb.scan_weight > 0.0 => {
                            measured = Some(placed);
                            out.physics_blended = true;
                            blend(placed, at, pb.scan_weight)
                        }
                        _ => placed,
                    });
                }
            }
        }
        // Neither features nor scan: relocalise against older keyframes,
        // near the prediction.
        if tracked.is_none()
            && let Some(gate) = self.cfg.reloc_lost
            && let Some(r) = self.relocalise(&cur)
            && (r.pose.x - pred.x).hypot(r.pose.y - pred.y) <= gate
        {
            tracked = Some(r.pose);
            out.relocalised = true;
            out.inliers = r.inliers;
        }
        // Manhattan yaw prior.
        let mut yaw_reset = None;
        if let (Some(sc), Some(pose)) = (self.cfg.scan, tracked.as_mut())
            && sc.manhattan
            && !held_yaw
            && let Some(d) = crate::scan::wall_direction(&scan)
            && d.strength >= sc.manhattan_min_strength
            && d.length >= sc.manhattan_min_length
        {
            let world = crate::scan::wrap_quarter(d.angle + pose.yaw);
            match self.manhattan {
                None => self.manhattan = Some(world),
                Some(m) => {
                    let err = crate::scan::wrap_quarter(world - m);
                    if err.abs() <= sc.manhattan_max_deg.to_radians() {
                        pose.yaw = wrap_angle(pose.yaw - sc.manhattan_gain * err);
                        out.manhattan_deg = Some(err.to_degrees());
                        self.manhattan_streak = None;
                    } else if sc.manhattan_streak > 0 {
                        let tol = sc.manhattan_streak_tol_deg.to_radians();
                        let (mean, n) = match self.manhattan_streak {
                            Some((mean, n)) if crate::scan::wrap_quarter(err - mean).abs() <= tol => {
                                ((mean * n as f64 + err) / (n + 1) as f64, n + 1)
                            }
                            _ => (err, 1),
                        };
                        self.manhattan_streak = Some((mean, n));
                        if n >= sc.manhattan_streak {
                            pose.yaw = wrap_angle(pose.yaw - mean);
                            out.manhattan_deg = Some(mean.to_degrees());
                            out.yaw_reset = true;
                            self.manhattan_streak = None;
                            yaw_reset = Some(mean);
                        }
                    }
                }
            }
        }
        if let (true, Some(pose)) = (held_yaw, tracked.as_mut()) {
            pose.yaw = pred.yaw;
        }
        if let Some(pose) = tracked
            && !self.provisional
        {
            self.insert_scan(scan, pose);
        }
        // A frame the features tracked against a checked map anchors the
        // physics' reach.
        if let (true, Some(pose)) = (orb_tracked && !self.provisional, tracked) {
            self.reach = Some(([pose.x, pose.y], 0.0));
        }
        // A rebuilt map's correction moved the frame the last pose was in,
        // not the player: the motion is measured without it.
        let unshift = |p: Pose| Pose { x: p.x - shift[0], y: p.y - shift[1], ..p };
        match tracked {
            Some(pose) if !orb_tracked => {
                // The scan (or relocalisation) alone placed the frame: its
                // keypoints become map points at that pose, so features can
                // take over again. A relocalised pose corrects the drift of
                // the dead-reckoned ones before it: no velocity from that.
                if !out.relocalised {
                    let (pose, measured) = (unshift(pose), measured.map(unshift));
                    self.velocity =
                        [pose.x - prev.x, pose.y - prev.y, pose.z - prev.z, wrap_angle(pose.yaw - prev.yaw)];
                    if let Some(m) = momentum_from(&measured.unwrap_or(pose), self.cfg.scan_momentum_share) {
                        self.momentum = m;
                    }
                } else if let Some((_, v)) = sim {
                    self.momentum = v;
                }
                self.pose = pose;
                self.state = TrackState::Ok;
                self.insert_keyframe(&cur, &[], 0, true);
                out.keyframe = true;
            }
            Some(pose) => {
                let (step_end, measured) = (unshift(pose), measured.map(unshift));
                self.velocity = [
                    step_end.x - prev.x,
                    step_end.y - prev.y,
                    step_end.z - prev.z,
                    wrap_angle(step_end.yaw - prev.yaw),
                ];
                if let Some(m) = momentum_from(&measured.unwrap_or(step_end), 1.0) {
                    self.momentum = m;
                }
                self.pose = pose;
                self.state = TrackState::Ok;
                let last = self.keyframes.last().map_or(0, |k| k.inliers);
                if last == 0 {
                    // A keyframe that started a map: its reference count is
                    // what the first frame after it tracks.
                    if let Some(k) = self.keyframes.last_mut() {
                        k.inliers = out.inliers;
                    }
                } else if (out.inliers as f64) < self.cfg.keyframe_ratio * last as f64
                    || out.inliers < self.cfg.keyframe_min_inliers
                {
                    self.insert_keyframe(&cur, &matched, out.inliers, true);
                    out.keyframe = true;
                }
            }
            None => {
                // Keep the prediction; try again next frame.
                // Without a hint, decay the velocity by a step of Doom's
                // friction so that dead reckoning stops rather than flies off.
                let decay = if hint.is_some() { speed } else { crate::hint::FRICTION.powi(4) };
                self.pose = pred;
                self.velocity = [decay * self.velocity[0], decay * self.velocity[1], 0.0, decay * dyaw];
                if let Some((d, v)) = lost_sim {
                    self.momentum = v;
                    if self.cfg.lost_physics {
                        // Dead reckoning by the held keys: no move key,
                        // and friction stops the player.
                        self.pose = Pose { x: prev.x + d[0], y: prev.y + d[1], ..pred };
                        self.velocity = [d[0], d[1], 0.0, dyaw];
                    }
                }
                let frames = match self.state {
                    TrackState::Lost { frames } => frames + 1,
                    _ => 1,
                };
                self.state = TrackState::Lost { frames };
                if frames >= self.cfg.reinit_after {
                    self.points.clear();
                    self.keyframes.clear();
                    self.provisional = self.cfg.check_rebuilt_map;
                    self.insert_keyframe(&cur, &[], 0, false);
                    out.keyframe = true;
                    out.reinitialised = true;
                    // Tracking restarts from this map on the next frame.
                    self.state = TrackState::Lost { frames };
                }
            }
        }
        if let Some(err) = yaw_reset {
            // The local map was built at the wrong yaw, consistently with
            // itself: it moves with the pose, from the yaw it had to the one
            // set right, and the correction is taken out of the motion.
            let before = Pose { yaw: wrap_angle(self.pose.yaw + err), ..self.pose };
            let now = self.pose;
            self.move_local_map(&before, &now);
            self.turn_motion(-err);
            self.velocity[3] = wrap_angle(self.velocity[3] + err);
        }
        self.cull();
        self.since_loop_query = self.since_loop_query.saturating_add(1);
        if out.keyframe
            && self.state == TrackState::Ok
            && !out.relocalised
            && let Some(lc) = self.cfg.loops
            && self.since_loop_query >= lc.every_frames
        {
            self.since_loop_query = 0;
            if let Some(query) = self.loop_query(&cur, &lc) {
                self.loop_job = Some(query.start(self.cfg.loop_thread));
            }
        }
        self.since_wall_loop = self.since_wall_loop.saturating_add(1);
        if out.keyframe
            && self.state == TrackState::Ok
            && !out.relocalised
            && let Some(wc) = self.cfg.wall_loops
            && self.since_wall_loop >= wc.every_frames
        {
            self.since_wall_loop = 0;
            let (here, node) = (self.pose, self.graph.nodes().len().saturating_sub(1));
            if let Some(t) = self.wall_loop_try(&wc) {
                let handle = Background::start("slam-wall-loop", self.cfg.loop_thread, t, run_wall_loop);
                self.wall_job = Some(Job { handle, here, node });
            }
        }
        if !self.cfg.loop_thread {
            // Inline: both ran above on the state as it was; they are
            // applied now, in the order the next frame applies threaded ones.
            let settled = self.join_background();
            out.report(&settled);
        }
        out.pose = self.pose;
        out.state = self.state;
        out.total_ms = t0.elapsed().as_secs_f64() * 1e3;
        Ok(out)
    }

    /// The wall-loop try of the current frame, the newest node
    /// ([`crate::wall_loop`]): the scans of the last stretch of path and
    /// those of the earlier visits to the place; `None` when there is no
    /// earlier visit.
    fn wall_loop_try(&mut self, wc: &WallLoopConfig) -> Option<WallLoopTry> {
        let c = self.graph.nodes().len().checked_sub(1)?;
        let sc = self.cfg.scan?;
        self.pending_wall_loop = crate::loop_closing::age(self.pending_wall_loop, wc.confirm_within);
        let nodes = self.graph.nodes();
        let path_c = nodes[c].path;
        let here = self.pose;
        // Earlier visits: the old nodes near the pose, nearest first, one
        // per stretch of path.
        let mut near: Vec<(usize, f64)> = (0..c)
            .filter(|&n| path_c - nodes[n].path >= wc.min_path)
            .map(|n| (n, (nodes[n].pose.x - here.x).hypot(nodes[n].pose.y - here.y)))
            .filter(|&(_, d)| d <= wc.candidate_radius)
            .collect();
        near.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let mut visits: Vec<usize> = Vec::new();
        for (n, _) in near {
            if visits.len() < wc.max_visits
                && visits.iter().all(|&v| (nodes[v].path - nodes[n].path).abs() > 2.0 * wc.visit_path)
            {
                visits.push(n);
            }
        }
        if visits.is_empty() {
            return None;
        }
        let recent = self.recent_scan_points(wc.window_path, wc.window_scans);
        // Each visit's walls, in the frame of its node: the stretch of path
        // around it is consistent with the node, whatever the drift between
        // visits.
        let visits = visits
            .iter()
            .map(|&v| Visit {
                node: v,
                pose: nodes[v].pose,
                scans: self
                    .scans
                    .iter()
                    .filter(|(n, _, _)| {
                        (nodes[*n].path - nodes[v].path).abs() <= wc.visit_path
                            && path_c - nodes[*n].path >= wc.min_path
                    })
                    .map(|(n, rel, scan)| (relative(&nodes[v].pose, &compose(&nodes[*n].pose, rel)), scan.clone()))
                    .collect(),
            })
            .collect();
        // A held yaw: positions only, the match refined at that yaw.
        let cfg = if self.cfg.hint_yaw {
            WallLoopConfig { search_yaw_deg: 0.0, yaw_step_deg: HELD_YAW_SIGMA_DEG, ..*wc }
        } else {
            *wc
        };
        Some(WallLoopTry { cfg, scan: sc, recent, here, visits })
    }

    /// Closes a loop from what the wall-loop try of node `c` (tracked at
    /// `here`) found, once the next detection agrees: adds the loop edge
    /// from the visit's node and moves everything with the optimised
    /// graph. `try_ms` is what the try took; the outcome adds the time
    /// taken here.
    fn close_wall_loop(
        &mut self,
        found: Option<WallLoopFound>,
        here: Pose,
        c: usize,
        wc: &WallLoopConfig,
        try_ms: f64,
    ) -> LoopEvent {
        let t = Instant::now();
        let mut event = LoopEvent { closed: None, pending: None, refused: None, ms: 0.0 };
        if let Some(f) = found {
            let delta = [f.world.x - here.x, f.world.y - here.y, wrap_angle(f.world.yaw - here.yaw)];
            let correction = delta[0].hypot(delta[1]);
            if !crate::loop_closing::confirms(
                self.pending_wall_loop,
                &delta,
                wc.confirm_distance,
                wc.confirm_yaw_deg.to_radians(),
            ) {
                self.pending_wall_loop = Some((delta, 0));
                event.pending = Some(correction);
            } else {
                self.pending_wall_loop = None;
                if correction >= wc.min_correction {
                    let rel = Pose { z: here.z - f.node_pose.z, ..f.found.pose };
                    self.graph.add_loop(f.node, c, rel, wc.weight);
                    self.optimise_and_move(c);
                    event.closed = Some(correction);
                }
            }
        }
        event.ms = try_ms + t.elapsed().as_secs_f64() * 1e3;
        event
    }

    /// Searches the local map around the projections at `pred` (the normal
    /// window, then the wide one) and solves the pose by RANSAC: the pose
    /// and its inliers, or `None` under `min_inliers`. `held`: every
    /// hypothesis takes the prior's yaw.
    fn solve_from(&mut self, cur: &[Cur], pred: &Pose, prior: Option<YawPrior>, held: bool) -> Option<(Pose, usize)> {
        // A held yaw: every hypothesis takes it (1-point samples).
        let rc = if held {
            RansacConfig {
                iterations: 0,
                prior_iterations: self.cfg.ransac.iterations + self.cfg.ransac.prior_iterations,
                ..self.cfg.ransac
            }
        } else {
            self.cfg.ransac
        };
        for radius in [self.cfg.radius, self.cfg.wide_radius] {
            let m = self.search(cur, pred, radius, false);
            let cs = self.correspondences(cur, &m);
            if let Some(s) = ransac(&self.k, &self.cfg.noise, &cs, Some(*pred), prior, &rc, &mut self.rng)
                && s.n_inliers >= self.cfg.min_inliers
            {
                return Some((s.pose, s.n_inliers));
            }
        }
        None
    }

    /// How well `pose` explains the frame: the matches in the tight window
    /// around its projections, the inliers after one refinement from it
    /// and the refined pose. The map's visibility counts are left alone.
    fn fit_at(&mut self, cur: &[Cur], pose: &Pose, prior: Option<YawPrior>) -> (usize, Pose) {
        let m = self.search_with(cur, pose, self.cfg.local_radius, true, false);
        let cs = self.correspondences(cur, &m);
        let th = self.cfg.ransac.chi2;
        let inl: Vec<bool> = cs.iter().map(|c| chi2(&self.k, &self.cfg.noise, pose, c) < th).collect();
        let refined = refine(&self.k, &self.cfg.noise, &cs, &inl, *pose, prior, 5);
        let n = cs.iter().filter(|c| chi2(&self.k, &self.cfg.noise, &refined, c) < th).count();
        (n, refined)
    }

    /// Adds a scan to the wall map at `pose` (and keeps it for rebuilds).
    fn insert_scan(&mut self, scan: Vec<[f64; 2]>, pose: Pose) {
        self.walls.insert(&scan, &pose);
        if self.cfg.loops.is_some()
            && let Some(node) = self.graph.nodes().len().checked_sub(1)
        {
            let rel = relative(&self.graph.nodes()[node].pose, &pose);
            self.scans.push((node, rel, scan));
        }
    }

    /// The loop query of the current frame (the newest node): the frame's
    /// points against the database keyframes far back along the path.
    /// `None` without a database or a node.
    fn loop_query(&mut self, cur: &[Cur], lc: &LoopConfig) -> Option<LoopQuery> {
        self.cfg.reloc?;
        let c = self.graph.nodes().len().checked_sub(1)?;
        let (nodes, path_c) = (self.graph.nodes(), self.graph.nodes()[c].path);
        let here = self.pose;
        let allowed = nodes
            .iter()
            .enumerate()
            .map(|(n, node)| {
                let p = &node.pose;
                n + lc.min_gap_nodes <= c
                    && path_c - node.path >= lc.min_path
                    && (p.x - here.x).hypot(p.y - here.y) <= lc.search_radius
                    && wrap_angle(p.yaw - here.yaw).abs() <= lc.search_turn_deg.to_radians()
            })
            .collect();
        Some(LoopQuery {
            db: Arc::clone(&self.db),
            k: self.k,
            noise: self.cfg.noise,
            chi2: self.cfg.ransac.chi2,
            points: self.query_points(cur),
            rng: std::mem::replace(&mut self.loop_rng, Rng::new(0)),
            min_inliers: lc.min_inliers,
            prior: YawPrior {
                yaw: here.yaw,
                sigma: if self.cfg.hint_yaw { HELD_YAW_SIGMA_DEG } else { lc.yaw_sigma_deg }.to_radians(),
            },
            allowed,
            here,
            node: c,
        })
    }

    /// Applies the loop query and the wall-loop try still on their threads
    /// (the ones the last [`Tracker::track`] call started), waiting for
    /// them; call it after a run's last frame. The next `track` call does
    /// the same on its own.
    pub fn settle_loop(&mut self) -> Settled {
        self.join_background()
    }

    /// Applies the wall-loop try, then the loop query, started at the last
    /// frame on their threads ([`TrackerConfig::loop_thread`]), waiting
    /// for them if they are still running: the order in which they would
    /// have been applied inline.
    fn join_background(&mut self) -> Settled {
        let walls = self.wall_job.take().and_then(|job| {
            let wc = self.cfg.wall_loops?;
            // A try that panicked found nothing.
            let (found, ms) = job.handle.join().unwrap_or((None, 0.0));
            Some(self.close_wall_loop(found, job.here, job.node, &wc, ms))
        });
        let features = self.loop_job.take().and_then(|job| {
            let lc = self.cfg.loops?;
            // A query that panicked found nothing; its generator is seeded afresh.
            let (found, rng, ms) = job.handle.join().unwrap_or_else(|| (None, Rng::new(self.cfg.seed ^ 0x100F), 0.0));
            self.loop_rng = rng;
            Some(self.close_loop(found, job.here, job.node, &lc, ms))
        });
        Settled { features, walls }
    }

    /// Closes a loop from what the query of node `c` (tracked at `here`)
    /// found: when the pose found lies within a plausible drift of the
    /// tracked one and the previous detection agrees, adds the loop edge
    /// and moves everything with the optimised graph. `query_ms` is what
    /// the query took; the outcome adds the time taken here.
    fn close_loop(
        &mut self,
        found: Option<Relocalised>,
        here: Pose,
        c: usize,
        lc: &LoopConfig,
        query_ms: f64,
    ) -> LoopEvent {
        let t = Instant::now();
        self.pending_loop = crate::loop_closing::age(self.pending_loop, lc.confirm_within);
        self.loop_refused = None;
        let closed = found.and_then(|r| self.accept_loop(&r, here, c, lc));
        LoopEvent {
            closed,
            pending: self.pending_loop.filter(|p| p.1 == 0).map(|(d, _)| d[0].hypot(d[1])),
            refused: self.loop_refused.take(),
            ms: query_ms + t.elapsed().as_secs_f64() * 1e3,
        }
    }

    /// The gates and the confirmation of a loop found from node `c`
    /// (tracked at `here`); the position correction when it closed.
    fn accept_loop(&mut self, r: &Relocalised, here: Pose, c: usize, lc: &LoopConfig) -> Option<f64> {
        let delta = [r.pose.x - here.x, r.pose.y - here.y, wrap_angle(r.pose.yaw - here.yaw)];
        let correction = delta[0].hypot(delta[1]);
        if correction > lc.max_correction || delta[2].abs() > lc.max_yaw_deg.to_radians() {
            return None;
        }
        if lc.wall_check.is_some_and(|w| correction > w)
            && (!self.walls_confirm(&r.pose, &here, lc.confirm_distance)
                || lc.visit_ratio.is_some_and(|k| !self.visit_prefers(r, &here, k)))
        {
            self.loop_refused = Some(correction);
            return None;
        }
        // Confirmation: the previous detection saw the same drift.
        if !crate::loop_closing::confirms(
            self.pending_loop,
            &delta,
            lc.confirm_distance,
            lc.confirm_yaw_deg.to_radians(),
        ) {
            self.pending_loop = Some((delta, 0));
            return None;
        }
        self.pending_loop = None;
        self.graph.add_loop(r.node, c, relative(&r.keyframe_pose, &r.pose), lc.loop_weight);
        if correction >= lc.min_correction {
            self.optimise_and_move(c);
        }
        Some(correction)
    }

    /// Whether the latest scan, moved as `here` moves to `to`, lies on the
    /// wall map there: it aligns (accepted) within `within` map units of
    /// where the move puts it ([`LoopConfig::wall_check`]).
    fn walls_confirm(&self, to: &Pose, here: &Pose, within: f64) -> bool {
        let (Some(sc), Some((n, rel, scan))) = (self.cfg.scan, self.scans.last()) else { return true };
        let Some(node) = self.graph.nodes().get(*n) else { return true };
        let at = compose(to, &relative(here, &compose(&node.pose, rel)));
        let yaw_sigma = if self.cfg.hint_yaw { HELD_YAW_SIGMA_DEG } else { sc.tracked_prior.1 };
        self.walls.confirms(scan, &at, (sc.tracked_prior.0, yaw_sigma), within)
    }

    /// Whether the walls of the earlier visit the loop `r` found (the scans
    /// of the frames around its keyframe's node, in that node's frame) fit
    /// the recent scans at the loop's pose at least `ratio` times as well
    /// as at the tracked pose `here` ([`LoopConfig::visit_ratio`]). `true`
    /// when there is nothing to judge by.
    fn visit_prefers(&self, r: &Relocalised, here: &Pose, ratio: f64) -> bool {
        let (Some(sc), nodes) = (self.cfg.scan, self.graph.nodes()) else { return true };
        let Some(kf) = nodes.get(r.node) else { return true };
        let wc = self.cfg.wall_loops.unwrap_or_default();
        let mut visit = ScanMap::new(sc);
        for (n, rel, scan) in &self.scans {
            if let Some(node) = nodes.get(*n)
                && (node.path - kf.path).abs() <= wc.visit_path
            {
                visit.insert(scan, &relative(&kf.pose, &compose(&node.pose, rel)));
            }
        }
        let recent = self.recent_scan_points(wc.window_path, usize::MAX);
        let q = crate::wall_loop::query_points(recent, here, sc.cell);
        if q.is_empty() {
            return true;
        }
        let corrected = visit.on_walls(&q, &relative(&r.keyframe_pose, &r.pose));
        let tracked = visit.on_walls(&q, &relative(&kf.pose, here));
        corrected as f64 >= ratio * tracked as f64 && corrected > 0
    }

    /// The wall points (world) of the latest scans, at most `max_scans`,
    /// whose nodes lie within `window_path` map units of path of the
    /// newest node: the query of a wall loop and of a loop's visit check.
    fn recent_scan_points(&self, window_path: f64, max_scans: usize) -> Vec<[f64; 2]> {
        let nodes = self.graph.nodes();
        let Some(last) = nodes.last() else { return Vec::new() };
        self.scans
            .iter()
            .rev()
            .take(max_scans)
            .take_while(|(n, _, _)| nodes.get(*n).is_some_and(|node| last.path - node.path <= window_path))
            .flat_map(|(n, rel, scan)| {
                let at = compose(&nodes[*n].pose, rel);
                scan.iter().map(move |&b| crate::scan::to_world(&at, b))
            })
            .collect()
    }

    /// Optimises the pose graph and moves everything with its nodes; the
    /// frame is node `current`.
    fn optimise_and_move(&mut self, current: usize) {
        let before = self.graph.optimise(!self.cfg.hint_yaw);
        let after: Vec<Pose> = self.graph.nodes().iter().map(|n| n.pose).collect();
        self.move_nodes(&before, &after, current);
    }

    /// Moves the local map (keyframes and points) as the pose moves from
    /// `from` to `to`: a map built consistently with a wrong pose.
    fn move_local_map(&mut self, from: &Pose, to: &Pose) {
        for p in &mut self.points {
            p.pos = move_point(from, to, p.pos);
        }
        for kf in &mut self.keyframes {
            kf.pose = compose(to, &relative(from, &kf.pose));
        }
    }

    /// Turns the world-frame motion estimates (velocity, momentum) by
    /// `dyaw`, as the frame they were measured in was turned.
    fn turn_motion(&mut self, dyaw: f64) {
        let (c, s) = (dyaw.cos(), dyaw.sin());
        let turn = |v: [f64; 2]| [v[0] * c - v[1] * s, v[0] * s + v[1] * c];
        [self.velocity[0], self.velocity[1]] = turn([self.velocity[0], self.velocity[1]]);
        self.momentum = turn(self.momentum);
    }

    /// Moves what hangs off the graph's nodes from `before` to `after`:
    /// the pose (the frame is node `current`), the keyframes, the local
    /// map's points, the database and the wall map.
    fn move_nodes(&mut self, before: &[Pose], after: &[Pose], current: usize) {
        let moved = |n: usize, p: &Pose| compose(&after[n], &relative(&before[n], p));
        let dyaw = wrap_angle(after[current].yaw - before[current].yaw);
        let (x0, y0) = (self.pose.x, self.pose.y);
        self.pose = moved(current, &self.pose);
        // The reach's anchor is a recent pose: it moves with this one.
        if let Some((at, _)) = self.reach.as_mut() {
            *at = [at[0] + self.pose.x - x0, at[1] + self.pose.y - y0];
        }
        self.turn_motion(dyaw);
        let node = |id: KeyFrameId| id.0.checked_sub(self.node_base).map(|n| n as usize).filter(|&n| n < after.len());
        for kf in &mut self.keyframes {
            if let Some(n) = node(kf.id) {
                kf.pose = moved(n, &kf.pose);
            }
        }
        for p in &mut self.points {
            if let Some(n) = node(p.keyframe) {
                p.pos = move_point(&before[n], &after[n], p.pos);
            }
        }
        Arc::make_mut(&mut self.db).move_nodes(before, after);
        self.walls.clear();
        for (n, rel, scan) in &self.scans {
            self.walls.insert(scan, &compose(&after[*n], rel));
        }
    }

    fn build_grid(&mut self, cur: &[Cur]) {
        let (gw, gh) = (self.k.width.div_ceil(GRID), self.k.height.div_ceil(GRID));
        self.grid.resize_with(gw * gh, Vec::new);
        self.grid.iter_mut().for_each(Vec::clear);
        for (i, c) in cur.iter().enumerate() {
            let gx = (c.pixel[0].max(0.0) as usize / GRID).min(gw - 1);
            let gy = (c.pixel[1].max(0.0) as usize / GRID).min(gh - 1);
            self.grid[gy * gw + gx].push(i as u32);
        }
    }

    /// Projection search: (current keypoint, map point) pairs, at most one
    /// map point per keypoint. `count` updates the points' visibility and
    /// takes the tight depth gate of a refinement.
    fn search(&mut self, cur: &[Cur], pose: &Pose, radius: f64, count: bool) -> Vec<(usize, usize)> {
        self.search_with(cur, pose, radius, count, count)
    }

    /// [`Tracker::search`] with the depth gate (`tight`: the refinement's)
    /// and the visibility counting (`count`) chosen apart.
    fn search_with(&mut self, cur: &[Cur], pose: &Pose, radius: f64, tight: bool, count: bool) -> Vec<(usize, usize)> {
        let (w, h) = (self.k.width as f64, self.k.height as f64);
        let (gw, gh) = (self.k.width.div_ceil(GRID), self.k.height.div_ceil(GRID));
        let ln_s = (self.cfg.orb.scale_factor as f64).ln();
        let max_level = self.cfg.orb.n_levels as i32 - 1;
        // best[keypoint] = (distance, point)
        let mut best: Vec<(u32, usize)> = vec![(u32::MAX, usize::MAX); cur.len()];
        for (pi, mp) in self.points.iter_mut().enumerate() {
            let b = world_to_body(pose, mp.pos);
            if b[0] < 8.0 {
                continue;
            }
            let Some((u, v)) = self.k.project(b[0], b[1], b[2] - crate::solve::EYE_HEIGHT) else { continue };
            if u < 0.0 || v < 0.0 || u >= w || v >= h {
                continue;
            }
            if count {
                mp.visible += 1;
            }
            let lvl = (mp.level as i32 + ((mp.dist / b[0]).ln() / ln_s).round() as i32).clamp(0, max_level);
            let r = radius * (self.cfg.orb.scale_factor as f64).powi(lvl);
            let gate = if tight { 25.0 + 0.05 * b[0] } else { 40.0 + 0.25 * b[0] };
            let (x0, x1) = (((u - r).max(0.0) as usize / GRID), (((u + r).min(w - 1.0)) as usize / GRID).min(gw - 1));
            let (y0, y1) = (((v - r).max(0.0) as usize / GRID), (((v + r).min(h - 1.0)) as usize / GRID).min(gh - 1));
            let (mut d1, mut d2, mut i1) = (u32::MAX, u32::MAX, usize::MAX);
            for gy in y0..=y1 {
                for gx in x0..=x1 {
                    for &ci in &self.grid[gy * gw + gx] {
                        let c = &cur[ci as usize];
                        if (c.level as i32 - lvl).abs() > 1 {
                            continue;
                        }
                        let (du, dv) = (c.pixel[0] - u, c.pixel[1] - v);
                        if du * du + dv * dv > r * r || (c.body[0] - b[0]).abs() > gate {
                            continue;
                        }
                        let d = hamming(&c.desc, &mp.desc).min(hamming(&c.desc, &mp.desc_last));
                        if d < d1 {
                            (d2, d1, i1) = (d1, d, ci as usize);
                        } else if d < d2 {
                            d2 = d;
                        }
                    }
                }
            }
            if i1 == usize::MAX
                || d1 > self.cfg.max_hamming
                || (d2 != u32::MAX && d1 as f32 > self.cfg.ratio * d2 as f32)
            {
                continue;
            }
            if d1 < best[i1].0 {
                best[i1] = (d1, pi);
            }
        }
        best.iter().enumerate().filter(|(_, b)| b.1 != usize::MAX).map(|(ci, b)| (ci, b.1)).collect()
    }

    fn correspondences(&self, cur: &[Cur], m: &[(usize, usize)]) -> Vec<Correspondence> {
        let s = self.cfg.orb.scale_factor as f64;
        m.iter()
            .map(|&(ci, pi)| {
                let c = &cur[ci];
                Correspondence {
                    body: c.body,
                    world: self.points[pi].pos,
                    pixel: c.pixel,
                    sigma_px: s.powi(c.level as i32),
                }
            })
            .collect()
    }

    /// Makes the current frame a keyframe; `store`: also offer it to the
    /// relocalisation database (only frames whose pose was measured, not
    /// dead-reckoned).
    fn insert_keyframe(&mut self, cur: &[Cur], matched: &[bool], inliers: usize, store: bool) {
        let node = self.graph.add_node(self.pose, !self.chain_broken);
        self.chain_broken = false;
        if store && self.cfg.reloc.is_some() {
            let pts: Vec<([f64; 3], Descriptor)> = cur.iter().map(|c| (c.body, c.desc)).collect();
            let levels: Vec<u8> = cur.iter().map(|c| c.level).collect();
            Arc::make_mut(&mut self.db).offer(&self.pose, node, &pts, &levels);
        }
        let id = KeyFrameId(self.next_kf);
        self.next_kf += 1;
        debug_assert_eq!(id.0 - self.node_base, node as u32, "one node per keyframe since the reset");
        self.keyframes.push(KeyFrame { id, pose: self.pose, inliers });
        let mut fresh: Vec<usize> = (0..cur.len()).filter(|&i| !matched.get(i).copied().unwrap_or(false)).collect();
        fresh.sort_by(|&a, &b| cur[a].body[0].total_cmp(&cur[b].body[0]));
        fresh.truncate(self.cfg.new_points);
        for i in fresh {
            let c = &cur[i];
            self.points.push(MapPoint {
                pos: body_to_world(&self.pose, c.body),
                desc: c.desc,
                desc_last: c.desc,
                level: c.level,
                dist: c.body[0],
                keyframe: id,
                visible: 1,
                found: 1,
            });
        }
        if self.keyframes.len() > self.cfg.keyframe_window {
            let drop = self.keyframes.len() - self.cfg.keyframe_window;
            self.keyframes.drain(..drop);
        }
        let oldest = self.keyframes.first().map_or(id, |k| k.id);
        self.recalled.retain(|r| r.1 >= oldest);
        if let Some(rc) = self.cfg.recall
            && store
        {
            let near = self
                .db
                .near(&self.pose, rc.max_distance, rc.max_turn_deg.to_radians(), |n| n + rc.min_node_gap <= node);
            for i in near {
                if self.recalled.iter().any(|r| r.0 == i) {
                    continue;
                }
                self.recalled.push((i, id));
                for sp in self.db.points_of(i) {
                    self.points.push(MapPoint {
                        pos: sp.world,
                        desc: sp.desc,
                        desc_last: sp.desc,
                        level: sp.level,
                        dist: sp.dist,
                        keyframe: id,
                        visible: 1,
                        found: 1,
                    });
                }
            }
        }
    }

    fn cull(&mut self) {
        let oldest = self.keyframes.first().map_or(KeyFrameId(0), |k| k.id);
        self.points.retain(|p| p.keyframe >= oldest && !(p.visible >= 6 && (p.found as f64) < 0.25 * p.visible as f64));
    }
}
