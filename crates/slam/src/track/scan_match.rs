//! Scan matching (step 5 of the module documentation; [`crate::scan`]): the
//! frame's horizon-row scan aligned to the wall map where the features
//! could not place it (or to check a rebuilt local map), the Manhattan yaw
//! prior, and the scan joining the wall map at the final pose.

use slamdoom_core::Pose;
use slamdoom_core::pose::wrap_angle;

use super::frame::Frame;
use super::motion::{Placement, Prediction};
use super::{HELD_YAW_SIGMA_DEG, TrackOutput, Tracker};
use crate::loop_closing::relative;
use crate::scan::{Alignment, ScanConfig};

#[cfg(doc)]
use super::TrackerConfig;

impl Tracker {
    /// The frame's horizon-row scan (empty without scan matching).
    pub(super) fn horizon_scan(&self, frame: &Frame<'_>, out: &mut TrackOutput) -> Vec<[f64; 2]> {
        let scan = self.cfg.scan.map(|sc| crate::scan::extract(frame, &self.k, &self.depth, &sc)).unwrap_or_default();
        out.scan_points = scan.len();
        scan
    }

    /// Scan matching from the feature pose (or the prediction): a frame
    /// the features did not place is placed by an accepted alignment to the
    /// wall map; a frame of a rebuilt local map takes the scan's pose, and
    /// the map moves with the correction ([`TrackerConfig::check_rebuilt_map`]).
    pub(super) fn place_by_scan(
        &mut self,
        scan: &[[f64; 2]],
        m: &Prediction,
        p: &mut Placement,
        out: &mut TrackOutput,
    ) {
        let orb_tracked = p.by_features;
        // A rebuilt map's frames are checked by the scan.
        let check = orb_tracked && self.provisional;
        if let Some(sc) = self.cfg.scan
            && !scan.is_empty()
            && (!orb_tracked || check)
        {
            let start = p.pose.unwrap_or(m.pred);
            let al = self.align_to_walls(scan, &start, &sc, m, orb_tracked, check, out);
            out.scan_matches = al.matches;
            out.scan_accepted = al.accepted;
            if al.accepted {
                // (Written as the step from the start: the same bits as
                // the runs in results/.)
                let placed = Pose {
                    x: start.x + (al.pose.x - start.x),
                    y: start.y + (al.pose.y - start.y),
                    z: start.z,
                    yaw: wrap_angle(start.yaw + wrap_angle(al.pose.yaw - start.yaw)),
                };
                if self.provisional {
                    // The rebuilt map was placed where the start is: it
                    // moves with the correction.
                    self.move_local_map(&start, &placed);
                    self.provisional = false;
                    p.shift = [placed.x - start.x, placed.y - start.y];
                    out.rebuilt_moved = Some((placed.x - start.x).hypot(placed.y - start.y));
                }
                if check {
                    // The features' pose against the moved map is the
                    // scan's.
                    p.pose = Some(placed);
                    p.measured = Some(placed);
                } else {
                    p.pose = Some(placed);
                }
            }
        }
    }

    /// The scan's alignment to the wall map from `start`: from the last
    /// position too when that fails (`ScanConfig::retry_from_last`); refused beyond the physics'
    /// reach of the last feature-tracked pose ([`TrackerConfig::scan_reach`]).
    #[allow(clippy::too_many_arguments)]
    fn align_to_walls(
        &self,
        scan: &[[f64; 2]],
        start: &Pose,
        sc: &ScanConfig,
        m: &Prediction,
        orb_tracked: bool,
        check: bool,
        out: &mut TrackOutput,
    ) -> Alignment {
        let (prev, held_yaw, start) = (m.prev, m.held_yaw, *start);
        let mut prior = sc.predicted_prior;
        if held_yaw {
            prior.1 = HELD_YAW_SIGMA_DEG;
        }
        let mut al = self.walls.align(scan, &start, prior);
        if !al.accepted && !orb_tracked && sc.retry_from_last {
            // The velocity may have run away: try the last position too.
            let last = Pose { x: prev.x, y: prev.y, ..start };
            let again = self.walls.align(scan, &last, prior);
            if again.accepted {
                al = again;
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
        al
    }

    /// The yaw of a placed frame: pulled towards the level's Manhattan
    /// frame when the scan's walls show it clearly (`ScanConfig::manhattan`,
    /// without a held yaw), or set right after a streak of readings
    /// (`ScanConfig::manhattan_streak`); then, with a held yaw, the turn
    /// model's. Returns the error a streak set right: the local map and
    /// the motion turn with it ([`Tracker::apply_yaw_reset`]).
    pub(super) fn correct_yaw(
        &mut self,
        scan: &[[f64; 2]],
        m: &Prediction,
        p: &mut Placement,
        out: &mut TrackOutput,
    ) -> Option<f64> {
        let held_yaw = m.held_yaw;
        // Manhattan yaw prior.
        let mut yaw_reset = None;
        if let (Some(sc), Some(pose)) = (self.cfg.scan, p.pose.as_mut())
            && sc.manhattan
            && !held_yaw
            && let Some(d) = crate::scan::wall_direction(scan)
            && d.strength >= sc.manhattan_min_strength
            && d.length >= sc.manhattan_min_length
        {
            let world = crate::scan::wrap_quarter(d.angle + pose.yaw);
            match self.manhattan {
                None => self.manhattan = Some(world),
                Some(mh) => {
                    let err = crate::scan::wrap_quarter(world - mh);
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
        if let (true, Some(pose)) = (held_yaw, p.pose.as_mut()) {
            pose.yaw = m.pred.yaw;
        }
        yaw_reset
    }

    /// The local map was built at the wrong yaw, consistently with
    /// itself: it moves with the pose, from the yaw it had to the one
    /// set right (by `err`), and the correction is taken out of the motion.
    pub(super) fn apply_yaw_reset(&mut self, err: f64) {
        let before = Pose { yaw: wrap_angle(self.pose.yaw + err), ..self.pose };
        let now = self.pose;
        self.move_local_map(&before, &now);
        self.turn_motion(-err);
        self.velocity[3] = wrap_angle(self.velocity[3] + err);
    }

    /// The scan joins the wall map at the frame's final pose, unless the
    /// frame was not placed or its local map is still provisional.
    pub(super) fn join_wall_map(&mut self, scan: Vec<[f64; 2]>, p: &Placement) {
        if let Some(pose) = p.pose
            && !self.provisional
        {
            self.insert_scan(scan, pose);
        }
    }

    /// A frame the features tracked against a checked map anchors the
    /// physics' reach ([`TrackerConfig::scan_reach`]).
    pub(super) fn anchor_reach(&mut self, p: &Placement) {
        if let (true, Some(pose)) = (p.by_features && !self.provisional, p.pose) {
            self.reach = Some(([pose.x, pose.y], 0.0));
        }
    }

    /// Adds a scan to the wall map at `pose` (and keeps it for rebuilds).
    pub(super) fn insert_scan(&mut self, scan: Vec<[f64; 2]>, pose: Pose) {
        self.walls.insert(&scan, &pose);
        if self.cfg.loops.is_some()
            && let Some(node) = self.graph.nodes().len().checked_sub(1)
        {
            let rel = relative(&self.graph.nodes()[node].pose, &pose);
            self.scans.push((node, rel, scan));
        }
    }
}
