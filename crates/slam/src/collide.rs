//! Doom's physics with the walls in: a step simulated against what the last
//! frame saw ahead ([`crate::track::TrackerConfig::collide`]).
//!
//! [`crate::hint::simulate`] moves the player by its momentum as if nothing
//! stood in the way. A player walking into a wall stops there (or slides
//! along it), so a frame the features lose next to a wall is dead-reckoned
//! through it: on deathmatch seed 4 three lost frames ran 85 units past a
//! wall the player had stopped at, an offset the map kept for 34 steps,
//! until a wall loop took it out. This module runs the same tics against
//! the points that stop a player ([`crate::free_path::blocking_points`])
//! in the frame before the step, the way Doom's `P_XYMovement` does
//! against lines: a tic whose move would put a blocking point inside the
//! player's box (axis-aligned, half side [`PLAYER_RADIUS`]) moves up to the
//! obstacle and tries the rest along each axis alone (`P_SlideMove`'s
//! "stairstep"; Doom's walls are mostly axis-aligned, where this is its
//! slide), and the momentum across the blocked axis is dropped. Points the
//! player's box already holds at the step's start are the estimate's error,
//! not an obstacle, and are ignored.

use crate::free_path::PLAYER_RADIUS;
use crate::hint::{FRICTION, MotionHint, add_thrust};

/// What a colliding step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Collided {
    /// The step's displacement, world x, y.
    pub displacement: [f64; 2],
    /// The momentum after the step, world map units per tic.
    pub momentum: [f64; 2],
    /// Whether a blocking point stopped some tic's move (along one axis or
    /// both).
    pub blocked: bool,
}

/// Runs a step's tics as [`crate::hint::simulate`] does, from momentum
/// `v0` and heading `yaw0`, against `blockers`: points that stop a player,
/// world axes, relative to the step's start (so the player starts at the
/// origin). `shrink` map units come off the box's half side: the points'
/// depth is quantised, and a wall read a unit too near must not stop a
/// player walking along it.
pub fn simulate_colliding(v0: [f64; 2], yaw0: f64, hint: &MotionHint, blockers: &[[f64; 2]], shrink: f64) -> Collided {
    let half = PLAYER_RADIUS - shrink;
    // Points already inside the box at the start are not obstacles, and
    // points beyond the step's reach cannot enter it (the momentum grows
    // by at most the thrust a tic; friction only slows it).
    let tics = f64::from(hint.tics);
    let far = tics * (v0[0].hypot(v0[1]) + tics * hint.thrust[0].hypot(hint.thrust[1])) + half;
    let live: Vec<[f64; 2]> = blockers
        .iter()
        .copied()
        .filter(|b| (b[0].abs() >= half || b[1].abs() >= half) && b[0].abs() < far && b[1].abs() < far)
        .collect();
    let free = |p: [f64; 2]| !live.iter().any(|b| (b[0] - p[0]).abs() < half && (b[1] - p[1]).abs() < half);
    let (mut v, mut p, mut blocked) = (v0, [0.0; 2], false);
    for k in 0..hint.tics {
        add_thrust(&mut v, yaw0, hint, k);
        let full = [p[0] + v[0], p[1] + v[1]];
        if free(full) {
            p = full;
        } else {
            blocked = true;
            // Up to the obstacle along the move (bisection), then the rest
            // along one axis: vanilla's stairstep tries y first, then x.
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..10 {
                let m = 0.5 * (lo + hi);
                if free([p[0] + m * v[0], p[1] + m * v[1]]) {
                    lo = m;
                } else {
                    hi = m;
                }
            }
            p = [p[0] + lo * v[0], p[1] + lo * v[1]];
            let rest = [(1.0 - lo) * v[0], (1.0 - lo) * v[1]];
            if free([p[0], p[1] + rest[1]]) {
                p[1] += rest[1];
                v[0] = 0.0;
            } else if free([p[0] + rest[0], p[1]]) {
                p[0] += rest[0];
                v[1] = 0.0;
            } else {
                v = [0.0; 2];
            }
        }
        v[0] *= FRICTION;
        v[1] *= FRICTION;
    }
    Collided { displacement: p, momentum: v, blocked }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hint::{THRUST_FORWARD, simulate};

    fn walk(tics: u32) -> MotionHint {
        MotionHint { dyaw: 0.0, speed: 1.0, thrust: [THRUST_FORWARD, 0.0], tics }
    }

    /// Points of a wall x = `at` (world), y from -100 to 100.
    fn wall_x(at: f64) -> Vec<[f64; 2]> {
        (-100..=100).map(|y| [at, y as f64]).collect()
    }

    #[test]
    fn with_nothing_in_the_way_it_is_the_free_simulation() {
        let v0 = [5.0, -2.0];
        let h = MotionHint { dyaw: 0.2, ..walk(4) };
        let (d, v) = simulate(v0, 0.3, &h);
        let c = simulate_colliding(v0, 0.3, &h, &wall_x(500.0), 1.0);
        assert_eq!((c.displacement, c.momentum, c.blocked), (d, v, false));
    }

    #[test]
    fn a_wall_ahead_stops_the_player_at_its_radius() {
        // Running at 8 units a tic towards a wall 30 units ahead: the
        // player's centre comes up to the half side (15 with a unit off)
        // and the momentum into the wall is dropped.
        let c = simulate_colliding([8.0, 0.0], 0.0, &walk(4), &wall_x(30.0), 1.0);
        assert!(c.blocked);
        assert!(c.displacement[0] <= 15.0 && c.displacement[0] > 14.9, "{:?}", c.displacement);
        assert_eq!(c.momentum, [0.0, 0.0]);
    }

    #[test]
    fn a_player_walking_into_a_wall_at_an_angle_slides_along_it() {
        // Heading 60 degrees off the wall's normal: the move along the wall
        // (y) goes on as without the wall, the one into it stops.
        let yaw = 60f64.to_radians();
        let v0 = [8.0 * yaw.cos(), 8.0 * yaw.sin()];
        let (free_d, _) = simulate(v0, yaw, &walk(4));
        let c = simulate_colliding(v0, yaw, &walk(4), &wall_x(20.0), 1.0);
        assert!(c.blocked);
        assert!(c.displacement[0] <= 5.0 && c.displacement[0] > 4.9, "{:?}", c.displacement);
        assert!(c.displacement[1] > 0.9 * free_d[1], "slid {:?} of {:?}", c.displacement, free_d);
        assert_eq!(c.momentum[0], 0.0);
        assert!(c.momentum[1] > 0.0);
    }

    #[test]
    fn points_inside_the_box_at_the_start_are_not_obstacles() {
        // A wall point 10 units ahead lies inside the box already (an
        // estimate a few units into the wall): the player walks on.
        let pts = vec![[10.0, 0.0]];
        let (d, _) = simulate([8.0, 0.0], 0.0, &walk(4));
        let c = simulate_colliding([8.0, 0.0], 0.0, &walk(4), &pts, 1.0);
        assert!(!c.blocked);
        assert_eq!(c.displacement, d);
    }
}
