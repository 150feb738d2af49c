//! Relocalisation against the database of earlier keyframes
//! ([`crate::reloc`]): a frame whose pose is unknown (after
//! [`Tracker::kidnapped`]).

use std::time::Instant;

use slamdoom_core::Pose;

use super::frame::Cur;
use super::{TrackOutput, TrackState, Tracker};
use crate::reloc::Relocalised;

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
}
