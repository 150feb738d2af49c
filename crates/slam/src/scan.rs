//! 2-D scan matching against a map of the walls seen so far: a Doom prior
//! beyond ORB-SLAM2.
//!
//! Doom's walls are vertical and its camera never pitches or rolls, so the
//! depth buffer's horizon rows are a laser scan at eye height: one range per
//! image column, on every frame, whatever the texture. Features need texture
//! and depth under them (a frame facing a bare or far wall gives ORB too few
//! points), but a scan needs only walls in range. Each frame's scan is
//! aligned to a grid map built from the scans of earlier frames (Hector
//! SLAM's scan-to-map idea, with point-to-line residuals as in
//! Censi's PL-ICP), starting from the feature tracker's pose or, when that
//! failed, its prediction; a soft prior towards that start keeps
//! degenerate scans (a straight corridor constrains no motion along it)
//! from sliding. Aligning to the map, not to the previous scan, is what keeps
//! the error from growing while the player stays in mapped space.
//!
//! Range quantisation: the buffer gives walls in steps of ~7.14 units (240
//! rows). Every map cell holds the mean of all points that fell in it, from
//! many distances and angles, so the map averages the steps out; one scan's
//! steps are independent from wall to wall and mostly average out in the
//! least squares.

use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};

use slamdoom_core::pose::wrap_angle;
use slamdoom_core::{Intrinsics, Pose};

use crate::depth::{DepthModel, SATURATED};
use crate::track::Frame;

/// Scan-matching settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanConfig {
    /// Rows above and below the horizon row read for each column.
    pub half_band: usize,
    /// Columns between two scan points.
    pub column_step: usize,
    /// Map cell side, map units.
    pub cell: f64,
    /// Association radius around a scan point, in cells.
    pub search_cells: i32,
    /// Half side, in cells, of the neighbourhood whose cell means give a
    /// wall's direction.
    pub normal_cells: i32,
    /// A neighbourhood is a line when its smaller covariance eigenvalue is
    /// under this fraction of the larger.
    pub line_ratio: f64,
    /// Gauss-Newton iterations.
    pub iterations: usize,
    /// Standard deviation of a point-to-line residual, map units.
    pub sigma: f64,
    /// Residuals over this many sigmas are outliers.
    pub outlier_sigmas: f64,
    /// Matched points needed to accept an alignment. Default 30: most
    /// frames the tracker lost had scans of 25-38 points, all matched.
    /// With [`ScanConfig::min_support`] keeping the scans of one wall from
    /// sliding along it, 30 instead of 40 over deathmatch seeds 1-60 (2,000
    /// steps) raised the tracked fraction 0.968 → 0.981 and cut the
    /// re-initialisations 1,024 → 397, runs within 8 units 44 → 47, mean /
    /// median ATE 7.44 / 5.77 → 7.39 / 5.82, better in 16 runs, worse in 11
    /// (`results/slam-scan-min-matches-30-seeds1-60.json`); 24 before
    /// `min_support` had doubled the mean ATE.
    pub min_matches: usize,
    /// Fraction of the scan that must match.
    pub min_match_fraction: f64,
    /// Also refine the poses the feature tracker solved (otherwise the scan
    /// places only the frames the features could not).
    pub refine_tracked: bool,
    /// With `refine_tracked`: the fraction of the way from the feature
    /// position to the scan's that is taken (1: the scan's pose replaces
    /// the features'; small: a complementary filter, the features' precise
    /// steps with the map's slow correction of their drift).
    pub tracked_gain: f64,
    /// Manhattan-world yaw prior: when the walls a scan sees run along two
    /// perpendicular directions, their direction in the world must be the
    /// level's (`manhattan_frame_deg`, mod 90°); the yaw is pulled towards
    /// it. For levels whose walls are mostly axis-aligned, as Doom's
    /// deathmatch map entirely is.
    pub manhattan: bool,
    /// The level's Manhattan direction in the world (degrees, mod 90) when
    /// it is known; `None`: the direction the first frame that shows one
    /// clearly measures, at that frame's pose, whose yaw error it then
    /// keeps for the whole run. Default `Some(0.0)`, the map's axes: Doom
    /// levels are drawn on the editor's grid, and on deathmatch 99.8% of
    /// the wall length lies within 0.1° of an axis (engine test
    /// `deathmatch_walls_lie_on_the_axes`), while the first clear frame's
    /// direction was 0.02-0.97° off on seeds 1-5, 14, 20 and 33, most of it
    /// the pose's yaw error at that frame.
    #[serde(with = "crate::optional")]
    pub manhattan_frame_deg: Option<f64>,
    /// Fraction of the Manhattan yaw error corrected per frame.
    pub manhattan_gain: f64,
    /// Larger errors (degrees) are taken as a non-Manhattan view and ignored
    /// (but see `manhattan_streak`).
    pub manhattan_max_deg: f64,
    /// A larger error that this many scans in a row show alike (within
    /// `manhattan_streak_tol_deg`) is the yaw's, not the walls': the yaw is
    /// set right at once and the local map, built at the wrong yaw, turns
    /// with it about the current position. 0: off (a yaw more than
    /// `manhattan_max_deg` off stays off). Default 8: on deathmatch seeds
    /// 1-40 it fired in 7 runs and lowered the ATE in 6 (seed 4: 166 → 72,
    /// seed 33: 169 → 35; seed 6: 439 → 466), mean 76.7 → 71.1
    /// (`results/slam-manhattan-streak-seeds1-40.json`); runs where the
    /// yaw never went more than 10° off are unchanged.
    pub manhattan_streak: u32,
    /// How closely the errors of such a streak must agree, degrees.
    pub manhattan_streak_tol_deg: f64,
    /// Least agreement of the wall directions with one Manhattan frame
    /// (1: every wall on it).
    pub manhattan_min_strength: f64,
    /// Least length of fitted walls in the scan, map units.
    pub manhattan_min_length: f64,
    /// A frame neither the features nor the scan from the prediction could
    /// place is aligned again from the last frame's position (a velocity
    /// gone wrong walks the prediction through walls). Default off: it
    /// mends the runaway it targets (engine test: a player sliding along
    /// the wall it walked into ends 499.9 units off without, 1.9 with) and
    /// over deathmatch seeds 1-60 the mean ATE went 57.8 → 56.2 and the
    /// median 24.8 → 26.2, better in 10 runs and worse in 11 (seed 1:
    /// 16.5 → 34.2; seed 24: 86.8 → 18.9;
    /// `results/slam-scan-retry-seeds1-60.json`): no gain.
    pub retry_from_last: bool,
    /// Prior towards the start pose when the feature tracker solved it:
    /// position and yaw standard deviations (units, degrees).
    pub tracked_prior: (f64, f64),
    /// The same when the start is only a prediction.
    pub predicted_prior: (f64, f64),
    /// An alignment that turns the pose more than this from the start
    /// (degrees) is not accepted. The start's yaw comes from the turn
    /// keys' exact model (14.06 degrees a step) and rarely errs by more
    /// than a few degrees, while a scan matched to the wrong walls can
    /// turn it much further against its prior, with a hundred points
    /// outweighing it (deathmatch seed 24, step 967-968: 17 then 46
    /// degrees off, which the Manhattan prior cannot see at 45). Default
    /// 10; on top of [`crate::track::AliasCheck::free_path`] over
    /// deathmatch seeds 1-60 it changed 5 runs by over half a unit (seed 51
    /// 75.7 → 17.3, seed 4 88.4 → 14.8, seed 27 57.4 → 61.9), mean ATE 28.7 →
    /// 26.5, yaw RMSE 1.52° → 0.92°
    /// (`results/slam-free-path-turn-gate-seeds1-60.json`).
    #[serde(with = "crate::optional")]
    pub max_turn_deg: Option<f64>,
    /// An alignment that moves the position more than this from the start
    /// (map units) is not accepted. Default `None` (off). Per step it is
    /// right: on verbose runs of deathmatch seeds 7, 11, 21 and 28, where a
    /// scan's step and the colliding physics' differed by over 8 units the
    /// physics was the nearer to the engine in 55 of 67 frames, and with
    /// the gate at 8 over seeds 1-32 the RPE went 2.395 → 2.056 and the
    /// bad steps 923 → 515. But the mean / median ATE went 25.8 / 13.6 →
    /// 29.2 / 20.3, better in 6 runs and worse in 23, tracked 0.969 →
    /// 0.948 (`results/slam-scan-max-shift-seeds1-32.json`): the scan's
    /// large steps are the wall map taking out drift.
    #[serde(with = "crate::optional")]
    pub max_shift: Option<f64>,
    /// An alignment moves the position from the start only along the
    /// directions its matches pin as firmly as this many points on a wall
    /// square to them would ([`Alignment::support`]'s eigenvalues); along a
    /// weaker one the start's position is kept. A scan of one long wall
    /// fixes the distance to it, not the place along it, and a wrong
    /// association can slide it there far past what the player moved
    /// (deathmatch seed 27, step 1568: eigenvalues 41.0 and 0.0, a 38-unit
    /// slide while the player stood still; engine test
    /// `a_scan_does_not_slide_the_pose_along_the_one_wall_it_sees`).
    /// `None`: off. Default 1 (less than one point's worth: only what no
    /// match pins at all): over deathmatch seeds 1-60 (2,000 steps) mean /
    /// median ATE 8.2 / 5.8 → 7.4 / 5.8, runs within 8 41 → 44, bad steps
    /// 723 → 440, tracked 0.966 → 0.968, better in 12 runs, worse in 2
    /// (`results/slam-scan-min-support-seeds1-60.json`). At 8 it also
    /// kept the prediction where the scan's weak (3-5 point) corrections
    /// were right, against a physics that ran a blocked player on: mean
    /// 9.7 → 13.7 on seeds 1-24 (`slam-loop-visit-check-seeds1-60.json`).
    #[serde(with = "crate::optional")]
    pub min_support: Option<f64>,
}

impl Default for ScanConfig {
    fn default() -> Self {
        Self {
            half_band: 3,
            column_step: 2,
            cell: 4.0,
            search_cells: 3,
            normal_cells: 3,
            line_ratio: 0.5,
            iterations: 12,
            sigma: 3.0,
            outlier_sigmas: 3.0,
            min_matches: 30,
            min_match_fraction: 0.4,
            refine_tracked: false,
            tracked_gain: 1.0,
            manhattan: true,
            manhattan_frame_deg: Some(0.0),
            manhattan_gain: 0.3,
            manhattan_max_deg: 10.0,
            manhattan_streak: 8,
            manhattan_streak_tol_deg: 3.0,
            manhattan_min_strength: 0.8,
            manhattan_min_length: 100.0,
            retry_from_last: false,
            tracked_prior: (8.0, 2.0),
            predicted_prior: (40.0, 4.0),
            max_turn_deg: Some(10.0),
            max_shift: None,
            min_support: Some(1.0),
        }
    }
}

/// The scan of one frame: wall points in the body frame (forward, left).
///
/// A column gives a point when at least half of its band's pixels are
/// background (labels 0: no object, floor or weapon), unsaturated, and
/// agree within one depth byte; the point takes the median byte.
pub fn extract(frame: &Frame<'_>, k: &Intrinsics, depth: &DepthModel, cfg: &ScanConfig) -> Vec<[f64; 2]> {
    let (w, h) = (frame.width, frame.height);
    if h < 2 * cfg.half_band + 1 {
        return Vec::new();
    }
    let cy = (k.cy.round().max(0.0) as usize).clamp(cfg.half_band, h - cfg.half_band - 1);
    let mut out = Vec::with_capacity(w / cfg.column_step.max(1) + 1);
    let mut band = Vec::with_capacity(2 * cfg.half_band + 1);
    for u in (0..w).step_by(cfg.column_step.max(1)) {
        band.clear();
        for v in cy - cfg.half_band..=cy + cfg.half_band {
            let i = v * w + u;
            let d = frame.depth[i];
            if d == 0 || d >= SATURATED || frame.labels.is_some_and(|l| l[i] != 0) {
                continue;
            }
            band.push(d);
        }
        if 2 * band.len() < 2 * cfg.half_band + 1 {
            continue;
        }
        band.sort_unstable();
        if band[band.len() - 1] - band[0] > 1 {
            continue;
        }
        let z = depth.wall(band[band.len() / 2]);
        out.push([z, (k.cx - u as f64) * z / k.fx]);
    }
    out
}

/// The dominant wall direction of a scan, modulo 90°.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallDirection {
    /// Direction in the body frame, radians in [-45°, 45°).
    pub angle: f64,
    /// Length-weighted agreement of the walls with it, 0..1 (the mean
    /// resultant length of 4θ).
    pub strength: f64,
    /// Total length of the fitted walls, map units.
    pub length: f64,
}

/// Fits straight walls to a scan (runs of neighbouring points split where
/// they bend: Douglas-Peucker with a tolerance above the range
/// quantisation) and returns their length-weighted dominant direction
/// modulo 90° (the 4θ mean). Walls shorter than 30 units or with fewer
/// than 6 points are left out: over short spans the range steps bias the
/// direction towards the view's perpendicular.
pub fn wall_direction(scan: &[[f64; 2]]) -> Option<WallDirection> {
    let mut runs: Vec<&[[f64; 2]]> = Vec::new();
    let mut start = 0;
    for i in 1..=scan.len() {
        let split = i == scan.len() || {
            let (a, b) = (scan[i - 1], scan[i]);
            (a[0] - b[0]).hypot(a[1] - b[1]) > 0.05 * a[0].max(b[0]) + 10.0
        };
        if split {
            runs.push(&scan[start..i]);
            start = i;
        }
    }
    let mut segs: Vec<&[[f64; 2]]> = Vec::new();
    for r in runs {
        split_run(r, 6.0, &mut segs);
    }
    let (mut c, mut s, mut wsum) = (0.0, 0.0, 0.0);
    for seg in segs {
        let (a, b) = (seg[0], seg[seg.len() - 1]);
        let len = (a[0] - b[0]).hypot(a[1] - b[1]);
        if seg.len() < 6 || len < 30.0 {
            continue;
        }
        let th = principal_angle(seg);
        c += len * (4.0 * th).cos();
        s += len * (4.0 * th).sin();
        wsum += len;
    }
    if wsum <= 0.0 {
        return None;
    }
    Some(WallDirection { angle: s.atan2(c) / 4.0, strength: c.hypot(s) / wsum, length: wsum })
}

/// Douglas-Peucker: splits `run` at its farthest point from the chord
/// while that is over `tol`.
fn split_run<'a>(run: &'a [[f64; 2]], tol: f64, out: &mut Vec<&'a [[f64; 2]]>) {
    if run.len() < 3 {
        out.push(run);
        return;
    }
    let (a, b) = (run[0], run[run.len() - 1]);
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let n = dx.hypot(dy).max(1e-9);
    let (mut worst, mut at) = (0.0, 0);
    for (i, p) in run.iter().enumerate() {
        let d = ((p[0] - a[0]) * dy - (p[1] - a[1]) * dx).abs() / n;
        if d > worst {
            (worst, at) = (d, i);
        }
    }
    if worst > tol && at > 0 && at + 1 < run.len() {
        split_run(&run[..=at], tol, out);
        split_run(&run[at..], tol, out);
    } else {
        out.push(run);
    }
}

/// Direction of the principal axis of a point set, radians.
fn principal_angle(pts: &[[f64; 2]]) -> f64 {
    let n = pts.len() as f64;
    let (mx, my) = (pts.iter().map(|p| p[0]).sum::<f64>() / n, pts.iter().map(|p| p[1]).sum::<f64>() / n);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in pts {
        let (x, y) = (p[0] - mx, p[1] - my);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    0.5 * (2.0 * sxy).atan2(sxx - syy)
}

/// `a` wrapped into [-45°, 45°).
pub fn wrap_quarter(a: f64) -> f64 {
    let q = std::f64::consts::FRAC_PI_2;
    a - q * (a / q).round()
}

/// What [`ScanMap::align`] found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    /// The aligned pose (z kept from the start pose).
    pub pose: Pose,
    /// Scan points matched to the map within the outlier gate.
    pub matches: usize,
    /// Points in the scan.
    pub points: usize,
    /// RMS of the matched residuals, map units.
    pub rms: f64,
    /// Whether the alignment passed [`ScanConfig::min_matches`] and
    /// [`ScanConfig::min_match_fraction`].
    pub accepted: bool,
    /// How the matched points pin the position: the sum over matches of
    /// `j jᵀ` for the translation rows (a point-to-line row adds the
    /// wall normal's outer product, a point-to-point match the identity),
    /// as (xx, xy, yy). A scan of one long wall pins the position across
    /// it and not along it.
    pub support: [f64; 3],
}

#[derive(Clone, Copy, Debug, Default)]
struct Cell {
    sx: f64,
    sy: f64,
    n: u32,
}

impl Cell {
    fn mean(&self) -> [f64; 2] {
        [self.sx / self.n as f64, self.sy / self.n as f64]
    }
}

/// The wall map: a hash grid of cells, each the mean of the scan points
/// that fell in it.
#[derive(Clone, Debug, Default)]
pub struct ScanMap {
    cfg: ScanConfig,
    /// Hashed with rustc-hash's Fx hasher rather than the standard
    /// SipHash: the scan matcher and the wall-loop refinement make ~100
    /// lookups per scan point per iteration, and those lookups dominated a
    /// wall-loop try. No result depends on the iteration order.
    cells: FxHashMap<(i32, i32), Cell>,
}

impl ScanMap {
    /// An empty map.
    pub fn new(cfg: ScanConfig) -> Self {
        Self { cfg, cells: FxHashMap::default() }
    }

    /// Cells holding points.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether no scan was inserted yet.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Drops every cell.
    pub fn clear(&mut self) {
        self.cells.clear();
    }

    /// Cell side, map units.
    pub fn cell(&self) -> f64 {
        self.cfg.cell
    }

    /// The cells holding points, as (column, row) indices (a point `p` is
    /// in cell (⌊p.x / cell⌋, ⌊p.y / cell⌋)), in no particular order.
    pub fn cells(&self) -> impl Iterator<Item = (i32, i32)> + '_ {
        self.cells.keys().copied()
    }

    fn key(&self, p: [f64; 2]) -> (i32, i32) {
        ((p[0] / self.cfg.cell).floor() as i32, (p[1] / self.cfg.cell).floor() as i32)
    }

    /// The points of `scan` (body frame at `pose`) that fall in a wall
    /// cell or next to one.
    pub fn on_walls(&self, scan: &[[f64; 2]], pose: &Pose) -> usize {
        scan.iter()
            .filter(|&&b| {
                let (cx, cy) = self.key(to_world(pose, b));
                (-1..=1).any(|dy| (-1..=1).any(|dx| self.cells.contains_key(&(cx + dx, cy + dy))))
            })
            .count()
    }

    /// Cell means, for pictures and tests.
    pub fn points(&self) -> Vec<[f64; 2]> {
        self.cells.values().map(Cell::mean).collect()
    }

    /// Adds a scan seen from `pose`.
    pub fn insert(&mut self, scan: &[[f64; 2]], pose: &Pose) {
        for &b in scan {
            let p = to_world(pose, b);
            let c = self.cells.entry(self.key(p)).or_default();
            c.sx += p[0];
            c.sy += p[1];
            c.n += 1;
        }
    }

    /// The map point nearest to `p` within the search radius, and the unit
    /// normal of the wall there (PCA of the cell means around it), if the
    /// neighbourhood is line-like.
    fn nearest(&self, p: [f64; 2], radius_cells: i32) -> Option<([f64; 2], Option<[f64; 2]>)> {
        let (kx, ky) = self.key(p);
        let mut best: Option<((i32, i32), [f64; 2], f64)> = None;
        for dy in -radius_cells..=radius_cells {
            for dx in -radius_cells..=radius_cells {
                if let Some(c) = self.cells.get(&(kx + dx, ky + dy)) {
                    let m = c.mean();
                    let d2 = (m[0] - p[0]).powi(2) + (m[1] - p[1]).powi(2);
                    if best.is_none_or(|b| d2 < b.2) {
                        best = Some(((kx + dx, ky + dy), m, d2));
                    }
                }
            }
        }
        let (key, m, _) = best?;
        // Covariance of the means of the cells around the match.
        let (mut n, mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let nb = self.cfg.normal_cells;
        for dy in -nb..=nb {
            for dx in -nb..=nb {
                if let Some(c) = self.cells.get(&(key.0 + dx, key.1 + dy)) {
                    let q = c.mean();
                    n += 1.0;
                    sx += q[0];
                    sy += q[1];
                    sxx += q[0] * q[0];
                    sxy += q[0] * q[1];
                    syy += q[1] * q[1];
                }
            }
        }
        if n < 3.0 {
            return Some((m, None));
        }
        let (mx, my) = (sx / n, sy / n);
        let (a, b, c) = (sxx / n - mx * mx, sxy / n - mx * my, syy / n - my * my);
        // Eigenvalues of [[a, b], [b, c]]; the normal is the eigenvector of
        // the smaller one. A blob (two similar eigenvalues: a corner) has none.
        let tr = 0.5 * (a + c);
        let disc = (0.25 * (a - c).powi(2) + b * b).sqrt();
        let (l_small, l_big) = (tr - disc, tr + disc);
        if l_big <= 0.0 || l_small > self.cfg.line_ratio * l_big {
            return Some((m, None));
        }
        // (A - l_small I) v = 0: v = (b, l_small - a) or (l_small - c, b).
        let v = if (l_small - a).abs() + b.abs() > (l_small - c).abs() + b.abs() {
            [b, l_small - a]
        } else {
            [l_small - c, b]
        };
        let norm = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if norm < 1e-12 {
            return Some((m, None));
        }
        // Point-to-line: the line through the neighbourhood's mean.
        let nrm = [v[0] / norm, v[1] / norm];
        let along = (m[0] - mx) * -nrm[1] + (m[1] - my) * nrm[0];
        Some(([mx - along * nrm[1], my + along * nrm[0]], Some(nrm)))
    }

    /// Aligns `scan` to the map by Gauss-Newton on (x, y, yaw) from
    /// `start`, with a prior of standard deviations `prior` (units,
    /// degrees) towards it. Point-to-line residuals where the map is
    /// line-like, point-to-point elsewhere; residuals over the outlier gate
    /// are dropped each iteration.
    pub fn align(&self, scan: &[[f64; 2]], start: &Pose, prior: (f64, f64)) -> Alignment {
        let cfg = &self.cfg;
        let mut pose = *start;
        let (wp, wy) = (1.0 / (prior.0 * prior.0), 1.0 / prior.1.to_radians().powi(2));
        let ws = 1.0 / (cfg.sigma * cfg.sigma);
        let gate = cfg.outlier_sigmas * cfg.sigma;
        let (mut matches, mut sq) = (0usize, 0.0);
        let mut support = [0.0f64; 3];
        for it in 0..cfg.iterations {
            // Wide association first, then the gate's reach.
            let radius = if it < 3 { cfg.search_cells } else { (gate / cfg.cell).ceil() as i32 };
            let gate_it = if it < 3 { cfg.search_cells as f64 * cfg.cell } else { gate };
            let mut hm = [[0.0f64; 3]; 3];
            let mut g = [0.0f64; 3];
            let (c, s) = (pose.yaw.cos(), pose.yaw.sin());
            matches = 0;
            sq = 0.0;
            support = [0.0; 3];
            for &b in scan {
                let p = to_world(&pose, b);
                let Some((m, nrm)) = self.nearest(p, radius) else { continue };
                // d p / d yaw = perp(R b).
                let dth = [-(s * b[0] + c * b[1]), c * b[0] - s * b[1]];
                // One point-to-line row, or two point-to-point rows.
                let (all, used) = match nrm {
                    Some(n) => {
                        let r = n[0] * (p[0] - m[0]) + n[1] * (p[1] - m[1]);
                        ([(r, [n[0], n[1], n[0] * dth[0] + n[1] * dth[1]]), (0.0, [0.0; 3])], 1)
                    }
                    None => ([(p[0] - m[0], [1.0, 0.0, dth[0]]), (p[1] - m[1], [0.0, 1.0, dth[1]])], 2),
                };
                let rows = &all[..used];
                let r2: f64 = rows.iter().map(|(r, _)| r * r).sum();
                if r2.sqrt() > gate_it {
                    continue;
                }
                matches += 1;
                sq += r2;
                for &(r, j) in rows {
                    support[0] += j[0] * j[0];
                    support[1] += j[0] * j[1];
                    support[2] += j[1] * j[1];
                    for a in 0..3 {
                        g[a] += ws * j[a] * r;
                        for bb in 0..3 {
                            hm[a][bb] += ws * j[a] * j[bb];
                        }
                    }
                }
            }
            // The prior towards the start.
            let e = [pose.x - start.x, pose.y - start.y, wrap_angle(pose.yaw - start.yaw)];
            for (a, w) in [wp, wp, wy].into_iter().enumerate() {
                hm[a][a] += w;
                g[a] += w * e[a];
            }
            let Some(delta) = solve3(&hm, &g) else { break };
            pose.x -= delta[0];
            pose.y -= delta[1];
            pose.yaw = wrap_angle(pose.yaw - delta[2]);
            if delta[0].abs() + delta[1].abs() < 1e-3 && delta[2].abs() < 1e-5 && it >= 3 {
                break;
            }
        }
        if let Some(n) = cfg.min_support {
            let d = pinned_shift(support, [pose.x - start.x, pose.y - start.y], n);
            pose.x = start.x + d[0];
            pose.y = start.y + d[1];
        }
        let rms = if matches > 0 { (sq / matches as f64).sqrt() } else { f64::INFINITY };
        let turned = wrap_angle(pose.yaw - start.yaw).abs().to_degrees();
        let accepted = matches >= cfg.min_matches
            && matches as f64 >= cfg.min_match_fraction * scan.len() as f64
            && cfg.max_turn_deg.is_none_or(|m| turned <= m)
            && cfg.max_shift.is_none_or(|m| (pose.x - start.x).hypot(pose.y - start.y) <= m);
        Alignment { pose, matches, points: scan.len(), rms, accepted, support }
    }
}

impl ScanMap {
    /// Whether `scan` (body frame) placed at `at` lies on the walls: it
    /// aligns (accepted) from `at` with a prior of standard deviations
    /// `prior` (units, degrees) towards it and ends within `within` map
    /// units of it.
    pub fn confirms(&self, scan: &[[f64; 2]], at: &Pose, prior: (f64, f64), within: f64) -> bool {
        let al = self.align(scan, at, prior);
        al.accepted && (al.pose.x - at.x).hypot(al.pose.y - at.y) <= within
    }
}

/// The part of the shift `d` along the directions the support
/// `[xx, xy, yy]` pins with an eigenvalue of at least `n`
/// ([`ScanConfig::min_support`]).
pub fn pinned_shift(support: [f64; 3], d: [f64; 2], n: f64) -> [f64; 2] {
    let [a, b, c] = support;
    let (mean, half) = ((a + c) / 2.0, (((a - c) / 2.0).powi(2) + b * b).sqrt());
    let (big, small) = (mean + half, mean - half);
    if small >= n {
        return d;
    }
    if big < n {
        return [0.0, 0.0];
    }
    // The unit eigenvector of the larger eigenvalue.
    let e = if b.abs() > 1e-12 {
        let v = [b, big - a];
        let l = v[0].hypot(v[1]);
        [v[0] / l, v[1] / l]
    } else if a >= c {
        [1.0, 0.0]
    } else {
        [0.0, 1.0]
    };
    let k = d[0] * e[0] + d[1] * e[1];
    [k * e[0], k * e[1]]
}

/// A body point (forward, left) in the world at `pose`.
pub fn to_world(pose: &Pose, b: [f64; 2]) -> [f64; 2] {
    let (c, s) = (pose.yaw.cos(), pose.yaw.sin());
    [pose.x + b[0] * c - b[1] * s, pose.y + b[0] * s + b[1] * c]
}

/// Solves the 3x3 system `h x = g` (Cramer's rule); `None` when singular.
fn solve3(h: &[[f64; 3]; 3], g: &[f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(h);
    if d.abs() < 1e-18 {
        return None;
    }
    let mut x = [0.0; 3];
    for (i, xi) in x.iter_mut().enumerate() {
        let mut m = *h;
        for r in 0..3 {
            m[r][i] = g[r];
        }
        *xi = det(&m) / d;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Body-frame scan of a square room of side 2a centred on the origin,
    /// seen from `pose`: one ray every degree over 90°, as the camera sees.
    fn room_scan(pose: &Pose, a: f64) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        for i in 0..90 {
            let th = pose.yaw + (-45.0 + i as f64).to_radians();
            let (dx, dy) = (th.cos(), th.sin());
            // Distance to the first wall hit from (x, y) along (dx, dy).
            let mut t = f64::INFINITY;
            for (o, d) in [(pose.x, dx), (pose.y, dy)] {
                if d.abs() > 1e-9 {
                    let tt = if d > 0.0 { (a - o) / d } else { (-a - o) / d };
                    t = t.min(tt);
                }
            }
            let w = [pose.x + t * dx, pose.y + t * dy];
            // Into the body frame.
            let (c, s) = (pose.yaw.cos(), pose.yaw.sin());
            let (ex, ey) = (w[0] - pose.x, w[1] - pose.y);
            out.push([ex * c + ey * s, -ex * s + ey * c]);
        }
        out
    }

    fn dense_room_map(a: f64) -> ScanMap {
        let mut m = ScanMap::new(ScanConfig::default());
        // Scans from the centre facing 4 ways cover every wall.
        for k in 0..8 {
            let p = Pose { x: 0.0, y: 0.0, z: 0.0, yaw: (k as f64 * 45.0).to_radians() };
            m.insert(&room_scan(&p, a), &p);
        }
        m
    }

    #[test]
    fn on_walls_counts_the_points_a_pose_lays_on_the_map() {
        let map = dense_room_map(200.0);
        let truth = Pose { x: 30.0, y: -20.0, z: 0.0, yaw: 0.4 };
        let scan = room_scan(&truth, 200.0);
        // At the true pose every point lies on a wall cell or next to one.
        assert_eq!(map.on_walls(&scan, &truth), scan.len());
        // 40 units back along the view the points facing the player are
        // off the walls; only those on the side walls it walked along stay.
        let behind = Pose { x: truth.x - 40.0 * truth.yaw.cos(), y: truth.y - 40.0 * truth.yaw.sin(), ..truth };
        assert!(map.on_walls(&scan, &behind) < scan.len() / 2, "{}", map.on_walls(&scan, &behind));
        // Far outside the room nothing does.
        assert_eq!(map.on_walls(&scan, &Pose { x: 5000.0, ..truth }), 0);
    }

    #[test]
    fn a_scan_confirms_the_pose_it_was_taken_at_and_not_one_a_period_off() {
        let map = dense_room_map(200.0);
        let truth = Pose { x: 30.0, y: -20.0, z: 0.0, yaw: 0.4 };
        let scan = room_scan(&truth, 200.0);
        let prior = (8.0, 0.01);
        assert!(map.confirms(&scan, &truth, prior, 8.0));
        // A few units off it aligns back: still confirmed.
        assert!(map.confirms(&scan, &Pose { x: truth.x + 4.0, y: truth.y - 3.0, ..truth }, prior, 8.0));
        // 64 units off (two periods of a 32-unit texture) across the wall
        // most of the view sees, the walls are elsewhere.
        for (dx, dy) in [(64.0, 0.0), (-64.0, 0.0), (-45.0, 45.0)] {
            let off = Pose { x: truth.x + dx, y: truth.y + dy, ..truth };
            assert!(!map.confirms(&scan, &off, prior, 8.0), "confirmed {dx}, {dy} off");
        }
        // Along that wall (x = 200: four fifths of the rays) the scan
        // cannot tell: a slide along it is confirmed.
        assert!(map.confirms(&scan, &Pose { y: truth.y - 64.0, ..truth }, prior, 8.0));
        // The support says so: at the true pose the matches pin x (the
        // wall x = 200) with about four fifths of the points, y with the
        // fifth on the wall y = 200.
        let al = map.align(&scan, &truth, prior);
        let [xx, xy, yy] = al.support;
        assert!(xx > 50.0 && yy > 8.0 && yy < xx && xy.abs() < xx, "{:?}", al.support);
    }

    #[test]
    fn a_shift_keeps_only_what_the_support_pins() {
        // One wall square to x (normal x) seen by 40 points: x is pinned,
        // y not at all.
        assert_eq!(pinned_shift([40.0, 0.0, 0.0], [3.0, 20.0], 8.0), [3.0, 0.0]);
        // Two walls: everything pinned.
        assert_eq!(pinned_shift([40.0, 0.0, 20.0], [3.0, 20.0], 8.0), [3.0, 20.0]);
        // Too few points for anything.
        assert_eq!(pinned_shift([5.0, 0.0, 2.0], [3.0, 20.0], 8.0), [0.0, 0.0]);
        // A wall at 45°: normal (1, 1)/√2, support 40 n nᵀ; the shift
        // (10, 0) keeps its part along the normal, (5, 5).
        let d = pinned_shift([20.0, 20.0, 20.0], [10.0, 0.0], 8.0);
        assert!((d[0] - 5.0).abs() < 1e-9 && (d[1] - 5.0).abs() < 1e-9, "{d:?}");
    }

    #[test]
    fn to_world_is_the_body_frame_of_solve() {
        let p = Pose { x: 10.0, y: -4.0, z: 3.0, yaw: 0.7 };
        let w = to_world(&p, [5.0, 2.0]);
        let w3 = crate::solve::body_to_world(&p, [5.0, 2.0, 0.0]);
        assert!((w[0] - w3[0]).abs() < 1e-12 && (w[1] - w3[1]).abs() < 1e-12);
    }

    #[test]
    fn solve3_known_answer() {
        let h = [[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]];
        let x = [1.0, -2.0, 0.5];
        let g = [2.0 - 2.0, 1.0 - 6.0 + 0.5, -2.0 + 2.0];
        let s = solve3(&h, &g).expect("regular");
        for i in 0..3 {
            assert!((s[i] - x[i]).abs() < 1e-12, "{s:?}");
        }
        assert!(solve3(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]], &[1.0, 2.0, 3.0]).is_none());
    }

    #[test]
    fn aligns_a_displaced_start_back_to_the_true_pose() {
        let a = 200.0;
        let map = dense_room_map(a);
        let truth = Pose { x: 30.0, y: -20.0, z: 0.0, yaw: 0.4 };
        let scan = room_scan(&truth, a);
        // Start 6 units and 2 degrees off, with a loose prior.
        let start = Pose { x: 36.0, y: -16.0, z: 0.0, yaw: 0.4 + 2f64.to_radians() };
        let al = map.align(&scan, &start, (40.0, 4.0));
        assert!(al.accepted, "{al:?}");
        let (dx, dy) = (al.pose.x - truth.x, al.pose.y - truth.y);
        assert!((dx * dx + dy * dy).sqrt() < 1.0, "position error {dx} {dy}");
        assert!(wrap_angle(al.pose.yaw - truth.yaw).abs().to_degrees() < 0.3, "yaw {}", al.pose.yaw);
    }

    /// The map of room `a`'s scans seen from its centre, turning by 45°.
    fn origin_room_map(cfg: ScanConfig, a: f64) -> ScanMap {
        let mut m = ScanMap::new(cfg);
        for k in 0..8 {
            let p = Pose { x: 0.0, y: 0.0, z: 0.0, yaw: (k as f64 * 45.0).to_radians() };
            m.insert(&room_scan(&p, a), &p);
        }
        m
    }

    #[test]
    fn an_alignment_turning_past_max_turn_is_not_accepted() {
        let a = 100.0;
        let truth = Pose { x: 10.0, y: -5.0, z: 0.0, yaw: 0.4 };
        let scan = room_scan(&truth, a);
        // Start 6 degrees off: the alignment turns the pose about 6 degrees.
        let start = Pose { yaw: truth.yaw + 6f64.to_radians(), ..truth };
        let aligned = |max_turn_deg| {
            origin_room_map(ScanConfig { max_turn_deg, ..ScanConfig::default() }, a).align(&scan, &start, (40.0, 20.0))
        };
        let free = aligned(None);
        assert!(free.accepted, "{free:?}");
        assert!(wrap_angle(free.pose.yaw - truth.yaw).abs().to_degrees() < 0.5, "{free:?}");
        assert!(aligned(Some(10.0)).accepted);
        assert!(!aligned(Some(5.0)).accepted);
    }

    #[test]
    fn an_alignment_moving_past_max_shift_is_not_accepted() {
        let a = 100.0;
        let truth = Pose { x: 10.0, y: -5.0, z: 0.0, yaw: 0.4 };
        let scan = room_scan(&truth, a);
        // Start 7 units off: the alignment moves the pose about 7 units.
        let start = Pose { x: truth.x + 7.0, ..truth };
        let aligned = |max_shift| {
            origin_room_map(ScanConfig { max_shift, ..ScanConfig::default() }, a).align(&scan, &start, (40.0, 4.0))
        };
        let free = aligned(None);
        assert!(free.accepted, "{free:?}");
        assert!((free.pose.x - truth.x).hypot(free.pose.y - truth.y) < 1.5, "{free:?}");
        assert!(aligned(Some(8.0)).accepted);
        assert!(!aligned(Some(6.0)).accepted);
    }

    #[test]
    fn a_scan_of_another_place_is_not_accepted() {
        let map = dense_room_map(200.0);
        // A room four times as large: no wall lies where the map has one.
        let p = Pose { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };
        let al = map.align(&room_scan(&p, 800.0), &p, (40.0, 4.0));
        assert!(!al.accepted, "{al:?}");
    }

    #[test]
    fn wall_direction_of_an_l_shaped_corner_rotated_by_a_known_angle() {
        // Two perpendicular walls, 100 units each, sampled every 2 units
        // with the range quantised to 7.2-unit steps, rotated by 17°.
        let rot = 17f64.to_radians();
        let (c, s) = (rot.cos(), rot.sin());
        let mut scan = Vec::new();
        for i in 0..50 {
            scan.push([200.0, 50.0 - 2.0 * i as f64]);
        }
        for i in 1..50 {
            scan.push([200.0 - 2.0 * i as f64, -50.0]);
        }
        let scan: Vec<[f64; 2]> = scan
            .into_iter()
            .map(|p| {
                let q = [150.0 + p[0] * c - p[1] * s, p[0] * s + p[1] * c];
                // Quantise the range along the ray.
                let r = q[0].hypot(q[1]);
                let rq = (r / 7.2).round() * 7.2;
                [q[0] * rq / r, q[1] * rq / r]
            })
            .collect();
        let d = wall_direction(&scan).expect("walls");
        assert!((d.angle - rot).abs().to_degrees() < 1.5, "angle {}", d.angle.to_degrees());
        assert!(d.strength > 0.9 && d.length > 150.0, "{d:?}");
        assert!((wrap_quarter(100f64.to_radians()) - 10f64.to_radians()).abs() < 1e-12);
        assert!((wrap_quarter(-50f64.to_radians()) - 40f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn extract_reads_the_horizon_band_and_survives_tiny_frames() {
        let (w, h) = (8, 12);
        let k = Intrinsics::vizdoom(w, h);
        let dm = DepthModel::for_rows(h);
        let rgb = vec![0u8; 3 * w * h];
        let mut depth = vec![20u8; w * h];
        // Column 2's band is saturated: no point there.
        for v in 0..h {
            depth[v * w + 2] = SATURATED;
        }
        let f = Frame { width: w, height: h, rgb: &rgb, depth: &depth, labels: None };
        let pts = extract(&f, &k, &dm, &ScanConfig::default());
        assert_eq!(pts.len(), 3, "{pts:?}"); // columns 0, 4, 6
        assert!(pts.iter().all(|p| (p[0] - dm.wall(20)).abs() < 1e-9));
        let tiny = Frame { width: 2, height: 4, rgb: &rgb[..24], depth: &depth[..8], labels: None };
        assert!(extract(&tiny, &Intrinsics::vizdoom(2, 4), &dm, &ScanConfig::default()).is_empty());
    }

    #[test]
    fn insert_averages_points_per_cell() {
        let mut m = ScanMap::new(ScanConfig::default());
        let p = Pose { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };
        m.insert(&[[1.0, 1.0], [3.0, 3.0], [9.0, 1.0]], &p);
        assert_eq!(m.len(), 2);
        let mut pts = m.points();
        pts.sort_by(|a, b| a[0].total_cmp(&b[0]));
        assert_eq!(pts[0], [2.0, 2.0]);
        assert_eq!(pts[1], [9.0, 1.0]);
    }
}
