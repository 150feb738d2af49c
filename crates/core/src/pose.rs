//! The player's pose in the world frame.

use serde::{Deserialize, Serialize};

/// Position (Doom map units; x east, y north, z up) and heading (yaw,
/// radians, counter-clockwise from +x) of the player. Doom has no roll and the
/// agents here never pitch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// East coordinate.
    pub x: f64,
    /// North coordinate.
    pub y: f64,
    /// Height of the player's feet (the engine's POSITION_Z).
    pub z: f64,
    /// Heading in radians, counter-clockwise from +x.
    pub yaw: f64,
}

impl Pose {
    /// Builds a pose from the engine's variables (ANGLE in degrees).
    pub fn from_engine(x: f64, y: f64, z: f64, angle_deg: f64) -> Self {
        Self { x, y, z, yaw: angle_deg.to_radians() }
    }

    /// Unit heading vector (cos yaw, sin yaw).
    pub fn heading(&self) -> (f64, f64) {
        (self.yaw.cos(), self.yaw.sin())
    }

    /// Maps a point given in the player's frame (forward, left) to the world.
    pub fn to_world(&self, forward: f64, left: f64) -> (f64, f64) {
        let (c, s) = self.heading();
        (self.x + forward * c - left * s, self.y + forward * s + left * c)
    }

    /// Maps a world point into the player's frame, returning (forward, left).
    pub fn to_local(&self, wx: f64, wy: f64) -> (f64, f64) {
        let (c, s) = self.heading();
        let (dx, dy) = (wx - self.x, wy - self.y);
        (dx * c + dy * s, -dx * s + dy * c)
    }
}

/// Wraps an angle in radians into (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut r = a % t;
    if r <= -std::f64::consts::PI {
        r += t;
    } else if r > std::f64::consts::PI {
        r -= t;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_world_round_trip() {
        let p = Pose { x: 10.0, y: -5.0, z: 0.0, yaw: 0.7 };
        let (wx, wy) = p.to_world(3.0, 4.0);
        let (f, l) = p.to_local(wx, wy);
        assert!((f - 3.0).abs() < 1e-12 && (l - 4.0).abs() < 1e-12);
    }

    #[test]
    fn facing_north_forward_is_plus_y_left_is_minus_x() {
        let p = Pose::from_engine(0.0, 0.0, 0.0, 90.0);
        let (x, y) = p.to_world(1.0, 0.0);
        assert!(x.abs() < 1e-12 && (y - 1.0).abs() < 1e-12);
        let (x, y) = p.to_world(0.0, 1.0);
        assert!((x + 1.0).abs() < 1e-12 && y.abs() < 1e-12);
    }

    #[test]
    fn wrap_angle_known_values() {
        use std::f64::consts::PI;
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI / 2.0 - 2.0 * PI) + PI / 2.0).abs() < 1e-12);
        assert_eq!(wrap_angle(0.25), 0.25);
    }
}
