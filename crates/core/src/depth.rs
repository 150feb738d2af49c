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

/// What a depth pixel shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Surface {
    /// A vertical surface.
    Wall,
    /// A horizontal surface below the eye.
    Floor,
    /// A horizontal surface above the eye (the sky included: sky pixels
    /// carry the depth of the ceiling plane).
    Ceiling,
}

impl Surface {
    /// A floor or a ceiling: [`DepthModel::flat`] converts its bytes.
    pub fn is_flat(self) -> bool {
        self != Surface::Wall
    }
}

/// The per-pixel surface rule, without knowing the level: SLAM and fusion
/// both classify with it.
///
/// The z-depth of a vertical surface is the same all along an image
/// column, while that of a horizontal plane changes with the row
/// (z = height * fy / (v - cy)). So a pixel is a wall when the pixels
/// `gap` rows above and below it hold the same byte, and a floor (below
/// the horizon row `cy`) or ceiling (above) otherwise. `None`: no usable
/// depth (byte 0: the player's weapon or nothing; a wall at or past
/// [`WALL_SATURATION`] may be anywhere beyond; a pixel within `gap` rows of
/// the top or bottom cannot be told and counts as a flat only if its
/// byte is past the walls' saturation).
///
/// Measured against the labels buffer (0 walls, 1 floors and ceilings) on
/// 300 explore steps of deathmatch seeds 1 and 2, every 2nd pixel with a
/// byte under the saturation (`crates/eval/examples/surface_rules.rs`,
/// `results/surface-rules.json`): at gap 1 97.8-99.0% of wall pixels and
/// 64-69% of flat pixels are called right; a wider gap tells more near
/// floors apart (whose byte stays the same over several rows) and loses
/// walls that end within it (gap 3: walls 94.6-97.1%, flats 90.7-92.0%;
/// gap 4: 93.1-96.2%, 95.9-96.5%). The rule the fusion used before (the
/// pixel `gap` rows above or below holds the pixel's own byte) called
/// 99.8-99.9% of walls and 24-63% of flats right at gaps 1-3. The tracker
/// classifies at gap 1 (its keypoints' depth was tuned so); the fusion at
/// gap 4 (`BackProjectConfig::classify_gap`): its wall IoU at the true
/// pose went 0.891 / 0.932 / 0.936 → 0.944 / 0.967 / 0.959 on deathmatch
/// seeds 1-3 (`results/fusion.md`).
#[inline]
pub fn classify(depth: &[u8], width: usize, height: usize, u: usize, v: usize, gap: usize, cy: f64) -> Option<Surface> {
    let d = depth[v * width + u];
    if d == 0 {
        return None;
    }
    let flat = if (v as f64) > cy { Surface::Floor } else { Surface::Ceiling };
    if v < gap || v + gap >= height {
        return (d > WALL_SATURATION).then_some(flat);
    }
    if depth[(v - gap) * width + u] == depth[(v + gap) * width + u] {
        (d < WALL_SATURATION).then_some(Surface::Wall)
    } else {
        Some(flat)
    }
}

/// World height a vertical run of one depth byte must span to be a wall,
/// map units: a floor's run spans `7.14 h / z` units (h its distance below
/// the eye), at most 4.5 because the nearest floor visible is at
/// `z >= 1.6 h`, while a wall's spans what is visible of the wall.
pub const WALL_RUN_UNITS: f64 = 6.0;

/// The surface of every pixel of a `width x height` frame by the runs of
/// one byte down each column: a run spanning at least [`WALL_RUN_UNITS`] in
/// the world (`rows * z / fy`, z by the wall formula) is a wall, a shorter
/// one a floor (below the horizon row `cy`) or ceiling. Byte 0 (the
/// weapon, or nothing) gives `None`; a saturated byte (127) stays a wall,
/// as in the engine's labels buffer, and bytes past it are flats.
/// Written into `out` (resized) as `label` of each pixel's surface, so a
/// caller keeping its own codes (the perception's labels buffer) writes
/// them in the one pass.
///
/// Against the engine's labels buffer over 200 frames of deathmatch seed 1
/// it called 99.2% of wall pixels walls and 99.5% of flat pixels flats
/// (`results/perception.md`): a run sees how far the byte goes, where a
/// test of two neighbours ([`classify`]) calls a near floor, whose byte
/// stays the same over several rows, a wall.
pub fn surfaces_by_runs<T: Clone>(
    depth: &[u8],
    width: usize,
    height: usize,
    fy: f64,
    cy: f64,
    out: &mut Vec<T>,
    label: impl Fn(Option<Surface>) -> T,
) {
    out.clear();
    out.resize(width * height, label(None));
    let model = DepthModel;
    for u in 0..width {
        let mut v = 0;
        while v < height {
            let d = depth[v * width + u];
            let mut end = v + 1;
            while end < height && depth[end * width + u] == d {
                end += 1;
            }
            let wall = match d {
                0 => None,
                WALL_SATURATION => Some(true),
                d if d > WALL_SATURATION => Some(false),
                d => Some((end - v) as f64 * model.wall(d) / fy >= WALL_RUN_UNITS),
            };
            for r in v..end {
                out[r * width + u] = label(wall.map(|wall| match wall {
                    true => Surface::Wall,
                    false if (r as f64) > cy => Surface::Floor,
                    false => Surface::Ceiling,
                }));
            }
            v = end;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_column_of_one_byte_is_a_wall_and_a_changing_one_a_flat() {
        // One column, 9 rows: a wall (30) over rows 0-4, a floor below.
        let d: Vec<u8> = vec![30, 30, 30, 30, 30, 29, 26, 23, 20];
        let cy = 4.0;
        assert_eq!(classify(&d, 1, 9, 0, 2, 1, cy), Some(Surface::Wall));
        assert_eq!(classify(&d, 1, 9, 0, 6, 1, cy), Some(Surface::Floor));
        // Row 4's neighbours read 30 and 29: a flat (the wall's foot).
        assert_eq!(classify(&d, 1, 9, 0, 4, 1, cy), Some(Surface::Ceiling));
        // At gap 2 row 2 still sees the wall, row 3 sees 30 against 26.
        assert_eq!(classify(&d, 1, 9, 0, 2, 2, cy), Some(Surface::Wall));
        assert_eq!(classify(&d, 1, 9, 0, 3, 2, cy), Some(Surface::Ceiling));
        // The border rows cannot be told (their bytes are wall bytes).
        assert_eq!(classify(&d, 1, 9, 0, 0, 1, cy), None);
        assert_eq!(classify(&d, 1, 9, 0, 8, 1, cy), None);
        // Byte 0 is the weapon; a saturated wall is unusable; past the
        // saturation only a flat can be.
        let sat: Vec<u8> = vec![0, 0, 0, 127, 127, 127, 200, 180, 160];
        assert_eq!(classify(&sat, 1, 9, 0, 1, 1, cy), None);
        assert_eq!(classify(&sat, 1, 9, 0, 4, 1, cy), None);
        assert_eq!(classify(&sat, 1, 9, 0, 7, 1, cy), Some(Surface::Floor));
        assert_eq!(classify(&sat, 1, 9, 0, 8, 1, cy), Some(Surface::Floor));
        assert!(Surface::Floor.is_flat() && Surface::Ceiling.is_flat() && !Surface::Wall.is_flat());
    }

    #[test]
    fn runs_of_one_byte_tall_in_the_world_are_walls() {
        // One column of 12 rows at fy 192: 8 rows of byte 30 (z 223: they
        // span 9.3 units), then byte 10 for 3 rows (z 80: 1.25 units), then
        // the weapon.
        let d: Vec<u8> = [vec![30; 8], vec![10; 3], vec![0]].concat();
        let mut out = Vec::new();
        surfaces_by_runs(&d, 1, 12, 192.0, 5.5, &mut out, |s| s);
        assert!(out[..8].iter().all(|s| *s == Some(Surface::Wall)), "{out:?}");
        assert!(out[8..11].iter().all(|s| *s == Some(Surface::Floor)), "{out:?}");
        assert_eq!(out[11], None);
        // Five rows of byte 30 span 5.8 units: short of a wall, a ceiling
        // above the horizon; saturated bytes stay walls, bytes past them
        // are flats.
        let d: Vec<u8> = [vec![30; 5], vec![127; 2], vec![200, 201]].concat();
        surfaces_by_runs(&d, 1, 9, 192.0, 4.0, &mut out, |s| s);
        assert_eq!(&out[..5], &[Some(Surface::Ceiling); 5]);
        assert_eq!(&out[5..], &[Some(Surface::Wall), Some(Surface::Wall), Some(Surface::Floor), Some(Surface::Floor)]);
    }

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
