//! Tracking: each frame's pose against a local map of 3-D points.
//!
//! Per frame (ORB-SLAM2's `Tracking::Track`, cut to what this slice needs):
//! 1. ORB features; a depth for each (walls; floors and ceilings by a
//!    line fitted along the column; objects rejected).
//! 2. Predict the pose: Doom's player physics from the action's thrust
//!    ([`crate::hint::simulate`], [`TrackerConfig::doom_physics`]) or a
//!    constant velocity in the world frame for the position, the action's
//!    yaw change ([`MotionHint`]) for the heading, held fixed with
//!    [`TrackerConfig::hint_yaw`] (constant velocities without a hint).
//!    The solved step is then checked against the physics
//!    ([`TrackerConfig::alias_check`]) and blended with it
//!    ([`TrackerConfig::physics_blend`]).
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
//!
//! The code follows these steps, one private module each: `frame` (1: the
//! frame's keypoints with a depth), `motion` (2 and 6: the prediction, the
//! blend with Doom's physics, the motion model's update and the dead
//! reckoning of a lost frame), `matching` (3-4: the projection search, the
//! solve and the physics' checks of it), `scan_match` (5: the scan against
//! the wall map, the Manhattan yaw), `relocalise` (relocalisation against
//! the keyframe database), `keyframes` (7: keyframes, map points and their
//! culling), `loops` (8: the loop query and the wall-loop try, on their
//! threads, and applying what they found), `output` ([`TrackOutput`]) and
//! `config` ([`TrackerConfig`]). [`Tracker::track`] is the sequence of the
//! steps.

mod config;
mod frame;
mod keyframes;
mod loops;
mod matching;
mod motion;
mod output;
mod relocalise;
mod scan_match;

use std::sync::Arc;
use std::time::Instant;

use slamdoom_core::rng::Rng;
use slamdoom_core::{Intrinsics, Pose};

pub use self::config::{AliasCheck, Collide, PhysicsBlend, ScanReach, TrackerConfig};
pub use self::frame::Frame;
pub use self::keyframes::{KeyFrame, KeyFrameId, MapPoint};
pub use self::output::{LoopEvent, Settled, TrackOutput};

use self::config::manhattan_frame;
use self::loops::{Job, LoopResult, WallLoopResult};
use crate::Result;
use crate::depth::DepthModel;
use crate::hint::MotionHint;
use crate::loop_closing::PoseGraph;
use crate::orb::OrbExtractor;
use crate::reloc::KeyFrameDb;
use crate::scan::ScanMap;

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
            blockers: Vec::new(),
            pending_wall_loop: None,
            pending_loop: None,
            loop_rng: Rng::new(cfg.seed ^ 0x100F),
            loop_job: None,
            wall_job: None,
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

    /// Keyframes in the relocalisation database.
    pub fn database_len(&self) -> usize {
        self.db.len()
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
        self.check_frame(frame)?;
        let t0 = Instant::now();
        // This frame's yaw is the turn model's.
        let held_yaw = self.cfg.hint_yaw && hint.is_some();
        let prev_blockers = self.swap_blockers(frame);
        self.grey(frame);
        let feats = self.orb.extract(&self.gray, frame.width, frame.height);
        let extract_ms = t0.elapsed().as_secs_f64() * 1e3;
        let cur = self.keypoints_with_depth(frame, &feats);
        let mut out = TrackOutput::new(self.pose, self.state, feats.keypoints.len(), cur.len(), extract_ms);
        // The last frame's loop query, before anything reads the pose or
        // the map (the features above need neither).
        self.apply_background(&mut out);
        let scan = self.horizon_scan(frame, &mut out);
        match self.state {
            TrackState::NotInitialised => return Ok(self.start_map(&cur, scan, out, t0)),
            TrackState::Unknown => return Ok(self.relocalise_unknown(&cur, out, t0)),
            _ => {}
        }
        self.build_grid(&cur);
        let motion = self.predict(hint, held_yaw, &prev_blockers, &mut out);
        let solved = self.solve_from(&cur, &motion.pred, motion.prior, held_yaw);
        let solved = self.check_alias(frame, &cur, &scan, &motion, solved, &mut out);
        let (tracked, matched) = self.refine_solved(&cur, solved.map(|(p, _)| p), motion.prior, &mut out);
        let mut placed = self.blend_with_physics(tracked, &motion, &mut out);
        self.place_by_scan(&scan, &motion, &mut placed, &mut out);
        let yaw_reset = self.correct_yaw(&scan, &motion, &mut placed, &mut out);
        self.join_wall_map(scan, &placed);
        self.anchor_reach(&placed);
        match placed.pose {
            Some(pose) if !placed.by_features => self.adopt_scan_pose(&cur, pose, &motion, &placed, &mut out),
            Some(pose) => self.adopt_feature_pose(&cur, &matched, pose, &motion, &placed, &mut out),
            None => self.dead_reckon(&cur, &motion, &mut out),
        }
        if let Some(err) = yaw_reset {
            self.apply_yaw_reset(err);
        }
        self.cull();
        self.start_loop_query(&cur, &out);
        self.start_wall_loop_try(&out);
        if !self.cfg.loop_thread {
            // Inline: both ran above on the state as it was; they are
            // applied now, in the order the next frame applies threaded ones.
            self.apply_background(&mut out);
        }
        Ok(self.finish(out, t0))
    }

    /// The first frame (or the first after [`Tracker::reset`] or
    /// [`Tracker::anchor`]): it starts the map as a keyframe at the known
    /// pose, and its scan the wall map.
    fn start_map(&mut self, cur: &[frame::Cur], scan: Vec<[f64; 2]>, mut out: TrackOutput, t0: Instant) -> TrackOutput {
        self.insert_keyframe(cur, &[], 0, true);
        self.insert_scan(scan, self.pose);
        self.state = TrackState::Ok;
        out.keyframe = true;
        self.finish(out, t0)
    }
}
