//! Keyframes and the local map (ORB-SLAM2's `NeedNewKeyFrame`,
//! `CreateNewKeyFrame` and map-point culling; step 7 of the module
//! documentation): a keyframe's unmatched depth keypoints become map
//! points, the local map is the points of the last few keyframes, and points seldom
//! found where they should be seen are culled.

use std::sync::Arc;

use slamdoom_core::Pose;

use super::frame::Cur;
use super::{TrackOutput, TrackState, Tracker};
use crate::loop_closing::{compose, move_point, relative};
use crate::orb::Descriptor;
use crate::solve::body_to_world;

#[cfg(doc)]
use super::TrackerConfig;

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

impl Tracker {
    /// Makes the current frame a keyframe; `store`: also offer it to the
    /// relocalisation database (only frames whose pose was measured, not
    /// dead-reckoned).
    pub(super) fn insert_keyframe(&mut self, cur: &[Cur], matched: &[bool], inliers: usize, store: bool) {
        let node = self.graph.add_node(self.pose, !self.chain_broken);
        self.chain_broken = false;
        if store && self.cfg.reloc.is_some() {
            let pts: Vec<([f64; 3], Descriptor)> = cur.iter().map(|c| (c.body, c.desc)).collect();
            Arc::make_mut(&mut self.db).offer(&self.pose, node, &pts);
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
    }

    /// Removes the points of keyframes that left the local map, and those
    /// found in under a quarter of the frames that should have seen them.
    pub(super) fn cull(&mut self) {
        let oldest = self.keyframes.first().map_or(KeyFrameId(0), |k| k.id);
        self.points.retain(|p| p.keyframe >= oldest && !(p.visible >= 6 && (p.found as f64) < 0.25 * p.visible as f64));
    }

    /// A tracked frame becomes a keyframe when its inliers fall under
    /// [`TrackerConfig::keyframe_ratio`] of the last keyframe's or under
    /// [`TrackerConfig::keyframe_min_inliers`] (`matched`: the keypoints
    /// that were inliers).
    pub(super) fn keyframe_if_needed(&mut self, cur: &[Cur], matched: &[bool], out: &mut TrackOutput) {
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
            self.insert_keyframe(cur, matched, out.inliers, true);
            out.keyframe = true;
        }
    }

    /// After `frames` lost frames the local map is rebuilt from the current
    /// frame at the dead-reckoned pose, provisional until a scan checks it
    /// ([`TrackerConfig::check_rebuilt_map`]).
    pub(super) fn rebuild_local_map(&mut self, cur: &[Cur], frames: u32, out: &mut TrackOutput) {
        self.points.clear();
        self.keyframes.clear();
        self.provisional = self.cfg.check_rebuilt_map;
        self.insert_keyframe(cur, &[], 0, false);
        out.keyframe = true;
        out.reinitialised = true;
        // Tracking restarts from this map on the next frame.
        self.state = TrackState::Lost { frames };
    }

    /// Moves the local map (keyframes and points) as the pose moves from
    /// `from` to `to`: a map built consistently with a wrong pose.
    pub(super) fn move_local_map(&mut self, from: &Pose, to: &Pose) {
        for p in &mut self.points {
            p.pos = move_point(from, to, p.pos);
        }
        for kf in &mut self.keyframes {
            kf.pose = compose(to, &relative(from, &kf.pose));
        }
    }
}
