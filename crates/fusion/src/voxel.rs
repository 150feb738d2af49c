//! Voxel hashing: a sparse map of 8x8x8-voxel blocks in a hash table keyed
//! by block coordinates, allocated only where points land, holding log-odds
//! occupancy.
//!
//! Written here because no crate does it: the Rust voxel crates found are
//! dense grids or octrees for rendering, not a hashed block table that takes
//! one frame's points in parallel and records occupancy.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::hash::FxHashMap;
use crate::{Error, Result};

/// Voxels along each side of a block.
pub const BLOCK: i32 = 8;
/// Voxels in a block.
pub const BLOCK_VOXELS: usize = (BLOCK * BLOCK * BLOCK) as usize;

/// Bits per packed block coordinate (so +-2^20 blocks each way).
const KEY_BITS: u32 = 21;
const KEY_MASK: u64 = (1 << KEY_BITS) - 1;
const KEY_BIAS: i32 = 1 << (KEY_BITS - 1);

/// Integer coordinates of a block (voxel coordinates divided by [`BLOCK`],
/// rounded toward minus infinity).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BlockKey {
    /// Along world x.
    pub x: i32,
    /// Along world y.
    pub y: i32,
    /// Along height.
    pub z: i32,
}

impl BlockKey {
    /// The block holding voxel `v`, and the voxel's index inside it
    /// (`lx + 8 ly + 64 lz`, each in 0..8).
    #[inline]
    pub fn split(v: [i32; 3]) -> (BlockKey, u16) {
        let key = BlockKey { x: v[0] >> 3, y: v[1] >> 3, z: v[2] >> 3 };
        let local = (v[0] & 7) | (v[1] & 7) << 3 | (v[2] & 7) << 6;
        (key, local as u16)
    }

    /// The voxel coordinates of local index `i` in this block.
    #[inline]
    pub fn voxel(&self, i: usize) -> [i32; 3] {
        let i = i as i32;
        [self.x * BLOCK + (i & 7), self.y * BLOCK + (i >> 3 & 7), self.z * BLOCK + (i >> 6)]
    }

    /// The key packed into one word (for the hash table).
    #[inline]
    pub fn pack(&self) -> u64 {
        let f = |c: i32| ((c + KEY_BIAS) as u64) & KEY_MASK;
        f(self.x) | f(self.y) << KEY_BITS | f(self.z) << (2 * KEY_BITS)
    }

    /// Inverse of [`BlockKey::pack`].
    #[inline]
    pub fn unpack(k: u64) -> Self {
        let f = |s: u32| ((k >> s) & KEY_MASK) as i32 - KEY_BIAS;
        Self { x: f(0), y: f(KEY_BITS), z: f(2 * KEY_BITS) }
    }
}

/// Occupancy parameters and the voxel size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoxelConfig {
    /// Side of a voxel, map units (default 4: a quarter of the player's
    /// radius, and about the p50-p90 spread of back-projected wall pixels).
    pub voxel_size: f64,
    /// Log-odds added to a voxel hit by a frame (default 0.85, p = 0.7).
    /// A voxel counts once per frame however many pixels land in it.
    pub hit: f32,
    /// Log-odds removed from a voxel a ray passes through, when carving
    /// (default 0.4, p = 0.4).
    pub miss: f32,
    /// Lower clamp of the log-odds (default -2).
    pub min_logodds: f32,
    /// Upper clamp of the log-odds (default 20: with carving off the map
    /// only accumulates, and the projection ranks columns by evidence, so
    /// the clamp is set high enough not to flatten that ranking; lower it
    /// when carving should let the map forget).
    pub max_logodds: f32,
    /// A voxel is occupied above this log-odds (default 2.0: hit in three
    /// frames, so one or two stray frames do not make a wall). It was 1.0
    /// (two frames) until measured at the tracked pose, where a frame
    /// fused at a slightly wrong pose leaves thin ghost walls: with 2.0 the
    /// reconstructed map's wall IoU on deathmatch seeds 4, 7 and 8 (the
    /// tuning seeds) went 0.851 / 0.595 / 0.802 -> 0.864 / 0.601 / 0.835
    /// (seed 4 at 1.7, which also asks for three hits), and 2.6 (four
    /// frames) lost recall (0.840 on seed 4); then on the reported seeds
    /// 1-3 0.791 -> 0.824, seeds 5-6 0.684 -> 0.685, and at the true pose
    /// 0.944 / 0.967 / 0.959 -> 0.958 / 0.966 / 0.961 (`results/perception.md`,
    /// `results/fusion.md`).
    pub occupied: f32,
    /// Free-space carving: each wall ray removes [`VoxelConfig::miss`] from
    /// the voxels it crosses in the last `carve_depth` map units before its
    /// surface, in blocks that exist (free space allocates nothing).
    /// Default 0: off. Measured (deathmatch, seed 3, 1000 frames): carving
    /// 16 units took integration from 1.9 to 6.8 ms a frame and lowered
    /// the wall IoU from 0.866 to 0.836 (recall 0.887 -> 0.853: it also
    /// thins real walls seen at grazing angles), so the evidence thinning
    /// of the projection does that job instead.
    pub carve_depth: f64,
}

impl Default for VoxelConfig {
    fn default() -> Self {
        Self {
            voxel_size: 4.0,
            hit: 0.85,
            miss: 0.4,
            min_logodds: -2.0,
            max_logodds: 20.0,
            occupied: 2.0,
            carve_depth: 0.0,
        }
    }
}

impl VoxelConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if !(self.voxel_size.is_finite() && (0.25..=256.0).contains(&self.voxel_size)) {
            return Err(Error::Config(format!("voxel_size must be 0.25..=256 map units, got {}", self.voxel_size)));
        }
        let finite = [self.hit, self.miss, self.min_logodds, self.max_logodds, self.occupied];
        if finite.iter().any(|v| !v.is_finite()) || self.hit <= 0.0 || self.miss < 0.0 {
            return Err(Error::Config("hit must be positive, miss >= 0, all log-odds finite".into()));
        }
        if !(self.min_logodds < self.occupied && self.occupied < self.max_logodds) {
            return Err(Error::Config(format!(
                "need min_logodds < occupied < max_logodds, got {} {} {}",
                self.min_logodds, self.occupied, self.max_logodds
            )));
        }
        if !(self.carve_depth.is_finite() && self.carve_depth >= 0.0) {
            return Err(Error::Config(format!("carve_depth must be >= 0, got {}", self.carve_depth)));
        }
        Ok(())
    }
}

/// One block: log-odds of its 512 voxels, index `lx + 8 ly + 64 lz`, and
/// which of them floor points have hit.
#[derive(Clone, Debug, PartialEq)]
pub struct Block {
    /// Log-odds occupancy per voxel (0 = unknown).
    pub logodds: [f32; BLOCK_VOXELS],
    /// Bit i set: a point classified as floor hit voxel i (ever).
    pub floor: [u64; BLOCK_VOXELS / 64],
}

impl Block {
    fn new() -> Self {
        Self { logodds: [0.0; BLOCK_VOXELS], floor: [0; BLOCK_VOXELS / 64] }
    }

    /// Has a floor point hit voxel `i`?
    #[inline]
    pub fn is_floor(&self, i: usize) -> bool {
        self.floor[i >> 6] >> (i & 63) & 1 == 1
    }
}

/// One frame's updates of one block, as produced by the back-projection
/// bands: local voxel indices hit, and crossed (for carving).
#[derive(Default, Debug)]
pub(crate) struct BlockUpdate {
    pub hits: Vec<u16>,
    pub misses: Vec<u16>,
    /// Hits by floor points (also in `hits`).
    pub floors: Vec<u16>,
}

/// `floor` as an integer without the libm call (`f32::floor` is one on
/// x86-64 without SSE4.1, and it was a third of the integration time).
/// Values beyond the i32 range saturate, as `as` does.
#[inline]
fn fast_floor(x: f32) -> i32 {
    let t = x as i32;
    t - i32::from(x < t as f32)
}

/// The sparse voxel map.
#[derive(Clone, Debug)]
pub struct VoxelMap {
    cfg: VoxelConfig,
    /// 1 / voxel size.
    inv: f32,
    index: FxHashMap<u64, u32>,
    keys: Vec<BlockKey>,
    blocks: Vec<Block>,
    /// The slots of each (x, y) column of blocks, in allocation order.
    columns: FxHashMap<(i32, i32), Vec<u32>>,
    /// The (x, y) columns whose blocks changed since the last
    /// [`VoxelMap::take_dirty_columns`].
    dirty: crate::hash::FxHashSet<(i32, i32)>,
}

impl VoxelMap {
    /// An empty map.
    pub fn new(cfg: VoxelConfig) -> Result<Self> {
        cfg.validate()?;
        let inv = (1.0 / cfg.voxel_size) as f32;
        Ok(Self {
            cfg,
            inv,
            index: FxHashMap::default(),
            keys: Vec::new(),
            blocks: Vec::new(),
            columns: FxHashMap::default(),
            dirty: Default::default(),
        })
    }

    /// Its parameters.
    pub fn config(&self) -> &VoxelConfig {
        &self.cfg
    }

    /// Side of a voxel, map units.
    pub fn voxel_size(&self) -> f64 {
        self.cfg.voxel_size
    }

    /// The voxel holding world point `p` (x, y, height). Voxel `v` is
    /// *centred* on `v * voxel_size` (it covers `[(v - 1/2) s, (v + 1/2) s)`
    /// on each axis): Doom's lines sit on multiples of 8 or more units, so
    /// with voxel sizes that divide 8 a wall's line runs through the middle
    /// of its voxel column instead of along a column border, where depth
    /// noise would split it over two columns.
    #[inline]
    pub fn voxel_of(&self, p: [f32; 3]) -> [i32; 3] {
        p.map(|c| fast_floor(c * self.inv + 0.5))
    }

    /// The centre of voxel `v` in the world.
    pub fn centre(&self, v: [i32; 3]) -> [f64; 3] {
        v.map(|c| c as f64 * self.cfg.voxel_size)
    }

    /// Allocated blocks.
    pub fn len(&self) -> usize {
        self.blocks.len()
    }

    /// No block allocated yet.
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Approximate memory held by the blocks, bytes.
    pub fn bytes(&self) -> usize {
        self.blocks.len() * std::mem::size_of::<Block>() + self.index.capacity() * 16
    }

    /// Drops every block.
    pub fn clear(&mut self) {
        self.index.clear();
        self.keys.clear();
        self.blocks.clear();
        self.columns.clear();
        self.dirty.clear();
    }

    /// The blocks of column (`x`, `y`) (block coordinates), bottom to top
    /// in no particular order but always the same (allocation order).
    pub fn column(&self, x: i32, y: i32) -> impl Iterator<Item = (BlockKey, &Block)> + '_ {
        self.columns.get(&(x, y)).into_iter().flatten().map(|&i| (self.keys[i as usize], &self.blocks[i as usize]))
    }

    /// The (x, y) block columns changed since the last call (every column
    /// with a block whose occupancy or floor marks a frame updated), sorted;
    /// the incremental projection ([`crate::incremental`]) re-projects only
    /// these.
    pub fn take_dirty_columns(&mut self) -> Vec<(i32, i32)> {
        let mut d: Vec<(i32, i32)> = self.dirty.drain().collect();
        d.sort_unstable();
        d
    }

    /// The block at `key`, if allocated.
    pub fn block(&self, key: BlockKey) -> Option<&Block> {
        self.index.get(&key.pack()).map(|&i| &self.blocks[i as usize])
    }

    /// Every allocated block with its key (allocation order).
    pub fn blocks(&self) -> impl ExactSizeIterator<Item = (BlockKey, &Block)> + '_ {
        self.keys.iter().copied().zip(self.blocks.iter())
    }

    /// The blocks as parallel slices (same order as [`VoxelMap::blocks`]).
    pub fn block_slices(&self) -> (&[BlockKey], &[Block]) {
        (&self.keys, &self.blocks)
    }

    /// Log-odds of voxel `v` (0 where nothing is allocated).
    pub fn logodds(&self, v: [i32; 3]) -> f32 {
        let (key, i) = BlockKey::split(v);
        self.block(key).map_or(0.0, |b| b.logodds[i as usize])
    }

    /// Is voxel `v` occupied?
    pub fn occupied(&self, v: [i32; 3]) -> bool {
        self.logodds(v) > self.cfg.occupied
    }

    /// Adds one hit per distinct voxel holding any of `points` (world x, y,
    /// height), as one frame; `floor` marks them as floor points too. The
    /// simple entry point (the fusion uses the banded one).
    pub fn insert_points(&mut self, points: &[[f32; 3]], floor: bool) {
        let mut groups: FxHashMap<u64, BlockUpdate> = FxHashMap::default();
        for &p in points {
            let (key, i) = BlockKey::split(self.voxel_of(p));
            let g = groups.entry(key.pack()).or_default();
            g.hits.push(i);
            if floor {
                g.floors.push(i);
            }
        }
        self.apply(vec![groups]);
    }

    fn slot(&mut self, packed: u64) -> u32 {
        if let Some(&i) = self.index.get(&packed) {
            return i;
        }
        let i = self.blocks.len() as u32;
        let key = BlockKey::unpack(packed);
        self.index.insert(packed, i);
        self.keys.push(key);
        self.blocks.push(Block::new());
        self.columns.entry((key.x, key.y)).or_default().push(i);
        i
    }

    /// Applies one frame's grouped updates (one map per back-projection
    /// band): allocates the blocks hit, then updates the touched blocks in
    /// parallel. Misses only touch blocks that exist (or are hit this
    /// frame). Within a frame each voxel gets at most one hit and, if it is
    /// not hit, at most one miss. Returns the number of blocks touched.
    pub(crate) fn apply(&mut self, bands: Vec<FxHashMap<u64, BlockUpdate>>) -> usize {
        // (block slot, band, key) for every group whose block exists or is hit.
        let mut work: Vec<(u32, u32, u64)> = Vec::new();
        for (b, band) in bands.iter().enumerate() {
            for (&k, up) in band {
                if !up.hits.is_empty() {
                    work.push((self.slot(k), b as u32, k));
                } else if let Some(&i) = self.index.get(&k) {
                    work.push((i, b as u32, k));
                }
            }
        }
        work.sort_unstable();
        for &(_, _, k) in &work {
            let key = BlockKey::unpack(k);
            self.dirty.insert((key.x, key.y));
        }
        // Pair each touched block with its run of work items, without
        // unsafe: walk the blocks and the sorted work together.
        type Job<'a> = (&'a mut Block, &'a [(u32, u32, u64)]);
        let mut jobs: Vec<Job> = Vec::new();
        let mut rest = work.as_slice();
        for (i, block) in self.blocks.iter_mut().enumerate() {
            if rest.is_empty() {
                break;
            }
            let n = rest.iter().take_while(|w| w.0 as usize == i).count();
            if n > 0 {
                jobs.push((block, &rest[..n]));
                rest = &rest[n..];
            }
        }
        let touched = jobs.len();
        let cfg = &self.cfg;
        jobs.into_par_iter().for_each(|(block, items)| {
            let (mut hit, mut miss) = ([0u64; BLOCK_VOXELS / 64], [0u64; BLOCK_VOXELS / 64]);
            for &(_, b, k) in items {
                let up = &bands[b as usize][&k];
                for &i in &up.hits {
                    hit[i as usize >> 6] |= 1 << (i & 63);
                }
                for &i in &up.misses {
                    miss[i as usize >> 6] |= 1 << (i & 63);
                }
                for &i in &up.floors {
                    block.floor[i as usize >> 6] |= 1 << (i & 63);
                }
            }
            for w in 0..BLOCK_VOXELS / 64 {
                let (h, m) = (hit[w], miss[w] & !hit[w]);
                for (bits, delta) in [(h, cfg.hit), (m, -cfg.miss)] {
                    let mut bits = bits;
                    while bits != 0 {
                        let j = w * 64 + bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        let l = &mut block.logodds[j];
                        *l = (*l + delta).clamp(cfg.min_logodds, cfg.max_logodds);
                    }
                }
            }
        });
        touched
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_floor_matches_floor() {
        for x in [-2.5f32, -2.0, -1.0001, -0.5, -0.0, 0.0, 0.3, 1.0, 7.999, -1e6, 1e6] {
            assert_eq!(fast_floor(x), x.floor() as i32, "{x}");
        }
    }

    #[test]
    fn index_math_with_negative_coordinates() {
        let m = VoxelMap::new(VoxelConfig::default()).expect("valid");
        // Voxel size 4, voxel v centred on 4v: -2.1 is in voxel -1, which is
        // the last voxel (7) of block -1; -1.9 is in voxel 0.
        assert_eq!(m.voxel_of([-2.1, -1.9, 1.99]), [-1, 0, 0]);
        assert_eq!(m.voxel_of([-6.0, -6.01, 6.0]), [-1, -2, 2]);
        let (k, i) = BlockKey::split([-1, 0, 0]);
        assert_eq!((k, i), (BlockKey { x: -1, y: 0, z: 0 }, 7));
        let (k, i) = BlockKey::split([-9, -8, 17]);
        assert_eq!(k, BlockKey { x: -2, y: -1, z: 2 });
        assert_eq!(i, 7 + 64); // lx 7, ly 0, lz 1
        // Round trips: voxel -> (block, index) -> voxel, and key packing.
        for v in [[-9, -8, 17], [0, 0, 0], [-1, -1, -1], [1000, -12345, 77], [-(1 << 23), (1 << 23) - 1, 5]] {
            let (k, i) = BlockKey::split(v);
            assert_eq!(k.voxel(i as usize), v);
            assert_eq!(BlockKey::unpack(k.pack()), k);
        }
        assert_eq!(m.centre([-1, 0, 2]), [-4.0, 0.0, 8.0]);
    }

    #[test]
    fn points_allocate_exactly_their_blocks_and_hit_once_per_frame() {
        let mut m = VoxelMap::new(VoxelConfig::default()).expect("valid");
        // Blocks are 32 units wide, block 0 covering [-2, 30). Three points in
        // block (0,0,0), two in (-1,0,0), one in (2,-3,1).
        let pts = [
            [1.0, 1.0, 1.0],
            [1.5, 1.5, 1.5],
            [29.0, 0.0, 0.0],
            [-2.5, 5.0, 5.0],
            [-33.0, 0.0, 0.0],
            [70.0, -90.0, 40.0],
        ];
        m.insert_points(&pts, false);
        let mut keys: Vec<BlockKey> = m.blocks().map(|(k, _)| k).collect();
        keys.sort();
        let b = |x, y, z| BlockKey { x, y, z };
        assert_eq!(keys, vec![b(-1, 0, 0), b(0, 0, 0), b(2, -3, 1)]);
        // The first two points share a voxel: one hit, not two.
        let v = m.voxel_of([1.0, 1.0, 1.0]);
        assert_eq!(m.logodds(v), 0.85);
        assert!(!m.occupied([1, 1, 1]));
        // Only the voxels hit changed.
        let nonzero: usize = m.blocks().map(|(_, b)| b.logodds.iter().filter(|&&l| l != 0.0).count()).sum();
        assert_eq!(nonzero, 5);
        // Occupied from the third frame on; frames add up to the clamp.
        m.insert_points(&pts[..1], false);
        assert!(!m.occupied(v));
        m.insert_points(&pts[..1], false);
        assert!(m.occupied(v) && !m.occupied(m.voxel_of([29.0, 0.0, 0.0])));
        for _ in 0..30 {
            m.insert_points(&pts[..1], false);
        }
        assert_eq!(m.logodds(v), 20.0);
        assert_eq!(m.len(), 3);
    }
}
