//! Top-down projection: occupied voxels in the height band where they
//! would stop a player become cells of a 2D wall grid in world coordinates.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use slamdoom_semmap::Segment;

use crate::voxel::{BLOCK, BLOCK_VOXELS, VoxelMap};
use crate::{Error, Result};

/// Which voxels count as walls.
///
/// The band is relative to the floor *observed around each voxel column*,
/// not to the ceiling and not to the level's sectors (which a
/// reconstruction does not know): the floor of a column is the lowest
/// occupied voxel hit by floor points (see [`crate::Surface::Floor`])
/// within `floor_radius` cells, and a column is a wall when
/// it has an occupied voxel *that no floor point hit* whose centre is
/// between `min_above_floor` and `max_above_floor` above that floor's
/// centre. (Without the last condition, floors next to a drop count as
/// walls: deathmatch's central pit descends in 16-24-unit rings, within
/// the window of each other.) Defaults 50 and 56 (voxel centres 52 and
/// 56 above the floor voxel's at 4-unit voxels): above a climbable step
/// (Doom's 24) plus the height smear measured on those stairs (floors and
/// risers read up to 8 units off, so a 24-unit riser spanned 36 units of
/// voxels and a 32-unit threshold made a false ring of walls: seed 3,
/// chamfer 7.2 at 32, 3.8 at 40), and below the player's height (56), so
/// the band holds what a player would bump into. The lower bound was 40
/// until the depth formulas were refitted (`core::depth`); re-tuned then
/// on one fusion per seed (`examples/project_sweep.rs`,
/// `results/fusion-project-sweep.json`, seeds 1-10, 1,000 steps), 40 let
/// in false walls (seed 5: precision 0.879 at 40, 0.907 at 44, 0.966 at
/// 48, 0.988 at 50), and with the band so raised a 2-cell floor window
/// (recall 0.862 → 0.889 on seed 1) and `relative_evidence` 0.3 no longer
/// cost chamfer. A ledge 25-50 units high with no wall above it is missed:
/// deathmatch has none the oracle counts.
/// the band holds what a player would bump into. Lintels and the
/// faces above low openings stay out (the oracle does not call them
/// walls); ceilings and the sky never enter, since the band is well under
/// any ceiling a player fits below. A column with no floor point near it
/// is never a wall: that is what keeps out phantom surfaces in the air
/// (sky pixels are constant along columns, so they back-project as
/// vertical "walls" at the ceiling plane's depth, often beyond the real
/// wall; with floor evidence required, they sit far above the band).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectConfig {
    /// Lowest height above the local floor that counts, map units.
    pub min_above_floor: f64,
    /// Highest height above the local floor that counts, map units.
    pub max_above_floor: f64,
    /// Radius of the window (in cells, Chebyshev) over which the local
    /// floor is the lowest occupied floor voxel (default 2: the floor in
    /// front of a wall is in the next column or the one after, as depth
    /// noise smears the wall over 2-3 columns; a wider window reaches down
    /// the 16-unit rings of deathmatch's central stairs, which made walls
    /// of their risers while the band started at 40).
    pub floor_radius: usize,
    /// Voxels in the band a column needs to be a wall (default 1).
    pub min_voxels: usize,
    /// Thinning: a column is a wall only if its evidence (the summed
    /// log-odds of its voxels in the band) is at least this share of the
    /// largest evidence within `suppress_radius` cells (default 0.3). Depth
    /// noise (quantised to 7.14 units a byte) scatters a wall's points over
    /// 2-3 columns; the columns off the wall are hit less often.
    /// 0 turns thinning off.
    pub relative_evidence: f64,
    /// Radius of that comparison, cells (default 2).
    pub suppress_radius: usize,
}

impl Default for ProjectConfig {
    fn default() -> Self {
        Self {
            min_above_floor: 50.0,
            max_above_floor: slamdoom_core::doom::PLAYER_HEIGHT,
            floor_radius: 2,
            min_voxels: 1,
            relative_evidence: 0.3,
            suppress_radius: 2,
        }
    }
}

impl ProjectConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if !(self.min_above_floor.is_finite()
            && self.max_above_floor.is_finite()
            && self.min_above_floor < self.max_above_floor)
        {
            return Err(Error::Config(format!(
                "need min_above_floor < max_above_floor, got {} and {}",
                self.min_above_floor, self.max_above_floor
            )));
        }
        if self.floor_radius > 64 || self.suppress_radius > 64 || self.min_voxels == 0 {
            return Err(Error::Config("floor_radius and suppress_radius must be <= 64, min_voxels >= 1".into()));
        }
        if !(0.0..=1.0).contains(&self.relative_evidence) {
            return Err(Error::Config(format!("relative_evidence must be in [0, 1], got {}", self.relative_evidence)));
        }
        Ok(())
    }
}

/// A 2D grid over the world, one cell per voxel column: cell (col, row)
/// covers x in [origin.x + col * cell, +cell), y in [origin.y + row * cell,
/// +cell) (row 0 is the southern edge; rows grow north).
#[derive(Clone, Debug, PartialEq)]
pub struct WallGrid {
    /// World (x, y) of the south-west corner of cell (0, 0).
    pub origin: [f64; 2],
    /// Side of a cell, map units.
    pub cell: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Wall cells, row-major.
    pub walls: Vec<bool>,
    /// Cells holding any occupied voxel (floor, wall or other): where the
    /// map has seen something.
    pub observed: Vec<bool>,
}

impl WallGrid {
    /// An empty grid.
    pub fn empty(origin: [f64; 2], cell: f64, width: usize, height: usize) -> Self {
        Self { origin, cell, width, height, walls: vec![false; width * height], observed: vec![false; width * height] }
    }

    /// The cell holding world point (x, y), if on the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let c = ((x - self.origin[0]) / self.cell).floor();
        let r = ((y - self.origin[1]) / self.cell).floor();
        (c >= 0.0 && r >= 0.0 && (c as usize) < self.width && (r as usize) < self.height)
            .then_some((c as usize, r as usize))
    }

    /// World centre of cell (col, row).
    pub fn centre(&self, col: usize, row: usize) -> [f64; 2] {
        [self.origin[0] + (col as f64 + 0.5) * self.cell, self.origin[1] + (row as f64 + 0.5) * self.cell]
    }

    /// Is (col, row) a wall?
    pub fn wall(&self, col: usize, row: usize) -> bool {
        self.walls[row * self.width + col]
    }

    /// Number of wall cells.
    pub fn wall_count(&self) -> usize {
        self.walls.iter().filter(|&&w| w).count()
    }

    /// The walls as segments for a `SemanticMap`, by run-length merging:
    /// each maximal horizontal run of two or more wall cells becomes one
    /// segment through the run's cell centres; of the cells left, each
    /// maximal vertical run becomes one (a lone cell: a zero-length
    /// segment at its centre, which the renderer draws as its pixel).
    /// Diagonal walls come out as staircases of short runs: exact, and
    /// still far fewer segments than cells.
    pub fn to_segments(&self) -> Vec<Segment> {
        let (w, h) = (self.width, self.height);
        let mut used = vec![false; w * h];
        let mut out = Vec::new();
        for r in 0..h {
            let mut c = 0;
            while c < w {
                if !self.walls[r * w + c] {
                    c += 1;
                    continue;
                }
                let start = c;
                while c < w && self.walls[r * w + c] {
                    c += 1;
                }
                if c - start >= 2 {
                    used[r * w + start..r * w + c].iter_mut().for_each(|u| *u = true);
                    out.push(Segment::new(self.centre(start, r), self.centre(c - 1, r)));
                }
            }
        }
        for c in 0..w {
            let mut r = 0;
            while r < h {
                let left = |r: usize| self.walls[r * w + c] && !used[r * w + c];
                if !left(r) {
                    r += 1;
                    continue;
                }
                let start = r;
                while r < h && left(r) {
                    r += 1;
                }
                out.push(Segment::new(self.centre(c, start), self.centre(c, r - 1)));
            }
        }
        out
    }
}

/// Projects the map's occupied voxels to a wall grid (cells = voxel
/// columns, covering every allocated block).
pub fn project(map: &VoxelMap, cfg: &ProjectConfig) -> Result<WallGrid> {
    cfg.validate()?;
    let s = map.voxel_size();
    let (keys, blocks) = map.block_slices();
    let Some(first) = keys.first() else { return Ok(WallGrid::empty([0.0, 0.0], s, 0, 0)) };
    let (mut bx0, mut by0, mut bx1, mut by1) = (first.x, first.y, first.x, first.y);
    for k in keys {
        (bx0, by0, bx1, by1) = (bx0.min(k.x), by0.min(k.y), bx1.max(k.x), by1.max(k.y));
    }
    let b = BLOCK as usize;
    let (w, h) = ((bx1 - bx0 + 1) as usize * b, (by1 - by0 + 1) as usize * b);
    let occupied = map.config().occupied;
    let cell_index = |kx: i32, ky: i32, i: usize| {
        let (col, row) = ((kx - bx0) as usize * b + (i & 7), (ky - by0) as usize * b + (i >> 3 & 7));
        row * w + col
    };
    // Pass 1 (parallel over blocks): per column of a block, the lowest
    // occupied voxel that floor points hit, and whether anything is occupied.
    let lows: Vec<([i32; 64], u64)> = blocks
        .par_iter()
        .zip(keys.par_iter())
        .map(|(blk, k)| {
            let (mut low, mut any) = ([i32::MAX; 64], 0u64);
            for (i, &l) in blk.logodds.iter().enumerate() {
                if l > occupied {
                    let col = i & 63;
                    any |= 1 << col;
                    if blk.is_floor(i) {
                        low[col] = low[col].min(k.z * BLOCK + (i >> 6) as i32);
                    }
                }
            }
            (low, any)
        })
        .collect();
    let mut floor = vec![i32::MAX; w * h];
    // Voxel v is centred on v * s, so cell 0's corner is half a voxel lower.
    let corner = |b: i32| (b as f64 * BLOCK as f64 - 0.5) * s;
    let mut grid = WallGrid::empty([corner(bx0), corner(by0)], s, w, h);
    for (k, (low, any)) in keys.iter().zip(&lows) {
        for (col, &z) in low.iter().enumerate() {
            let c = cell_index(k.x, k.y, col);
            floor[c] = floor[c].min(z);
            grid.observed[c] |= any >> col & 1 == 1;
        }
    }
    let floor = min_filter(&floor, w, h, cfg.floor_radius);
    // Band in voxel steps above the floor voxel (centre to centre).
    let lo = (cfg.min_above_floor / s).ceil() as i32;
    let hi = (cfg.max_above_floor / s).floor() as i32;
    // Pass 2 (parallel over blocks): columns with enough voxels in the band.
    // Each column's voxel count and evidence (summed log-odds) in the band.
    let hits: Vec<Vec<(u32, u16, f32)>> = blocks
        .par_iter()
        .zip(keys.par_iter())
        .map(|(blk, k)| {
            let (mut count, mut sum) = ([0u16; 64], [0f32; 64]);
            for (i, &l) in blk.logodds.iter().enumerate().take(BLOCK_VOXELS) {
                if l > occupied && !blk.is_floor(i) {
                    let f = floor[cell_index(k.x, k.y, i & 63)];
                    let dz = (k.z * BLOCK + (i >> 6) as i32).saturating_sub(f);
                    if f != i32::MAX && (lo..=hi).contains(&dz) {
                        count[i & 63] += 1;
                        sum[i & 63] += l;
                    }
                }
            }
            (0..64).filter(|&c| count[c] > 0).map(|c| (cell_index(k.x, k.y, c) as u32, count[c], sum[c])).collect()
        })
        .collect();
    let (mut counts, mut score) = (vec![0u16; w * h], vec![0f32; w * h]);
    for (c, n, e) in hits.into_iter().flatten() {
        counts[c as usize] += n;
        score[c as usize] += e;
    }
    let best = max_filter(&score, w, h, cfg.suppress_radius);
    let rel = cfg.relative_evidence as f32;
    for i in 0..w * h {
        grid.walls[i] = counts[i] as usize >= cfg.min_voxels && score[i] >= rel * best[i];
    }
    Ok(grid)
}

/// Max filter over a (2r+1)^2 window, separable.
pub(crate) fn max_filter(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    if r == 0 {
        return src.to_vec();
    }
    let mut tmp = vec![0f32; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        for x in 0..w {
            tmp[y * w + x] = row[x.saturating_sub(r)..(x + r + 1).min(w)].iter().copied().fold(0.0, f32::max);
        }
    }
    let mut out = vec![0f32; w * h];
    for x in 0..w {
        for y in 0..h {
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            out[y * w + x] = (y0..y1).map(|yy| tmp[yy * w + x]).fold(0.0, f32::max);
        }
    }
    out
}

/// Min filter over a (2r+1)^2 window, separable (i32::MAX = empty).
pub(crate) fn min_filter(src: &[i32], w: usize, h: usize, r: usize) -> Vec<i32> {
    if r == 0 {
        return src.to_vec();
    }
    let mut tmp = vec![i32::MAX; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        for x in 0..w {
            tmp[y * w + x] = row[x.saturating_sub(r)..(x + r + 1).min(w)].iter().copied().min().unwrap_or(i32::MAX);
        }
    }
    let mut out = vec![i32::MAX; w * h];
    for x in 0..w {
        for y in 0..h {
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            out[y * w + x] = (y0..y1).map(|yy| tmp[yy * w + x]).min().unwrap_or(i32::MAX);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::voxel::VoxelConfig;

    /// The same points in three frames (a voxel is occupied from its third hit).
    fn insert3(map: &mut VoxelMap, pts: &[[f32; 3]], floor: bool) {
        for _ in 0..3 {
            map.insert_points(pts, floor);
        }
    }

    #[test]
    fn min_filter_spreads_the_lowest_value() {
        let m = i32::MAX;
        let src = [m, m, m, m, 5, m, m, m, m, m, m, 2];
        let out = min_filter(&src, 4, 3, 1);
        assert_eq!(out, vec![5, 5, m, m, 5, 5, 2, 2, 5, 5, 2, 2]);
    }

    #[test]
    fn vertical_wall_projects_to_its_cells_and_the_floor_does_not() {
        let mut map = VoxelMap::new(VoxelConfig::default()).expect("valid");
        let mut pts = Vec::new();
        // A floor at height 1 over x, y in [-64, 64).
        let mut floor = Vec::new();
        for x in -64..64 {
            for y in -64..64 {
                floor.push([x as f32 + 0.5, y as f32 + 0.5, 1.0]);
            }
        }
        insert3(&mut map, &floor, true);
        // A wall on the plane x = 21 (voxel column 5, centred on x = 20),
        // y in [-38, 38) (voxels -9..=9), height 0..128.
        for y in -38..38 {
            for z in 0..128 {
                pts.push([21.0, y as f32 + 0.5, z as f32 + 0.5]);
            }
        }
        insert3(&mut map, &pts, false);
        let g = project(&map, &ProjectConfig::default()).expect("valid");
        assert_eq!(g.cell, 4.0);
        let walls: Vec<(usize, usize)> =
            (0..g.height).flat_map(|r| (0..g.width).map(move |c| (c, r))).filter(|&(c, r)| g.wall(c, r)).collect();
        // Exactly the column x in [18, 22), y in [-38, 38): 19 cells.
        assert_eq!(walls.len(), 19, "{walls:?}");
        for &(c, r) in &walls {
            let [x, y] = g.centre(c, r);
            assert_eq!(x, 20.0);
            assert!((-36.0..=36.0).contains(&y));
        }
        assert_eq!(g.cell_of(21.9, 0.0).map(|(c, r)| g.wall(c, r)), Some(true));
        assert_eq!(g.cell_of(22.1, 0.0).map(|(c, r)| g.wall(c, r)), Some(false));
        assert!(g.observed.iter().filter(|&&o| o).count() >= 32 * 32);
        // One vertical segment through the 20 cell centres.
        assert_eq!(g.to_segments(), vec![Segment::new([20.0, -36.0], [20.0, 36.0])]);
        // A surface floating with no floor point near it (the sky's) is not a wall.
        let phantom: Vec<[f32; 3]> =
            (0..200).flat_map(|y| (100..180).map(move |z| [300.0, y as f32, z as f32])).collect();
        insert3(&mut map, &phantom, false);
        let g = project(&map, &ProjectConfig::default()).expect("valid");
        assert_eq!(g.wall_count(), 19);
        assert!(g.cell_of(300.0, 50.0).is_some_and(|(c, r)| g.observed[r * g.width + c]));
    }

    #[test]
    fn a_climbable_step_and_a_lintel_are_not_walls() {
        let mut map = VoxelMap::new(VoxelConfig::default()).expect("valid");
        let (mut pts, mut floor) = (Vec::new(), Vec::new());
        for x in -32..32 {
            for y in 0..16 {
                // Floor at 0 for x < 0, at 24 for x >= 0 (a 24-unit step).
                let f = if x < 0 { 1.0 } else { 25.0 };
                floor.push([x as f32 + 0.5, y as f32 + 0.5, f]);
                // A lintel: a face from 72 to 128 above the floor at x = -16.
                if x == -16 {
                    for z in 72..128 {
                        pts.push([x as f32 + 0.5, y as f32 + 0.5, z as f32]);
                    }
                }
            }
            // The riser of the step.
            for z in 0..24 {
                pts.push([0.5, 8.0, z as f32]);
            }
        }
        insert3(&mut map, &floor, true);
        insert3(&mut map, &pts, false);
        let g = project(&map, &ProjectConfig::default()).expect("valid");
        assert_eq!(g.wall_count(), 0);
    }

    #[test]
    fn segments_merge_rows_then_columns() {
        let mut g = WallGrid::empty([0.0, 0.0], 2.0, 4, 3);
        for (c, r) in [(0, 0), (1, 0), (2, 0), (3, 2), (3, 1), (0, 2)] {
            g.walls[r * 4 + c] = true;
        }
        let s = g.to_segments();
        assert_eq!(
            s,
            vec![
                Segment::new([1.0, 1.0], [5.0, 1.0]), // row 0, three cells
                Segment::new([1.0, 5.0], [1.0, 5.0]), // lone cell
                Segment::new([7.0, 3.0], [7.0, 5.0]), // column 3, rows 1-2
            ]
        );
    }
}
