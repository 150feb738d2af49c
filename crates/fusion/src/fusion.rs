//! [`Fusion`]: back-projection, voxel integration and projection behind one
//! object.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::depth::{BackProjectConfig, DepthFrame, Mask, PixelCounts, Projector, Surface};
use crate::hash::FxHashMap;
use crate::project::{ProjectConfig, WallGrid, project};
use crate::voxel::{BlockKey, BlockUpdate, VoxelConfig, VoxelMap};
use crate::{Error, Result};

/// Everything the fusion is configured by.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Pixels to points.
    pub back_project: BackProjectConfig,
    /// The voxel map.
    pub voxel: VoxelConfig,
    /// Voxels to walls.
    pub project: ProjectConfig,
}

impl FusionConfig {
    /// Checks every part.
    pub fn validate(&self) -> Result<()> {
        self.back_project.validate()?;
        self.voxel.validate()?;
        self.project.validate()
    }
}

/// What one integrated frame did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameStats {
    /// What happened to the pixels.
    pub pixels: PixelCounts,
    /// Blocks updated.
    pub blocks_touched: usize,
    /// Blocks allocated after the frame.
    pub blocks: usize,
    /// The frame was not integrated: the pose's height changed within the
    /// last [`BackProjectConfig::settle_frames`] frames.
    pub skipped: bool,
}

/// Rows per back-projection band (a rayon task).
const BAND_ROWS: usize = 16;

/// A fused map: integrate depth frames at known poses, project walls.
#[derive(Clone, Debug)]
pub struct Fusion {
    cfg: FusionConfig,
    map: VoxelMap,
    /// The last pose height seen, and for how many frames it has held.
    last_z: Option<f64>,
    held: usize,
}

impl Fusion {
    /// An empty map.
    pub fn new(cfg: FusionConfig) -> Result<Self> {
        cfg.validate()?;
        let map = VoxelMap::new(cfg.voxel.clone())?;
        Ok(Self { cfg, map, last_z: None, held: 0 })
    }

    /// Its configuration.
    pub fn config(&self) -> &FusionConfig {
        &self.cfg
    }

    /// The voxel map.
    pub fn map(&self) -> &VoxelMap {
        &self.map
    }

    /// Forgets everything (a new level).
    pub fn clear(&mut self) {
        self.map.clear();
        self.last_z = None;
    }

    /// Integrates one frame: back-projects its pixels in parallel bands of
    /// rows, each band grouping its voxel hits (and carving misses) by
    /// block, then updates the touched blocks in parallel.
    /// A frame taken while the view height settles after a change of
    /// `pose.z` is checked but skipped (see
    /// [`BackProjectConfig::settle_frames`]).
    pub fn integrate(&mut self, frame: &DepthFrame, mask: Mask) -> Result<FrameStats> {
        let proj = Projector::new(frame, mask, &self.cfg.back_project)?;
        let settle = self.cfg.back_project.settle_frames;
        let z = frame.pose.z;
        self.held = match self.last_z {
            Some(l) if (z - l).abs() <= 0.5 => self.held + 1,
            Some(_) => 0,
            // The first frame of a map: the player starts standing.
            None => settle,
        };
        self.last_z = Some(z);
        if self.held < settle {
            return Ok(FrameStats { skipped: true, blocks: self.map.len(), ..FrameStats::default() });
        }
        let map = &self.map;
        let carve = self.cfg.voxel.carve_depth as f32;
        let step = map.voxel_size() as f32;
        let origin = proj.origin();
        let bands: Vec<(FxHashMap<u64, BlockUpdate>, PixelCounts)> = (0..frame.height.div_ceil(BAND_ROWS))
            .into_par_iter()
            .map(|b| {
                let mut groups: FxHashMap<u64, BlockUpdate> = FxHashMap::default();
                // Consecutive pixels mostly fall in one block: keep its
                // hits in `cur` and touch the table only when it changes.
                let (mut last, mut cur, mut cur_floor) = (u64::MAX, Vec::new(), Vec::new());
                let rows = b * BAND_ROWS..((b + 1) * BAND_ROWS).min(frame.height);
                let counts = proj.rows(rows, |pt| {
                    let (key, i) = BlockKey::split(map.voxel_of(pt.p));
                    let k = key.pack();
                    if k != last {
                        if last != u64::MAX {
                            let g = groups.entry(last).or_default();
                            g.hits.append(&mut cur);
                            g.floors.append(&mut cur_floor);
                        }
                        last = k;
                    }
                    // Neighbouring pixels often land in one voxel: record it once.
                    if cur.last() != Some(&i) {
                        cur.push(i);
                    }
                    if pt.surface == Surface::Floor && cur_floor.last() != Some(&i) {
                        cur_floor.push(i);
                    }
                    if carve > 0.0 && pt.surface == Surface::Wall {
                        let d = [origin[0] - pt.p[0], origin[1] - pt.p[1], origin[2] - pt.p[2]];
                        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
                        let mut t = step;
                        while t <= carve.min(len - step) {
                            let q = [pt.p[0] + d[0] * t / len, pt.p[1] + d[1] * t / len, pt.p[2] + d[2] * t / len];
                            let (qk, qi) = BlockKey::split(map.voxel_of(q));
                            groups.entry(qk.pack()).or_default().misses.push(qi);
                            t += step;
                        }
                    }
                });
                if last != u64::MAX {
                    let g = groups.entry(last).or_default();
                    g.hits.append(&mut cur);
                    g.floors.append(&mut cur_floor);
                }
                (groups, counts)
            })
            .collect();
        let mut pixels = PixelCounts::default();
        let groups = bands
            .into_iter()
            .map(|(g, c)| {
                pixels.add(&c);
                g
            })
            .collect();
        let blocks_touched = self.map.apply(groups);
        Ok(FrameStats { pixels, blocks_touched, blocks: self.map.len(), skipped: false })
    }

    /// The block columns the frames integrated since the last call changed
    /// (see [`VoxelMap::take_dirty_columns`]), for [`crate::WallTiles`].
    pub fn take_dirty_columns(&mut self) -> Vec<(i32, i32)> {
        self.map.take_dirty_columns()
    }

    /// The top-down wall grid of the map so far.
    pub fn project(&self) -> Result<WallGrid> {
        project(&self.map, &self.cfg.project)
    }
}

impl TryFrom<FusionConfig> for Fusion {
    type Error = Error;
    fn try_from(cfg: FusionConfig) -> Result<Self> {
        Self::new(cfg)
    }
}
