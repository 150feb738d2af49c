//! Where a detected object stands: its box, the depth inside it and the
//! camera's pose.
//!
//! ViZDoom draws a sprite as a billboard facing the view plane, so every
//! pixel of an object has one z-depth, its distance along the view axis
//! (`slamdoom_core::DepthModel::sprite` turns the byte into units). Inside
//! a box the object's pixels are the nearest large group of equal bytes:
//! the background behind it is farther (a wall seen face-on is one other
//! byte, a floor a new byte every row), an occluder in front is rare. The
//! object's pixels then give its image column (their mean) and so its
//! bearing, and the world position follows from K and the pose.

use slamdoom_core::{DepthModel, Intrinsics, Pose};
use slamdoom_detect::BBox;

/// Fewest pixels at the object's byte for a placement.
pub const MIN_PIXELS: usize = 3;

/// A byte counts as the object's when it has at least this share of the
/// box's most frequent byte.
pub const NEAR_SHARE: f64 = 0.25;

/// The world position (x, y) of the object in `bbox`, seen in a frame with
/// this `depth` buffer from `pose` through `k`; `None` when the box holds
/// too few pixels with depth.
pub fn place(bbox: &BBox, depth: &[u8], k: &Intrinsics, model: &DepthModel, pose: &Pose) -> Option<(f64, f64)> {
    let (w, h) = (k.width, k.height);
    let byte = object_byte(bbox, depth, w, h)?;
    let (x0, x1, y0, y1) = clip(bbox, w, h);
    // The object's pixels: its byte and the next (a sprite edge can round
    // either way); their mean column is its bearing.
    let (mut n, mut su) = (0usize, 0f64);
    for v in y0..y1 {
        for u in x0..x1 {
            let d = depth[v * w + u];
            if d == byte || d == byte.saturating_add(1) {
                n += 1;
                su += u as f64;
            }
        }
    }
    // Pixel u is centred on u in K (cx = 159.5 is the middle of 320).
    let u = su / n.max(1) as f64;
    let z = model.sprite(byte);
    let (forward, left, _) = k.back_project(u, (y0 + y1) as f64 / 2.0, z);
    Some(pose.to_world(forward, left))
}

/// The box clipped to a `w x h` frame: column and row ranges.
fn clip(bbox: &BBox, w: usize, h: usize) -> (usize, usize, usize, usize) {
    let (x0, x1) = ((bbox.x0.max(0.0) as usize).min(w), (bbox.x1.max(0.0).ceil() as usize).min(w));
    let (y0, y1) = ((bbox.y0.max(0.0) as usize).min(h), (bbox.y1.max(0.0).ceil() as usize).min(h));
    (x0, x1, y0, y1)
}

/// The depth byte of the object in `bbox` (module docs: the nearest byte
/// holding at least [`NEAR_SHARE`] of the box's most frequent one); `None`
/// when the box holds too few pixels with depth.
pub fn object_byte(bbox: &BBox, depth: &[u8], w: usize, h: usize) -> Option<u8> {
    let (x0, x1, y0, y1) = clip(bbox, w, h);
    let mut hist = [0usize; 256];
    for v in y0..y1 {
        for &d in &depth[v * w + x0..v * w + x1] {
            hist[d as usize] += 1;
        }
    }
    hist[0] = 0; // the weapon, or nothing
    let top = *hist.iter().max()?;
    if top < MIN_PIXELS {
        return None;
    }
    let need = ((top as f64 * NEAR_SHARE).ceil() as usize).max(MIN_PIXELS);
    (1..256).find(|&d| hist[d] >= need).map(|d| d as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 320x240 frame: a face-on wall at byte 40 behind everything, a
    /// floor below row 160 whose byte grows by row, and a sprite at byte 20
    /// in columns 195..=205 (mean column 200), rows 130..170; the box is a
    /// little wider than the sprite.
    fn frame() -> (Vec<u8>, BBox) {
        let (w, h) = (320, 240);
        let mut d = vec![40u8; w * h];
        for v in 160..h {
            d[v * w..(v + 1) * w].iter_mut().for_each(|p| *p = 20 + (v - 160) as u8);
        }
        for v in 130..170 {
            for u in 195..=205 {
                d[v * w + u] = 20;
            }
        }
        (d, BBox { x0: 190.0, y0: 128.0, x1: 211.0, y1: 171.0 })
    }

    #[test]
    fn a_box_lands_where_its_sprite_depth_and_bearing_put_it() {
        let (depth, b) = frame();
        let k = Intrinsics::vizdoom(320, 240);
        let pose = Pose { x: 100.0, y: 50.0, z: 0.0, yaw: std::f64::consts::FRAC_PI_2 };
        let (x, y) = place(&b, &depth, &k, &DepthModel, &pose).expect("placed");
        // z = 7.35 * 20 + 4.4 = 151.4 forward; left = (159.5 - 200) z / 160
        // = -38.32; facing north, forward is +y and left is -x.
        let z = 7.35 * 20.0 + 4.4;
        let left = (159.5 - 200.0) * z / 160.0;
        assert!((x - (100.0 - left)).abs() < 1e-9, "x {x}");
        assert!((y - (50.0 + z)).abs() < 1e-9, "y {y}");
        assert!((x - 138.32).abs() < 0.01 && (y - 201.4).abs() < 0.01);
    }

    #[test]
    fn an_empty_or_depthless_box_is_not_placed() {
        let k = Intrinsics::vizdoom(320, 240);
        let zero = vec![0u8; 320 * 240];
        let b = BBox { x0: 10.0, y0: 10.0, x1: 30.0, y1: 30.0 };
        assert_eq!(place(&b, &zero, &k, &DepthModel, &Pose::default()), None);
        let (depth, _) = frame();
        let outside = BBox { x0: 400.0, y0: 10.0, x1: 420.0, y1: 30.0 };
        assert_eq!(place(&outside, &depth, &k, &DepthModel, &Pose::default()), None);
    }
}
