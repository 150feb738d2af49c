//! Loop detection by the walls: the recent scans, put together as a small
//! local map, matched against the walls an earlier visit to the place saw.
//!
//! The features' loop queries ([`crate::loop_closing`]) need a stored
//! keyframe that saw the same texture from nearly the same spot; on
//! deathmatch seed 1 only 12 of 327 queries found 25 inliers, and Doom's
//! repeated textures made some of those wrong (one keyframe matched five
//! times, always 68 units off). A revisited room's walls are there whatever
//! the view, and the horizon-row scans ([`crate::scan`]) hold them for
//! every frame. So the scans of the last stretch of path (a few hundred
//! units, consistent with each other) are matched against the scans of an
//! earlier visit: the frames within [`WallLoopConfig::visit_path`] of a
//! keyframe at least [`WallLoopConfig::min_path`] back along the path, put
//! in that keyframe's frame. The search is exhaustive over position and
//! yaw around the tracked pose (Olson's correlative scan matching, as
//! Cartographer uses for its loop closures), then refined by the scan
//! matcher's point-to-line Gauss-Newton. The loop edge joins the visit's
//! keyframe and the current one with the relative pose found in the
//! visit's own frame, so it holds whatever the drift between the visits
//! (a first version matched against the wall map of every old scan and
//! joined the nearest old keyframe, mixing visits of different drift: on
//! seeds 1-20 it raised the mean ATE from 61 to 81). A corridor matches
//! all along its length and a look-alike room may match too: a match must
//! score well above every other peak of the search, cover most of the
//! query, and the next detection must agree with it.
//!
//! Design decision: the search is brute force over a dense grid (one byte
//! per 4-unit cell, built for each visit from its hash cells) instead of
//! branch and bound: ±64 units and ±3° by 4 units and 1° is 7,623 poses of
//! a few hundred points, a few million byte reads. The point-to-line
//! refinement of the best pose costs more than the search (a try, up to
//! three visits, took 13-15 ms median on a slow machine:
//! `results/slam-wall-loops-timing.json`); a try runs on a thread of its
//! own ([`WallLoopTry`], `TrackerConfig::loop_thread`), so the tracking
//! does not wait for it.

use serde::{Deserialize, Serialize};
use slamdoom_core::Pose;
use slamdoom_core::pose::wrap_angle;

use crate::loop_closing::{compose, relative};
use crate::scan::{ScanConfig, ScanMap, to_world};

/// Settings of loop detection by the walls.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WallLoopConfig {
    /// A keyframe is tried at most once per this many frames.
    pub every_frames: u32,
    /// The query: the scans of the frames within this path length (map
    /// units) of the current one...
    pub window_path: f64,
    /// ... at most this many of them (the latest).
    pub window_scans: usize,
    /// Earlier visits are the nodes at least this far back along the path
    /// (map units) ...
    pub min_path: f64,
    /// ... within this distance of the tracked pose (map units), the
    /// nearest first, ...
    pub candidate_radius: f64,
    /// ... at most this many, each with the scans of the frames within
    /// this path length of it (map units; two visits lie at least twice
    /// as far apart along the path).
    pub visit_path: f64,
    /// Visits searched per try.
    pub max_visits: usize,
    /// Position search half-width around the tracked pose, map units.
    pub search: f64,
    /// Yaw search half-width, degrees, ...
    pub search_yaw_deg: f64,
    /// ... in steps of this many degrees.
    pub yaw_step_deg: f64,
    /// Query points (4-unit cells of the window's walls) needed to try.
    pub min_points: usize,
    /// Fraction of the query points that must lie on the old walls after
    /// the refinement.
    pub min_overlap: f64,
    /// The best peak's score must exceed every other peak's (at least
    /// `peak_separation` units away) by this factor.
    pub min_peak_ratio: f64,
    /// Distance between two peaks that count as different, map units.
    pub peak_separation: f64,
    /// Two detections in a row (at most `confirm_within` tries apart) must
    /// agree on the correction within this distance (map units) ...
    pub confirm_distance: f64,
    /// ... and this yaw, degrees.
    pub confirm_yaw_deg: f64,
    /// Tries a first detection waits for its confirmation.
    pub confirm_within: u32,
    /// Corrections smaller than this (map units) add no edge.
    pub min_correction: f64,
    /// Weight of a wall loop edge relative to an odometry edge.
    pub weight: f64,
}

impl Default for WallLoopConfig {
    fn default() -> Self {
        Self {
            every_frames: 10,
            window_path: 300.0,
            window_scans: 40,
            min_path: 800.0,
            candidate_radius: 200.0,
            visit_path: 300.0,
            max_visits: 3,
            search: 64.0,
            search_yaw_deg: 3.0,
            yaw_step_deg: 1.0,
            min_points: 120,
            min_overlap: 0.6,
            min_peak_ratio: 1.25,
            peak_separation: 16.0,
            confirm_distance: 8.0,
            confirm_yaw_deg: 1.5,
            confirm_within: 3,
            min_correction: 2.0,
            weight: 1.0,
        }
    }
}

/// What [`search`] found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallMatch {
    /// The pose that puts the query on the old walls (z kept).
    pub pose: Pose,
    /// Fraction of the query points on the old walls at that pose.
    pub overlap: f64,
    /// The best peak's score over the best other peak's (infinite when
    /// there is none).
    pub peak_ratio: f64,
    /// Query points.
    pub points: usize,
}

/// The query points: world wall points (the recent scans at their poses)
/// merged per map cell and expressed in the body frame at `here`.
pub fn query_points(world: impl IntoIterator<Item = [f64; 2]>, here: &Pose, cell: f64) -> Vec<[f64; 2]> {
    let mut cells: rustc_hash::FxHashMap<(i32, i32), ([f64; 2], u32)> = rustc_hash::FxHashMap::default();
    for p in world {
        let e = cells.entry(((p[0] / cell).floor() as i32, (p[1] / cell).floor() as i32)).or_insert(([0.0; 2], 0));
        e.0[0] += p[0];
        e.0[1] += p[1];
        e.1 += 1;
    }
    let mut keys: Vec<(i32, i32)> = cells.keys().copied().collect();
    // Hash order is random per process: sort, so runs repeat exactly.
    keys.sort_unstable();
    keys.iter()
        .map(|k| {
            let (s, n) = cells[k];
            let (f, l) = here.to_local(s[0] / n as f64, s[1] / n as f64);
            [f, l]
        })
        .collect()
}

/// Searches positions within `cfg.search` and yaws within
/// `cfg.search_yaw_deg` of `here` for the one that lays `points` (body
/// frame at `here`) on the walls of `map`, then refines it; `None` when
/// too few points, the match is not unique or does not cover enough of
/// the query.
pub fn search(map: &ScanMap, points: &[[f64; 2]], here: &Pose, cfg: &WallLoopConfig) -> Option<WallMatch> {
    if points.len() < cfg.min_points || map.is_empty() {
        return None;
    }
    let cell = map.cell();
    let n = (cfg.search / cell).ceil() as i64;
    let side = (2 * n + 1) as usize;
    let ny = (cfg.search_yaw_deg / cfg.yaw_step_deg).round() as i64;
    let yaws: Vec<f64> = (-ny..=ny).map(|k| here.yaw + (k as f64 * cfg.yaw_step_deg).to_radians()).collect();
    // Bounding box of the query at every yaw, widened by the search.
    let key = |v: f64| (v / cell).floor() as i64;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for &yaw in &yaws {
        let at = Pose { yaw, ..*here };
        for &p in points {
            let q = to_world(&at, p);
            for a in 0..2 {
                lo[a] = lo[a].min(q[a]);
                hi[a] = hi[a].max(q[a]);
            }
        }
    }
    let (x0, y0) = (key(lo[0]) - n - 2, key(lo[1]) - n - 2);
    let (x1, y1) = (key(hi[0]) + n + 2, key(hi[1]) + n + 2);
    let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    // 2 on a wall cell, 1 next to one.
    let mut grid = vec![0u8; w * h];
    for (cx, cy) in map.cells() {
        let (gx, gy) = (cx as i64 - x0, cy as i64 - y0);
        if gx < 1 || gy < 1 || gx >= w as i64 - 1 || gy >= h as i64 - 1 {
            continue;
        }
        for dy in -1..=1 {
            for dx in -1..=1 {
                let i = (gy + dy) as usize * w + (gx + dx) as usize;
                grid[i] = grid[i].max(if dx == 0 && dy == 0 { 2 } else { 1 });
            }
        }
    }
    // Scores of every (yaw, dy, dx).
    let mut scores = vec![0u32; yaws.len() * side * side];
    for (yi, &yaw) in yaws.iter().enumerate() {
        let at = Pose { yaw, ..*here };
        let s = &mut scores[yi * side * side..(yi + 1) * side * side];
        for &p in points {
            let q = to_world(&at, p);
            let (gx, gy) = ((key(q[0]) - x0 - n) as usize, (key(q[1]) - y0 - n) as usize);
            for dy in 0..side {
                let row = &grid[(gy + dy) * w + gx..(gy + dy) * w + gx + side];
                for (sc, &g) in s[dy * side..(dy + 1) * side].iter_mut().zip(row) {
                    *sc += g as u32;
                }
            }
        }
    }
    let unpack = |i: usize| {
        let (yi, r) = (i / (side * side), i % (side * side));
        let (dy, dx) = ((r / side) as i64 - n, (r % side) as i64 - n);
        (yi, dx as f64 * cell, dy as f64 * cell)
    };
    let (best_i, &best) = scores.iter().enumerate().max_by_key(|&(i, &s)| (s, std::cmp::Reverse(i)))?;
    if best == 0 {
        return None;
    }
    let (byi, bdx, bdy) = unpack(best_i);
    let second = scores
        .iter()
        .enumerate()
        .filter(|&(i, _)| {
            let (_, dx, dy) = unpack(i);
            (dx - bdx).hypot(dy - bdy) > cfg.peak_separation
        })
        .map(|(_, &s)| s)
        .max()
        .unwrap_or(0);
    let peak_ratio = if second == 0 { f64::INFINITY } else { best as f64 / second as f64 };
    if peak_ratio < cfg.min_peak_ratio {
        return None;
    }
    // The search's pose rotates the query about `here`; refine it with the
    // scan matcher, whose points are in the body frame at its start.
    let start = Pose { x: here.x + bdx, y: here.y + bdy, yaw: yaws[byi], ..*here };
    let al = map.align(points, &start, (cell, cfg.yaw_step_deg));
    let overlap = al.matches as f64 / points.len() as f64;
    if overlap < cfg.min_overlap || (al.pose.x - start.x).hypot(al.pose.y - start.y) > 2.0 * cell {
        return None;
    }
    Some(WallMatch {
        pose: Pose { yaw: wrap_angle(al.pose.yaw), ..al.pose },
        overlap,
        peak_ratio,
        points: points.len(),
    })
}

/// An earlier visit as a try reads it: its node, the node's pose, and
/// the scans of its stretch of path, each at its pose in the node's frame.
#[derive(Clone, Debug)]
pub struct Visit {
    /// The visit's pose-graph node.
    pub node: usize,
    /// The node's pose when the try was made.
    pub pose: Pose,
    /// The scans (body-frame points) and their poses relative to the node.
    pub scans: Vec<(Pose, Vec<[f64; 2]>)>,
}

/// A wall-loop try with everything it reads, so that it can run on a
/// thread of its own while the tracker goes on
/// (`TrackerConfig::loop_thread`).
#[derive(Clone, Debug)]
pub struct WallLoopTry {
    /// The settings.
    pub cfg: WallLoopConfig,
    /// The scan matcher's settings (the visits' maps are built with them).
    pub scan: ScanConfig,
    /// The recent scans' wall points in the world.
    pub recent: Vec<[f64; 2]>,
    /// The tracked pose of the current frame.
    pub here: Pose,
    /// The earlier visits, nearest first.
    pub visits: Vec<Visit>,
}

/// The best match of a [`WallLoopTry`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallLoopFound {
    /// The visit's node.
    pub node: usize,
    /// The node's pose when the try was made.
    pub node_pose: Pose,
    /// The current frame's pose the match puts it at, in the world as the
    /// node's pose places it.
    pub world: Pose,
    /// The match, in the node's frame.
    pub found: WallMatch,
}

impl WallLoopTry {
    /// Builds each visit's wall map in its node's frame and searches it;
    /// the match covering most of the query wins.
    pub fn run(&self) -> Option<WallLoopFound> {
        let q = query_points(self.recent.iter().copied(), &self.here, self.scan.cell);
        let mut best: Option<WallLoopFound> = None;
        for v in &self.visits {
            let mut map = ScanMap::new(self.scan);
            for (rel, scan) in &v.scans {
                map.insert(scan, rel);
            }
            let here_v = relative(&v.pose, &self.here);
            if let Some(m) = search(&map, &q, &here_v, &self.cfg)
                && best.as_ref().is_none_or(|b| m.overlap > b.found.overlap)
            {
                best =
                    Some(WallLoopFound { node: v.node, node_pose: v.pose, world: compose(&v.pose, &m.pose), found: m });
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Wall points of an irregular room: an outer rectangle with a notch and
    /// a pillar, every 2 units.
    fn room() -> Vec<[f64; 2]> {
        let mut pts = Vec::new();
        let mut seg = |a: [f64; 2], b: [f64; 2]| {
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            let k = (len / 2.0).ceil() as usize;
            for i in 0..=k {
                let t = i as f64 / k as f64;
                pts.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
            }
        };
        let outline = [[0.0, 0.0], [400.0, 0.0], [400.0, 150.0], [330.0, 150.0], [330.0, 250.0], [0.0, 250.0]];
        for i in 0..outline.len() {
            seg(outline[i], outline[(i + 1) % outline.len()]);
        }
        for (a, b) in
            [([120.0, 90.0], [170.0, 90.0]), ([170.0, 90.0], [170.0, 140.0]), ([170.0, 140.0], [120.0, 140.0])]
        {
            seg(a, b);
        }
        pts
    }

    fn map_of(pts: &[[f64; 2]]) -> ScanMap {
        let mut m = ScanMap::new(ScanConfig::default());
        m.insert(pts, &Pose::default());
        m
    }

    #[test]
    fn finds_a_known_offset_and_turn() {
        let map = map_of(&room());
        // The player really stands at `truth`; the tracker believes `here`,
        // 37 units and 2° off.
        let truth = Pose { x: 250.0, y: 120.0, z: 0.0, yaw: 0.3 };
        let here = Pose { x: 250.0 + 30.0, y: 120.0 - 21.6, z: 0.0, yaw: 0.3 + 2f64.to_radians() };
        // The walls seen from the truth, in its body frame, are what the
        // tracker reads as its own body frame at `here`.
        let body: Vec<[f64; 2]> = room()
            .iter()
            .map(|p| {
                let (f, l) = truth.to_local(p[0], p[1]);
                [f, l]
            })
            .collect();
        let world_believed = body.iter().map(|&b| to_world(&here, b));
        let q = query_points(world_believed, &here, 4.0);
        let m = search(&map, &q, &here, &WallLoopConfig::default()).expect("a match");
        assert!((m.pose.x - truth.x).hypot(m.pose.y - truth.y) < 1.5, "{m:?}");
        assert!(wrap_angle(m.pose.yaw - truth.yaw).abs() < 0.3f64.to_radians(), "{m:?}");
        assert!(m.overlap > 0.9 && m.peak_ratio > 1.25, "{m:?}");
    }

    #[test]
    fn a_corridor_is_ambiguous_along_its_length() {
        // Two long parallel walls: any shift along them fits as well.
        let pts: Vec<[f64; 2]> = (0..=500).flat_map(|i| [[i as f64 * 2.0, 0.0], [i as f64 * 2.0, 64.0]]).collect();
        let map = map_of(&pts);
        let here = Pose { x: 500.0, y: 32.0, z: 0.0, yaw: 0.0 };
        // The middle 300 units of the corridor, seen shifted by 20 along it.
        let world = pts.iter().filter(|p| (p[0] - 500.0).abs() < 150.0).map(|p| [p[0] + 20.0, p[1]]);
        let q = query_points(world, &here, 4.0);
        assert!(search(&map, &q, &here, &WallLoopConfig::default()).is_none());
    }

    #[test]
    fn walls_not_in_the_map_do_not_match() {
        let map = map_of(&room());
        let here = Pose { x: 250.0, y: 120.0, z: 0.0, yaw: 0.0 };
        // The same room turned 45° about the tracked pose: far outside the
        // yaw search, so only stray crossings touch the walls.
        let turned = Pose { yaw: std::f64::consts::FRAC_PI_4, ..here };
        let world: Vec<[f64; 2]> = room()
            .iter()
            .map(|p| {
                let (f, l) = here.to_local(p[0], p[1]);
                to_world(&turned, [f, l])
            })
            .collect();
        let q = query_points(world, &here, 4.0);
        assert!(search(&map, &q, &here, &WallLoopConfig::default()).is_none());
    }

    #[test]
    fn query_points_merge_per_cell_in_the_body_frame() {
        let here = Pose { x: 10.0, y: 0.0, z: 0.0, yaw: std::f64::consts::FRAC_PI_2 };
        // Two points in one cell, one in another.
        let q = query_points([[10.5, 20.5], [11.5, 21.5], [30.0, 20.0]], &here, 4.0);
        assert_eq!(q.len(), 2);
        // (11, 21) in the world is 21 ahead and 1 to the right (-1 left).
        assert!(q.iter().any(|p| (p[0] - 21.0).abs() < 1e-9 && (p[1] + 1.0).abs() < 1e-9), "{q:?}");
        assert!(q.iter().any(|p| (p[0] - 20.0).abs() < 1e-9 && (p[1] + 20.0).abs() < 1e-9), "{q:?}");
    }
}
