//! ViZDoom's u8 depth buffer in map units: the one place the engine's
//! surface-dependent conversion is written down (measured at 240 rows in
//! `shared/vizdoom-facts.md`; SLAM and fusion both read it from here).

/// The byte at which wall depth saturates (about 920 map units at 240 rows):
/// a wall pixel with this value may be anywhere beyond.
pub const WALL_SATURATION: u8 = 127;

/// ViZDoom's depth bytes in map units of z-depth (along the view axis), per
/// surface kind. The engine scales depth by the frame's rows (rows / 480),
/// so other heights scale every formula by `240 / rows` (this scaling is
/// from the facts file, not re-measured here).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthModel {
    scale: f64,
}

impl DepthModel {
    /// The model for frames with `rows` rows.
    pub fn for_rows(rows: usize) -> Self {
        Self { scale: 240.0 / rows.max(1) as f64 }
    }

    /// Walls: z = 7.20 d + 5.0 (saturating at d = [`WALL_SATURATION`]).
    #[inline]
    pub fn wall(&self, d: u8) -> f64 {
        (7.20 * d as f64 + 5.0) * self.scale
    }

    /// Floors and ceilings: z = (d * 469223 + 716000) / 65536.
    #[inline]
    pub fn flat(&self, d: u8) -> f64 {
        (d as f64 * 469_223.0 + 716_000.0) / 65_536.0 * self.scale
    }

    /// Sprites (objects, monsters): z = 7.35 d + 4.4, fitted on 893
    /// labelled objects (the wall formula is off by ~10 units on them).
    #[inline]
    pub fn sprite(&self, d: u8) -> f64 {
        (7.35 * d as f64 + 4.4) * self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        let m = DepthModel::for_rows(240);
        assert!((m.wall(27) - 199.4).abs() < 1e-9);
        assert!((m.wall(100) - 725.0).abs() < 1e-9);
        assert!((m.flat(0) - 716_000.0 / 65_536.0).abs() < 1e-9);
        assert!((m.sprite(10) - 77.9).abs() < 1e-9);
        // Twice the rows, twice the depth resolution.
        assert!((DepthModel::for_rows(480).wall(27) - 99.7).abs() < 1e-9);
    }
}
