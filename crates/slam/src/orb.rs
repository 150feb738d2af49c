//! ORB features as ORB-SLAM2 extracts them (`ORBextractor.cc`): an image
//! pyramid (8 levels, scale 1.2), oriented FAST-9 with two thresholds per
//! grid cell (a cell with no corner at the initial threshold is searched
//! again at the minimum one), bucketing so that the features spread over
//! the image and the levels, the intensity-centroid orientation, and a
//! 256-bit steered BRIEF descriptor computed on a Gaussian-blurred level.
//!
//! Differences from ORB-SLAM2, each for a reason:
//! - Bucketing takes the best corners of every 30-pixel cell in rounds
//!   (best of each cell, then second best, ...) instead of the quadtree
//!   split: the same spread, simpler, and no per-frame allocation of nodes.
//! - The BRIEF test pattern is generated (isotropic Gaussian, sigma² =
//!   S²/25 as in BRIEF's G II, clipped to the 31-pixel disc, fixed seed)
//!   rather than ORB's learned table; steering rotates it per keypoint.
//! - The FAST score is the sum of absolute differences beyond the
//!   threshold over the arc's side (FAST's own SAD score), not OpenCV's
//!   "largest threshold that still passes", which costs a search.
//! - The minimum threshold defaults to 5 (ORB-SLAM2: 7): Doom textures
//!   are flat (OpenCV FAST 20 found ~550 corners on deathmatch frames).
//!
//! Speed: the extractor is written by hand (the kornia-imgproc one took
//! 25 ms a frame). Its pixel loops are plain Rust shaped so that the
//! compiler vectorises them, and the costly ones (the FAST pass, the
//! pyramid's resize, the blur, orientation and descriptors) are compiled
//! twice by `multiversion`, for the baseline x86-64 and for
//! AVX2, the one picked at run time (`results/orb-speed.json`: 3.0 →
//! 2.06 ms a 320x240 frame, the same features bit for bit; OpenCV's ORB
//! 2.04 ms with 570 features against our 908).

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Hamming distance between two descriptors.
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    (a[0] ^ b[0]).count_ones() + (a[1] ^ b[1]).count_ones() + (a[2] ^ b[2]).count_ones() + (a[3] ^ b[3]).count_ones()
}

/// Extractor settings (defaults: ORB-SLAM2's, except `min_threshold`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrbConfig {
    /// Features wanted over all levels (default 1000).
    pub n_features: usize,
    /// Pyramid levels (default 8).
    pub n_levels: usize,
    /// Scale between consecutive levels (default 1.2).
    pub scale_factor: f32,
    /// FAST threshold tried first in each cell (default 20).
    pub ini_threshold: u8,
    /// FAST threshold for cells with no corner at the first (default 5).
    pub min_threshold: u8,
    /// Side of a bucketing cell in pixels of its level (default 30).
    pub cell: usize,
}

impl Default for OrbConfig {
    fn default() -> Self {
        Self { n_features: 1000, n_levels: 8, scale_factor: 1.2, ini_threshold: 20, min_threshold: 5, cell: 30 }
    }
}

/// One oriented keypoint. Coordinates are in level-0 pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyPoint {
    /// Column in level-0 pixels.
    pub x: f32,
    /// Row in level-0 pixels.
    pub y: f32,
    /// Pyramid level the corner was found on.
    pub level: u8,
    /// Orientation in radians (intensity centroid).
    pub angle: f32,
    /// FAST score (sum of absolute differences beyond the threshold).
    pub score: u32,
}

/// The features of one frame: keypoints and their descriptors, index-aligned.
#[derive(Clone, Debug, Default)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<KeyPoint>,
    /// Descriptors, `descriptors[i]` belongs to `keypoints[i]`.
    pub descriptors: Vec<Descriptor>,
}

/// One pyramid level: a grey image and its blurred copy.
#[derive(Clone, Debug, Default)]
pub struct Level {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Grey pixels, row-major.
    pub image: Vec<u8>,
    /// Gaussian-blurred (7x7, sigma 2) pixels for the descriptor.
    blurred: Vec<u8>,
}

/// Distance from a level's border inside which no keypoint is kept: the
/// orientation disc (radius 15) and the steered pattern (radius <= 15,
/// rounded) must stay inside the image.
pub const BORDER: usize = 17;
const HALF_PATCH: i32 = 15;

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

/// The ORB extractor; keeps its buffers between frames.
#[derive(Clone, Debug)]
pub struct OrbExtractor {
    cfg: OrbConfig,
    levels: Vec<Level>,
    /// Features wanted per level (geometric, as ORB-SLAM2).
    per_level: Vec<usize>,
    score: Vec<u32>,
    tmp16: Vec<u16>,
}

/// Level sizes of the pyramid for an image: level l is the image scaled by
/// `1 / scale^l`, rounded (as ORB-SLAM2's `cvRound`).
pub fn pyramid_sizes(width: usize, height: usize, n_levels: usize, scale: f32) -> Vec<(usize, usize)> {
    (0..n_levels)
        .map(|l| {
            let s = scale.powi(l as i32);
            ((width as f32 / s).round() as usize, (height as f32 / s).round() as usize)
        })
        .collect()
}

impl OrbExtractor {
    /// An extractor with the given settings.
    ///
    /// # Panics
    /// If `n_levels` is 0, `scale_factor <= 1` or `cell` is 0.
    pub fn new(cfg: OrbConfig) -> Self {
        assert!(cfg.n_levels > 0 && cfg.scale_factor > 1.0 && cfg.cell > 0, "bad ORB config {cfg:?}");
        let f = 1.0 / cfg.scale_factor;
        let mut per_level = Vec::with_capacity(cfg.n_levels);
        let first = cfg.n_features as f32 * (1.0 - f) / (1.0 - f.powi(cfg.n_levels as i32));
        let mut sum = 0;
        for l in 0..cfg.n_levels - 1 {
            let n = (first * f.powi(l as i32)).round() as usize;
            per_level.push(n);
            sum += n;
        }
        per_level.push(cfg.n_features.saturating_sub(sum));
        Self { cfg, levels: Vec::new(), per_level, score: Vec::new(), tmp16: Vec::new() }
    }

    /// The settings.
    pub fn config(&self) -> &OrbConfig {
        &self.cfg
    }

    /// The pyramid of the last extracted frame.
    pub fn levels(&self) -> &[Level] {
        &self.levels
    }

    /// Scale of a level relative to level 0 (`scale_factor^level`).
    pub fn level_scale(&self, level: u8) -> f32 {
        self.cfg.scale_factor.powi(level as i32)
    }

    /// Extracts features from a grey image.
    ///
    /// # Panics
    /// If `gray.len() != width * height`.
    pub fn extract(&mut self, gray: &[u8], width: usize, height: usize) -> Features {
        assert_eq!(gray.len(), width * height, "image size does not match {width}x{height}");
        self.build_pyramid(gray, width, height);
        let mut out = Features::default();
        let mut cands: Vec<(u32, u32, u32, bool)> = Vec::new();
        for l in 0..self.levels.len() {
            let want = self.per_level[l];
            let (w, h) = (self.levels[l].width, self.levels[l].height);
            if w <= 2 * BORDER || h <= 2 * BORDER || want == 0 {
                continue;
            }
            cands.clear();
            detect_fast(
                &self.levels[l].image,
                w,
                h,
                self.cfg.min_threshold,
                self.cfg.ini_threshold,
                self.cfg.cell,
                &mut self.score,
                &mut cands,
            );
            let picked = bucket(&cands, w, h, self.cfg.cell, want);
            // Level pixel centres in level-0 pixels: the resize is
            // centre-aligned, so x0 = (x + 0.5) * W0 / W - 0.5 (ORB-SLAM2
            // uses x * 1.2^l, off by up to 1.3 px at level 7).
            let scale = (width as f32 / w as f32, height as f32 / h as f32);
            describe(&self.levels[l], l as u8, scale, &picked, &mut out);
        }
        out
    }

    fn build_pyramid(&mut self, gray: &[u8], width: usize, height: usize) {
        let sizes = pyramid_sizes(width, height, self.cfg.n_levels, self.cfg.scale_factor);
        self.levels.resize_with(sizes.len(), Level::default);
        for (l, &(w, h)) in sizes.iter().enumerate() {
            let mut img = std::mem::take(&mut self.levels[l].image);
            if l == 0 {
                img.clear();
                img.extend_from_slice(gray);
            } else {
                let prev = &self.levels[l - 1];
                resize_bilinear(&prev.image, prev.width, prev.height, w, h, &mut img);
            }
            let mut blurred = std::mem::take(&mut self.levels[l].blurred);
            gaussian7(&img, w, h, &mut self.tmp16, &mut blurred);
            self.levels[l] = Level { width: w, height: h, image: img, blurred };
        }
    }
}

/// Orients and describes a level's picked corners (x, y, score), pushing
/// them to `out` in level-0 pixels (`scale`: level-0 pixels per level
/// pixel, x and y).
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn describe(lv: &Level, level: u8, scale: (f32, f32), picked: &[(u32, u32, u32)], out: &mut Features) {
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

/// Bilinear resize (fixed point, pixel-centre aligned, as OpenCV's
/// INTER_LINEAR). Separable: each output row first blends its two source
/// rows over the whole width (contiguous, so vectorised), then picks and
/// blends two columns of that per output pixel; the same integer sums as
/// blending the four pixels at once, so the same bytes (the extraction
/// 2.46 -> 2.31 ms a frame).
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub fn resize_bilinear(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize, out: &mut Vec<u8>) {
    out.clear();
    out.resize(dw * dh, 0);
    let (fx, fy) = (sw as f32 / dw as f32, sh as f32 / dh as f32);
    let map = |i: usize, f: f32, n: usize| -> (usize, usize, u32) {
        let p = ((i as f32 + 0.5) * f - 0.5).max(0.0);
        let i0 = (p as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        let w1 = ((p - i0 as f32) * 256.0).round() as u32;
        (i0, i1, w1.min(256))
    };
    let xs: Vec<(usize, usize, u32)> = (0..dw).map(|i| map(i, fx, sw)).collect();
    // 255 * 256 fits a u16: the vertical blend before its rounding.
    let mut col = vec![0u16; sw];
    for y in 0..dh {
        let (y0, y1, wy) = map(y, fy, sh);
        let (r0, r1) = (&src[y0 * sw..(y0 + 1) * sw], &src[y1 * sw..(y1 + 1) * sw]);
        let (w0, w1) = (256 - wy as u16, wy as u16);
        for ((c, &a), &b) in col.iter_mut().zip(r0).zip(r1) {
            *c = u16::from(a) * w0 + u16::from(b) * w1;
        }
        let row = &mut out[y * dw..(y + 1) * dw];
        for (o, &(x0, x1, wx)) in row.iter_mut().zip(&xs) {
            let v = u32::from(col[x0]) * (256 - wx) + u32::from(col[x1]) * wx;
            *o = ((v + (1 << 15)) >> 16) as u8;
        }
    }
}

/// 7x7 Gaussian blur, sigma 2 (ORB-SLAM2 blurs each level before BRIEF),
/// separable, integer weights summing to 256, borders replicated.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn gaussian7(src: &[u8], w: usize, h: usize, tmp: &mut Vec<u16>, out: &mut Vec<u8>) {
    const K: [u32; 7] = [18, 34, 49, 54, 49, 34, 18];
    tmp.clear();
    tmp.resize(w * h, 0);
    out.clear();
    out.resize(w * h, 0);
    let clampi = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let tap = |r: &[u8], x: usize| -> u16 {
        K.iter().enumerate().map(|(k, &kw)| kw * r[clampi(x as isize + k as isize - 3, r.len())] as u32).sum::<u32>()
            as u16
    };
    for (r, t) in src.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
        for (tv, win) in t[3..w - 3].iter_mut().zip(r.windows(7)) {
            let a = |k: usize| win[k] as u32;
            *tv = (18 * (a(0) + a(6)) + 34 * (a(1) + a(5)) + 49 * (a(2) + a(4)) + 54 * a(3)) as u16;
        }
        for x in (0..3).chain(w - 3..w) {
            t[x] = tap(r, x);
        }
    }
    for y in 0..h {
        let rows: [&[u16]; 7] = std::array::from_fn(|k| {
            let r = clampi(y as isize + k as isize - 3, h);
            &tmp[r * w..(r + 1) * w]
        });
        let o = &mut out[y * w..(y + 1) * w];
        for (x, ov) in o.iter_mut().enumerate() {
            let a = |k: usize| rows[k][x] as u32;
            let acc = K[0] * (a(0) + a(6)) + K[1] * (a(1) + a(5)) + K[2] * (a(2) + a(4)) + K[3] * a(3);
            *ov = ((acc + (1 << 15)) >> 16) as u8;
        }
    }
}

/// FAST-9 over a level, per bucketing cell as ORB-SLAM2: corners at the
/// initial threshold `ini` over the whole level, then at `min` inside the
/// cells that got none. Pushes (x, y, score, found at `ini`) for every
/// corner that is a 3x3 local maximum of its score.
#[allow(clippy::too_many_arguments)]
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn detect_fast(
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
fn bucket(cands: &[(u32, u32, u32, bool)], w: usize, h: usize, cell: usize, want: usize) -> Vec<(u32, u32, u32)> {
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

    #[test]
    fn pyramid_sizes_and_feature_split_match_orb_slam2() {
        let s = pyramid_sizes(320, 240, 8, 1.2);
        assert_eq!(s[0], (320, 240));
        assert_eq!(s[1], (267, 200));
        assert_eq!(s[7], (89, 67));
        let e = OrbExtractor::new(OrbConfig::default());
        assert_eq!(e.per_level.iter().sum::<usize>(), 1000);
        assert_eq!(e.per_level[0], 217); // 1000 (1 - 1/1.2) / (1 - 1.2^-8)
        assert!(e.per_level.windows(2).all(|w| w[0] >= w[1]));
    }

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

    /// A smooth pseudo-random pattern: a few Gaussian blobs.
    fn blobs(w: usize, h: usize, seed: u64) -> Vec<u8> {
        let mut r = slamdoom_core::rng::Rng::new(seed);
        let b: Vec<(f64, f64, f64, f64)> = (0..40)
            .map(|_| (r.unit() * w as f64, r.unit() * h as f64, 2.0 + r.unit() * 5.0, r.unit() * 200.0 - 100.0))
            .collect();
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let v: f64 = b
                    .iter()
                    .map(|&(bx, by, s, a)| {
                        a * (-((x as f64 - bx).powi(2) + (y as f64 - by).powi(2)) / (2.0 * s * s)).exp()
                    })
                    .sum();
                img[y * w + x] = (128.0 + v).clamp(0.0, 255.0) as u8;
            }
        }
        img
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

    #[test]
    fn resize_equals_the_four_pixel_blend() {
        let (sw, sh) = (77, 53);
        let src = blobs(sw, sh, 3);
        for (dw, dh) in [(64, 44), (31, 20), (77, 53)] {
            let mut out = Vec::new();
            resize_bilinear(&src, sw, sh, dw, dh, &mut out);
            let map = |i: usize, src_n: usize, dst_n: usize| {
                let p = ((i as f32 + 0.5) * (src_n as f32 / dst_n as f32) - 0.5).max(0.0);
                let i0 = (p as usize).min(src_n - 1);
                (i0, (i0 + 1).min(src_n - 1), (((p - i0 as f32) * 256.0).round() as u32).min(256))
            };
            for y in 0..dh {
                let (y0, y1, wy) = map(y, sh, dh);
                for x in 0..dw {
                    let (x0, x1, wx) = map(x, sw, dw);
                    let px = |yy: usize, xx: usize| u32::from(src[yy * sw + xx]);
                    let top = px(y0, x0) * (256 - wx) + px(y0, x1) * wx;
                    let bot = px(y1, x0) * (256 - wx) + px(y1, x1) * wx;
                    let want = ((top * (256 - wy) + bot * wy + (1 << 15)) >> 16) as u8;
                    assert_eq!(out[y * dw + x], want, "pixel ({x}, {y}) of {dw}x{dh}");
                }
            }
        }
    }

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

    #[test]
    fn extractor_spreads_features_over_levels_and_space() {
        let (w, h) = (320, 240);
        let img = blobs(w, h, 21);
        let mut e = OrbExtractor::new(OrbConfig::default());
        let f = e.extract(&img, w, h);
        assert_eq!(f.keypoints.len(), f.descriptors.len());
        assert!(f.keypoints.len() > 150, "only {} keypoints", f.keypoints.len());
        assert!(f.keypoints.len() <= 1000);
        let levels: std::collections::BTreeSet<u8> = f.keypoints.iter().map(|k| k.level).collect();
        assert!(levels.len() >= 5, "levels {levels:?}");
        // Every quadrant has features.
        for (qx, qy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let n = f.keypoints.iter().filter(|k| (k.x >= 160.0) as i32 == qx && (k.y >= 120.0) as i32 == qy).count();
            assert!(n > 10, "quadrant ({qx}, {qy}) has {n}");
        }
        // Deterministic.
        let g = e.extract(&img, w, h);
        assert_eq!(f.keypoints, g.keypoints);
        assert_eq!(f.descriptors, g.descriptors);
    }
}
