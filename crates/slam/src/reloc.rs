//! Relocalisation: finding the pose of a frame with no usable prior (a
//! new episode at an unknown spot, or tracking lost) against every place
//! mapped so far.
//!
//! A database keeps a thinned copy of the keyframes: their depth keypoints
//! as (descriptor, world point), one keyframe per few metres or degrees
//! of travel, the nearest points first. A query matches the frame's
//! descriptors against every stored keyframe (Hamming, ratio test), takes
//! the keyframes with the most matches, and solves each by 4-DoF RANSAC
//! ([`crate::solve::ransac`]) with no pose guess; the first solution with
//! enough inliers is the pose.
//!
//! Design decision: exhaustive matching instead of ORB-SLAM2's bag of
//! words. A deathmatch run of 2,000 steps stores ~100 keyframes of 300
//! points, so a query is ~10^7 Hamming distances (a few milliseconds of
//! popcounts) and needs no vocabulary trained and shipped beforehand; BoW
//! pays once maps hold thousands of keyframes, which these runs do not.

use serde::{Deserialize, Serialize};
use slamdoom_core::pose::wrap_angle;
use slamdoom_core::rng::Rng;
use slamdoom_core::{Intrinsics, Pose};

use crate::loop_closing::{compose, move_point, relative};
use crate::orb::{Descriptor, hamming};
use crate::solve::{Correspondence, NoiseModel, RansacConfig, YawPrior, body_to_world, ransac};

/// Relocalisation settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RelocConfig {
    /// A keyframe enters the database when it lies this far (map units)
    /// from every stored one...
    pub min_distance: f64,
    /// ... or is turned this much (degrees) from the nearest stored one.
    pub min_turn_deg: f64,
    /// Points kept per stored keyframe (nearest first).
    pub points: usize,
    /// Largest Hamming distance of a match.
    pub max_hamming: u32,
    /// Best-to-second-best ratio test.
    pub ratio: f32,
    /// Stored keyframes tried per query (most matches first).
    pub candidates: usize,
    /// Matches a keyframe needs to be tried.
    pub min_matches: usize,
    /// Inliers needed to accept a pose.
    pub min_inliers: usize,
    /// RANSAC hypotheses per candidate.
    pub iterations: usize,
}

impl Default for RelocConfig {
    fn default() -> Self {
        Self {
            min_distance: 96.0,
            min_turn_deg: 40.0,
            points: 300,
            max_hamming: 50,
            ratio: 0.8,
            candidates: 3,
            min_matches: 20,
            min_inliers: 30,
            iterations: 300,
        }
    }
}

/// A keyframe as the database keeps it.
#[derive(Clone, Debug)]
struct Stored {
    pose: Pose,
    /// The pose-graph node of the keyframe ([`crate::loop_closing`]).
    node: usize,
    descs: Vec<Descriptor>,
    world: Vec<[f64; 3]>,
}

/// A keypoint of the query frame: body-frame point, pixel, pyramid level
/// scale (pixel sigma) and descriptor.
#[derive(Clone, Copy, Debug)]
pub struct QueryPoint {
    /// Body-frame point (forward, left, up from the feet).
    pub body: [f64; 3],
    /// Pixel (level-0 coordinates).
    pub pixel: [f64; 2],
    /// Pixel standard deviation (the level's scale).
    pub sigma_px: f64,
    /// Descriptor.
    pub desc: Descriptor,
}

/// What a successful query found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relocalised {
    /// The frame's pose.
    pub pose: Pose,
    /// RANSAC inliers.
    pub inliers: usize,
    /// Index of the stored keyframe it was solved against.
    pub keyframe: usize,
    /// Pose of that stored keyframe.
    pub keyframe_pose: Pose,
    /// Its pose-graph node.
    pub node: usize,
}

/// The keyframe database.
#[derive(Clone, Debug, Default)]
pub struct KeyFrameDb {
    cfg: RelocConfig,
    frames: Vec<Stored>,
}

impl KeyFrameDb {
    /// An empty database.
    pub fn new(cfg: RelocConfig) -> Self {
        Self { cfg, frames: Vec::new() }
    }

    /// Stored keyframes.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Drops everything.
    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// Offers a keyframe at `pose` (pose-graph node `node`) with its depth
    /// keypoints (body point, descriptor); stored when it is far or turned enough from every stored
    /// one. Returns whether it was stored.
    pub fn offer(&mut self, pose: &Pose, node: usize, points: &[([f64; 3], Descriptor)]) -> bool {
        let near = self.frames.iter().any(|f| {
            (f.pose.x - pose.x).hypot(f.pose.y - pose.y) < self.cfg.min_distance
                && wrap_angle(f.pose.yaw - pose.yaw).abs() < self.cfg.min_turn_deg.to_radians()
        });
        if near || points.len() < self.cfg.min_inliers {
            return false;
        }
        let mut order: Vec<usize> = (0..points.len()).collect();
        order.sort_by(|&a, &b| points[a].0[0].total_cmp(&points[b].0[0]));
        order.truncate(self.cfg.points);
        self.frames.push(Stored {
            pose: *pose,
            node,
            descs: order.iter().map(|&i| points[i].1).collect(),
            world: order.iter().map(|&i| body_to_world(pose, points[i].0)).collect(),
        });
        true
    }

    /// Moves every stored keyframe with its pose-graph node: a keyframe of
    /// node `i` goes from `before[i]` to `after[i]`, its points with it.
    pub fn move_nodes(&mut self, before: &[Pose], after: &[Pose]) {
        for f in &mut self.frames {
            let (Some(b), Some(a)) = (before.get(f.node), after.get(f.node)) else { continue };
            for w in &mut f.world {
                *w = move_point(b, a, *w);
            }
            f.pose = compose(a, &relative(b, &f.pose));
        }
    }

    /// The pose of a frame from its keypoints, or `None` when no stored
    /// keyframe gives `min_inliers` inliers.
    pub fn query(
        &self,
        k: &Intrinsics,
        noise: &NoiseModel,
        chi2: f64,
        cur: &[QueryPoint],
        rng: &mut Rng,
    ) -> Option<Relocalised> {
        self.query_where(k, noise, chi2, cur, rng, self.cfg.min_inliers, None, |_| true)
    }

    /// [`KeyFrameDb::query`] against the stored keyframes whose pose-graph
    /// node passes `keep`, asking for `min_inliers` inliers (loop
    /// detection: only keyframes far back along the path). With a yaw
    /// `prior` the hypotheses take its yaw (one-point samples) and the
    /// refinement holds to it: a position search for a frame whose heading
    /// is known.
    #[allow(clippy::too_many_arguments)]
    pub fn query_where(
        &self,
        k: &Intrinsics,
        noise: &NoiseModel,
        chi2: f64,
        cur: &[QueryPoint],
        rng: &mut Rng,
        min_inliers: usize,
        prior: Option<YawPrior>,
        keep: impl Fn(usize) -> bool,
    ) -> Option<Relocalised> {
        let cfg = &self.cfg;
        // (matches as (query, stored point), keyframe)
        let mut ranked: Vec<(Vec<(usize, usize)>, usize)> = self
            .frames
            .iter()
            .enumerate()
            .filter(|(_, f)| keep(f.node))
            .map(|(fi, f)| {
                let m: Vec<(usize, usize)> = cur
                    .iter()
                    .enumerate()
                    .filter_map(|(qi, q)| {
                        let (mut d1, mut d2, mut j1) = (u32::MAX, u32::MAX, 0);
                        for (j, d) in f.descs.iter().enumerate() {
                            let h = hamming(&q.desc, d);
                            if h < d1 {
                                (d2, d1, j1) = (d1, h, j);
                            } else if h < d2 {
                                d2 = h;
                            }
                        }
                        (d1 <= cfg.max_hamming && (d2 == u32::MAX || (d1 as f32) < cfg.ratio * d2 as f32))
                            .then_some((qi, j1))
                    })
                    .collect();
                (m, fi)
            })
            .filter(|(m, _)| m.len() >= cfg.min_matches)
            .collect();
        ranked.sort_by_key(|r| std::cmp::Reverse(r.0.len()));
        let rcfg = match prior {
            None => RansacConfig { iterations: cfg.iterations, prior_iterations: 0, chi2 },
            Some(_) => RansacConfig { iterations: 0, prior_iterations: cfg.iterations, chi2 },
        };
        for (m, fi) in ranked.into_iter().take(cfg.candidates) {
            let f = &self.frames[fi];
            let cs: Vec<Correspondence> = m
                .iter()
                .map(|&(qi, j)| Correspondence {
                    body: cur[qi].body,
                    world: f.world[j],
                    pixel: cur[qi].pixel,
                    sigma_px: cur[qi].sigma_px,
                })
                .collect();
            if let Some(s) = ransac(k, noise, &cs, None, prior, &rcfg, rng)
                && s.n_inliers >= min_inliers
            {
                return Some(Relocalised {
                    pose: s.pose,
                    inliers: s.n_inliers,
                    keyframe: fi,
                    keyframe_pose: f.pose,
                    node: f.node,
                });
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::{camera_to_body, world_to_body};

    fn desc(i: u64) -> Descriptor {
        let h = |s: u64| s.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17) ^ s;
        [h(i), h(i + 1_000_003), h(i + 2_000_003), h(i + 3_000_003)]
    }

    /// A scene of 200 textured wall points in front of `pose`.
    fn scene(seed: u64) -> Vec<([f64; 3], Descriptor)> {
        let mut rng = Rng::new(seed);
        (0..200)
            .map(|i| {
                let w = [300.0 + 200.0 * rng.unit(), -200.0 + 400.0 * rng.unit(), 10.0 + 60.0 * rng.unit()];
                (w, desc(seed * 10_000 + i))
            })
            .collect()
    }

    fn observe(pose: &Pose, world: &[([f64; 3], Descriptor)], k: &Intrinsics) -> Vec<QueryPoint> {
        world
            .iter()
            .filter_map(|(w, d)| {
                let b = world_to_body(pose, *w);
                let (u, v) = k.project(b[0], b[1], b[2] - crate::solve::EYE_HEIGHT)?;
                let back = camera_to_body(k.back_project(u, v, b[0]));
                ((0.0..k.width as f64).contains(&u) && (0.0..k.height as f64).contains(&v)).then_some(QueryPoint {
                    body: back,
                    pixel: [u, v],
                    sigma_px: 1.0,
                    desc: *d,
                })
            })
            .collect()
    }

    #[test]
    fn finds_the_pose_of_a_frame_seen_from_elsewhere() {
        let k = Intrinsics::vizdoom(320, 240);
        let mut db = KeyFrameDb::new(RelocConfig::default());
        // Two places; the keyframes were taken at the origin of each.
        let (a, b) = (scene(1), scene(2));
        let origin = Pose::default();
        let to_body = |s: &[([f64; 3], Descriptor)]| -> Vec<([f64; 3], Descriptor)> {
            s.iter().map(|(w, d)| (world_to_body(&origin, *w), *d)).collect()
        };
        assert!(db.offer(&origin, 0, &to_body(&a)));
        // The same spot again is not stored twice.
        assert!(!db.offer(&origin, 1, &to_body(&a)));
        let far = Pose { x: 5000.0, ..origin };
        let b_far: Vec<([f64; 3], Descriptor)> = b.iter().map(|(w, d)| ([w[0] + 5000.0, w[1], w[2]], *d)).collect();
        assert!(db.offer(&far, 7, &b_far.iter().map(|(w, d)| (world_to_body(&far, *w), *d)).collect::<Vec<_>>()));
        assert_eq!(db.len(), 2);
        // A frame in place B, displaced and turned.
        let truth = Pose { x: 5030.0, y: -20.0, z: 0.0, yaw: 0.15 };
        let q = observe(&truth, &b_far, &k);
        let mut rng = Rng::new(3);
        let r = db.query(&k, &NoiseModel::default(), crate::solve::CHI2_3DOF, &q, &mut rng).expect("relocalised");
        assert_eq!((r.keyframe, r.node), (1, 7));
        assert_eq!(r.keyframe_pose, far);
        // Loop detection may rule place B out by its node: then nothing
        // else matches.
        let chi2 = crate::solve::CHI2_3DOF;
        assert!(db.query_where(&k, &NoiseModel::default(), chi2, &q, &mut rng, 30, None, |n| n != 7).is_none());
        assert!((r.pose.x - truth.x).hypot(r.pose.y - truth.y) < 1.0, "{r:?}");
        assert!(wrap_angle(r.pose.yaw - truth.yaw).abs() < 0.01, "{r:?}");
        // A frame of a place never mapped is not relocalised.
        let unseen =
            observe(&truth, &scene(3).iter().map(|(w, d)| ([w[0] + 5000.0, w[1], w[2]], *d)).collect::<Vec<_>>(), &k);
        assert!(db.query(&k, &NoiseModel::default(), crate::solve::CHI2_3DOF, &unseen, &mut rng).is_none());
    }

    #[test]
    fn moving_a_node_moves_its_keyframe_and_points_rigidly() {
        let k = Intrinsics::vizdoom(320, 240);
        let mut db = KeyFrameDb::new(RelocConfig::default());
        let a = scene(1);
        let origin = Pose::default();
        let body: Vec<([f64; 3], Descriptor)> = a.iter().map(|(w, d)| (world_to_body(&origin, *w), *d)).collect();
        assert!(db.offer(&origin, 0, &body));
        // The node turns 90° about the origin and shifts 100 along x.
        let after = Pose { x: 100.0, y: 0.0, z: 0.0, yaw: std::f64::consts::FRAC_PI_2 };
        db.move_nodes(&[origin], &[after]);
        // A frame at the old origin now relocalises at the moved one.
        let moved: Vec<([f64; 3], Descriptor)> = a.iter().map(|(w, d)| (body_to_world(&after, *w), *d)).collect();
        let q = observe(&after, &moved, &k);
        let mut rng = Rng::new(4);
        let r = db.query(&k, &NoiseModel::default(), crate::solve::CHI2_3DOF, &q, &mut rng).expect("relocalised");
        assert!((r.pose.x - 100.0).abs() < 1.0 && r.pose.y.abs() < 1.0, "{r:?}");
        assert!(wrap_angle(r.pose.yaw - after.yaw).abs() < 0.01, "{r:?}");
        assert_eq!(r.keyframe_pose, after);
    }
}
