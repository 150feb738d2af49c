//! Could the player have been stopped? A Doom prior for the physics
//! cross-check ([`crate::track::AliasCheck::free_path`]).
//!
//! When the features say the player moved clearly less than Doom's physics
//! for the held keys, either the features alias a repeated texture (a
//! player walking one brick period a step matches as if it stood still) or
//! something stopped the player: a wall, a ledge over the 24-unit step
//! height, a monster or a solid thing. Only the second is physics, and it
//! leaves a trace in the frame: the obstacle is within a player's radius
//! of where the features put the player, across the path. This module
//! reads the depth and labels buffers for that trace: the pixels whose
//! back-projection lies in the rectangle the player's body (radius 16)
//! would sweep along the simulated direction, at heights that stop a
//! player (above the step height, below the player's height). No such
//! pixel and the features' stop is not physics.

use slamdoom_core::Intrinsics;

use crate::depth::{DepthModel, SATURATED};
use crate::solve::EYE_HEIGHT;

pub use slamdoom_core::doom::{PLAYER_HEIGHT, STEP_HEIGHT};
/// Doom's player radius, map units.
pub const PLAYER_RADIUS: f64 = 16.0;

/// The smallest radius of a solid Doom thing (a barrel's), map units.
pub const MIN_THING_RADIUS: f64 = 10.0;

/// The last labels-buffer value of an object (255 is the player's own
/// weapon, which has no depth).
const LAST_OBJECT_LABEL: u8 = 254;

/// What [`free_path`] found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PathCheck {
    /// The direction lies outside the view (or too few pixels see the
    /// path): no evidence either way.
    Unseen,
    /// Nothing that stops a player lies across the path.
    Free,
    /// A blocking pixel lies across the path this far ahead, map units.
    Blocked(f64),
}

/// Looks for an obstacle across the path of length `length` (map units)
/// along `dir` (body frame: x forward, y left; need not be unit) from the
/// camera's position. Pixels: every second column and row; walls (label 0)
/// and objects (labels 2-254) at heights between [`STEP_HEIGHT`] and
/// [`PLAYER_HEIGHT`] above the player's floor (pickups, which do not
/// block, are mostly shorter; monsters and solid decorations are not;
/// objects nearer than [`PLAYER_RADIUS`] + [`MIN_THING_RADIUS`] cannot be
/// solid and are skipped),
/// whose back-projection lies within `PLAYER_RADIUS + margin` of
/// the path's line and ahead of the camera by less than `length +
/// PLAYER_RADIUS`. Saturated walls (beyond ~920 units) never block.
/// Without a labels buffer nothing can be told apart: `Unseen`.
pub fn free_path(
    depth: &[u8],
    labels: Option<&[u8]>,
    k: &Intrinsics,
    model: &DepthModel,
    dir: [f64; 2],
    length: f64,
    margin: f64,
) -> PathCheck {
    let (w, h) = (k.width, k.height);
    let norm = dir[0].hypot(dir[1]);
    let Some(labels) = labels else { return PathCheck::Unseen };
    if norm < 1e-9 || depth.len() != w * h || labels.len() != w * h {
        return PathCheck::Unseen;
    }
    let (dx, dy) = (dir[0] / norm, dir[1] / norm);
    let half = PLAYER_RADIUS + margin;
    // The path's edges must be in view at its end: both sides of the
    // swept rectangle at `length` ahead project inside the image.
    let reach = length + PLAYER_RADIUS;
    for side in [-1.0, 1.0] {
        let (f, l) = (reach * dx - side * half * dy, reach * dy + side * half * dx);
        match k.project(f, l, 0.0) {
            Some((u, _)) if u >= 0.0 && u < w as f64 => {}
            _ => return PathCheck::Unseen,
        }
    }
    let nearest = blocking_points(depth, labels, k, model, reach.hypot(half))
        .into_iter()
        .map(|[fwd, left]| (fwd * dx + left * dy, left * dx - fwd * dy))
        .filter(|&(along, across)| along > 0.0 && along < reach && across.abs() < half)
        .map(|(along, _)| along)
        .reduce(f64::min);
    nearest.map_or(PathCheck::Free, PathCheck::Blocked)
}

/// The points of the frame that stop a player, body frame (forward, left)
/// at the camera's position, within `reach` map units of it: every second
/// column and row; walls (label 0) and objects (labels 2-254) between
/// [`STEP_HEIGHT`] and [`PLAYER_HEIGHT`] above the player's floor; objects
/// nearer than [`PLAYER_RADIUS`] + [`MIN_THING_RADIUS`] skipped (they cannot
/// be solid: pickups walked over, effects); saturated walls and byte 0 (no
/// depth: the weapon, effects drawn over it) skipped. `labels` tells walls
/// from objects, whose depth formulas differ.
pub fn blocking_points(depth: &[u8], labels: &[u8], k: &Intrinsics, model: &DepthModel, reach: f64) -> Vec<[f64; 2]> {
    let (w, h) = (k.width, k.height);
    let mut out = Vec::new();
    if depth.len() != w * h || labels.len() != w * h {
        return out;
    }
    for v in (0..h).step_by(2) {
        for u in (0..w).step_by(2) {
            let i = v * w + u;
            let (label, d) = (labels[i], depth[i]);
            if d == 0 {
                continue;
            }
            let z = match label {
                0 if d < SATURATED => model.wall(d),
                // A sprite stands at its thing's centre, so a solid thing's
                // lies at least the two radii away: nearer ones are pickups
                // walked over and effects.
                2..=LAST_OBJECT_LABEL if model.sprite(d) >= PLAYER_RADIUS + MIN_THING_RADIUS => model.sprite(d),
                _ => continue,
            };
            if z > reach {
                continue;
            }
            let (fwd, left, up) = k.back_project(u as f64, v as f64, z);
            let height = up + EYE_HEIGHT;
            if (STEP_HEIGHT..=PLAYER_HEIGHT).contains(&height) && fwd.hypot(left) < reach {
                out.push([fwd, left]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame facing a wall `dist` units ahead (a wall's z is constant
    /// over the frame), floor below the horizon, ceiling above the wall.
    fn facing_wall(k: &Intrinsics, byte: u8) -> (Vec<u8>, Vec<u8>) {
        let n = k.width * k.height;
        (vec![byte; n], vec![0u8; n])
    }

    #[test]
    fn a_wall_ahead_blocks_and_a_far_one_does_not() {
        let k = Intrinsics::vizdoom(320, 240);
        let m = DepthModel::for_rows(240);
        // Byte 5: a wall 44.5 units ahead.
        let (depth, labels) = facing_wall(&k, 5);
        let z = m.wall(5);
        match free_path(&depth, Some(&labels), &k, &m, [1.0, 0.0], 33.0, 4.0) {
            PathCheck::Blocked(a) => assert!((a - z).abs() < 1e-9, "blocked at {a}, wall at {z}"),
            other => panic!("{other:?}"),
        }
        // The same wall 33 + 16 units away is not reached by a 20-unit step.
        assert_eq!(free_path(&depth, Some(&labels), &k, &m, [1.0, 0.0], 20.0, 4.0), PathCheck::Free);
        // Saturated walls never block.
        let (far, labels) = facing_wall(&k, SATURATED);
        assert_eq!(free_path(&far, Some(&labels), &k, &m, [1.0, 0.0], 33.0, 4.0), PathCheck::Free);
    }

    #[test]
    fn a_low_step_does_not_block_an_object_does() {
        let k = Intrinsics::vizdoom(320, 240);
        let m = DepthModel::for_rows(240);
        // Only the bottom rows are a wall 30 units ahead: a riser of a few
        // units (its pixels are below STEP_HEIGHT); the rest is far.
        let (w, h) = (k.width, k.height);
        let mut depth = vec![SATURATED; w * h];
        let labels = vec![0u8; w * h];
        let byte = 3u8; // 30.2 units
        let z = m.wall(byte);
        for v in 0..h {
            let height = -(v as f64 - k.cy) * z / k.fy + EYE_HEIGHT;
            if height < 10.0 {
                depth[v * w..(v + 1) * w].fill(byte);
            }
        }
        assert_eq!(free_path(&depth, Some(&labels), &k, &m, [1.0, 0.0], 33.0, 4.0), PathCheck::Free);
        // A monster to the right, 26 units ahead and 21-25 units right of
        // the straight path: it does not stand in it, but it does in a
        // path bearing 22 degrees right.
        let mut labels = labels;
        for v in 60..180 {
            for u in 290..310 {
                labels[v * w + u] = 7;
                depth[v * w + u] = byte;
            }
        }
        assert_eq!(free_path(&depth, Some(&labels), &k, &m, [1.0, 0.0], 33.0, 4.0), PathCheck::Free);
        let right = [1.0, -0.4];
        assert!(matches!(free_path(&depth, Some(&labels), &k, &m, right, 25.0, 0.0), PathCheck::Blocked(_)));
    }

    #[test]
    fn paths_out_of_view_are_unseen() {
        let k = Intrinsics::vizdoom(320, 240);
        let m = DepthModel::for_rows(240);
        let (depth, labels) = facing_wall(&k, 50);
        // Backwards and sideways.
        assert_eq!(free_path(&depth, Some(&labels), &k, &m, [-1.0, 0.0], 33.0, 4.0), PathCheck::Unseen);
        assert_eq!(free_path(&depth, Some(&labels), &k, &m, [0.0, 1.0], 33.0, 4.0), PathCheck::Unseen);
        // No labels.
        assert_eq!(free_path(&depth, None, &k, &m, [1.0, 0.0], 33.0, 4.0), PathCheck::Unseen);
    }
}
