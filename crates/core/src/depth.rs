//! ViZDoom's u8 depth buffer in map units: the one place the engine's
//! surface-dependent conversion is written down (measured at 240 rows in
//! `docs/vizdoom-facts.md`; SLAM and fusion both read it from here).

/// The byte at which wall depth saturates (about 920 map units at 240 rows):
/// a wall pixel with this value may be anywhere beyond.
pub const WALL_SATURATION: u8 = 127;

/// ViZDoom's depth bytes in map units of z-depth (along the view axis), per
/// surface kind. The formulas were fitted at 320x240. The bytes do not
/// scale with the frame's rows: `studies/depth_rows.py` rendered the same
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

    /// Walls: z = 7.1431 d + 8.741 (saturating at d = [`WALL_SATURATION`]),
    /// the middle of the byte's bin. Fitted against ray-cast ground truth
    /// (`studies/wall_depth_fit.py`, `results/wall-depth-fit.json`: 197,032
    /// wall pixels of seeds 3, 7, 11, the nearest blocking line along each
    /// pixel's ray from the engine's pose): the median residual is within
    /// ±0.3 units in every byte band. The facts file's 7.20 d + 5.0 is the
    /// bottom of the bin near the camera (3.4 units short at bytes 1-10) and
    /// 0.8% long far away (2.8 units at bytes 100-127).
    #[inline]
    pub fn wall(&self, d: u8) -> f64 {
        7.1431 * d as f64 + 8.741
    }

    /// Floors and ceilings: z = 7.1431 d + 14.794, the walls' slope with
    /// another offset. Fitted on the floor rows of standing frames (no view
    /// bob), whose truth is 41 fy / (v - cy) (`studies/wall_depth_fit.py`,
    /// `results/wall-depth-fit.json`: 425 rows of 4 seeds, median residual
    /// within ±0.5 units from byte 10 up, +0.8 below). The facts file's
    /// (469223 d + 716000) / 65536 was 2.4% short (3.2-4.6 units).
    #[inline]
    pub fn flat(&self, d: u8) -> f64 {
        7.1431 * d as f64 + 14.794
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
        assert!((m.wall(27) - 201.6047).abs() < 1e-9);
        assert!((m.wall(100) - 723.051).abs() < 1e-9);
        assert!((m.flat(0) - 14.794).abs() < 1e-9);
        assert!((m.flat(100) - 729.104).abs() < 1e-9);
        assert!((m.sprite(10) - 77.9).abs() < 1e-9);
        // The bytes do not scale with the rows (measured up to 1600x1200).
        assert_eq!(DepthModel::for_rows(480), m);
    }
}
