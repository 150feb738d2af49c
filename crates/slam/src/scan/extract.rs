//! The horizon-row scan of a frame and the dominant direction of the walls
//! it shows.

use slamdoom_core::Intrinsics;

use super::ScanConfig;
use crate::depth::{DepthModel, SATURATED};
use crate::track::Frame;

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
