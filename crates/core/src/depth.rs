//! ViZDoom's u8 depth buffer in map units: the one place the engine's
//! surface-dependent conversion is written down (measured at 240 rows in
//! `shared/vizdoom-facts.md`; SLAM and fusion both read it from here).

/// The byte at which wall depth saturates (about 920 map units at 240 rows):
/// a wall pixel with this value may be anywhere beyond.
pub const WALL_SATURATION: u8 = 127;

/// ViZDoom's depth bytes in map units of z-depth (along the view axis), per
/// surface kind. The formulas were fitted at 320x240. The bytes do not
/// scale with the frame's rows: `scripts/depth_rows.py` rendered the same
/// 12 steps of deathmatch at every 4:3 resolution the engine has and
/// compared each byte with the 320x240 byte at the same place
/// (`results/depth-rows.json`). Floor and ceiling bytes are the same at
/// every resolution (median ratio 1.000). Wall bytes match within 1-5%
/// from 256x192 up to 1600x1200 (median ratio 0.95-1.00). Below 240 rows,
/// walls no longer follow the formula: at 160x120 the fit to the 240-row
/// byte has slope 2.07. So one model serves every frame of 240 rows or
/// more, and walls in smaller frames are off. The engine test
/// `depth_bytes_do_not_scale_with_the_rows` checks 640x480 against 320x240.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthModel;

impl DepthModel {
    /// The model for frames with `rows` rows: the same formulas at every
    /// height (see the type's docs; walls below 240 rows are off).
    pub fn for_rows(rows: usize) -> Self {
        let _ = rows;
        Self
    }

    /// Walls: z = 7.20 d + 5.0 (saturating at d = [`WALL_SATURATION`]).
    #[inline]
    pub fn wall(&self, d: u8) -> f64 {
        7.20 * d as f64 + 5.0
    }

    /// Floors and ceilings: z = (d * 469223 + 716000) / 65536.
    #[inline]
    pub fn flat(&self, d: u8) -> f64 {
        (d as f64 * 469_223.0 + 716_000.0) / 65_536.0
    }

    /// Sprites (objects, monsters): z = 7.35 d + 4.4, fitted on 893
    /// labelled objects (the wall formula is off by ~10 units on them).
    #[inline]
    pub fn sprite(&self, d: u8) -> f64 {
        7.35 * d as f64 + 4.4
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
        // The bytes do not scale with the rows (measured up to 1600x1200).
        assert_eq!(DepthModel::for_rows(480), m);
    }
}
