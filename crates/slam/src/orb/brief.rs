//! Orientation by the intensity centroid and the steered BRIEF descriptor:
//! the test pattern, its table of rotations and the per-keypoint description.

use std::sync::OnceLock;

use super::{Descriptor, Features, HALF_PATCH, KeyPoint, Level};

/// Orients and describes a level's picked corners (x, y, score), pushing
/// them to `out` in level-0 pixels (`scale`: level-0 pixels per level
/// pixel, x and y).
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub(super) fn describe(lv: &Level, level: u8, scale: (f32, f32), picked: &[(u32, u32, u32)], out: &mut Features) {
    let table = steered_table();
    let w = lv.width;
    for &(x, y, score) in picked {
        let angle = ic_angle(&lv.image, w, x as usize, y as usize);
        let d = brief_from_table(&lv.blurred, w, x as usize, y as usize, &table[angle_bin(angle)]);
        let (x0, y0) = ((x as f32 + 0.5) * scale.0 - 0.5, (y as f32 + 0.5) * scale.1 - 0.5);
        out.keypoints.push(KeyPoint { x: x0, y: y0, level, angle, score });
        out.descriptors.push(d);
    }
}

/// Row half-widths of the radius-15 disc (ORB-SLAM2's `umax`), made
/// symmetric under transposition so that a 90° turn of the image turns the
/// centroid by exactly 90°.
fn umax() -> &'static [i32; 16] {
    static U: OnceLock<[i32; 16]> = OnceLock::new();
    U.get_or_init(|| {
        let hp = HALF_PATCH as usize;
        let r = HALF_PATCH as f64;
        let mut u = [0i32; 16];
        let vmax = (r * std::f64::consts::SQRT_2 / 2.0 + 1.0).floor() as usize;
        let vmin = (r * std::f64::consts::SQRT_2 / 2.0).ceil() as usize;
        for (v, uv) in u.iter_mut().enumerate().take(vmax + 1) {
            *uv = (r * r - (v * v) as f64).sqrt().round() as i32;
        }
        let mut v0 = 0;
        for v in (vmin..=hp).rev() {
            while u[v0] == u[v0 + 1] {
                v0 += 1;
            }
            u[v] = v0 as i32;
            v0 += 1;
        }
        u
    })
}

/// Orientation by the intensity centroid over the radius-15 disc.
#[inline(always)]
fn ic_angle(img: &[u8], w: usize, x: usize, y: usize) -> f32 {
    // i32 sums over contiguous row slices (exact: |m10| < 15 * 510 * 709),
    // which the compiler vectorises; the disc's rows come in pairs.
    const RAMP: [i32; 2 * HALF_PATCH as usize + 1] = {
        let mut r = [0i32; 2 * HALF_PATCH as usize + 1];
        let mut i = 0;
        while i < r.len() {
            r[i] = i as i32 - HALF_PATCH;
            i += 1;
        }
        r
    };
    let u = umax();
    let c = y * w + x;
    let h = HALF_PATCH as usize;
    let mut m10: i32 = img[c - h..=c + h].iter().zip(&RAMP).map(|(&a, &r)| r * a as i32).sum();
    let mut m01 = 0i32;
    for (dy, &d) in u.iter().enumerate().take(h + 1).skip(1) {
        let d = d as usize;
        let (up, dn) = (c - dy * w, c + dy * w);
        let (a_row, b_row, ramp) = (&img[dn - d..=dn + d], &img[up - d..=up + d], &RAMP[h - d..=h + d]);
        let (mut s10, mut s01) = (0i32, 0i32);
        for ((&a, &b), &r) in a_row.iter().zip(b_row).zip(ramp) {
            s10 += r * (a as i32 + b as i32);
            s01 += a as i32 - b as i32;
        }
        m10 += s10;
        m01 += dy as i32 * s01;
    }
    (m01 as f32).atan2(m10 as f32)
}

/// The 256 point pairs of the BRIEF test, inside the radius-15 disc.
fn pattern() -> &'static [[(f32, f32); 2]; 256] {
    static P: OnceLock<[[(f32, f32); 2]; 256]> = OnceLock::new();
    P.get_or_init(|| {
        // SplitMix64 + Box-Muller: deterministic, no dependency.
        let mut s: u64 = 0x5EED_0B1F_u64;
        let mut uni = move || {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let sigma = 31.0 / 5.0; // sigma^2 = S^2 / 25
        let mut point = || loop {
            let (u1, u2) = (uni().max(1e-12), uni());
            let r = (-2.0 * u1.ln()).sqrt() * sigma;
            let (x, y) = (r * (std::f64::consts::TAU * u2).cos(), r * (std::f64::consts::TAU * u2).sin());
            let (x, y) = (x.round(), y.round());
            if x * x + y * y <= 14.0 * 14.0 {
                return (x as f32, y as f32);
            }
        };
        std::array::from_fn(|_| {
            loop {
                let (a, b) = (point(), point());
                if a != b {
                    return [a, b];
                }
            }
        })
    })
}

/// Angle bins of the steered-pattern table (5 degrees each).
const ANGLE_BINS: usize = 72;

/// Rows and columns of the patch window BRIEF reads: the pattern's
/// radius (15 after steering and rounding) each side of the keypoint.
const PATCH: usize = 2 * HALF_PATCH as usize + 1;
/// Row stride of the patch window (a power of two above [`PATCH`], so
/// that a masked index needs no bounds check).
const PATCH_STRIDE: usize = 32;

/// The pattern rotated to each angle bin, as indices into the keypoint's
/// patch window (ORB-SLAM2 rotates it exactly per keypoint; a table of
/// 5-degree steps costs at most 0.6 px at the pattern's rim and is 3x
/// faster). The indices do not depend on the image width, so one table
/// serves every level.
fn steered_table() -> &'static [[u16; 512]; ANGLE_BINS] {
    static T: OnceLock<[[u16; 512]; ANGLE_BINS]> = OnceLock::new();
    T.get_or_init(|| {
        let pat = pattern();
        std::array::from_fn(|b| {
            let (s, c) = ((b as f32) * std::f32::consts::TAU / ANGLE_BINS as f32).sin_cos();
            let mut t = [0u16; 512];
            for (k, pair) in pat.iter().enumerate() {
                for (j, p) in pair.iter().enumerate() {
                    let px = (p.0 * c - p.1 * s).round() as i32 + HALF_PATCH;
                    let py = (p.0 * s + p.1 * c).round() as i32 + HALF_PATCH;
                    t[2 * k + j] = (py as usize * PATCH_STRIDE + px as usize) as u16;
                }
            }
            t
        })
    })
}

/// BRIEF from a steered table entry at pixel (x, y) of a blurred level
/// `w` pixels wide. The 31x31 patch is copied into a window first: 31 row
/// copies, after which the 512 reads need no bounds checks (they were a
/// third of the descriptor's time).
#[inline(always)]
fn brief_from_table(blur: &[u8], w: usize, x: usize, y: usize, idx: &[u16; 512]) -> Descriptor {
    let h = HALF_PATCH as usize;
    let mut win = [0u8; PATCH_STRIDE * PATCH_STRIDE];
    for (r, row) in win.chunks_exact_mut(PATCH_STRIDE).take(PATCH).enumerate() {
        let at = (y + r - h) * w + x - h;
        row[..PATCH].copy_from_slice(&blur[at..at + PATCH]);
    }
    let mut d = [0u64; 4];
    for (k, pair) in idx.chunks_exact(2).enumerate() {
        let a = win[usize::from(pair[0]) & (PATCH_STRIDE * PATCH_STRIDE - 1)];
        let b = win[usize::from(pair[1]) & (PATCH_STRIDE * PATCH_STRIDE - 1)];
        d[k / 64] |= u64::from(a < b) << (k % 64);
    }
    d
}

/// The table bin of an angle.
fn angle_bin(angle: f32) -> usize {
    let b = (angle / std::f32::consts::TAU * ANGLE_BINS as f32).round() as i64;
    b.rem_euclid(ANGLE_BINS as i64) as usize
}

/// Steered BRIEF: the pattern rotated by the keypoint's angle, on the
/// blurred level.
#[cfg_attr(not(test), allow(dead_code))]
fn steered_brief(blur: &[u8], w: usize, x: i32, y: i32, angle: f32, pat: &[[(f32, f32); 2]; 256]) -> Descriptor {
    let (s, c) = angle.sin_cos();
    let centre = y as isize * w as isize + x as isize;
    let at = |p: (f32, f32)| {
        let px = (p.0 * c - p.1 * s).round() as isize;
        let py = (p.0 * s + p.1 * c).round() as isize;
        blur[(centre + py * w as isize + px) as usize]
    };
    let mut d = [0u64; 4];
    for (k, pair) in pat.iter().enumerate() {
        if at(pair[0]) < at(pair[1]) {
            d[k / 64] |= 1 << (k % 64);
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::orb::hamming;
    use crate::orb::image::gaussian7;
    use crate::orb::tests::blobs;

    #[test]
    fn ic_angle_equals_the_intensity_centroid_summed_pixel_by_pixel() {
        let (w, h) = (64, 64);
        let img = blobs(w, h, 11);
        let u = umax();
        for (x, y) in [(20, 20), (32, 40), (44, 17), (16, 47)] {
            let (mut m01, mut m10) = (0i64, 0i64);
            for dy in -HALF_PATCH..=HALF_PATCH {
                let d = u[dy.unsigned_abs() as usize];
                for dx in -d..=d {
                    let v = img[(y as i32 + dy) as usize * w + (x as i32 + dx) as usize] as i64;
                    m10 += dx as i64 * v;
                    m01 += dy as i64 * v;
                }
            }
            assert_eq!(ic_angle(&img, w, x, y), (m01 as f32).atan2(m10 as f32), "at ({x}, {y})");
        }
    }

    #[test]
    fn brief_is_identical_for_the_same_patch_anywhere() {
        let (w, h) = (200, 160);
        let img = blobs(w, h, 7);
        let mut moved = vec![0u8; w * h];
        for y in 0..h - 5 {
            for x in 0..w - 7 {
                moved[(y + 5) * w + x + 7] = img[y * w + x];
            }
        }
        let (mut tmp, mut b1, mut b2) = (Vec::new(), Vec::new(), Vec::new());
        gaussian7(&img, w, h, &mut tmp, &mut b1);
        gaussian7(&moved, w, h, &mut tmp, &mut b2);
        let p = pattern();
        let (a1, a2) = (ic_angle(&img, w, 80, 70), ic_angle(&moved, w, 87, 75));
        assert_eq!(a1, a2);
        let (d1, d2) = (steered_brief(&b1, w, 80, 70, a1, p), steered_brief(&b2, w, 87, 75, a2, p));
        assert_eq!(hamming(&d1, &d2), 0);
        // A different place has a different descriptor.
        let d3 = steered_brief(&b1, w, 120, 90, ic_angle(&img, w, 120, 90), p);
        assert!(hamming(&d1, &d3) > 40, "{}", hamming(&d1, &d3));
    }

    #[test]
    fn steered_brief_is_rotation_invariant() {
        let n = 81; // odd: rotation about the centre pixel is exact
        let c = (n / 2) as i32;
        let img = blobs(n, n, 3);
        // Rotate by 90 degrees counter-clockwise in image coordinates.
        let mut rot = vec![0u8; n * n];
        for y in 0..n as i32 {
            for x in 0..n as i32 {
                let (sx, sy) = (c + (y - c), c - (x - c));
                rot[(y * n as i32 + x) as usize] = img[(sy * n as i32 + sx) as usize];
            }
        }
        let (mut tmp, mut b1, mut b2) = (Vec::new(), Vec::new(), Vec::new());
        gaussian7(&img, n, n, &mut tmp, &mut b1);
        gaussian7(&rot, n, n, &mut tmp, &mut b2);
        let p = pattern();
        let (a1, a2) = (ic_angle(&img, n, c as usize, c as usize), ic_angle(&rot, n, c as usize, c as usize));
        let turn = wrap(a2 - a1).abs().to_degrees();
        assert!((turn - 90.0).abs() < 1.0, "orientation turned by {turn}");
        let steered = hamming(&steered_brief(&b1, n, c, c, a1, p), &steered_brief(&b2, n, c, c, a2, p));
        let plain = hamming(&steered_brief(&b1, n, c, c, 0.0, p), &steered_brief(&b2, n, c, c, 0.0, p));
        assert!(steered <= 20, "steered descriptors differ by {steered} bits");
        assert!(plain >= 60, "unsteered descriptors differ by only {plain} bits");
    }

    #[test]
    fn steered_table_matches_exact_steering() {
        let n = 81;
        let c = n / 2;
        let img = blobs(n, n, 9);
        let (mut tmp, mut b) = (Vec::new(), Vec::new());
        gaussian7(&img, n, n, &mut tmp, &mut b);
        let table = steered_table();
        for bin in [0, 7, 18, 40, 71] {
            let angle = bin as f32 * std::f32::consts::TAU / ANGLE_BINS as f32;
            assert_eq!(angle_bin(angle), bin);
            let exact = steered_brief(&b, n, c as i32, c as i32, angle, pattern());
            let fast = brief_from_table(&b, n, c, c, &table[bin]);
            assert!(hamming(&exact, &fast) <= 2, "bin {bin}: {}", hamming(&exact, &fast));
        }
        assert_eq!(angle_bin(-0.01), 0);
    }

    fn wrap(a: f32) -> f32 {
        let t = std::f32::consts::TAU;
        (a + std::f32::consts::PI).rem_euclid(t) - std::f32::consts::PI
    }
}
