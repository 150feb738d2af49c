//! The top-down projection kept up to date frame by frame.
//!
//! [`project`](crate::project::project) re-projects the whole map, tens of
//! milliseconds on a deathmatch level, which no training loop can pay per
//! step. A [`WallTiles`] holds the projection per 8x8-cell tile (one
//! column of voxel blocks) and, after each frame, redoes only the tiles
//! whose voxels changed and the neighbours their filters reach: the floor
//! under a cell is the lowest within `floor_radius` cells, a wall's evidence
//! is compared with the best within `suppress_radius`, so a change moves
//! the floor up to `floor_radius` cells away and the walls up to
//! `floor_radius + suppress_radius`. The result equals the full
//! projection cell for cell (a test holds it to that), and each tile keeps
//! its own wall segments so that a renderer can ask for those near the
//! agent only.

use rayon::prelude::*;
use slamdoom_semmap::Segment;

use crate::hash::FxHashMap;
use crate::project::{ProjectConfig, WallGrid};
use crate::voxel::{BLOCK, BLOCK_VOXELS, VoxelMap};
use crate::{Error, Result};

/// Cells along a tile's side (a block's voxels along x and y).
const T: usize = BLOCK as usize;
/// Cells in a tile.
const CELLS: usize = T * T;

/// A tile's key (block column x, y).
type TileKey = (i32, i32);
/// A tile's new wall-band evidence: counts and summed log-odds per cell.
type Evidence = (TileKey, [u16; CELLS], [f32; CELLS]);
/// A tile's new wall bits, and its segments when they changed.
type NewWalls = (TileKey, u64, Option<Vec<Segment>>);

/// One tile's projection.
#[derive(Clone, Debug)]
struct Tile {
    /// The lowest occupied floor voxel (voxel z) per cell, before the
    /// neighbourhood minimum; `i32::MAX` where none.
    raw_floor: [i32; CELLS],
    /// Cells holding any occupied voxel (bit `col + 8 row`).
    observed: u64,
    /// Occupied non-floor voxels in the wall band, per cell.
    count: [u16; CELLS],
    /// Their summed log-odds, per cell.
    score: [f32; CELLS],
    /// Wall cells (bit `col + 8 row`).
    walls: u64,
    /// The walls as segments (rows of two or more cells, then columns of
    /// what is left), cut at the tile's border.
    segments: Vec<Segment>,
}

impl Tile {
    fn empty() -> Self {
        Self {
            raw_floor: [i32::MAX; CELLS],
            observed: 0,
            count: [0; CELLS],
            score: [0.0; CELLS],
            walls: 0,
            segments: Vec::new(),
        }
    }
}

/// The wall grid of a [`VoxelMap`], updated incrementally (module docs).
#[derive(Clone, Debug)]
pub struct WallTiles {
    cfg: ProjectConfig,
    /// Cell side, map units (the voxel size).
    cell: f64,
    tiles: FxHashMap<(i32, i32), Tile>,
    /// Tile bounds (min x, min y, max x, max y) of every tile with blocks.
    bounds: Option<[i32; 4]>,
}

impl WallTiles {
    /// An empty projection for maps with voxels of side `voxel_size`.
    pub fn new(cfg: ProjectConfig, voxel_size: f64) -> Result<Self> {
        cfg.validate()?;
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(Error::Config(format!("voxel size must be positive, got {voxel_size}")));
        }
        Ok(Self { cfg, cell: voxel_size, tiles: FxHashMap::default(), bounds: None })
    }

    /// Forgets everything (a new map).
    pub fn clear(&mut self) {
        self.tiles.clear();
        self.bounds = None;
    }

    /// Tiles held.
    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// No tile yet.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// Brings the projection up to date with `map` after the block columns
    /// in `dirty` changed (what [`VoxelMap::take_dirty_columns`] returns).
    /// Returns the tiles whose walls were recomputed.
    pub fn update(&mut self, map: &VoxelMap, dirty: &[(i32, i32)]) -> Result<usize> {
        if (map.voxel_size() - self.cell).abs() > 1e-12 {
            return Err(Error::Config(format!(
                "the map's voxels are {} units, this projection's cells {}",
                map.voxel_size(),
                self.cell
            )));
        }
        if dirty.is_empty() {
            return Ok(0);
        }
        let occupied = map.config().occupied;
        // 1. Each changed column's own floor and observed cells.
        let raws: Vec<((i32, i32), [i32; CELLS], u64)> = dirty
            .par_iter()
            .map(|&(x, y)| {
                let (mut low, mut any) = ([i32::MAX; CELLS], 0u64);
                for (k, blk) in map.column(x, y) {
                    for (i, &l) in blk.logodds.iter().enumerate() {
                        if l > occupied {
                            let c = i & 63;
                            any |= 1 << c;
                            if blk.is_floor(i) {
                                low[c] = low[c].min(k.z * BLOCK + (i >> 6) as i32);
                            }
                        }
                    }
                }
                ((x, y), low, any)
            })
            .collect();
        for (key, low, any) in raws {
            let t = self.tiles.entry(key).or_insert_with(Tile::empty);
            t.raw_floor = low;
            t.observed = any;
            self.bounds = Some(match self.bounds {
                None => [key.0, key.1, key.0, key.1],
                Some([x0, y0, x1, y1]) => [x0.min(key.0), y0.min(key.1), x1.max(key.0), y1.max(key.1)],
            });
        }
        // 2. The wall-band evidence wherever the floor may have moved.
        let (fr, sr) = (self.cfg.floor_radius, self.cfg.suppress_radius);
        let scored = self.dilate(dirty, fr.div_ceil(T) as i32);
        let lo = (self.cfg.min_above_floor / self.cell).ceil() as i32;
        let hi = (self.cfg.max_above_floor / self.cell).floor() as i32;
        let evidence: Vec<Evidence> = scored
            .par_iter()
            .map(|&(x, y)| {
                let floor = min_window(&self.window(x, y, fr, i32::MAX, |t| t.raw_floor), fr);
                let (mut count, mut score) = ([0u16; CELLS], [0f32; CELLS]);
                // Block by block, as the full projection adds them up, so
                // that the sums are the same to the bit.
                for (k, blk) in map.column(x, y) {
                    let (mut n, mut s) = ([0u16; CELLS], [0f32; CELLS]);
                    for (i, &l) in blk.logodds.iter().enumerate().take(BLOCK_VOXELS) {
                        if l > occupied && !blk.is_floor(i) {
                            let f = floor[i & 63];
                            let dz = (k.z * BLOCK + (i >> 6) as i32).saturating_sub(f);
                            if f != i32::MAX && (lo..=hi).contains(&dz) {
                                n[i & 63] += 1;
                                s[i & 63] += l;
                            }
                        }
                    }
                    for c in 0..CELLS {
                        if n[c] > 0 {
                            count[c] += n[c];
                            score[c] += s[c];
                        }
                    }
                }
                ((x, y), count, score)
            })
            .collect();
        for (key, count, score) in evidence {
            if let Some(t) = self.tiles.get_mut(&key) {
                t.count = count;
                t.score = score;
            }
        }
        // 3. Walls wherever the evidence or its neighbourhood changed.
        let walled = self.dilate(dirty, (fr + sr).div_ceil(T) as i32);
        let rel = self.cfg.relative_evidence as f32;
        let min_voxels = self.cfg.min_voxels;
        let cell = self.cell;
        let walls: Vec<NewWalls> = walled
            .par_iter()
            .filter_map(|&(x, y)| {
                let t = self.tiles.get(&(x, y))?;
                let best = max_window(&self.window(x, y, sr, 0.0, |t| t.score), sr);
                let mut bits = 0u64;
                for (c, &b) in best.iter().enumerate() {
                    if t.count[c] as usize >= min_voxels && t.score[c] >= rel * b {
                        bits |= 1 << c;
                    }
                }
                let segments = (bits != t.walls).then(|| tile_segments(bits, x, y, cell));
                Some(((x, y), bits, segments))
            })
            .collect();
        let n = walls.len();
        for (key, bits, segments) in walls {
            if let (Some(t), Some(s)) = (self.tiles.get_mut(&key), segments) {
                t.walls = bits;
                t.segments = s;
            }
        }
        Ok(n)
    }

    /// The tiles with blocks within `r` tiles of any in `keys`, sorted.
    fn dilate(&self, keys: &[(i32, i32)], r: i32) -> Vec<(i32, i32)> {
        let mut out: Vec<(i32, i32)> = keys
            .iter()
            .flat_map(|&(x, y)| (-r..=r).flat_map(move |dy| (-r..=r).map(move |dx| (x + dx, y + dy))))
            .filter(|k| self.tiles.contains_key(k))
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }

    /// A `(8 + 2r)`-cell square window of one per-cell field, centred on
    /// tile (`x`, `y`), `outside` where no tile is.
    fn window<V: Copy>(&self, x: i32, y: i32, r: usize, outside: V, field: impl Fn(&Tile) -> [V; CELLS]) -> Window<V> {
        let n = T + 2 * r;
        let mut w = vec![outside; n * n];
        let reach = r.div_ceil(T) as i32;
        for ty in -reach..=reach {
            for tx in -reach..=reach {
                let Some(t) = self.tiles.get(&(x + tx, y + ty)) else { continue };
                let f = field(t);
                for (i, &v) in f.iter().enumerate() {
                    // The cell's place in the window, if it falls inside.
                    let wc = tx as i64 * T as i64 + (i & 7) as i64 + r as i64;
                    let wr = ty as i64 * T as i64 + (i >> 3) as i64 + r as i64;
                    if (0..n as i64).contains(&wc) && (0..n as i64).contains(&wr) {
                        w[wr as usize * n + wc as usize] = v;
                    }
                }
            }
        }
        Window { n, cells: w }
    }

    /// The whole projection as one grid: equal to what
    /// [`project`](crate::project::project) makes of the same map.
    pub fn grid(&self) -> WallGrid {
        let Some([x0, y0, x1, y1]) = self.bounds else { return WallGrid::empty([0.0, 0.0], self.cell, 0, 0) };
        let (w, h) = ((x1 - x0 + 1) as usize * T, (y1 - y0 + 1) as usize * T);
        let corner = |b: i32| (b as f64 * BLOCK as f64 - 0.5) * self.cell;
        let mut g = WallGrid::empty([corner(x0), corner(y0)], self.cell, w, h);
        for (&(x, y), t) in &self.tiles {
            for c in 0..CELLS {
                let col = (x - x0) as usize * T + (c & 7);
                let row = (y - y0) as usize * T + (c >> 3);
                g.walls[row * w + col] = t.walls >> c & 1 == 1;
                g.observed[row * w + col] = t.observed >> c & 1 == 1;
            }
        }
        g
    }

    /// Appends the wall segments of every tile that reaches within the
    /// square of half-side `r` around (`x`, `y`) (world units).
    pub fn segments_near(&self, x: f64, y: f64, r: f64, out: &mut Vec<Segment>) {
        // Tile (tx, ty) covers [(8 tx - 1/2) s, (8 tx + 15/2) s) on each axis.
        let tile = |v: f64| ((v / self.cell + 0.5) / T as f64).floor() as i32;
        let (tx0, tx1, ty0, ty1) = (tile(x - r), tile(x + r), tile(y - r), tile(y + r));
        if ((tx1 - tx0 + 1) as usize) * ((ty1 - ty0 + 1) as usize) > self.tiles.len() {
            for (&(tx, ty), t) in &self.tiles {
                if (tx0..=tx1).contains(&tx) && (ty0..=ty1).contains(&ty) {
                    out.extend_from_slice(&t.segments);
                }
            }
            return;
        }
        for ty in ty0..=ty1 {
            for tx in tx0..=tx1 {
                if let Some(t) = self.tiles.get(&(tx, ty)) {
                    out.extend_from_slice(&t.segments);
                }
            }
        }
    }

    /// Appends every wall segment.
    pub fn segments(&self, out: &mut Vec<Segment>) {
        let mut keys: Vec<&(i32, i32)> = self.tiles.keys().collect();
        keys.sort_unstable();
        for k in keys {
            out.extend_from_slice(&self.tiles[k].segments);
        }
    }
}

/// A square of cells around a tile.
struct Window<V> {
    n: usize,
    cells: Vec<V>,
}

/// The minimum over each centre cell's (2r+1)-square, the tile's 64
/// cells in order.
fn min_window(w: &Window<i32>, r: usize) -> [i32; CELLS] {
    let m = crate::project::min_filter(&w.cells, w.n, w.n, r);
    centre(&m, w.n, r)
}

/// The maximum over each centre cell's (2r+1)-square.
fn max_window(w: &Window<f32>, r: usize) -> [f32; CELLS] {
    let m = crate::project::max_filter(&w.cells, w.n, w.n, r);
    centre(&m, w.n, r)
}

fn centre<V: Copy + Default>(m: &[V], n: usize, r: usize) -> [V; CELLS] {
    let mut out = [V::default(); CELLS];
    for (c, o) in out.iter_mut().enumerate() {
        *o = m[((c >> 3) + r) * n + (c & 7) + r];
    }
    out
}

/// A tile's walls as segments, in world units: runs of two or more cells
/// along rows, then what is left along columns (the rule of
/// [`WallGrid::to_segments`], inside the tile).
fn tile_segments(bits: u64, tx: i32, ty: i32, cell: f64) -> Vec<Segment> {
    let at = |c: usize, r: usize| bits >> (r * T + c) & 1 == 1;
    // Cell (c, r) of tile (tx, ty) is centred on voxel (8 tx + c, 8 ty + r).
    let centre =
        |c: usize, r: usize| [(tx as f64 * T as f64 + c as f64) * cell, (ty as f64 * T as f64 + r as f64) * cell];
    let mut used = 0u64;
    let mut out = Vec::new();
    for r in 0..T {
        let mut c = 0;
        while c < T {
            if !at(c, r) {
                c += 1;
                continue;
            }
            let start = c;
            while c < T && at(c, r) {
                c += 1;
            }
            if c - start >= 2 {
                for k in start..c {
                    used |= 1 << (r * T + k);
                }
                out.push(Segment::new(centre(start, r), centre(c - 1, r)));
            }
        }
    }
    for c in 0..T {
        let mut r = 0;
        let left = |r: usize| at(c, r) && used >> (r * T + c) & 1 == 0;
        while r < T {
            if !left(r) {
                r += 1;
                continue;
            }
            let start = r;
            while r < T && left(r) {
                r += 1;
            }
            out.push(Segment::new(centre(c, start), centre(c, r - 1)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::project::project;
    use crate::voxel::VoxelConfig;
    use slamdoom_core::rng::Rng;

    /// A room of floor with walls, a step and a phantom, inserted over
    /// frames; after every frame the incremental grid equals the full one.
    #[test]
    fn the_incremental_projection_equals_the_full_one_after_every_frame() {
        for (fr, sr) in [(2, 2), (0, 0), (5, 7), (9, 1)] {
            let cfg = ProjectConfig { floor_radius: fr, suppress_radius: sr, ..ProjectConfig::default() };
            let mut map = VoxelMap::new(VoxelConfig::default()).expect("valid");
            let mut tiles = WallTiles::new(cfg.clone(), map.voxel_size()).expect("valid");
            let mut rng = Rng::new(7 + fr as u64);
            for frame in 0..40 {
                // A patch of floor at one of two heights, and wall points
                // rising from it, somewhere in a 600-unit square.
                let (cx, cy) = (rng.unit() * 600.0 - 300.0, rng.unit() * 600.0 - 300.0);
                let fz = if rng.unit() < 0.5 { 0.0 } else { 24.0 };
                let floor: Vec<[f32; 3]> = (0..400)
                    .map(|_| [(cx + rng.unit() * 80.0) as f32, (cy + rng.unit() * 80.0) as f32, fz as f32 + 1.0])
                    .collect();
                let wall: Vec<[f32; 3]> = (0..600)
                    .map(|_| [(cx + 40.0) as f32, (cy + rng.unit() * 80.0) as f32, (fz + rng.unit() * 128.0) as f32])
                    .collect();
                for _ in 0..3 {
                    map.insert_points(&floor, true);
                    map.insert_points(&wall, false);
                }
                let dirty = map.take_dirty_columns();
                assert!(!dirty.is_empty());
                tiles.update(&map, &dirty).expect("same voxels");
                let full = project(&map, &cfg).expect("valid");
                let inc = tiles.grid();
                assert_eq!(inc, full, "radii {fr}/{sr}, frame {frame}");
                if frame % 10 == 9 {
                    let mut a = Vec::new();
                    tiles.segments(&mut a);
                    assert!(full.wall_count() > 0);
                    // Every wall cell lies on one of the tiles' segments.
                    for r in 0..full.height {
                        for c in 0..full.width {
                            if full.wall(c, r) {
                                let p = full.centre(c, r);
                                assert!(a.iter().any(|s| s.distance_to(p) < 1e-9), "cell {p:?}");
                            }
                        }
                    }
                }
            }
            assert!(map.take_dirty_columns().is_empty());
        }
    }

    #[test]
    fn segments_near_keep_the_tiles_around_a_point() {
        let mut map = VoxelMap::new(VoxelConfig::default()).expect("valid");
        let mut tiles = WallTiles::new(ProjectConfig::default(), 4.0).expect("valid");
        for x0 in [0.0f32, 1000.0] {
            let floor: Vec<[f32; 3]> =
                (0..32).flat_map(|i| (0..32).map(move |j| [x0 + i as f32 * 2.0, j as f32 * 2.0, 1.0])).collect();
            let wall: Vec<[f32; 3]> =
                (0..32).flat_map(|j| (0..40).map(move |z| [x0 + 40.0, j as f32 * 2.0, z as f32 * 2.0])).collect();
            for _ in 0..3 {
                map.insert_points(&floor, true);
                map.insert_points(&wall, false);
            }
        }
        tiles.update(&map, &map.clone().take_dirty_columns()).expect("same voxels");
        let (mut near, mut all) = (Vec::new(), Vec::new());
        tiles.segments_near(0.0, 0.0, 100.0, &mut near);
        tiles.segments(&mut all);
        assert!(!near.is_empty() && all.len() > near.len());
        assert!(near.iter().all(|s| s.a[0] < 200.0), "{near:?}");
        assert!(WallTiles::new(ProjectConfig::default(), 0.0).is_err());
        let other = VoxelMap::new(VoxelConfig { voxel_size: 2.0, ..VoxelConfig::default() }).expect("valid");
        assert!(tiles.update(&other, &[(0, 0)]).is_err());
    }
}
