//! Per-keypoint depth from ViZDoom's u8 depth buffer.
//!
//! The buffer holds z-depth (along the view axis) whose scale depends on
//! the surface (`docs/vizdoom-facts.md`, measured at 240 rows):
//! walls z ≈ 7.14 d + 8.7 (saturating at d = 127; `core::depth`), floors and ceilings
//! z ≈ 7.14 d + 14.8. The surface is told from the buffer
//! itself: on a vertical wall every pixel of an image column has the same
//! z-depth, on a floor or ceiling it changes from row to row
//! (`slamdoom_core::depth::classify`, the rule fusion uses too, here with
//! the rows one above and below). Pixels on
//! objects (labels buffer != 0: sprites, and the weapon, label 255 with
//! depth 0), saturated walls and depth edges are rejected. A wall pixel
//! can read a depth between the bytes from its neighbours along the row
//! ([`wall_plane_depth`]): measured against the level's walls at the
//! engine's pose (`examples/depth_check.rs`, `results/slam-depth-check.json`),
//! the p90 distance of back-projected wall pixels fell from 5.8-6.3 to
//! 4.6-5.1 units on three seeds.

use slamdoom_core::depth::classify;
pub use slamdoom_core::depth::{DepthModel, Surface};

/// Depth byte at which walls saturate (~920 units at 240 rows).
pub const SATURATED: u8 = slamdoom_core::depth::WALL_SATURATION;

/// Per-keypoint depth: the conversion of [`DepthModel`] plus the rejection
/// rules of this tracker.
pub trait KeypointDepth {
    /// Z-depth at pixel (u, v) of a frame `w` pixels wide, or `None` when
    /// the pixel is on an object or the weapon, on a saturated wall, too close
    /// to the image border, or on a depth edge (the 3x3 neighbourhood spans more
    /// than 2 depth steps). `labels` may be absent (no object rejection).
    fn at(&self, depth: &[u8], labels: Option<&[u8]>, w: usize, u: usize, v: usize) -> Option<(f64, Surface)>;
}

impl KeypointDepth for DepthModel {
    fn at(&self, depth: &[u8], labels: Option<&[u8]>, w: usize, u: usize, v: usize) -> Option<(f64, Surface)> {
        let h = depth.len() / w.max(1);
        if u < 1 || v < 1 || u + 1 >= w || v + 1 >= h {
            return None;
        }
        let (mut lo, mut hi) = (u8::MAX, 0u8);
        for dv in [v - 1, v, v + 1] {
            for du in [u - 1, u, u + 1] {
                let i = dv * w + du;
                // vizdoom 1.3 labels walls 0 and floors/ceilings 1: this
                // rejects floors and ceilings too, on purpose. Accepting
                // them (`> 1`) was measured on the straight-walk engine
                // test: 1085 units tracked for 1003 walked (8% long, end
                // error 82) against 990 (1.3% short, end error 14) without:
                // the floor depth formula or its quantisation biases scale.
                if labels.is_some_and(|l| l[i] != 0) {
                    return None;
                }
                let d = depth[i];
                lo = lo.min(d);
                hi = hi.max(d);
            }
        }
        let d = depth[v * w + u];
        if lo == 0 || hi - lo > 2 {
            return None;
        }
        // The one surface rule (`core::depth::classify`), rows v ± 1.
        let surface = classify(depth, w, h, u, v, 1, (h as f64 - 1.0) / 2.0)?;
        // Walls saturate at 127 (a neighbour's saturation too); floors and
        // ceilings go on to 255.
        if surface == Surface::Wall && hi >= SATURATED {
            return None;
        }
        let z = if surface.is_flat() { self.flat(d) } else { self.wall(d) };
        Some((z, surface))
    }
}

/// Pixels on each side of a keypoint that [`wall_plane_depth`] fits.
pub const PLANE_RADIUS: usize = 8;

/// Sub-byte z-depth of a wall pixel at sub-pixel column `x` of row `v`.
///
/// The buffer quantises wall depth to 7.14 units a byte at 240 rows. On a
/// vertical wall seen by a pinhole camera, inverse z-depth is affine in the
/// image column (a plane n·X = c through X = z (x_n, y_n, 1) with no
/// vertical normal component gives 1/z = (n_x x_n + n_z) / c), so a line
/// fitted to 1/z over the wall's pixels of the row on each side of the
/// keypoint (up to [`PLANE_RADIUS`]) runs through the middle of the
/// staircase the quantisation makes of it, and read at `x` gives the depth
/// to a fraction of a byte wherever the wall is slanted. The run stops at
/// an object or weapon pixel, a saturated or zero byte, a non-wall column
/// (depth differs between rows `v - 1` and `v + 1`) or a step of more than
/// one byte (a depth edge). A wall facing the camera has one byte over the
/// whole run and gets that byte's depth, as without the fit; so does a run
/// of under 5 pixels. The result is kept within the centre byte's bin
/// (±0.6 byte), so a bad fit cannot move a point further than the
/// quantisation does.
pub fn wall_plane_depth(
    model: &DepthModel,
    depth: &[u8],
    labels: Option<&[u8]>,
    w: usize,
    x: f64,
    v: usize,
) -> Option<f64> {
    let h = depth.len() / w.max(1);
    let u = x.round();
    if u < 0.0 || v < 1 || v + 1 >= h {
        return None;
    }
    let u = u as usize;
    if u >= w {
        return None;
    }
    let cy = (h as f64 - 1.0) / 2.0;
    let usable = |i: usize| {
        classify(depth, w, h, i, v, 1, cy) == Some(Surface::Wall) && labels.is_none_or(|l| l[v * w + i] == 0)
    };
    if !usable(u) {
        return None;
    }
    let centre = depth[v * w + u];
    // Walk out from the centre on each side while the wall goes on.
    let (lo, hi) = run_around(u, w, PLANE_RADIUS, |next, last| {
        usable(next) && depth[v * w + next].abs_diff(depth[v * w + last]) <= 1
    });
    let raw = model.wall(centre);
    let row = &depth[v * w + lo..=v * w + hi];
    if row.len() < 5 || row.iter().all(|&d| d == centre) {
        return Some(raw);
    }
    // Least squares of 1/z on (column - x).
    let Some((a, _)) = fit_line((lo..=hi).zip(row).map(|(i, &d)| (i as f64 - x, 1.0 / model.wall(d)))) else {
        return Some(raw);
    };
    if a <= 0.0 {
        return Some(raw);
    }
    let half = 0.6 * (model.wall(1) - model.wall(0));
    Some((1.0 / a).clamp(raw - half, raw + half))
}

/// The run of indices around `centre` that both sub-byte fits read: it
/// grows one index at a time on each side, at most `radius` out and below
/// `len`, while `joins(next, last)` accepts the next index.
fn run_around(centre: usize, len: usize, radius: usize, joins: impl Fn(usize, usize) -> bool) -> (usize, usize) {
    let (mut lo, mut hi) = (centre, centre);
    while lo > 0 && centre - (lo - 1) <= radius && joins(lo - 1, lo) {
        lo -= 1;
    }
    while hi + 1 < len && hi + 1 - centre <= radius && joins(hi + 1, hi) {
        hi += 1;
    }
    (lo, hi)
}

/// Least-squares line through (t, y) points: (value at t = 0, slope), or
/// `None` when the t's do not spread (under two distinct values).
fn fit_line(points: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64)> {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (t, y) in points {
        n += 1.0;
        sx += t;
        sy += y;
        sxx += t * t;
        sxy += t * y;
    }
    let det = n * sxx - sx * sx;
    if det <= 0.0 {
        return None;
    }
    Some(((sxx * sy - sx * sxy) / det, (n * sxy - sx * sy) / det))
}

/// Rows above and below a keypoint that [`flat_plane_depth`] fits.
pub const FLAT_RADIUS: usize = 6;

/// Sub-byte z-depth of a floor or ceiling pixel at sub-pixel row `y` of
/// column `u`, or `None` when the pixel is not on one.
///
/// On a horizontal plane seen by a level pinhole camera the z-depth is the
/// same along an image row and its inverse is affine in the row
/// (1/z = (v - cy) / (h fy), h the plane's height below or above the eye),
/// so a line fitted to 1/z over the plane's pixels of the column (up to
/// [`FLAT_RADIUS`] rows on each side) reads the depth between the bytes,
/// with the camera's view bob in it (h is not needed). The pixel must be
/// labelled 1 (vizdoom 1.3's floors and ceilings) with its 3x3
/// neighbourhood, lie at least 8 rows from the horizon `cy`, and have the
/// same byte as its row neighbours (a floor's depth does not change along
/// a row); the run stops at another label, a zero byte or a step of more
/// than 3 bytes (another sector's floor). A fit over under 5 rows or with
/// residuals over one byte gives `None`. The result stays within the
/// centre byte's bin (±0.6 byte).
pub fn flat_plane_depth(
    model: &DepthModel,
    depth: &[u8],
    labels: &[u8],
    w: usize,
    u: usize,
    y: f64,
    cy: f64,
) -> Option<f64> {
    let h = depth.len() / w.max(1);
    let v = y.round();
    if v < 1.0 || u < 1 || u + 1 >= w || labels.len() != depth.len() {
        return None;
    }
    let v = v as usize;
    if v + 1 >= h || (v as f64 - cy).abs() < 8.0 {
        return None;
    }
    let flat = |r: usize| {
        let i = r * w + u;
        let d = depth[i];
        d != 0 && labels[i] == 1 && labels[i - 1] == 1 && labels[i + 1] == 1 && depth[i - 1] == d && depth[i + 1] == d
    };
    for r in [v - 1, v, v + 1] {
        if !flat(r) {
            return None;
        }
    }
    let side = |r: usize| (r as f64 - cy).signum();
    let (lo, hi) = run_around(v, h, FLAT_RADIUS, |next, last| {
        flat(next) && side(next) == side(v) && depth[next * w + u].abs_diff(depth[last * w + u]) <= 3
    });
    let centre = depth[v * w + u];
    let raw = model.flat(centre);
    if hi - lo + 1 < 5 {
        return None;
    }
    let (a, b) = fit_line((lo..=hi).map(|r| (r as f64 - y, 1.0 / model.flat(depth[r * w + u]))))?;
    if a <= 0.0 {
        return None;
    }
    // Residuals in bytes: the fitted depth against each row's byte.
    let step = model.flat(1) - model.flat(0);
    for r in lo..=hi {
        let fit = a + b * (r as f64 - y);
        if fit <= 0.0 || (1.0 / fit - model.flat(depth[r * w + u])).abs() > step {
            return None;
        }
    }
    let half = 0.6 * step;
    Some((1.0 / a).clamp(raw - half, raw + half))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_conversions() {
        let m = DepthModel::for_rows(240);
        assert!((m.wall(27) - 201.6047).abs() < 1e-9);
        assert!((m.flat(0) - 14.794).abs() < 1e-9);
        assert_eq!(DepthModel::for_rows(480).wall(27), m.wall(27));
    }

    #[test]
    fn plane_fit_recovers_a_slanted_wall_below_one_byte() {
        // A slanted wall: 1/z affine in the column, from ~200 to ~330 units
        // over 64 columns, quantised to the nearest byte of the wall model.
        let (w, h) = (64, 3);
        let m = DepthModel::for_rows(240);
        let truth = |u: f64| 1.0 / (1.0 / 200.0 - u * (1.0 / 200.0 - 1.0 / 330.0) / 63.0);
        let mut depth = vec![0u8; w * h];
        for v in 0..h {
            for u in 0..w {
                depth[v * w + u] = ((truth(u as f64) - m.wall(0)) / (m.wall(1) - m.wall(0))).round() as u8;
            }
        }
        let (mut raw_err, mut fit_err) = (0.0f64, 0.0f64);
        for u in 10..54 {
            let x = u as f64 + 0.3;
            let raw = m.wall(depth[w + u]);
            let fit = wall_plane_depth(&m, &depth, None, w, x, 1).expect("a wall pixel");
            raw_err = raw_err.max((raw - truth(x)).abs());
            fit_err = fit_err.max((fit - truth(x)).abs());
        }
        // Rounding to bytes errs by up to half a byte (3.6 units, plus the
        // 0.3-column offset); the fit by a fraction of that.
        assert!(raw_err > 3.0, "raw {raw_err}");
        assert!(fit_err < 1.0, "fit {fit_err}");
        // A wall facing the camera (one byte) keeps that byte's depth.
        let flat = vec![30u8; w * h];
        assert_eq!(wall_plane_depth(&m, &flat, None, w, 20.0, 1), Some(m.wall(30)));
        // A labelled centre pixel, a non-wall column and the border rows are refused.
        let mut labels = vec![0u8; w * h];
        labels[w + 20] = 3;
        assert_eq!(wall_plane_depth(&m, &flat, Some(&labels), w, 20.0, 1), None);
        assert_eq!(wall_plane_depth(&m, &flat, None, w, 20.0, 0), None);
        let mut floor = flat.clone();
        floor[2 * w + 20] = 31;
        assert_eq!(wall_plane_depth(&m, &floor, None, w, 20.0, 1), None);
    }

    #[test]
    fn floor_fit_recovers_the_floor_below_one_byte() {
        // A floor 41 units below the eye: z = 41 fy / (v - cy), the same
        // along each row, quantised to the nearest byte of the flat model.
        let (w, h, fy, cy) = (5, 240, 192.0, 119.5);
        let m = DepthModel::for_rows(h);
        let truth = |v: f64| 41.0 * fy / (v - cy);
        let step = m.flat(1) - m.flat(0);
        let mut depth = vec![0u8; w * h];
        for v in 0..h {
            let d =
                if (v as f64) > cy { ((truth(v as f64) - m.flat(0)) / step).round().clamp(1.0, 255.0) } else { 0.0 };
            for u in 0..w {
                depth[v * w + u] = d as u8;
            }
        }
        let labels = vec![1u8; w * h];
        let (mut raw_err, mut fit_err, mut raw_sum, mut fit_sum, mut n) = (0.0f64, 0.0f64, 0.0, 0.0, 0);
        for v in 150..225 {
            let y = v as f64 + 0.3;
            let Some(fit) = flat_plane_depth(&m, &depth, &labels, w, 2, y, cy) else { continue };
            n += 1;
            let (r, f) = ((m.flat(depth[v * w + 2]) - truth(y)).abs(), (fit - truth(y)).abs());
            raw_err = raw_err.max(r);
            fit_err = fit_err.max(f);
            raw_sum += r;
            fit_sum += f;
        }
        // Rounding errs by up to half a byte (3.6 units); the fit by under
        // half of that at worst and a quarter of it on average.
        assert!(n > 60, "only {n} rows fitted");
        assert!(raw_err > 3.0, "raw {raw_err}");
        assert!(fit_err < 0.5 * raw_err, "fit {fit_err}, raw {raw_err}");
        assert!(fit_sum < 0.25 * raw_sum, "mean fit {} raw {}", fit_sum / n as f64, raw_sum / n as f64);
        // Walls (label 0), rows near the horizon and a row whose depth
        // changes along it are refused.
        assert_eq!(flat_plane_depth(&m, &depth, &vec![0u8; w * h], w, 2, 200.0, cy), None);
        assert_eq!(flat_plane_depth(&m, &depth, &labels, w, 2, 123.0, cy), None);
        let mut ramp = depth.clone();
        ramp[200 * w + 3] += 1;
        assert_eq!(flat_plane_depth(&m, &ramp, &labels, w, 2, 200.0, cy), None);
    }

    #[test]
    fn wall_floor_object_saturated_and_edges() {
        let (w, h) = (8, 8);
        // Columns of constant depth (a wall) on the left, rows of increasing
        // depth (a floor) on the right.
        let mut depth = vec![0u8; w * h];
        for v in 0..h {
            for u in 0..w {
                depth[v * w + u] = if u < 4 { 30 } else { 40 + v as u8 };
            }
        }
        let m = DepthModel::for_rows(240);
        assert_eq!(m.at(&depth, None, w, 1, 3), Some((m.wall(30), Surface::Wall)));
        assert_eq!(m.at(&depth, None, w, 5, 3), Some((m.flat(43), Surface::Ceiling)));
        // Depth edge between the two.
        assert_eq!(m.at(&depth, None, w, 4, 3), None);
        // Border.
        assert_eq!(m.at(&depth, None, w, 0, 3), None);
        // A labelled pixel next to it.
        let mut labels = vec![0u8; w * h];
        labels[5 * w + 3] = 255;
        assert_eq!(m.at(&depth, Some(&labels), w, 1, 3), Some((m.wall(30), Surface::Wall)));
        assert_eq!(m.at(&depth, Some(&labels), w, 2, 4), None);
        // Saturated wall and weapon depth 0; a far floor is not saturated.
        let sat = vec![SATURATED; w * h];
        assert_eq!(m.at(&sat, None, w, 3, 3), None);
        let far_floor: Vec<u8> = (0..w * h).map(|i| 180 + (i / w) as u8).collect();
        assert_eq!(m.at(&far_floor, None, w, 3, 3), Some((m.flat(183), Surface::Ceiling)));
        let zero = vec![0u8; w * h];
        assert_eq!(m.at(&zero, None, w, 3, 3), None);
    }
}
