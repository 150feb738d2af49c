//! Relocalisation against the database of earlier keyframes
//! ([`crate::reloc`]): a frame whose pose is unknown (after
//! [`Tracker::kidnapped`]), and a lost frame near its prediction
//! ([`TrackerConfig::reloc_lost`]).

use std::time::Instant;

use slamdoom_core::Pose;

use super::frame::Cur;
use super::motion::{Placement, Prediction};
use super::{TrackOutput, TrackState, Tracker};
use crate::reloc::Relocalised;

#[cfg(doc)]
use super::TrackerConfig;

impl Tracker {
    /// The frame against the keyframe database; `None` without
    /// relocalisation or when it did not match.
    pub(super) fn relocalise(&mut self, cur: &[Cur]) -> Option<Relocalised> {
        self.cfg.reloc?;
        let q = self.query_points(cur);
        self.db.query(&self.k, &self.cfg.noise, self.cfg.ransac.chi2, &q, &mut self.rng)
    }

    /// A frame at an unknown pose ([`TrackState::Unknown`]): relocalised,
    /// it restarts tracking as a keyframe at the pose found; else the pose
    /// stays unknown until a later frame.
    pub(super) fn relocalise_unknown(&mut self, cur: &[Cur], mut out: TrackOutput, t0: Instant) -> TrackOutput {
        if let Some(r) = self.relocalise(cur) {
            self.pose = Pose { z: r.pose.z, ..r.pose };
            self.reach = Some(([r.pose.x, r.pose.y], 0.0));
            self.state = TrackState::Ok;
            self.insert_keyframe(cur, &[], 0, false);
            out.keyframe = true;
            out.relocalised = true;
            out.inliers = r.inliers;
        }
        self.finish(out, t0)
    }

    /// Neither features nor scan placed the frame: relocalise against older
    /// keyframes, taking a pose near the prediction only
    /// ([`TrackerConfig::reloc_lost`]).
    pub(super) fn relocalise_lost(&mut self, cur: &[Cur], m: &Prediction, p: &mut Placement, out: &mut TrackOutput) {
        let pred = m.pred;
        if p.pose.is_none()
            && let Some(gate) = self.cfg.reloc_lost
            && let Some(r) = self.relocalise(cur)
            && (r.pose.x - pred.x).hypot(r.pose.y - pred.y) <= gate
        {
            p.pose = Some(r.pose);
            out.relocalised = true;
            out.inliers = r.inliers;
        }
    }
}
