//! The fusion evaluation: drive a game with the explore policy, fuse every
//! frame at the ground-truth pose, and compare the projected wall grid with
//! the sector walls rasterised on the same grid
//! ([`slamdoom_fusion::score`] defines the figures of [`WallScores`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use slamdoom_core::{Observation, Pose, Sectors};
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_fusion::score::{WallScores, dilate, rasterise, score};
use slamdoom_fusion::{DepthFrame, Fusion, FusionConfig, Mask, ProjectConfig, Surface, WallGrid, classify};
use slamdoom_semmap::{Segment, walls_from_sectors};
use slamdoom_slam::metrics::percentile;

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
        integrate_ms: percentile(&mut fused.integrate_ms, 0.5),
        integrate_ms_p90: percentile(&mut fused.integrate_ms, 0.9),
        project_ms: percentile(&mut ptimes, 0.5),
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
        let grid = slamdoom_fusion::project(self.fusion.map(), project)?;
        Ok(score(&grid, &self.oracle, tolerance_cells))
    }
}

/// Drives the game for `cfg.steps` frames with the explore policy and fuses
/// each at the ground-truth pose (the first half of [`run_with`]).
pub fn fuse(env: &mut Env, cfg: &EvalConfig, progress: &mut dyn FnMut(usize)) -> Result<Fused> {
    let mut fusion = Fusion::new(cfg.fusion.clone())?;
    let mut policy = ExplorePolicy::new(env.action_set(), cfg.seed).ok_or(Error::NoExploreActions)?;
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
            (MaskMode::OracleLabels, None) => return Err(slamdoom_fusion::Error::MissingBuffer("labels buffer").into()),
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
