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

mod brief;
mod fast;
mod image;

use serde::{Deserialize, Serialize};

use self::brief::describe;
use self::fast::{bucket, detect_fast};
use self::image::gaussian7;
pub use self::image::resize_bilinear;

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

    /// A smooth pseudo-random pattern: a few Gaussian blobs.
    pub(super) fn blobs(w: usize, h: usize, seed: u64) -> Vec<u8> {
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
