//! From depth pixels to world points: the engine's surface-dependent depth
//! conversion, a per-pixel surface rule, masks, and back-projection through
//! the camera K and a pose.

use serde::{Deserialize, Serialize};
use slamdoom_core::{Intrinsics, Observation, Pose};

use crate::{Error, Result};

pub use slamdoom_core::depth::{DepthModel, Surface, WALL_SATURATION, classify};

/// The depth byte the engine writes for decals (blood splats, scorch marks
/// on walls) whatever their distance: measured on deathmatch frames, where
/// a blood splat on a wall 10 units away read 64 (465 units) inside a wall
/// of bytes 1-5, sending its points far outside the level.
pub const DECAL_DEPTH: u8 = 64;

/// Marks the decal pixels of one row: maximal runs of [`DECAL_DEPTH`]
/// (and 0) whose depth jumps by more than 2 bytes at either end (a real
/// surface at that depth continues smoothly into its neighbours; a decal
/// is a flat 64 inside whatever wall carries it). Bytes 0 (bullet holes
/// read 0) and other 64s are looked past to find the ends.
pub fn mark_decals(row: &[u8], out: &mut [bool]) {
    out.iter_mut().for_each(|o| *o = false);
    let n = row.len();
    let mut u = 0;
    while u < n {
        if row[u] != DECAL_DEPTH {
            u += 1;
            continue;
        }
        let start = u;
        while u < n && (row[u] == DECAL_DEPTH || row[u] == 0) {
            u += 1;
        }
        let context = |d: &&u8| **d != 0 && **d != DECAL_DEPTH;
        let left = row[..start].iter().rev().find(context);
        let right = row[u..].iter().find(context);
        let jump = |d: Option<&u8>| d.is_some_and(|&d| d.abs_diff(DECAL_DEPTH) > 2);
        if jump(left) || jump(right) {
            out[start..u].iter_mut().for_each(|o| *o = true);
        }
    }
}

/// Which pixels to leave out of the map besides those without usable depth.
#[derive(Clone, Copy, Debug)]
pub enum Mask<'a> {
    /// Keep every pixel.
    None,
    /// Oracle masking from the engine's labels buffer: drop every pixel
    /// that shows an object. In ViZDoom 1.3 the buffer holds 0 for walls and
    /// 1 for floors and ceilings (measured: 1 covers about 40% of a
    /// deathmatch frame and is in no label list), 255 for the player's own
    /// weapon and the listed values for objects: everything but 0 and 1 is
    /// masked.
    Labels(&'a [u8]),
    /// Detection boxes, `[left, top, width, height]` in pixels (the future
    /// detector's output): every pixel inside a box is dropped.
    Boxes(&'a [[u16; 4]]),
}

/// One frame of depth with the pose it was taken from.
#[derive(Clone, Copy, Debug)]
pub struct DepthFrame<'a> {
    /// Depth bytes, row-major, `width * height`.
    pub depth: &'a [u8],
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// The camera's pose (feet position and yaw; the eye is
    /// [`BackProjectConfig::eye_height`] above `pose.z`).
    pub pose: Pose,
}

impl<'a> DepthFrame<'a> {
    /// The depth frame of an observation, at its ground-truth pose.
    pub fn from_observation(obs: &'a Observation) -> Result<Self> {
        let depth = obs.depth.as_deref().ok_or(Error::MissingBuffer("depth buffer"))?;
        let f = Self { depth, width: obs.width, height: obs.height, pose: obs.pose };
        f.check()?;
        Ok(f)
    }

    /// Checks the buffer against the frame size.
    pub fn check(&self) -> Result<()> {
        let expected = self.width * self.height;
        if self.depth.len() != expected || expected == 0 {
            return Err(Error::BufferSize { what: "depth buffer", got: self.depth.len(), expected });
        }
        Ok(())
    }
}

/// How pixels become points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackProjectConfig {
    /// Eye above the feet (`pose.z`), map units. Default 41, Doom's view
    /// height. Measured: with 41, deathmatch floors come out a median 1.1
    /// units high and ceilings 1.6 low (floor and ceiling agree on a z
    /// scale about 1% larger and an eye at 40.3); the top-down projection
    /// works relative to the observed floor, so this offset cancels there.
    pub eye_height: f64,
    /// Points farther than this z-depth are dropped, map units. Default
    /// 920: the range where wall depth saturates, so floors are integrated
    /// exactly as far as walls can be seen (this also bounds the explored
    /// area of the evaluation).
    pub max_range: f64,
    /// Rows between a pixel and the neighbours that [`classify`] compares
    /// (default 4: chosen on deathmatch seeds 4-5 among 2-5, and the
    /// per-pixel study of `core::depth::classify`).
    pub classify_gap: usize,
    /// Integrate ceiling (and sky) points too. Default false: the top-down
    /// projection never uses them (walls are found relative to the floor),
    /// and dropping them halves the points per frame.
    pub ceilings: bool,
    /// Use every `stride`-th pixel in both directions (default 1: all).
    pub stride: usize,
    /// A pixel below the horizon that [`classify`] calls a wall but whose
    /// point lies within this many units of the player's own floor height
    /// (`pose.z`) is a floor (default 8): near the camera a floor's depth
    /// byte is constant over several rows, and the projection needs floor
    /// points to know where the floor is. 0 turns the rule off.
    pub floor_snap: f64,
    /// Integrate a frame only after `pose.z` has stayed the same (within
    /// half a unit) for this many frames before it (default 2). Doom's view
    /// height lags a change of floor height: on a step up the view drops by
    /// the step and recovers by 1/8 a tic, on a step down the player falls
    /// over several tics, so for a few frames the eye is not at
    /// `pose.z + eye_height` and every point is off in height by up to the
    /// step. Measured: on deathmatch's stairs into the central pit, those
    /// frames put the risers into the wall band (a false ring of walls).
    /// 0 integrates every frame.
    pub settle_frames: usize,
}

impl Default for BackProjectConfig {
    fn default() -> Self {
        Self {
            eye_height: slamdoom_core::doom::EYE_HEIGHT,
            max_range: 920.0,
            classify_gap: 4,
            ceilings: false,
            stride: 1,
            floor_snap: 8.0,
            settle_frames: 2,
        }
    }
}

impl BackProjectConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if !(self.eye_height.is_finite()) {
            return Err(Error::Config(format!("eye_height must be finite, got {}", self.eye_height)));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            return Err(Error::Config(format!("max_range must be positive, got {}", self.max_range)));
        }
        if self.classify_gap == 0 || self.classify_gap > 16 {
            return Err(Error::Config(format!("classify_gap must be 1..=16, got {}", self.classify_gap)));
        }
        if !(self.floor_snap.is_finite() && self.floor_snap >= 0.0) {
            return Err(Error::Config(format!("floor_snap must be >= 0, got {}", self.floor_snap)));
        }
        if self.stride == 0 || self.stride > 16 {
            return Err(Error::Config(format!("stride must be 1..=16, got {}", self.stride)));
        }
        Ok(())
    }
}

/// A back-projected pixel in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// World position: x east, y north, z height (map units).
    pub p: [f32; 3],
    /// What the pixel was classified as.
    pub surface: Surface,
    /// Pixel column.
    pub u: u16,
    /// Pixel row.
    pub v: u16,
}

/// Counts of what happened to a frame's pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PixelCounts {
    /// Wall points kept.
    pub walls: usize,
    /// Floor points kept.
    pub floors: usize,
    /// Ceiling points kept.
    pub ceilings: usize,
    /// Pixels dropped by the mask (objects, boxes, the weapon's labels).
    pub masked: usize,
    /// Decal pixels dropped (see [`mark_decals`]).
    pub decals: usize,
    /// Pixels without usable depth (0, saturated) or beyond range, and
    /// ceilings when they are not integrated.
    pub rejected: usize,
}

impl PixelCounts {
    /// Points kept.
    pub fn points(&self) -> usize {
        self.walls + self.floors + self.ceilings
    }

    pub(crate) fn add(&mut self, o: &PixelCounts) {
        self.walls += o.walls;
        self.floors += o.floors;
        self.ceilings += o.ceilings;
        self.masked += o.masked;
        self.decals += o.decals;
        self.rejected += o.rejected;
    }
}

/// Per-frame tables that make back-projection a few multiply-adds a pixel.
pub(crate) struct Projector<'a> {
    frame: &'a DepthFrame<'a>,
    cfg: &'a BackProjectConfig,
    model: DepthModel,
    cy: f64,
    /// Per column: world x and y per unit of z (forward + left offset).
    col_x: Vec<f32>,
    col_y: Vec<f32>,
    /// Per row: height drop per unit of z, (v - cy) / fy.
    row_h: Vec<f32>,
    origin: [f32; 3],
    /// The player's own floor height, and the snap distance to it.
    feet: f32,
    snap: f32,
    /// Per-pixel mask (true = drop), when the mask needs one.
    boxes: Option<Vec<bool>>,
    labels: Option<&'a [u8]>,
}

impl<'a> Projector<'a> {
    pub(crate) fn new(frame: &'a DepthFrame<'a>, mask: Mask<'a>, cfg: &'a BackProjectConfig) -> Result<Self> {
        frame.check()?;
        let (w, h) = (frame.width, frame.height);
        let k = Intrinsics::vizdoom(w, h);
        let (c, s) = frame.pose.heading();
        let (mut col_x, mut col_y) = (Vec::with_capacity(w), Vec::with_capacity(w));
        for u in 0..w {
            let left = (k.cx - u as f64) / k.fx;
            col_x.push((c - left * s) as f32);
            col_y.push((s + left * c) as f32);
        }
        let row_h = (0..h).map(|v| ((v as f64 - k.cy) / k.fy) as f32).collect();
        let (mut boxes, mut labels) = (None, None);
        match mask {
            Mask::None => {}
            Mask::Labels(l) => {
                if l.len() != w * h {
                    return Err(Error::BufferSize { what: "labels buffer", got: l.len(), expected: w * h });
                }
                labels = Some(l);
            }
            Mask::Boxes(list) => {
                let mut m = vec![false; w * h];
                for &[x, y, bw, bh] in list {
                    let (x0, y0) = (x as usize, y as usize);
                    let (x1, y1) = ((x0 + bw as usize).min(w), (y0 + bh as usize).min(h));
                    for row in y0.min(h)..y1 {
                        m[row * w + x0.min(x1)..row * w + x1].iter_mut().for_each(|b| *b = true);
                    }
                }
                boxes = Some(m);
            }
        }
        let p = frame.pose;
        Ok(Self {
            frame,
            cfg,
            model: DepthModel::for_rows(h),
            cy: k.cy,
            col_x,
            col_y,
            row_h,
            origin: [p.x as f32, p.y as f32, (p.z + cfg.eye_height) as f32],
            feet: p.z as f32,
            snap: cfg.floor_snap as f32,
            boxes,
            labels,
        })
    }

    /// The eye in the world frame.
    #[allow(dead_code)]
    pub(crate) fn origin(&self) -> [f32; 3] {
        self.origin
    }

    /// Calls `f` for every kept pixel of rows `rows` (subsampled by the
    /// stride), returning the counts.
    #[inline]
    pub(crate) fn rows(&self, rows: std::ops::Range<usize>, mut f: impl FnMut(SurfacePoint)) -> PixelCounts {
        let (w, h) = (self.frame.width, self.frame.height);
        let depth = self.frame.depth;
        let st = self.cfg.stride;
        let max = self.cfg.max_range as f32;
        let mut n = PixelCounts::default();
        let mut decal = vec![false; w];
        for v in rows.filter(|v| v % st == 0) {
            let rh = self.row_h[v];
            mark_decals(&depth[v * w..(v + 1) * w], &mut decal);
            for u in (0..w).step_by(st) {
                let i = v * w + u;
                let dropped = match (self.labels, &self.boxes) {
                    (Some(l), _) => l[i] > 1,
                    (None, Some(b)) => b[i],
                    (None, None) => false,
                };
                if dropped {
                    n.masked += 1;
                    continue;
                }
                if decal[u] {
                    n.decals += 1;
                    continue;
                }
                let Some(mut surface) = classify(depth, w, h, u, v, self.cfg.classify_gap, self.cy) else {
                    n.rejected += 1;
                    continue;
                };
                if surface == Surface::Ceiling && !self.cfg.ceilings {
                    n.rejected += 1;
                    continue;
                }
                let d = depth[i];
                let mut z = (if surface == Surface::Wall { self.model.wall(d) } else { self.model.flat(d) }) as f32;
                if surface == Surface::Wall && rh > 0.0 && (self.origin[2] - z * rh - self.feet).abs() < self.snap {
                    surface = Surface::Floor;
                    z = self.model.flat(d) as f32;
                }
                if z > max {
                    n.rejected += 1;
                    continue;
                }
                match surface {
                    Surface::Wall => n.walls += 1,
                    Surface::Floor => n.floors += 1,
                    Surface::Ceiling => n.ceilings += 1,
                }
                let o = self.origin;
                f(SurfacePoint {
                    p: [o[0] + z * self.col_x[u], o[1] + z * self.col_y[u], o[2] - z * rh],
                    surface,
                    u: u as u16,
                    v: v as u16,
                });
            }
        }
        n
    }
}

/// Back-projects a whole frame (serially; the fusion does this in parallel
/// bands without collecting the points).
pub fn back_project(
    frame: &DepthFrame,
    mask: Mask,
    cfg: &BackProjectConfig,
) -> Result<(Vec<SurfacePoint>, PixelCounts)> {
    cfg.validate()?;
    let p = Projector::new(frame, mask, cfg)?;
    let mut out = Vec::new();
    let n = p.rows(0..frame.height, |pt| out.push(pt));
    Ok((out, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_formulas_known_values() {
        let m = DepthModel::for_rows(240);
        assert!((m.wall(100) - 723.051).abs() < 1e-3);
        assert!((m.flat(0) - 14.794).abs() < 1e-3);
        assert!((m.flat(100) - 729.104).abs() < 0.01);
        assert!((m.sprite(10) - 77.9).abs() < 1e-3);
        // The same bytes at every height of 240 rows or more.
        assert_eq!(DepthModel::for_rows(480).wall(200), m.wall(200));
    }

    #[test]
    fn decal_runs_inside_another_depth_are_marked() {
        let row = [3, 3, 64, 64, 0, 64, 3, 63, 64, 64, 65, 66, 64, 64];
        let mut out = [false; 14];
        mark_decals(&row, &mut out);
        // The first run (with the 0 inside it) sits in a wall of 3; the
        // second continues 63 -> 65 smoothly (a real wall at that depth);
        // the last one ends the row after a smooth 66.
        let want = [false, false, true, true, true, true, false, false, false, false, false, false, false, false];
        assert_eq!(out, want);
        // Runs separated by holes, reaching the edge: still inside a wall of 5.
        let row = [64, 64, 0, 0, 64, 5, 5];
        let mut out = [false; 7];
        mark_decals(&row, &mut out);
        assert_eq!(out, [true, true, true, true, true, false, false]);
    }
}
