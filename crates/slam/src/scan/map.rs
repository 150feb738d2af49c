//! The wall map and scan-to-map alignment (Gauss-Newton on point-to-line
//! residuals), with its helpers.

use rustc_hash::FxHashMap;

use slamdoom_core::Pose;
use slamdoom_core::pose::wrap_angle;

use super::ScanConfig;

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
            && cfg.max_turn_deg.is_none_or(|m| turned <= m);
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
    fn a_scan_of_another_place_is_not_accepted() {
        let map = dense_room_map(200.0);
        // A room four times as large: no wall lies where the map has one.
        let p = Pose { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };
        let al = map.align(&room_scan(&p, 800.0), &p, (40.0, 4.0));
        assert!(!al.accepted, "{al:?}");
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
