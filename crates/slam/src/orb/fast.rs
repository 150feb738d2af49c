//! FAST-9 corners: the branch-free block pass, the 3x3 maxima, the per-cell
//! retry at the minimum threshold and the bucketing over cells.

use super::BORDER;

/// The 16-pixel Bresenham circle of radius 3, clockwise from the top.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// FAST-9 over a level, per bucketing cell as ORB-SLAM2: corners at the
/// initial threshold `ini` over the whole level, then at `min` inside the
/// cells that got none. Pushes (x, y, score, found at `ini`) for every
/// corner that is a 3x3 local maximum of its score.
#[allow(clippy::too_many_arguments)]
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub(super) fn detect_fast(
    img: &[u8],
    w: usize,
    h: usize,
    min: u8,
    ini: u8,
    cell: usize,
    score: &mut Vec<u32>,
    out: &mut Vec<(u32, u32, u32, bool)>,
) {
    score.clear();
    score.resize(w * h, 0);
    let offs: [isize; 16] = CIRCLE.map(|(dx, dy)| dy as isize * w as isize + dx as isize);
    let g = CellGrid::new(w, h, cell);
    let mut has = vec![false; g.nx * g.ny];
    // One more pixel each side for the 3x3 suppression.
    scores_in(img, w, &offs, ini, (BORDER - 1, w - BORDER + 1), (BORDER - 1, h - BORDER + 1), score);
    maxima_in(score, w, (BORDER, w - BORDER), (BORDER, h - BORDER), |x, y, sc| {
        has[g.of(x, y)] = true;
        out.push((x as u32, y as u32, sc, true));
    });
    for cy in 0..g.ny {
        for cx in 0..g.nx {
            if has[cy * g.nx + cx] || min >= ini {
                continue;
            }
            let (xr, yr) = g.rect(cx, cy);
            scores_in(img, w, &offs, min, (xr.0 - 1, xr.1 + 1), (yr.0 - 1, yr.1 + 1), score);
            maxima_in(score, w, xr, yr, |x, y, sc| out.push((x as u32, y as u32, sc, false)));
        }
    }
}

/// The bucketing cells of a level's interior (inside [`BORDER`]).
#[derive(Clone, Copy, Debug)]
struct CellGrid {
    w: usize,
    h: usize,
    cell: usize,
    nx: usize,
    ny: usize,
}

impl CellGrid {
    fn new(w: usize, h: usize, cell: usize) -> Self {
        let (iw, ih) = (w - 2 * BORDER, h - 2 * BORDER);
        Self { w, h, cell, nx: iw.div_ceil(cell).max(1), ny: ih.div_ceil(cell).max(1) }
    }

    fn of(&self, x: usize, y: usize) -> usize {
        let cx = ((x - BORDER) / self.cell).min(self.nx - 1);
        let cy = ((y - BORDER) / self.cell).min(self.ny - 1);
        cy * self.nx + cx
    }

    /// Pixel ranges [x0, x1) and [y0, y1) of a cell.
    fn rect(&self, cx: usize, cy: usize) -> ((usize, usize), (usize, usize)) {
        let x0 = BORDER + cx * self.cell;
        let y0 = BORDER + cy * self.cell;
        let x1 = if cx + 1 == self.nx { self.w - BORDER } else { x0 + self.cell };
        let y1 = if cy + 1 == self.ny { self.h - BORDER } else { y0 + self.cell };
        ((x0, x1), (y0, y1))
    }
}

/// Pixels per block of the FAST pass: one AVX2 register of u8 lanes.
const LANES: usize = 32;

/// FAST scores at threshold `t` over [x0, x1) x [y0, y1) into `score`.
/// Branch-free over blocks of [`LANES`] pixels of a row, so that the
/// compiler vectorises it: for each of the 16 circle pixels the block sets
/// its bit in a "brighter than p + t" and a "darker than p - t" mask held
/// in registers (bits 0-7 and 8-15 in separate u8 masks, so that the
/// comparisons run on u8 lanes with saturating differences: v > p + t <=>
/// v -sat p > t, and p - t > v the same way); a 9-run of set bits on the
/// circle makes a corner, and only corners get their score summed. The
/// scalar version (the full test for every pixel passing a compass
/// pre-test) took most of the extraction time on Doom's grainy textures,
/// where many pixels pass the pre-test at the low threshold; a version
/// with the masks in memory rows (16 read-modify-write passes over the
/// row) was the larger part of a 2.77 ms extraction: the blocks, the u16
/// arc test and the unrolled masks took 0.5 ms a frame off it.
#[inline(always)]
fn scores_in(
    img: &[u8],
    w: usize,
    offs: &[isize; 16],
    t: u8,
    xr: (usize, usize),
    yr: (usize, usize),
    score: &mut [u32],
) {
    let n = xr.1 - xr.0;
    let t8 = t.max(1);
    for y in yr.0..yr.1 {
        let base = y * w + xr.0;
        let mut i0 = 0;
        while i0 < n {
            // The last block of a row ends at the row's end, overlapping
            // the one before (its pixels get the same scores again); a
            // range narrower than a block reads past its end, still inside
            // the image (ranges keep 16 rows off its bottom), and keeps the
            // scores of the range alone.
            let start = i0.min(n.saturating_sub(LANES));
            let len = LANES.min(n - start);
            let at = base + start;
            let arc = arc_block(img, at, offs, t8);
            let out = &mut score[at..at + len];
            for (i, (o, &a)) in out.iter_mut().zip(arc.iter()).enumerate() {
                *o = if a == 0 { 0 } else { arc_score(img, at + i, offs, t8 as i16, a & 1 != 0) };
            }
            i0 = start + LANES;
        }
    }
}

/// The FAST-9 arc test of the block of [`LANES`] pixels from index `at`:
/// bit 0 set where a pixel has a bright 9-arc, bit 1 where it has a dark
/// one.
#[inline(always)]
fn arc_block(img: &[u8], at: usize, offs: &[isize; 16], t: u8) -> [u8; LANES] {
    let block = |i: usize| -> &[u8; LANES] { img[i..i + LANES].try_into().expect("a block of LANES pixels") };
    let p = block(at);
    let (mut b_lo, mut b_hi, mut d_lo, mut d_hi) = ([0u8; LANES], [0u8; LANES], [0u8; LANES], [0u8; LANES]);
    // One statement per circle pixel, unrolled by hand: with a loop over
    // the 16 the masks went through memory on every pass (the extraction
    // 2.26 ms a frame against 2.07).
    macro_rules! ring_bit {
        ($k:literal, $bm:ident, $dm:ident) => {{
            let (c, bit) = (block((at as isize + offs[$k]) as usize), 1u8 << ($k % 8));
            for i in 0..LANES {
                let (pv, v) = (p[i], c[i]);
                $bm[i] |= u8::from(v.saturating_sub(pv) > t).wrapping_neg() & bit;
                $dm[i] |= u8::from(pv.saturating_sub(v) > t).wrapping_neg() & bit;
            }
        }};
    }
    ring_bit!(0, b_lo, d_lo);
    ring_bit!(1, b_lo, d_lo);
    ring_bit!(2, b_lo, d_lo);
    ring_bit!(3, b_lo, d_lo);
    ring_bit!(4, b_lo, d_lo);
    ring_bit!(5, b_lo, d_lo);
    ring_bit!(6, b_lo, d_lo);
    ring_bit!(7, b_lo, d_lo);
    ring_bit!(8, b_hi, d_hi);
    ring_bit!(9, b_hi, d_hi);
    ring_bit!(10, b_hi, d_hi);
    ring_bit!(11, b_hi, d_hi);
    ring_bit!(12, b_hi, d_hi);
    ring_bit!(13, b_hi, d_hi);
    ring_bit!(14, b_hi, d_hi);
    ring_bit!(15, b_hi, d_hi);
    let mut arc = [0u8; LANES];
    for i in 0..LANES {
        let b16 = u16::from(b_lo[i]) | u16::from(b_hi[i]) << 8;
        let d16 = u16::from(d_lo[i]) | u16::from(d_hi[i]) << 8;
        arc[i] = u8::from(has_arc9(b16)) | u8::from(has_arc9(d16)) << 1;
    }
    arc
}

/// Whether a 16-bit circle mask holds 9 contiguous set bits (wrapping).
/// Doubling run lengths on the circle: after `r &= r.rotate_right(1)`,
/// `(2)`, `(4)` a bit is set where the 8 bits from it are, and one more
/// `(1)` makes 9 (rotations of u16 lanes: 16 to a vector register).
#[inline(always)]
fn has_arc9(m: u16) -> bool {
    let mut r = m & m.rotate_right(1);
    r &= r.rotate_right(2);
    r &= r.rotate_right(4);
    r &= r.rotate_right(1);
    r != 0
}

/// The score of a corner: the summed excess over the threshold of its
/// brighter circle pixels when it has a bright arc, else of its darker ones.
#[inline(always)]
fn arc_score(img: &[u8], i: usize, offs: &[isize; 16], t: i16, bright: bool) -> u32 {
    let p = img[i] as i16;
    let mut sum = 0u32;
    for &o in offs {
        let v = img[(i as isize + o) as usize] as i16;
        if bright && v > p + t {
            sum += (v - p - t) as u32;
        } else if !bright && v < p - t {
            sum += (p - t - v) as u32;
        }
    }
    sum.max(1)
}

/// Calls `f(x, y, score)` for the 3x3 maxima of `score` in the ranges.
#[inline(always)]
fn maxima_in(score: &[u32], w: usize, xr: (usize, usize), yr: (usize, usize), mut f: impl FnMut(usize, usize, u32)) {
    for y in yr.0..yr.1 {
        for x in xr.0..xr.1 {
            let i = y * w + x;
            let s = score[i];
            if s == 0 {
                continue;
            }
            // Strict on one side so that equal neighbours keep one corner.
            let up = &score[i - w - 1..i - w + 2];
            let dn = &score[i + w - 1..i + w + 2];
            if s >= up[0]
                && s >= up[1]
                && s >= up[2]
                && s >= score[i - 1]
                && s > score[i + 1]
                && s > dn[0]
                && s > dn[1]
                && s > dn[2]
            {
                f(x, y, s);
            }
        }
    }
}

/// FAST-9 test at pixel index `i`: `Some(score)` when 9 contiguous circle
/// pixels are all brighter than p + t or all darker than p - t. The
/// pixel-at-a-time reference that [`scores_in`] is tested against.
#[cfg(test)]
fn fast_score(img: &[u8], i: usize, offs: &[isize; 16], t: u8) -> Option<u32> {
    let p = img[i] as i32;
    let t = t.max(1) as i32;
    let at = |k: usize| img[(i as isize + offs[k]) as usize] as i32;
    // Any 9-arc covers pixel 0 or 8, pixel 4 or 12, and two of the four.
    let (a, c) = (at(0), at(8));
    if (a - p).abs() <= t && (c - p).abs() <= t {
        return None;
    }
    let (b, d) = (at(4), at(12));
    if (b - p).abs() <= t && (d - p).abs() <= t {
        return None;
    }
    let nb = (a > p + t) as u32 + (b > p + t) as u32 + (c > p + t) as u32 + (d > p + t) as u32;
    let nd = (a < p - t) as u32 + (b < p - t) as u32 + (c < p - t) as u32 + (d < p - t) as u32;
    if nb < 2 && nd < 2 {
        return None;
    }
    let (mut bright, mut dark) = (0u32, 0u32);
    let (mut sb, mut sd) = (0u32, 0u32);
    for k in 0..16 {
        let v = at(k);
        if v > p + t {
            bright |= 1 << k;
            sb += (v - p - t) as u32;
        } else if v < p - t {
            dark |= 1 << k;
            sd += (p - t - v) as u32;
        }
    }
    let arc9 = |m: u32| {
        let mut r = m | (m << 16);
        for _ in 0..8 {
            r &= r >> 1;
        }
        r & 0xFFFF != 0 || (r >> 16) != 0
    };
    let hit_b = arc9(bright);
    let hit_d = arc9(dark);
    match (hit_b, hit_d) {
        (true, _) => Some(sb.max(1)),
        (false, true) => Some(sd.max(1)),
        _ => None,
    }
}

/// Keeps `want` corners spread over cells: in each cell the corners that
/// pass the initial threshold, or all when none does; then rounds of "the
/// next best of every cell" until `want` are taken.
pub(super) fn bucket(
    cands: &[(u32, u32, u32, bool)],
    w: usize,
    h: usize,
    cell: usize,
    want: usize,
) -> Vec<(u32, u32, u32)> {
    let g = CellGrid::new(w, h, cell);
    let mut cells: Vec<Vec<(u32, u32, u32)>> = vec![Vec::new(); g.nx * g.ny];
    let mut strong_in = vec![false; g.nx * g.ny];
    for &(x, y, _, strong) in cands {
        if strong {
            strong_in[g.of(x as usize, y as usize)] = true;
        }
    }
    for &(x, y, s, strong) in cands {
        let c = g.of(x as usize, y as usize);
        if strong || !strong_in[c] {
            cells[c].push((x, y, s));
        }
    }
    for c in &mut cells {
        c.sort_unstable_by_key(|k| std::cmp::Reverse(k.2));
    }
    let mut out = Vec::with_capacity(want);
    let mut rank = 0;
    loop {
        let mut any = false;
        for c in &cells {
            if let Some(&k) = c.get(rank) {
                any = true;
                if out.len() < want {
                    out.push(k);
                }
            }
        }
        rank += 1;
        if !any || out.len() >= want {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::orb::tests::blobs;

    #[test]
    fn fast_fires_at_a_square_corner_and_nowhere_else() {
        let (w, h) = (64, 64);
        let mut img = vec![20u8; w * h];
        for y in 32..h {
            for x in 32..w {
                img[y * w + x] = 200;
            }
        }
        let (mut score, mut out) = (Vec::new(), Vec::new());
        detect_fast(&img, w, h, 20, 20, 30, &mut score, &mut out);
        assert!(!out.is_empty(), "no corner found");
        for &(x, y, s, strong) in &out {
            assert!((x as i32 - 32).abs() <= 2 && (y as i32 - 32).abs() <= 2, "corner at ({x}, {y})");
            assert!(s > 0 && strong);
        }
        // A flat image and a straight edge have none.
        out.clear();
        let mut edge = vec![20u8; w * h];
        edge.iter_mut().enumerate().filter(|(i, _)| i % w >= 32).for_each(|(_, v)| *v = 200);
        detect_fast(&edge, w, h, 20, 20, 30, &mut score, &mut out);
        assert!(out.is_empty(), "edge gave corners {out:?}");
    }

    #[test]
    fn arc9_test_agrees_with_brute_force_on_every_mask() {
        for m in 0..=u16::MAX {
            let brute = (0..16).any(|i| (0..9).all(|j| m >> ((i + j) % 16) & 1 == 1));
            assert_eq!(has_arc9(m), brute, "mask {m:016b}");
        }
    }

    #[test]
    fn row_scores_equal_the_pixel_at_a_time_fast_test() {
        let (w, h) = (64, 48);
        let img = blobs(w, h, 7);
        // Grain on top of the blobs, as Doom's textures have.
        let img: Vec<u8> = img
            .iter()
            .enumerate()
            .map(|(i, &v)| v.saturating_add(((i as u32).wrapping_mul(2654435761) >> 28) as u8 * 3))
            .collect();
        let offs: [isize; 16] = CIRCLE.map(|(dx, dy)| dy as isize * w as isize + dx as isize);
        for t in [7u8, 20] {
            let mut score = vec![0u32; w * h];
            scores_in(&img, w, &offs, t, (3, w - 3), (3, h - 3), &mut score);
            let mut corners = 0;
            for y in 3..h - 3 {
                for x in 3..w - 3 {
                    let want = fast_score(&img, y * w + x, &offs, t).unwrap_or(0);
                    assert_eq!(score[y * w + x], want, "pixel ({x}, {y}) at t {t}");
                    corners += usize::from(want > 0);
                }
            }
            assert!(corners > 10, "the test image has corners at t {t}: {corners}");
            // Ranges as the per-cell retry passes them: narrower than a
            // block (read past their end) and a block and a bit (the last
            // block overlaps the one before); pixels outside keep a marker.
            for xr in [(20, 25), (9, 50)] {
                let mut score = vec![u32::MAX; w * h];
                scores_in(&img, w, &offs, t, xr, (17, 31), &mut score);
                for y in 0..h {
                    for x in 0..w {
                        let inside = (xr.0..xr.1).contains(&x) && (17..31).contains(&y);
                        let want = if inside { fast_score(&img, y * w + x, &offs, t).unwrap_or(0) } else { u32::MAX };
                        assert_eq!(score[y * w + x], want, "pixel ({x}, {y}) at t {t}, range {xr:?}");
                    }
                }
            }
        }
    }
}
