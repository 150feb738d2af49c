//! Scoring fused walls against the oracle's: drive a game with the explore
//! policy, fuse every frame at the ground-truth pose, and compare the
//! projected wall grid with the sector walls rasterised on the same grid.
//!
//! Definitions (the numbers in [`EvalReport`] mean exactly this):
//! - Grid: the projection's own grid (cells = voxel columns, 4 units by
//!   default). Oracle walls are `slamdoom_semmap::walls_from_sectors`,
//!   rasterised by sampling each segment every quarter cell.
//! - Explored area: cells where the map holds any occupied voxel (floor or
//!   wall points, out to the 920-unit range where wall depth saturates),
//!   dilated by one cell, so that a wall line bordering seen floor counts
//!   as explored. Every score is restricted to it.
//! - Precision: reconstructed wall cells within `tolerance_cells`
//!   (Chebyshev) of an oracle wall cell, over all reconstructed cells;
//!   recall: explored oracle cells within the tolerance of a reconstructed
//!   cell, over explored oracle cells; `wall_iou` = P R / (P + R - P R),
//!   the IoU these two imply. `wall_iou_strict` is the plain cell IoU with
//!   no tolerance.
//! - Chamfer: the mean of (a) the mean distance from each reconstructed
//!   wall cell's centre to the nearest oracle segment and (b) the mean
//!   distance from oracle wall points (sampled every map unit, in explored
//!   cells) to the nearest reconstructed cell centre.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use slamdoom_core::{Observation, Pose, Sectors};
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_semmap::{Segment, walls_from_sectors};

use crate::depth::{DepthFrame, Mask, Surface, classify};
use crate::fusion::{Fusion, FusionConfig};
use crate::project::{ProjectConfig, WallGrid};
use crate::{Error, Result};

/// Where the poses come from. Only the ground truth for now: the SLAM
/// crate will add its estimate here.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseSource {
    /// The engine's own pose.
    #[default]
    #[serde(rename = "gt")]
    GroundTruth,
}

/// Which pixels are masked before fusion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MaskMode {
    /// The labels buffer's objects (see [`Mask::Labels`]).
    #[default]
    OracleLabels,
    /// No mask (objects and monsters end up in the map).
    None,
}

/// One evaluation run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Scenario (default `deathmatch`).
    pub scenario: String,
    /// Agent steps (frames fused), across episodes (default 1000).
    pub steps: usize,
    /// Seed of the first episode and of the policy (episode k gets seed + k).
    pub seed: u64,
    /// Pose source.
    pub pose: PoseSource,
    /// Masking.
    pub mask: MaskMode,
    /// Invulnerable player, for long runs (default true).
    pub god_mode: bool,
    /// The fusion.
    pub fusion: FusionConfig,
    /// Matching tolerance of precision and recall, cells (default 1).
    pub tolerance_cells: usize,
    /// Compare the per-pixel surface rule with the labels buffer on every
    /// `surface_check_every`-th frame (0: never; default 10).
    pub surface_check_every: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            scenario: "deathmatch".into(),
            steps: 1000,
            seed: 1,
            pose: PoseSource::GroundTruth,
            mask: MaskMode::OracleLabels,
            god_mode: true,
            fusion: FusionConfig::default(),
            tolerance_cells: 1,
            surface_check_every: 10,
        }
    }
}

impl EvalConfig {
    /// The game this evaluation needs.
    pub fn env_config(&self) -> EnvConfig {
        EnvConfig {
            scenario: self.scenario.clone(),
            buffers: Buffers { depth: true, labels: true, objects: false, sectors: true },
            god_mode: self.god_mode,
            ..EnvConfig::default()
        }
    }
}

/// Wall scores of a grid against oracle segments.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WallScores {
    /// IoU implied by precision and recall at the tolerance.
    pub wall_iou: f64,
    /// Precision at the tolerance.
    pub wall_precision: f64,
    /// Recall at the tolerance.
    pub wall_recall: f64,
    /// Cell IoU without tolerance.
    pub wall_iou_strict: f64,
    /// Symmetric mean nearest distance, map units.
    pub chamfer: f64,
    /// Reconstructed to oracle part of the chamfer distance.
    pub chamfer_rec_to_oracle: f64,
    /// Oracle to reconstructed part of the chamfer distance.
    pub chamfer_oracle_to_rec: f64,
    /// Reconstructed wall cells.
    pub reconstructed_cells: usize,
    /// Oracle wall cells in the explored area.
    pub oracle_cells: usize,
    /// Explored cells.
    pub explored_cells: usize,
}

/// What [`run`] measured.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Scenario.
    pub scenario: String,
    /// Pose source.
    pub pose: PoseSource,
    /// Frames fused.
    pub steps: usize,
    /// First seed.
    pub seed: u64,
    /// Episodes started.
    pub episodes: usize,
    /// Voxel side, map units.
    pub voxel_size: f64,
    /// The wall scores.
    #[serde(flatten)]
    pub scores: WallScores,
    /// Median wall time of integrating one frame, ms.
    pub integrate_ms: f64,
    /// 90th percentile of the same, ms.
    pub integrate_ms_p90: f64,
    /// Median wall time of projecting the final map (3 runs), ms.
    pub project_ms: f64,
    /// Blocks allocated at the end.
    pub blocks: usize,
    /// Memory of the blocks, MiB.
    pub map_mib: f64,
    /// Mean points integrated per frame.
    pub points_per_frame: f64,
    /// Segments of the final walls after run-length merging.
    pub segments: usize,
    /// Share of label-0 (wall) pixels the surface rule called walls.
    pub surface_wall_recall: f64,
    /// Share of label-1 (floor/ceiling) pixels it called floor or ceiling.
    pub surface_flat_recall: f64,
    /// Rayon threads.
    pub threads: usize,
}

/// Starts the game and runs the evaluation; `png` gets the picture.
pub fn run(cfg: &EvalConfig, png: Option<&Path>, progress: &mut dyn FnMut(usize)) -> Result<EvalReport> {
    let mut env = Env::new(cfg.env_config())?;
    run_with(&mut env, cfg, png, progress)
}

/// Runs the evaluation on a game (which must produce depth, labels and
/// sectors). `progress` is called with the number of frames done.
pub fn run_with(
    env: &mut Env,
    cfg: &EvalConfig,
    png: Option<&Path>,
    progress: &mut dyn FnMut(usize),
) -> Result<EvalReport> {
    let mut fused = fuse(env, cfg, progress)?;
    let mut ptimes = Vec::new();
    let mut grid = fused.fusion.project()?;
    for _ in 0..3 {
        let t = Instant::now();
        grid = fused.fusion.project()?;
        ptimes.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let scores = score(&grid, &fused.oracle, cfg.tolerance_cells);
    if let Some(p) = png {
        write_png(&grid, &fused.oracle, &fused.path, p)?;
    }
    let map = fused.fusion.map();
    Ok(EvalReport {
        scenario: cfg.scenario.clone(),
        pose: cfg.pose,
        steps: cfg.steps,
        seed: cfg.seed,
        episodes: fused.episodes,
        voxel_size: map.voxel_size(),
        scores,
        integrate_ms: quantile(&mut fused.integrate_ms, 0.5),
        integrate_ms_p90: quantile(&mut fused.integrate_ms, 0.9),
        project_ms: quantile(&mut ptimes, 0.5),
        blocks: map.len(),
        map_mib: map.bytes() as f64 / (1024.0 * 1024.0),
        points_per_frame: fused.points as f64 / cfg.steps.max(1) as f64,
        segments: grid.to_segments().len(),
        surface_wall_recall: fused.surf.wall_ok as f64 / fused.surf.walls.max(1) as f64,
        surface_flat_recall: fused.surf.flat_ok as f64 / fused.surf.flats.max(1) as f64,
        threads: rayon::current_num_threads(),
    })
}

/// A fused run before projection: the map, the oracle walls of its level
/// and what the integration measured. [`Fused::score_with`] projects and
/// scores it under any [`ProjectConfig`], so projection settings can be
/// compared on one fusion.
pub struct Fused {
    /// The fused map.
    pub fusion: Fusion,
    /// The level's oracle wall segments.
    pub oracle: Vec<Segment>,
    /// The ground-truth path, one pose per fused frame.
    pub path: Vec<Pose>,
    /// Episodes started.
    pub episodes: usize,
    integrate_ms: Vec<f64>,
    points: usize,
    surf: SurfaceTally,
}

impl Fused {
    /// Projects the map with `project` and scores it at `tolerance_cells`.
    pub fn score_with(&self, project: &ProjectConfig, tolerance_cells: usize) -> Result<WallScores> {
        let grid = crate::project::project(self.fusion.map(), project)?;
        Ok(score(&grid, &self.oracle, tolerance_cells))
    }
}

/// Drives the game for `cfg.steps` frames with the explore policy and fuses
/// each at the ground-truth pose (the first half of [`run_with`]).
pub fn fuse(env: &mut Env, cfg: &EvalConfig, progress: &mut dyn FnMut(usize)) -> Result<Fused> {
    let mut fusion = Fusion::new(cfg.fusion.clone())?;
    let mut policy = ExplorePolicy::new(env.action_set(), cfg.seed)
        .ok_or_else(|| Error::Config("the action set lacks forward / turn_left / turn_right".into()))?;
    let mut obs = env.reset(cfg.seed)?;
    let sectors: Arc<Sectors> = obs.sectors.clone().ok_or(Error::NoGeometry)?;
    let oracle = walls_from_sectors(&sectors);
    if oracle.is_empty() {
        return Err(Error::NoGeometry);
    }
    let (mut times, mut points, mut path) = (Vec::with_capacity(cfg.steps), 0usize, Vec::new());
    let mut surf = SurfaceTally::default();
    let mut episodes = 1;
    for step in 0..cfg.steps {
        let frame = DepthFrame::from_observation(&obs)?;
        let labels = obs.labels_buffer.as_deref();
        let mask = match (cfg.mask, labels) {
            (MaskMode::OracleLabels, Some(l)) => Mask::Labels(l),
            (MaskMode::OracleLabels, None) => return Err(Error::MissingBuffer("labels buffer")),
            (MaskMode::None, _) => Mask::None,
        };
        let t = Instant::now();
        let stats = fusion.integrate(&frame, mask)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        points += stats.pixels.points();
        path.push(obs.pose);
        if cfg.surface_check_every > 0 && step % cfg.surface_check_every == 0 {
            surf.add(&obs, fusion.config().back_project.classify_gap);
        }
        let s = env.step(policy.act(&obs))?;
        obs = if s.done {
            policy.reset();
            episodes += 1;
            env.reset(cfg.seed + episodes as u64 - 1)?
        } else {
            s.obs
        };
        progress(step + 1);
    }
    Ok(Fused { fusion, oracle, path, episodes, integrate_ms: times, points, surf })
}

/// The surface rule against the labels buffer (0 wall, 1 floor/ceiling).
#[derive(Default)]
struct SurfaceTally {
    walls: usize,
    wall_ok: usize,
    flats: usize,
    flat_ok: usize,
}

impl SurfaceTally {
    fn add(&mut self, obs: &Observation, gap: usize) {
        let (Some(depth), Some(labels)) = (obs.depth.as_deref(), obs.labels_buffer.as_deref()) else { return };
        let (w, h) = (obs.width, obs.height);
        let cy = (h as f64 - 1.0) / 2.0;
        for v in 0..h {
            for u in 0..w {
                let Some(s) = classify(depth, w, h, u, v, gap, cy) else { continue };
                match labels[v * w + u] {
                    0 => {
                        self.walls += 1;
                        self.wall_ok += usize::from(s == Surface::Wall);
                    }
                    1 => {
                        self.flats += 1;
                        self.flat_ok += usize::from(s != Surface::Wall);
                    }
                    _ => {}
                }
            }
        }
    }
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Oracle segments rasterised on the grid (cells any segment passes
/// through, sampled every quarter cell).
pub fn rasterise(grid: &WallGrid, segments: &[Segment]) -> Vec<bool> {
    let mut out = vec![false; grid.width * grid.height];
    for s in segments {
        let n = (s.length() / (grid.cell / 4.0)).ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (s.a[0] + t * (s.b[0] - s.a[0]), s.a[1] + t * (s.b[1] - s.a[1]));
            if let Some((c, r)) = grid.cell_of(x, y) {
                out[r * grid.width + c] = true;
            }
        }
    }
    out
}

/// Chebyshev dilation by `r` cells.
fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            tmp[y * w + x] = (x.saturating_sub(r)..(x + r + 1).min(w)).any(|xx| m[y * w + xx]);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = (y.saturating_sub(r)..(y + r + 1).min(h)).any(|yy| tmp[yy * w + x]);
        }
    }
    out
}

/// Scores a wall grid against oracle segments (see the module docs).
pub fn score(grid: &WallGrid, oracle: &[Segment], tolerance_cells: usize) -> WallScores {
    let (w, h) = (grid.width, grid.height);
    let explored = dilate(&grid.observed, w, h, 1);
    let orc = rasterise(grid, oracle);
    let rec: Vec<bool> = grid.walls.iter().zip(&explored).map(|(&a, &e)| a && e).collect();
    let orc_e: Vec<bool> = orc.iter().zip(&explored).map(|(&a, &e)| a && e).collect();
    let count = |m: &[bool]| m.iter().filter(|&&b| b).count();
    let (n_rec, n_orc) = (count(&rec), count(&orc_e));
    let orc_d = dilate(&orc, w, h, tolerance_cells);
    let rec_d = dilate(&rec, w, h, tolerance_cells);
    let tp_rec = rec.iter().zip(&orc_d).filter(|&(&a, &b)| a && b).count();
    let tp_orc = orc_e.iter().zip(&rec_d).filter(|&(&a, &b)| a && b).count();
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let (p, r) = (ratio(tp_rec, n_rec), ratio(tp_orc, n_orc));
    let iou = if p + r - p * r > 0.0 { p * r / (p + r - p * r) } else { 0.0 };
    let inter = rec.iter().zip(&orc_e).filter(|&(&a, &b)| a && b).count();
    let union = rec.iter().zip(&orc_e).filter(|&(&a, &b)| a || b).count();
    // Chamfer, reconstructed -> oracle: exact distance to the segments.
    let mut rec_cells = Vec::with_capacity(n_rec);
    for row in 0..h {
        for col in 0..w {
            if rec[row * w + col] {
                rec_cells.push((col, row));
            }
        }
    }
    let a: f64 = rec_cells
        .iter()
        .map(|&(c, r)| oracle.iter().map(|s| s.distance_to(grid.centre(c, r))).fold(f64::INFINITY, f64::min))
        .sum::<f64>()
        / rec_cells.len().max(1) as f64;
    // Oracle -> reconstructed: samples every unit in explored cells, nearest
    // reconstructed centre by a ring search on the grid (capped at 256 units).
    let cap = 256.0;
    let (mut sum, mut n) = (0.0, 0usize);
    for s in oracle {
        let k = s.length().ceil().max(1.0) as usize;
        for i in 0..=k {
            let t = i as f64 / k as f64;
            let p = [s.a[0] + t * (s.b[0] - s.a[0]), s.a[1] + t * (s.b[1] - s.a[1])];
            let Some((c, r)) = grid.cell_of(p[0], p[1]) else { continue };
            if !explored[r * w + c] {
                continue;
            }
            sum += nearest(grid, &rec, p, (c, r), cap);
            n += 1;
        }
    }
    let b = if n == 0 { 0.0 } else { sum / n as f64 };
    WallScores {
        wall_iou: iou,
        wall_precision: p,
        wall_recall: r,
        wall_iou_strict: ratio(inter, union),
        chamfer: (a + b) / 2.0,
        chamfer_rec_to_oracle: a,
        chamfer_oracle_to_rec: b,
        reconstructed_cells: n_rec,
        oracle_cells: n_orc,
        explored_cells: count(&explored),
    }
}

/// Distance from `p` (in cell `at`) to the nearest set cell's centre of
/// `m`, searching rings outward; `cap` when none is that close.
fn nearest(grid: &WallGrid, m: &[bool], p: [f64; 2], at: (usize, usize), cap: f64) -> f64 {
    let (w, h) = (grid.width as i64, grid.height as i64);
    let (c0, r0) = (at.0 as i64, at.1 as i64);
    let mut best = cap;
    let max_ring = (cap / grid.cell).ceil() as i64 + 1;
    for ring in 0..=max_ring {
        // Every cell of this ring is at least (ring - 1) cells from p.
        if (ring - 1) as f64 * grid.cell >= best {
            break;
        }
        for dr in -ring..=ring {
            for dc in -ring..=ring {
                if dr.abs() != ring && dc.abs() != ring {
                    continue;
                }
                let (c, r) = (c0 + dc, r0 + dr);
                if c < 0 || r < 0 || c >= w || r >= h || !m[(r * w + c) as usize] {
                    continue;
                }
                let q = grid.centre(c as usize, r as usize);
                best = best.min((q[0] - p[0]).hypot(q[1] - p[1]));
            }
        }
    }
    best
}

/// The picture: unexplored black, explored dark blue, oracle walls grey,
/// reconstructed walls red, both yellow, the path green; north up, 2
/// pixels per cell.
pub fn write_png(grid: &WallGrid, oracle: &[Segment], path: &[Pose], out: &Path) -> Result<()> {
    let (w, h) = (grid.width, grid.height);
    let explored = dilate(&grid.observed, w, h, 1);
    let orc = rasterise(grid, oracle);
    let mut cells = vec![[0u8; 3]; w * h];
    for i in 0..w * h {
        cells[i] = match (grid.walls[i] && explored[i], orc[i]) {
            (true, true) => [250, 220, 40],
            (true, false) => [230, 40, 30],
            (false, true) => [150, 150, 150],
            (false, false) if explored[i] => [20, 30, 60],
            _ => [0, 0, 0],
        };
    }
    for p in path {
        if let Some((c, r)) = grid.cell_of(p.x, p.y)
            && (cells[r * w + c] == [20, 30, 60] || cells[r * w + c] == [0, 0, 0])
        {
            cells[r * w + c] = [46, 220, 90];
        }
    }
    let k = 2;
    let (iw, ih) = (w * k, h * k);
    let mut data = vec![0u8; iw * ih * 3];
    for y in 0..ih {
        let row = h - 1 - y / k; // north up
        for x in 0..iw {
            data[(y * iw + x) * 3..(y * iw + x) * 3 + 3].copy_from_slice(&cells[row * w + x / k]);
        }
    }
    let err = |source| Error::Image { path: PathBuf::from(out), source };
    let (Ok(iw), Ok(ih)) = (u32::try_from(iw), u32::try_from(ih)) else {
        return Err(Error::Config(format!("picture {iw}x{ih} too large")));
    };
    image::save_buffer_with_format(out, &data, iw, ih, image::ExtendedColorType::Rgb8, image::ImageFormat::Png)
        .map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_with(walls: &[(usize, usize)], observed_all: bool) -> WallGrid {
        let mut g = WallGrid::empty([0.0, 0.0], 4.0, 10, 10);
        for &(c, r) in walls {
            g.walls[r * 10 + c] = true;
        }
        g.observed.iter_mut().for_each(|o| *o = observed_all);
        g
    }

    #[test]
    fn perfect_and_shifted_walls_score_as_defined() {
        // Oracle: the vertical line x = 18 (column 4), y from 2 to 38.
        let oracle = [Segment::new([18.0, 2.0], [18.0, 38.0])];
        let exact: Vec<(usize, usize)> = (0..10).map(|r| (4, r)).collect();
        let s = score(&grid_with(&exact, true), &oracle, 1);
        assert_eq!((s.wall_precision, s.wall_recall, s.wall_iou, s.wall_iou_strict), (1.0, 1.0, 1.0, 1.0));
        assert_eq!(s.oracle_cells, 10);
        // Centres at x = 18: the reconstructed side is exact; the oracle side
        // measures from its samples to the nearest centre (at most 2 along y).
        assert!(s.chamfer_rec_to_oracle < 1e-9 && s.chamfer_oracle_to_rec <= 1.0, "{s:?}");
        // One column off: within the tolerance, but no strict overlap.
        let shifted: Vec<(usize, usize)> = (0..10).map(|r| (5, r)).collect();
        let s = score(&grid_with(&shifted, true), &oracle, 1);
        assert_eq!((s.wall_iou, s.wall_iou_strict), (1.0, 0.0));
        assert!((s.chamfer - 4.0).abs() < 0.5, "{}", s.chamfer);
        // Half the wall missing, plus two false cells far away.
        let mut half: Vec<(usize, usize)> = (0..5).map(|r| (4, r)).collect();
        half.extend([(9, 9), (0, 9)]);
        let s = score(&grid_with(&half, true), &oracle, 1);
        assert!((s.wall_precision - 5.0 / 7.0).abs() < 1e-9, "{s:?}");
        // Oracle cells 0-5 are within one cell of a reconstructed one.
        assert!((s.wall_recall - 0.6).abs() < 1e-9, "{s:?}");
        let (p, r) = (s.wall_precision, s.wall_recall);
        assert!((s.wall_iou - p * r / (p + r - p * r)).abs() < 1e-12);
        // Nothing observed: nothing to score.
        let s = score(&grid_with(&exact, false), &oracle, 1);
        assert_eq!((s.oracle_cells, s.reconstructed_cells, s.explored_cells), (0, 0, 0));
    }
}
