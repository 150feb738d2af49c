//! The 4-DoF pose solver: Doom has no roll and the agents never pitch, so a
//! pose is (x, y, z, yaw). From 3-D–3-D correspondences (a point measured
//! in the player's body frame, the same point in the world map) the pose
//! has a closed form: 2-D Kabsch/Umeyama on (x, y) for yaw and planar
//! translation, the mean height difference for z. RANSAC draws minimal
//! samples (2 points; or 1 point with the yaw of a motion prior), scores
//! them by a chi-square test on reprojection and depth, and Gauss-Newton
//! refines the winner on its inliers (Huber-weighted, with the yaw prior
//! as a soft term).

use serde::{Deserialize, Serialize};
use slamdoom_core::pose::wrap_angle;
use slamdoom_core::rng::Rng;
use slamdoom_core::{Intrinsics, Pose};

pub use slamdoom_core::doom::EYE_HEIGHT;

/// Chi-square, 3 degrees of freedom, 95% (ORB-SLAM2's RGB-D threshold).
pub const CHI2_3DOF: f64 = 7.815;

/// One correspondence between a keypoint of the current frame and a world
/// point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// The keypoint's 3-D point in the body frame: (forward, left, up),
    /// up measured from the feet.
    pub body: [f64; 3],
    /// The map point in the world.
    pub world: [f64; 3],
    /// The keypoint's pixel (level-0 column, row).
    pub pixel: [f64; 2],
    /// Standard deviation of the pixel, pixels (grows with the level).
    pub sigma_px: f64,
}

/// A body-frame point (forward, left, up-from-feet) in the world.
pub fn body_to_world(p: &Pose, b: [f64; 3]) -> [f64; 3] {
    let (c, s) = (p.yaw.cos(), p.yaw.sin());
    [p.x + b[0] * c - b[1] * s, p.y + b[0] * s + b[1] * c, p.z + b[2]]
}

/// A world point in the body frame (forward, left, up-from-feet).
pub fn world_to_body(p: &Pose, w: [f64; 3]) -> [f64; 3] {
    let (c, s) = (p.yaw.cos(), p.yaw.sin());
    let (dx, dy) = (w[0] - p.x, w[1] - p.y);
    [dx * c + dy * s, -dx * s + dy * c, w[2] - p.z]
}

/// A camera back-projection (forward, left, up-from-eye) as a body point.
pub fn camera_to_body(c: (f64, f64, f64)) -> [f64; 3] {
    [c.0, c.1, c.2 + EYE_HEIGHT]
}

/// Closed-form least-squares 4-DoF alignment: the pose that maps the body
/// points onto the world points (2-D Kabsch on x, y; mean offset on z).
/// `None` with fewer than 2 pairs or when the planar spread is degenerate.
pub fn align_4dof(pairs: &[([f64; 3], [f64; 3])]) -> Option<Pose> {
    if pairs.len() < 2 {
        return None;
    }
    let n = pairs.len() as f64;
    let (mut cb, mut cw) = ([0.0; 3], [0.0; 3]);
    for (b, w) in pairs {
        for k in 0..3 {
            cb[k] += b[k] / n;
            cw[k] += w[k] / n;
        }
    }
    let (mut sc, mut ss) = (0.0, 0.0);
    for (b, w) in pairs {
        let (bx, by) = (b[0] - cb[0], b[1] - cb[1]);
        let (wx, wy) = (w[0] - cw[0], w[1] - cw[1]);
        sc += bx * wx + by * wy;
        ss += bx * wy - by * wx;
    }
    if sc.hypot(ss) < 1e-9 {
        return None;
    }
    let yaw = ss.atan2(sc);
    let (c, s) = (yaw.cos(), yaw.sin());
    Some(Pose { x: cw[0] - (cb[0] * c - cb[1] * s), y: cw[1] - (cb[0] * s + cb[1] * c), z: cw[2] - cb[2], yaw })
}

/// Noise model of the chi-square test.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseModel {
    /// Depth standard deviation at zero range, map units (the depth byte
    /// is 7.14 units: ~2.1 from quantisation, plus view bob).
    pub sigma_z0: f64,
    /// Depth standard deviation growth per unit of range.
    pub sigma_z_per_unit: f64,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self { sigma_z0: 4.0, sigma_z_per_unit: 0.01 }
    }
}

/// Weighted residuals (du, dv, dz) of one correspondence under a pose;
/// `None` when the world point is behind the camera.
pub fn residual(k: &Intrinsics, noise: &NoiseModel, pose: &Pose, c: &Correspondence) -> Option<[f64; 3]> {
    let b = world_to_body(pose, c.world);
    let (u, v) = k.project(b[0], b[1], b[2] - EYE_HEIGHT)?;
    let sz = noise.sigma_z0 + noise.sigma_z_per_unit * c.body[0];
    Some([(u - c.pixel[0]) / c.sigma_px, (v - c.pixel[1]) / c.sigma_px, (b[0] - c.body[0]) / sz])
}

/// Chi-square of one correspondence (infinite behind the camera).
pub fn chi2(k: &Intrinsics, noise: &NoiseModel, pose: &Pose, c: &Correspondence) -> f64 {
    residual(k, noise, pose, c).map_or(f64::INFINITY, |r| r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
}

/// A yaw prior: the expected yaw and its standard deviation (radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct YawPrior {
    /// Expected yaw, radians.
    pub yaw: f64,
    /// Standard deviation, radians.
    pub sigma: f64,
}

/// RANSAC settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RansacConfig {
    /// Hypotheses from 2-point samples.
    pub iterations: usize,
    /// Extra hypotheses from 1 point plus the prior's yaw.
    pub prior_iterations: usize,
    /// Chi-square inlier threshold.
    pub chi2: f64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self { iterations: 60, prior_iterations: 40, chi2: CHI2_3DOF }
    }
}

/// The result of [`ransac`]: the refined pose and the inlier mask.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// The pose.
    pub pose: Pose,
    /// `inliers[i]` is true when correspondence i passed the final test.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
}

fn count_inliers(k: &Intrinsics, noise: &NoiseModel, pose: &Pose, cs: &[Correspondence], th: f64) -> (usize, f64) {
    let (mut n, mut cost) = (0, 0.0);
    for c in cs {
        let e = chi2(k, noise, pose, c);
        if e < th {
            n += 1;
            cost += e;
        } else {
            cost += th;
        }
    }
    (n, cost)
}

/// RANSAC over 4-DoF hypotheses, then Gauss-Newton refinement on the
/// inliers (re-classified between rounds, as ORB-SLAM2's pose optimiser).
/// `guess` (e.g. the motion prediction) is scored as one more hypothesis.
/// `None` when no hypothesis has 3 inliers.
pub fn ransac(
    k: &Intrinsics,
    noise: &NoiseModel,
    cs: &[Correspondence],
    guess: Option<Pose>,
    prior: Option<YawPrior>,
    cfg: &RansacConfig,
    rng: &mut Rng,
) -> Option<Solution> {
    if cs.len() < 2 {
        return None;
    }
    let mut best: Option<(usize, f64, Pose)> = None;
    let consider = |p: Pose, best: &mut Option<(usize, f64, Pose)>| {
        let (n, cost) = count_inliers(k, noise, &p, cs, cfg.chi2);
        if best.is_none_or(|b| n > b.0 || (n == b.0 && cost < b.1)) {
            *best = Some((n, cost, p));
        }
    };
    if let Some(g) = guess {
        consider(g, &mut best);
    }
    for _ in 0..cfg.iterations {
        let i = rng.below(cs.len());
        let j = rng.below(cs.len());
        let (a, b) = (&cs[i], &cs[j]);
        let spread = (a.body[0] - b.body[0]).hypot(a.body[1] - b.body[1]);
        if i == j || spread < 8.0 {
            continue;
        }
        if let Some(p) = align_4dof(&[(a.body, a.world), (b.body, b.world)]) {
            consider(p, &mut best);
        }
    }
    if let Some(pr) = prior {
        let (c, s) = (pr.yaw.cos(), pr.yaw.sin());
        for _ in 0..cfg.prior_iterations {
            let a = &cs[rng.below(cs.len())];
            let p = Pose {
                x: a.world[0] - (a.body[0] * c - a.body[1] * s),
                y: a.world[1] - (a.body[0] * s + a.body[1] * c),
                z: a.world[2] - a.body[2],
                yaw: pr.yaw,
            };
            consider(p, &mut best);
        }
    }
    let (n, _, mut pose) = best?;
    if n < 3 {
        return None;
    }
    let mut inliers: Vec<bool> = cs.iter().map(|c| chi2(k, noise, &pose, c) < cfg.chi2).collect();
    for _ in 0..4 {
        pose = refine(k, noise, cs, &inliers, pose, prior, 5);
        inliers = cs.iter().map(|c| chi2(k, noise, &pose, c) < cfg.chi2).collect();
    }
    let n_inliers = inliers.iter().filter(|&&b| b).count();
    Some(Solution { pose, inliers, n_inliers })
}

/// Gauss-Newton on (x, y, z, yaw) over the selected correspondences, with
/// Huber weights (delta = sqrt(chi2 threshold), per residual block) and
/// the yaw prior as a soft term. Returns `pose` unchanged when the normal
/// equations are singular.
pub fn refine(
    k: &Intrinsics,
    noise: &NoiseModel,
    cs: &[Correspondence],
    use_: &[bool],
    mut pose: Pose,
    prior: Option<YawPrior>,
    iterations: usize,
) -> Pose {
    let delta = CHI2_3DOF.sqrt();
    let params = |p: &Pose| [p.x, p.y, p.z, p.yaw];
    let from = |v: [f64; 4]| Pose { x: v[0], y: v[1], z: v[2], yaw: v[3] };
    let eps = [1e-3, 1e-3, 1e-3, 1e-6];
    for _ in 0..iterations {
        let mut h = [[0.0f64; 4]; 4];
        let mut g = [0.0f64; 4];
        let p0 = params(&pose);
        for (c, _) in cs.iter().zip(use_).filter(|(_, u)| **u) {
            let Some(r0) = residual(k, noise, &pose, c) else { continue };
            let norm = (r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2]).sqrt();
            let w = if norm <= delta { 1.0 } else { delta / norm };
            let mut jac = [[0.0f64; 4]; 3];
            let mut ok = true;
            for (j, e) in eps.iter().enumerate() {
                let mut p = p0;
                p[j] += e;
                match residual(k, noise, &from(p), c) {
                    Some(r1) => {
                        for i in 0..3 {
                            jac[i][j] = (r1[i] - r0[i]) / e;
                        }
                    }
                    None => ok = false,
                }
            }
            if !ok {
                continue;
            }
            for i in 0..3 {
                for a in 0..4 {
                    g[a] += w * jac[i][a] * r0[i];
                    for b in 0..4 {
                        h[a][b] += w * jac[i][a] * jac[i][b];
                    }
                }
            }
        }
        if let Some(pr) = prior {
            let r = wrap_angle(pose.yaw - pr.yaw) / pr.sigma;
            let j = 1.0 / pr.sigma;
            g[3] += j * r;
            h[3][3] += j * j;
        }
        for (a, row) in h.iter_mut().enumerate() {
            row[a] *= 1.0 + 1e-6;
            row[a] += 1e-9;
        }
        let Some(dx) = solve4(h, g) else { return pose };
        let v = [p0[0] - dx[0], p0[1] - dx[1], p0[2] - dx[2], p0[3] - dx[3]];
        pose = from(v);
        pose.yaw = wrap_angle(pose.yaw);
        if dx.iter().take(3).all(|d| d.abs() < 1e-4) && dx[3].abs() < 1e-7 {
            break;
        }
    }
    pose
}

/// Solves the 4x4 system `h x = g` by Gaussian elimination with partial
/// pivoting; `None` when singular.
fn solve4(mut h: [[f64; 4]; 4], mut g: [f64; 4]) -> Option<[f64; 4]> {
    for col in 0..4 {
        let piv = (col..4).max_by(|&a, &b| h[a][col].abs().total_cmp(&h[b][col].abs()))?;
        if h[piv][col].abs() < 1e-12 {
            return None;
        }
        h.swap(col, piv);
        g.swap(col, piv);
        let pivot_row = h[col];
        for r in col + 1..4 {
            let f = h[r][col] / pivot_row[col];
            for (hv, pv) in h[r].iter_mut().zip(&pivot_row).skip(col) {
                *hv -= f * pv;
            }
            g[r] -= f * g[col];
        }
    }
    let mut x = [0.0; 4];
    for r in (0..4).rev() {
        let s: f64 = (r + 1..4).map(|c| h[r][c] * x[c]).sum();
        x[r] = (g[r] - s) / h[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(truth: &Pose, n: usize, outliers: usize, rng: &mut Rng) -> Vec<Correspondence> {
        let k = Intrinsics::vizdoom(320, 240);
        let mut out = Vec::new();
        while out.len() < n + outliers {
            let u = 20.0 + rng.unit() * 280.0;
            let v = 20.0 + rng.unit() * 200.0;
            let z = 60.0 + rng.unit() * 500.0;
            let cam = k.back_project(u, v, z);
            let body = camera_to_body(cam);
            let mut world = body_to_world(truth, body);
            if out.len() >= n {
                world[0] += 50.0 + rng.unit() * 200.0;
                world[1] -= 30.0 + rng.unit() * 100.0;
            }
            out.push(Correspondence { body, world, pixel: [u, v], sigma_px: 1.0 });
        }
        out
    }

    #[test]
    fn align_recovers_exact_pose() {
        let truth = Pose { x: 120.0, y: -40.0, z: 8.0, yaw: 0.9 };
        let mut rng = Rng::new(3);
        let cs = synthetic(&truth, 10, 0, &mut rng);
        let pairs: Vec<_> = cs.iter().map(|c| (c.body, c.world)).collect();
        let p = align_4dof(&pairs).expect("pose");
        assert!((p.x - truth.x).abs() < 1e-9 && (p.y - truth.y).abs() < 1e-9 && (p.z - truth.z).abs() < 1e-9);
        assert!(wrap_angle(p.yaw - truth.yaw).abs() < 1e-12);
        assert!(align_4dof(&pairs[..1]).is_none());
    }

    #[test]
    fn ransac_recovers_yaw_and_translation_with_40_percent_outliers() {
        let truth = Pose { x: 512.0, y: 300.0, z: -4.0, yaw: (-163.0f64).to_radians() };
        let mut rng = Rng::new(11);
        let mut cs = synthetic(&truth, 60, 40, &mut rng);
        // Noise on the inliers: half a pixel, a depth byte's quantisation.
        for c in cs.iter_mut().take(60) {
            c.pixel[0] += rng.unit() - 0.5;
            c.pixel[1] += rng.unit() - 0.5;
            c.body[0] += (rng.unit() - 0.5) * 7.2;
        }
        let k = Intrinsics::vizdoom(320, 240);
        let sol = ransac(&k, &NoiseModel::default(), &cs, None, None, &RansacConfig::default(), &mut rng)
            .expect("a solution");
        let p = sol.pose;
        assert!((p.x - truth.x).hypot(p.y - truth.y) < 1.5, "translation {p:?} vs {truth:?}");
        assert!((p.z - truth.z).abs() < 2.0, "z {p:?}");
        assert!(wrap_angle(p.yaw - truth.yaw).abs().to_degrees() < 0.3, "yaw {p:?}");
        let outliers_in = sol.inliers[60..].iter().filter(|&&b| b).count();
        assert!(sol.n_inliers >= 55 && outliers_in <= 2, "{} inliers, {outliers_in} outliers kept", sol.n_inliers);
    }

    #[test]
    fn prior_yaw_hypotheses_work_when_two_point_samples_cannot() {
        // Only 1-point hypotheses (iterations 0): the prior's yaw makes it solvable.
        let truth = Pose { x: -100.0, y: 40.0, z: 0.0, yaw: 0.25 };
        let mut rng = Rng::new(5);
        let cs = synthetic(&truth, 30, 30, &mut rng);
        let k = Intrinsics::vizdoom(320, 240);
        let cfg = RansacConfig { iterations: 0, prior_iterations: 60, chi2: CHI2_3DOF };
        let prior = YawPrior { yaw: 0.25 + 0.5f64.to_radians(), sigma: 2f64.to_radians() };
        let sol = ransac(&k, &NoiseModel::default(), &cs, None, Some(prior), &cfg, &mut rng).expect("a solution");
        assert!(wrap_angle(sol.pose.yaw - truth.yaw).abs().to_degrees() < 0.05, "{:?}", sol.pose);
        assert!((sol.pose.x - truth.x).hypot(sol.pose.y - truth.y) < 0.5);
        assert!(ransac(&k, &NoiseModel::default(), &cs, None, None, &cfg, &mut rng).is_none());
    }
}
