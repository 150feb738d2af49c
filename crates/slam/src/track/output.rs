//! What a call reports: [`TrackOutput`] for each frame, with the loop
//! closing applied in it as [`LoopEvent`]s ([`Settled`] for the loop work
//! applied after a run's last frame).

use std::time::Instant;

use slamdoom_core::Pose;

use super::{TrackState, Tracker};

#[cfg(doc)]
use super::{AliasCheck, TrackerConfig};
#[cfg(doc)]
use crate::loop_closing::LoopConfig;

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
    /// The features' position was blended with the physics'
    /// ([`TrackerConfig::physics_blend`]).
    pub physics_blended: bool,
    /// The physics' displacement for this step (world x, y; free of
    /// collisions), when there was a hint with tics.
    pub physics_step: Option<[f64; 2]>,
    /// The colliding physics ([`TrackerConfig::collide`]) stopped some tic
    /// of this step's move at a blocking point.
    pub collided: bool,
    /// Blocking points of the last frame the colliding physics ran
    /// against (0: it did not run).
    pub blockers: usize,
    /// Whether an accepted scan alignment was dropped for lying beyond
    /// the physics' reach ([`TrackerConfig::scan_reach`]).
    pub out_of_reach: bool,
    /// The correction (map units) an accepted scan made to a local map
    /// rebuilt at a dead-reckoned pose ([`TrackerConfig::check_rebuilt_map`]).
    pub rebuilt_moved: Option<f64>,
    /// Milliseconds spent extracting features.
    pub extract_ms: f64,
    /// Milliseconds for the whole call.
    pub total_ms: f64,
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
    /// The output of a frame before it is placed: the pose and state it
    /// starts from, its keypoints (`features`, `with_depth` of them with a
    /// depth) and the milliseconds of their extraction; nothing else
    /// happened yet.
    pub(super) fn new(pose: Pose, state: TrackState, features: usize, with_depth: usize, extract_ms: f64) -> Self {
        Self {
            pose,
            state,
            features,
            with_depth,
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
            physics_blended: false,
            collided: false,
            blockers: 0,
            out_of_reach: false,
            rebuilt_moved: None,
            physics_step: None,
            extract_ms,
            total_ms: 0.0,
        }
    }

    /// Reports an applied loop query.
    pub(super) fn report_loop(&mut self, o: &LoopEvent) {
        self.loop_closed = o.closed.is_some();
        self.loop_correction = o.closed.unwrap_or(0.0);
        self.loop_pending = o.pending;
        self.loop_refused = o.refused;
        self.loop_ms = Some(o.ms);
    }

    /// Reports an applied wall-loop try.
    pub(super) fn report_wall_loop(&mut self, o: &LoopEvent) {
        self.wall_loop = o.closed;
        self.wall_loop_pending = o.pending;
        self.wall_loop_ms = Some(o.ms);
    }

    /// Reports the loop work applied: the wall-loop try, then the loop query.
    pub(super) fn report(&mut self, settled: &Settled) {
        if let Some(w) = &settled.walls {
            self.report_wall_loop(w);
        }
        if let Some(f) = &settled.features {
            self.report_loop(f);
        }
    }
}

impl Tracker {
    /// The output of the frame once done: the tracker's pose and state
    /// after it, and the milliseconds since `t0`, the start of the call.
    pub(super) fn finish(&self, mut out: TrackOutput, t0: Instant) -> TrackOutput {
        out.pose = self.pose;
        out.state = self.state;
        out.total_ms = t0.elapsed().as_secs_f64() * 1e3;
        out
    }
}
