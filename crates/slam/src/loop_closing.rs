//! Loop closing: a 4-DoF pose graph of the keyframes, loop edges from
//! matching a keyframe against much older ones, and an optimisation that
//! spreads the loop's error along the path.
//!
//! Nodes are keyframes (x, y, z, yaw), edges are relative poses: odometry
//! between consecutive keyframes as tracked, and loops found by solving a
//! keyframe against the relocalisation database ([`crate::reloc`]) with
//! only keyframes far back along the path allowed. The tracker
//! ([`crate::track`]) applies the optimised poses to everything it keeps
//! (keyframes, map points, the database, the wall map).
//!
//! Design decision: our own solver instead of `factrs`. The graph has only
//! yaw as rotation (Doom has no roll, the agents never pitch), so it
//! separates into two linear least-squares problems: the yaws first (each
//! edge says yaw_to - yaw_from = its turn), then with the yaws fixed the
//! positions (each edge says p_to - p_from = R(yaw_from) times its step),
//! one scalar problem per axis. Each is a weighted graph Laplacian, solved
//! by Jacobi-preconditioned conjugate gradients on the sparse edges (a
//! query takes 0.9 ms median in the evaluation, 17-29 ms at most with the
//! optimisation of ~1,200 nodes and the map moved: `loop_ms_median`,
//! `loop_ms_max`), no linear-algebra dependency, and no
//! SE(3) machinery for degrees of freedom the game does not have (the
//! same 4-DoF reduction VINS-Mono uses for its loop closure). The
//! rotation-first split is exact when the yaws agree with every edge and
//! a close approximation when yaw errors are small, as they are here (the
//! Manhattan prior keeps them near 1°).

use serde::{Deserialize, Serialize};
use slamdoom_core::Pose;
use slamdoom_core::pose::wrap_angle;

use crate::solve::{body_to_world, world_to_body};

/// Loop-closing settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// A keyframe is tried against the database at most once per this many
    /// frames.
    pub every_frames: u32,
    /// Only database keyframes at least this many nodes back...
    pub min_gap_nodes: usize,
    /// ... and at least this far back along the path (map units) are loop
    /// candidates (the recent past is the local map's job).
    pub min_path: f64,
    /// Inliers a loop needs (relocalisation asks for 30).
    pub min_inliers: usize,
    /// Only database keyframes this close to the tracked pose (map units)
    /// ...
    pub search_radius: f64,
    /// ... and turned at most this much from it (degrees) are tried: Doom
    /// repeats its textures, and unrestricted queries found 70-inlier
    /// solutions hundreds of units and 90° or 180° off.
    pub search_turn_deg: f64,
    /// Standard deviation of the yaw prior of the loop query, degrees
    /// (the tracked yaw: loop candidates are solved for their position).
    pub yaw_sigma_deg: f64,
    /// Largest position correction a loop may make (map units): the level
    /// repeats its rooms, and a look-alike room far away is not a loop.
    pub max_correction: f64,
    /// Largest yaw correction a loop may make, degrees (the Manhattan
    /// prior holds the yaw to about a degree: a loop that turns the pose
    /// much more is a wrong match).
    pub max_yaw_deg: f64,
    /// A loop is accepted when two detections in a row (at most
    /// `confirm_within` queries apart) agree on the correction within
    /// this distance (map units) ...
    pub confirm_distance: f64,
    /// ... and this yaw, degrees.
    pub confirm_yaw_deg: f64,
    /// Queries a first detection waits for its confirmation.
    pub confirm_within: u32,
    /// Corrections smaller than this (map units) add the edge but skip the
    /// optimisation.
    pub min_correction: f64,
    /// Weight of a loop edge relative to an odometry edge.
    pub loop_weight: f64,
    /// A loop correcting the pose by more than this (map units) must put
    /// the latest scan on the wall map too: moved by the correction, the
    /// scan must align there (the earlier visit's walls), within
    /// `confirm_distance`. A look-alike texture far off passes the
    /// features' gates; its walls seldom line up. `None`: no wall check.
    /// Default 16 units: over deathmatch seeds 1-60 (2,000 steps) it
    /// refused corrections of ~64 and ~128 units (two and four periods of
    /// a 32-unit texture) made while the pose was a few units off, and
    /// mean / median ATE went 10.2 / 6.3 → 8.9 / 6.1, better in 6 runs,
    /// worse in none (`results/slam-loop-wall-check-seeds1-60.json`).
    /// Engine test `a_loop_the_walls_refute_is_refused`.
    #[serde(with = "crate::optional")]
    pub wall_check: Option<f64>,
    /// With the wall check, a correction over its threshold must also fit
    /// the earlier visit's own walls better than no correction does: the
    /// recent scans (the wall loops' query window) on the scans of the
    /// stretch of path around the loop's keyframe, in that keyframe's
    /// frame, at the corrected pose must hit at least this many times the
    /// wall cells they hit at the tracked pose. The wall map of
    /// [`LoopConfig::wall_check`] holds the latest scans too, which fit
    /// wherever the tracker put them, and a level's repeated rooms fit a
    /// look-alike loop as well; the old visit alone says which of the two
    /// poses its walls were seen from. `None`: off. Default 1.25: over
    /// deathmatch seeds 1-60 (2,000 steps) mean / median ATE 8.9 / 6.1 →
    /// 8.2 / 5.8, better in 4 runs (seed 7: 38.6 → 9.4, its 128.8-unit
    /// loop refused), worse in 1 (seed 48: 7.6 → 8.9); 1.5 gave the same
    /// ATEs on seeds 1-15 (`results/slam-loop-visit-check-seeds1-60.json`).
    /// Engine test `a_loop_the_earlier_visit_refutes_is_refused`.
    #[serde(with = "crate::optional")]
    pub visit_ratio: Option<f64>,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            every_frames: 5,
            min_gap_nodes: 30,
            min_path: 800.0,
            min_inliers: 25,
            search_radius: 250.0,
            search_turn_deg: 60.0,
            yaw_sigma_deg: 2.0,
            max_correction: 150.0,
            max_yaw_deg: 3.0,
            confirm_distance: 8.0,
            confirm_yaw_deg: 1.5,
            confirm_within: 3,
            min_correction: 2.0,
            loop_weight: 1.0,
            wall_check: Some(16.0),
            visit_ratio: Some(1.25),
        }
    }
}

/// A loop detection waiting for its confirmation: its correction
/// (dx, dy, dyaw) and the tries since.
pub type Pending = Option<([f64; 3], u32)>;

/// `pending` one try older, dropped once older than `within` tries.
pub fn age(pending: Pending, within: u32) -> Pending {
    pending.map(|(d, n)| (d, n + 1)).filter(|&(_, n)| n <= within)
}

/// Whether `pending` confirms the correction `delta`: within `distance`
/// map units and `yaw` radians of it.
pub fn confirms(pending: Pending, delta: &[f64; 3], distance: f64, yaw: f64) -> bool {
    pending.is_some_and(|(p, _)| {
        (p[0] - delta[0]).hypot(p[1] - delta[1]) <= distance && wrap_angle(p[2] - delta[2]).abs() <= yaw
    })
}

/// The pose of `b` in the frame of `a` (a⁻¹ ∘ b), 4-DoF.
pub fn relative(a: &Pose, b: &Pose) -> Pose {
    let (x, y) = a.to_local(b.x, b.y);
    Pose { x, y, z: b.z - a.z, yaw: wrap_angle(b.yaw - a.yaw) }
}

/// `a ∘ r`: the pose `r` (in the frame of `a`) in the world.
pub fn compose(a: &Pose, r: &Pose) -> Pose {
    let (x, y) = a.to_world(r.x, r.y);
    Pose { x, y, z: a.z + r.z, yaw: wrap_angle(a.yaw + r.yaw) }
}

/// A world point `w` attached to a node that moves from `before` to
/// `after`: where it goes (the node's rigid motion applied to it).
pub fn move_point(before: &Pose, after: &Pose, w: [f64; 3]) -> [f64; 3] {
    body_to_world(after, world_to_body(before, w))
}

/// A node of the graph.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Node {
    /// The current estimate.
    pub pose: Pose,
    /// Held in place by the optimisation (the first node, anchors).
    pub fixed: bool,
    /// Path length from the first node along the odometry edges, map units.
    pub path: f64,
}

/// An edge: `to` seen from `from` is `rel`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edge {
    /// Node the measurement is relative to.
    pub from: usize,
    /// Node measured.
    pub to: usize,
    /// The measured relative pose (`from`⁻¹ ∘ `to`).
    pub rel: Pose,
    /// Weight (information) of the edge.
    pub weight: f64,
    /// Whether it closes a loop (else odometry).
    pub is_loop: bool,
}

/// A 4-DoF pose graph.
#[derive(Clone, Debug, Default)]
pub struct PoseGraph {
    nodes: Vec<Node>,
    edges: Vec<Edge>,
}

impl PoseGraph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// The nodes, in insertion order.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// The edges.
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }

    /// Loop edges added so far.
    pub fn loops(&self) -> usize {
        self.edges.iter().filter(|e| e.is_loop).count()
    }

    /// Drops everything.
    pub fn clear(&mut self) {
        self.nodes.clear();
        self.edges.clear();
    }

    /// Adds a node at `pose`; `link`: joined to the previous node by an
    /// odometry edge (their current relative pose), else fixed (a chain
    /// start: the first frame or an anchor). Returns its index.
    pub fn add_node(&mut self, pose: Pose, link: bool) -> usize {
        let i = self.nodes.len();
        match self.nodes.last() {
            Some(prev) if link => {
                let rel = relative(&prev.pose, &pose);
                let path = prev.path + rel.x.hypot(rel.y);
                self.edges.push(Edge { from: i - 1, to: i, rel, weight: 1.0, is_loop: false });
                self.nodes.push(Node { pose, fixed: false, path });
            }
            prev => {
                let path = prev.map_or(0.0, |p| p.path);
                self.nodes.push(Node { pose, fixed: true, path });
            }
        }
        i
    }

    /// Adds a loop edge: node `to` seen from node `from` is `rel`.
    ///
    /// # Panics
    /// If either index is not a node.
    pub fn add_loop(&mut self, from: usize, to: usize, rel: Pose, weight: f64) {
        assert!(from < self.nodes.len() && to < self.nodes.len(), "loop edge between unknown nodes");
        self.edges.push(Edge { from, to, rel, weight, is_loop: true });
    }

    /// Optimises the free nodes (yaws, then positions; see the module
    /// documentation; `yaws` false: the positions only, every yaw kept)
    /// and returns the poses they had before.
    pub fn optimise(&mut self, yaws: bool) -> Vec<Pose> {
        let before: Vec<Pose> = self.nodes.iter().map(|n| n.pose).collect();
        let n = self.nodes.len();
        let fixed: Vec<bool> = self.nodes.iter().map(|n| n.fixed).collect();
        let pairs: Vec<(usize, usize, f64)> = self.edges.iter().map(|e| (e.from, e.to, e.weight)).collect();
        // Yaws, unwrapped along the optimisation: solve for corrections of
        // the wrapped residuals twice (the wrap is the only non-linearity).
        let mut yaw: Vec<f64> = before.iter().map(|p| p.yaw).collect();
        let rounds = if yaws { 2 } else { 0 };
        for _ in 0..rounds {
            let m: Vec<f64> = self
                .edges
                .iter()
                .map(|e| {
                    // The step the edge wants, expressed from the current
                    // yaw of `from` so that the solution stays unwrapped.
                    let r = wrap_angle(yaw[e.to] - yaw[e.from] - e.rel.yaw);
                    yaw[e.to] - yaw[e.from] - r
                })
                .collect();
            yaw = solve_laplacian(n, &pairs, &m, &fixed, &yaw);
        }
        // Positions with the yaws fixed: one scalar problem per axis.
        let step = |e: &Edge| {
            let (c, s) = (yaw[e.from].cos(), yaw[e.from].sin());
            [e.rel.x * c - e.rel.y * s, e.rel.x * s + e.rel.y * c, e.rel.z]
        };
        let steps: Vec<[f64; 3]> = self.edges.iter().map(step).collect();
        let mut axes = [Vec::new(), Vec::new(), Vec::new()];
        for (a, out) in axes.iter_mut().enumerate() {
            let m: Vec<f64> = steps.iter().map(|s| s[a]).collect();
            let x0: Vec<f64> = before.iter().map(|p| [p.x, p.y, p.z][a]).collect();
            *out = solve_laplacian(n, &pairs, &m, &fixed, &x0);
        }
        for (i, node) in self.nodes.iter_mut().enumerate() {
            node.pose = Pose { x: axes[0][i], y: axes[1][i], z: axes[2][i], yaw: wrap_angle(yaw[i]) };
        }
        before
    }
}

/// Minimises Σ w (x[to] - x[from] - m)² over the free entries of `x`
/// (fixed ones keep `x0`), by Jacobi-preconditioned conjugate gradients on
/// the normal equations, warm-started at `x0`. A component with no fixed
/// node is singular but consistent: CG stays in the range and returns the
/// solution nearest the start.
fn solve_laplacian(n: usize, edges: &[(usize, usize, f64)], m: &[f64], fixed: &[bool], x0: &[f64]) -> Vec<f64> {
    let mut x = x0.to_vec();
    // Diagonal and right-hand side over all nodes (fixed rows unused).
    let mut diag = vec![0.0; n];
    let mut b = vec![0.0; n];
    for (&(f, t, w), &mi) in edges.iter().zip(m) {
        diag[f] += w;
        diag[t] += w;
        b[t] += w * mi;
        b[f] -= w * mi;
    }
    // A·v restricted to free rows, with free columns only.
    let apply = |v: &[f64], out: &mut [f64]| {
        for (i, o) in out.iter_mut().enumerate() {
            *o = if fixed[i] { 0.0 } else { diag[i] * v[i] };
        }
        for &(f, t, w) in edges {
            if !fixed[f] && !fixed[t] {
                out[f] -= w * v[t];
                out[t] -= w * v[f];
            }
        }
    };
    // r = b - A x, with the fixed nodes' contribution moved to b.
    let mut ax = vec![0.0; n];
    for (i, a) in ax.iter_mut().enumerate() {
        *a = if fixed[i] { 0.0 } else { diag[i] * x[i] };
    }
    for &(f, t, w) in edges {
        if !fixed[f] {
            ax[f] -= w * x[t];
        }
        if !fixed[t] {
            ax[t] -= w * x[f];
        }
    }
    let mut r: Vec<f64> = (0..n).map(|i| if fixed[i] { 0.0 } else { b[i] - ax[i] }).collect();
    let pre: Vec<f64> = diag.iter().zip(fixed).map(|(&d, &f)| if f || d == 0.0 { 0.0 } else { 1.0 / d }).collect();
    let mut z: Vec<f64> = r.iter().zip(&pre).map(|(a, p)| a * p).collect();
    let mut p = z.clone();
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let b_norm = b.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
    let mut ap = vec![0.0; n];
    for _ in 0..(4 * n).max(10) {
        let r_norm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
        if r_norm <= 1e-10 * b_norm || rz <= 0.0 {
            break;
        }
        apply(&p, &mut ap);
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        for i in 0..n {
            z[i] = r[i] * pre[i];
        }
        let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn close(a: &Pose, b: &Pose, tol: f64) -> bool {
        (a.x - b.x).abs() < tol
            && (a.y - b.y).abs() < tol
            && (a.z - b.z).abs() < tol
            && wrap_angle(a.yaw - b.yaw).abs() < tol
    }

    #[test]
    fn relative_and_compose_are_inverse() {
        let a = Pose { x: 10.0, y: -5.0, z: 2.0, yaw: 0.7 };
        let b = Pose { x: -3.0, y: 8.0, z: -1.0, yaw: -2.9 };
        let r = relative(&a, &b);
        assert!(close(&compose(&a, &r), &b, 1e-12));
        // Known answer: from the origin facing +y, a point 1 unit ahead.
        let o = Pose { x: 0.0, y: 0.0, z: 0.0, yaw: FRAC_PI_2 };
        let ahead = Pose { x: 0.0, y: 1.0, z: 0.0, yaw: FRAC_PI_2 };
        assert!(close(&relative(&o, &ahead), &Pose { x: 1.0, y: 0.0, z: 0.0, yaw: 0.0 }, 1e-12));
    }

    /// The 17 poses of a square of side 100 walked counter-clockwise from
    /// the origin in 4 legs of 4 steps, facing along each leg.
    fn square() -> Vec<Pose> {
        let corners = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)];
        let dirs = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)];
        (0..=16)
            .map(|i| {
                let leg = (i / 4).min(3);
                let k = if i == 16 { 4 } else { i % 4 };
                let ((cx, cy), (dx, dy)) = (corners[leg], dirs[leg]);
                Pose { x: cx + dx * 25.0 * k as f64, y: cy + dy * 25.0 * k as f64, z: 0.0, yaw: leg as f64 * FRAC_PI_2 }
            })
            .collect()
    }

    /// The graph of `truth` chained by odometry that `corrupt` alters
    /// (step `i`, its relative pose), the first node fixed; and how far
    /// its last node ends from the truth's.
    fn odometry(truth: &[Pose], corrupt: impl Fn(usize, &mut Pose)) -> (PoseGraph, f64) {
        let mut g = PoseGraph::new();
        let mut est = truth[0];
        g.add_node(est, false);
        for i in 1..truth.len() {
            let mut r = relative(&truth[i - 1], &truth[i]);
            corrupt(i, &mut r);
            est = compose(&est, &r);
            g.add_node(est, true);
        }
        let (end, t) = (g.nodes()[truth.len() - 1].pose, truth[truth.len() - 1]);
        let drift = (end.x - t.x).hypot(end.y - t.y);
        (g, drift)
    }

    /// A square of side 100 walked counter-clockwise in 4 legs of 4 steps;
    /// odometry under-turns each corner by 2° and over-steps by 1%. The
    /// loop edge says the last node is back at the start.
    #[test]
    fn a_loop_edge_pulls_a_drifted_square_shut_and_spreads_the_error() {
        let truth = square();
        let (mut g, drift) = odometry(&truth, |_, r| {
            r.x *= 1.01;
            if r.yaw.abs() > 0.1 {
                r.yaw -= 2f64.to_radians();
            }
        });
        let last = truth.len() - 1;
        assert!(drift > 10.0, "the drift the test needs: {drift}");
        g.add_loop(0, last, relative(&truth[0], &truth[last]), 10.0);
        let before = g.optimise(true);
        assert_eq!(before.len(), truth.len());
        assert!(g.nodes()[0].pose == truth[0], "the fixed node moved");
        let after = g.nodes()[last].pose;
        let err = (after.x - truth[last].x).hypot(after.y - truth[last].y);
        assert!(err < 3.0, "end error after the loop {err} (before {drift})");
        assert!(wrap_angle(after.yaw - truth[last].yaw).abs() < 0.5f64.to_radians());
        let rmse = |ps: &[Pose]| {
            (ps.iter().zip(&truth).map(|(p, t)| (p.x - t.x).powi(2) + (p.y - t.y).powi(2)).sum::<f64>()
                / ps.len() as f64)
                .sqrt()
        };
        let now: Vec<Pose> = g.nodes().iter().map(|n| n.pose).collect();
        assert!(rmse(&now) < 0.4 * rmse(&before), "rmse {} vs {} before", rmse(&now), rmse(&before));
    }

    /// The square of the test above with the yaws right and a 5% over-step
    /// on its first two legs: optimising the positions alone keeps every
    /// yaw to the bit and still pulls the square shut.
    #[test]
    fn positions_only_keep_the_yaws() {
        let truth = square();
        let (mut g, drift) = odometry(&truth, |i, r| {
            if i <= 8 {
                r.x *= 1.05;
            }
        });
        let last = truth.len() - 1;
        assert!(drift > 4.0, "the drift the test needs: {drift}");
        // A loop edge whose yaw disagrees by 2°: ignored.
        let mut rel = relative(&truth[0], &truth[last]);
        rel.yaw += 2f64.to_radians();
        g.add_loop(0, last, rel, 10.0);
        let before = g.optimise(false);
        for (n, b) in g.nodes().iter().zip(&before) {
            assert_eq!(n.pose.yaw.to_bits(), wrap_angle(b.yaw).to_bits(), "a yaw moved");
        }
        let after = g.nodes()[last].pose;
        let err = (after.x - truth[last].x).hypot(after.y - truth[last].y);
        assert!(err < 0.5, "end error after the loop {err} (before {drift})");
    }

    #[test]
    fn consistent_edges_leave_the_graph_where_it_is() {
        let mut g = PoseGraph::new();
        let poses = [
            Pose { x: 0.0, y: 0.0, z: 0.0, yaw: 3.0 },
            Pose { x: 5.0, y: 1.0, z: 0.5, yaw: -3.0 },
            Pose { x: 9.0, y: -4.0, z: 1.0, yaw: -2.0 },
        ];
        for (i, p) in poses.iter().enumerate() {
            g.add_node(*p, i > 0);
        }
        g.add_loop(0, 2, relative(&poses[0], &poses[2]), 1.0);
        g.optimise(true);
        for (n, p) in g.nodes().iter().zip(&poses) {
            assert!(close(&n.pose, p, 1e-9), "{:?} vs {p:?}", n.pose);
        }
        assert!((g.nodes()[2].path - (26f64.sqrt() + 41f64.sqrt())).abs() < 1e-9);
    }
}
