//! A labels buffer made without ground truth, for the tracker.
//!
//! The tracker reads ViZDoom's labels buffer with four meanings: 0 a wall,
//! 1 a floor or ceiling, 2..=254 an object, 255 no depth (the player's
//! weapon). The reconstructed map may not read the engine's buffer, so
//! this one is made from what the agent has: the depth buffer tells walls
//! from flats, and the detector's boxes mark objects: inside a box, the
//! pixels at the object's own depth byte (a sprite has one z-depth; see
//! [`crate::place::object_byte`]), or the whole box when no byte stands
//! out. Marking whole boxes, background included, cost the tracker most of
//! its accuracy (deathmatch seeds 2 and 3, 1,000 steps: ATE 17.6 and 24.5
//! against 4.3 and 4.8; results/perception.md): the pixels behind an
//! object lost their keypoints and its wall scan, and became blockers at a
//! sprite's depth.
//!
//! Walls from flats: the z-depth of a vertical surface is the same all
//! down an image column, so a wall is a long vertical run of one depth
//! byte; a floor's byte changes as the row does. Near the camera a floor
//! keeps its byte over several rows, though (the per-pixel test of
//! [`slamdoom_core::depth::classify`] at one row calls 64-69% of flat
//! pixels flats), so
//! a run is judged by the height it spans in the world, `rows * z / fy`:
//! a floor's run spans `7.14 h / z` units (h its distance below the eye),
//! at most 4.5 units because the nearest floor visible is at `z >= 1.6 h`,
//! while a wall's spans what is visible of the wall. Runs spanning at
//! least [`WALL_RUN_UNITS`] are walls.

use slamdoom_core::depth::{Surface, surfaces_by_runs};
use slamdoom_detect::BBox;

/// Label of wall pixels.
pub const WALL: u8 = 0;
/// Label of floor and ceiling pixels.
pub const FLAT: u8 = 1;
/// Label of pixels inside a detection box.
pub const OBJECT: u8 = 2;
/// Label of pixels without depth (the weapon, depth 0).
pub const NO_DEPTH: u8 = 255;

/// World height a run of one depth byte must span to be a wall, units
/// (`core::depth::WALL_RUN_UNITS`; see the module docs).
pub use slamdoom_core::depth::WALL_RUN_UNITS;

/// Writes the labels of a `width x height` frame into `out`: objects where
/// `boxes` cover, else by surface from `depth`
/// ([`slamdoom_core::depth::surfaces_by_runs`], module docs). `fy` is the
/// camera's vertical focal length in pixels. Bytes above the wall
/// saturation (127) can only be flats; a saturated byte stays a wall, as
/// in the engine's buffer.
pub fn labels_from_depth(depth: &[u8], width: usize, height: usize, fy: f64, boxes: &[BBox], out: &mut Vec<u8>) {
    // (The horizon row only tells floors from ceilings, which share a label.)
    surfaces_by_runs(depth, width, height, fy, height as f64 / 2.0, out, |s| match s {
        None => NO_DEPTH,
        Some(Surface::Wall) => WALL,
        Some(_) => FLAT,
    });
    for b in boxes {
        let (x0, x1) = (b.x0.max(0.0) as usize, (b.x1.max(0.0) as usize).min(width));
        let (y0, y1) = (b.y0.max(0.0) as usize, (b.y1.max(0.0) as usize).min(height));
        // Only the object's own pixels when its depth byte is found (a
        // sprite has one z-depth): the background inside the box keeps its
        // surface, so the tracker keeps its keypoints, its wall scan and its
        // blockers at their true depth.
        let byte = crate::place::object_byte(b, depth, width, height);
        for v in y0..y1 {
            for u in x0.min(x1)..x1 {
                let i = v * width + u;
                let on = byte.is_none_or(|o| depth[i] == o || depth[i] == o.saturating_add(1));
                if on && out[i] != NO_DEPTH {
                    out[i] = OBJECT;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walls_flats_objects_and_the_weapon_get_their_labels() {
        // 8x8: columns 0-3 a wall at byte 30 (z = 223: 8 rows span 9.3
        // units at fy 192), columns 4-7 a floor whose byte changes every
        // two rows (two rows at byte 10 span 0.8 units); the bottom-left
        // 2x2 the weapon (depth 0); one box over (5..7, 1..3).
        let (w, h) = (8, 8);
        let mut depth = vec![0u8; w * h];
        for v in 0..h {
            for u in 0..w {
                depth[v * w + u] = if u < 4 { 30 } else { 10 + (v / 2) as u8 };
            }
        }
        for v in 6..8 {
            depth[v * w] = 0;
            depth[v * w + 1] = 0;
        }
        let boxes = [BBox { x0: 5.0, y0: 1.0, x1: 7.0, y1: 3.0 }];
        let mut out = Vec::new();
        labels_from_depth(&depth, w, h, 192.0, &boxes, &mut out);
        assert_eq!(out[3 * w + 2], WALL);
        assert_eq!(out[5 * w + 3], WALL);
        assert_eq!(out[7 * w + 5], FLAT);
        assert_eq!(out[4], FLAT);
        assert_eq!(out[7 * w], NO_DEPTH);
        assert_eq!(out[6 * w + 1], NO_DEPTH);
        assert_eq!(out[w + 5], OBJECT);
        assert_eq!(out[2 * w + 6], OBJECT);
        assert_eq!(out[2 * w + 7], FLAT, "the box ends before x1");
        assert_eq!(out[3 * w + 6], FLAT, "and before y1");
        // The bottom-left wall column: six rows of byte 30 above the weapon
        // span 7 units, still a wall; three rows would not.
        assert_eq!(out[5 * w], WALL);
        let short: Vec<u8> = [30, 30, 30, 9, 9, 9, 9, 9].to_vec();
        labels_from_depth(&short, 1, 8, 192.0, &[], &mut out);
        assert_eq!(out, vec![FLAT; 8], "3 rows at z 223 span 3.5 units; 5 rows at z 73 span 1.9");
        // A box over a sprite (byte 20, 3x10 pixels) in front of a wall
        // (byte 40, z = 294: runs of 10 rows span 15 units): only the
        // sprite's pixels are the object's.
        let (w, h) = (8, 40);
        let mut d = vec![40u8; w * h];
        for v in 10..20 {
            for u in 3..6 {
                d[v * w + u] = 20;
            }
        }
        let b = [BBox { x0: 2.0, y0: 8.0, x1: 7.0, y1: 24.0 }];
        labels_from_depth(&d, w, h, 192.0, &b, &mut out);
        for v in 0..h {
            for u in 0..w {
                let want = if (10..20).contains(&v) && (3..6).contains(&u) { OBJECT } else { WALL };
                assert_eq!(out[v * w + u], want, "({u}, {v})");
            }
        }
        // A saturated wall is a wall, flats beyond saturation are flats.
        let sat = vec![127, 127, 200, 201];
        labels_from_depth(&sat, 1, 4, 192.0, &[], &mut out);
        assert_eq!(out, vec![WALL, WALL, FLAT, FLAT]);
    }
}
