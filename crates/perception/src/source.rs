//! [`ReconstructedSource`]: the semantic map from the agent's own camera.

use std::time::Instant;

use slamdoom_core::{DepthModel, Intrinsics, ObjectClass, Observation, Pose};
use slamdoom_detect::{BBox, DetectOptions, Detection, Detector};
use slamdoom_fusion::{DepthFrame, Fusion, Mask, WallTiles};
use slamdoom_semmap::{EpisodeInfo, Extent, MapObject, MapSource, SemanticMap};
use slamdoom_slam::{Frame, TrackState, Tracker, TrackerConfig, TurnModel};

use crate::config::PerceptionConfig;
use crate::height::HeightFilter;
use crate::labels::labels_from_depth;
use crate::place::place;
use crate::{Error, Result};

/// Milliseconds each stage of the last frame took.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// The detector (resampling, network, decoding).
    pub detect_ms: f64,
    /// The labels made from depth and boxes, and the tracker.
    pub track_ms: f64,
    /// Depth fusion of the frame at the tracked pose.
    pub integrate_ms: f64,
    /// The incremental wall projection, gathering the walls near the
    /// agent, and placing the objects.
    pub project_ms: f64,
}

/// What the last frame did, besides the map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameReport {
    /// Stage timings.
    pub times: StageTimes,
    /// The tracker's state after the frame.
    pub tracked: bool,
    /// The tracker had lost its map and this frame started a new one.
    pub restarted: bool,
    /// The frame's depth was fused.
    pub fused: bool,
    /// Boxes scoring at least `mask_score`.
    pub boxes: usize,
}

/// The reconstructed map (the paper's RSM): the detector finds objects in
/// the RGB-D frame; the tracker follows the camera with those boxes masked
/// out of its keypoints; the fusion integrates the box-masked depth at the
/// tracked pose and an incremental projection turns it into walls; each
/// box is placed in the world from its depth. No ground truth enters:
/// `update` reads only the RGB and depth buffers and the action taken
/// (a test strips everything else from the observations and gets the same
/// maps).
///
/// The map's frame is the tracker's own: the agent starts each episode at
/// the origin facing +x (nothing from the game anchors it). Render it
/// egocentric (`[input.render] egocentric = true`) so that the agent's
/// input means what the oracle's egocentric map means.
pub struct ReconstructedSource {
    cfg: PerceptionConfig,
    objects: bool,
    detector: Detector,
    /// The tracker, made at the first frame's size.
    tracker: Option<(Tracker, usize, usize)>,
    tracker_cfg: TrackerConfig,
    turns: TurnModel,
    pending: Option<String>,
    height: HeightFilter,
    fusion: Fusion,
    tiles: WallTiles,
    map: SemanticMap,
    labels: Vec<u8>,
    report: FrameReport,
}

impl ReconstructedSource {
    /// A source with the detector in `cfg.detector`; `objects: false` for
    /// the localisation-only map (walls and agent); `frame_skip` is the
    /// env's (the tracker's motion prior needs it); `seed` seeds the
    /// tracker's RANSAC.
    pub fn new(cfg: &PerceptionConfig, objects: bool, frame_skip: u32, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let mut detector = Detector::load(&cfg.detector, tch::Device::Cpu)
            .map_err(|source| Error::Detector { path: cfg.detector.clone(), source })?;
        let opts = DetectOptions { precision: cfg.precision, flip_test: cfg.flip_test, ..DetectOptions::default() };
        detector.configure(opts).map_err(|source| Error::Detector { path: cfg.detector.clone(), source })?;
        let fusion = Fusion::new(cfg.fusion.clone())?;
        let tiles = WallTiles::new(cfg.fusion.project.clone(), cfg.fusion.voxel.voxel_size)?;
        Ok(Self {
            cfg: cfg.clone(),
            objects,
            detector,
            tracker: None,
            tracker_cfg: tracker_config(cfg, seed),
            turns: TurnModel::new(frame_skip),
            pending: None,
            height: HeightFilter::default(),
            fusion,
            tiles,
            map: SemanticMap::default(),
            labels: Vec::new(),
            report: FrameReport::default(),
        })
    }

    /// The source a reconstructed `kind` names (`None` for the other kinds).
    pub fn of_kind(
        kind: &slamdoom_semmap::MapSourceKind,
        cfg: &PerceptionConfig,
        frame_skip: u32,
        seed: u64,
    ) -> Result<Option<Self>> {
        use slamdoom_semmap::MapSourceKind::{Reconstructed, ReconstructedLocalisation};
        Ok(match kind {
            Reconstructed => Some(Self::new(cfg, true, frame_skip, seed)?),
            ReconstructedLocalisation => Some(Self::new(cfg, false, frame_skip, seed)?),
            _ => None,
        })
    }

    /// The labels buffer the tracker was given for the last frame (see
    /// [`crate::labels`]).
    pub fn labels(&self) -> &[u8] {
        &self.labels
    }

    /// What the last `update` did.
    pub fn report(&self) -> &FrameReport {
        &self.report
    }

    /// The tracked pose in the map's frame.
    pub fn pose(&self) -> Pose {
        self.map.agent
    }

    /// The wall grid so far (the whole map, for scoring and pictures).
    pub fn wall_grid(&self) -> slamdoom_fusion::WallGrid {
        self.tiles.grid()
    }

    /// Milliseconds a full re-projection of the map so far takes (what
    /// the incremental one saves), and whether it equals the incremental
    /// grid.
    pub fn time_full_projection(&self) -> Result<(f64, bool)> {
        let t = Instant::now();
        let full = self.fusion.project()?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        Ok((ms, full == self.tiles.grid()))
    }

    /// Every wall segment so far.
    pub fn all_walls(&self) -> Vec<slamdoom_semmap::Segment> {
        let mut out = Vec::new();
        self.tiles.segments(&mut out);
        out
    }

    /// The last frame's detections at or above `mask_score`.
    pub fn detect(&mut self, obs: &Observation, depth: &[u8]) -> Result<Vec<Detection>> {
        self.detector
            .detect(&obs.rgb, Some(depth), obs.width, obs.height, self.cfg.top_k, self.cfg.mask_score)
            .map_err(|source| Error::Detector { path: self.cfg.detector.clone(), source })
    }

    /// Forgets the map: fusion, walls, held height, and the tracker's map
    /// (it restarts at the origin).
    fn clear_map(&mut self) {
        self.height.reset();
        self.fusion.clear();
        self.tiles.clear();
        if let Some((t, _, _)) = self.tracker.as_mut() {
            t.reset(Pose::default());
        }
    }

    /// A new map for frames of this size (a new tracker if the size changed).
    fn start_map(&mut self, width: usize, height: usize) {
        self.clear_map();
        if self.tracker.as_ref().is_none_or(|&(_, w, h)| (w, h) != (width, height)) {
            self.tracker = Some((Tracker::new(self.tracker_cfg, width, height, Pose::default()), width, height));
        }
    }

    /// One frame (see the type's docs); the fallible body of `update`.
    pub fn step(&mut self, obs: &Observation) -> Result<&SemanticMap> {
        let depth = obs.depth.as_deref().ok_or(Error::MissingBuffer("depth"))?;
        let (w, h) = (obs.width, obs.height);
        if depth.len() != w * h || obs.rgb.len() != 3 * w * h {
            return Err(Error::Config(format!(
                "a {w}x{h} frame with {} RGB and {} depth bytes",
                obs.rgb.len(),
                depth.len()
            )));
        }
        let mut report = FrameReport::default();
        let t0 = Instant::now();
        let dets = self.detect(obs, depth)?;
        let boxes: Vec<BBox> = dets.iter().map(|d| d.bbox).collect();
        report.boxes = boxes.len();
        let t1 = Instant::now();
        if self.tracker.as_ref().is_none_or(|&(_, tw, th)| (tw, th) != (w, h)) {
            self.start_map(w, h);
        }
        let fy = Intrinsics::vizdoom(w, h).fy;
        labels_from_depth(depth, w, h, fy, &boxes, &mut self.labels);
        // Held outside `self` while the frame borrows it (a restart below
        // clears the map through `&mut self`).
        let labels = std::mem::take(&mut self.labels);
        let frame = Frame { width: w, height: h, rgb: &obs.rgb, depth, labels: Some(&labels) };
        let hint = self.pending.take().map(|a| self.turns.hint(&a));
        let no_tracker = || Error::Config("no tracker".into());
        let mut out = self.tracker.as_mut().ok_or_else(no_tracker)?.0.track(&frame, hint)?;
        if out.state == TrackState::Unknown {
            // The tracker gave up on its map: start a new one here.
            report.restarted = true;
            self.clear_map();
            out = self.tracker.as_mut().ok_or_else(no_tracker)?.0.track(&frame, None)?;
        }
        self.labels = labels;
        report.tracked = out.state == TrackState::Ok;
        let pose = out.pose;
        let t2 = Instant::now();
        if report.tracked {
            let lt: Vec<[u16; 4]> = boxes.iter().map(to_ltwh).collect();
            let z = self.height.update(pose.z);
            let df = DepthFrame { depth, width: w, height: h, pose: Pose { z, ..pose } };
            // Whole boxes out of the fusion (only the sprite's pixels, as the
            // tracker gets them, leak object edges into the walls: wall
            // precision 0.755 against 0.800 on deathmatch seed 1).
            report.fused = !self.fusion.integrate(&df, Mask::Boxes(&lt))?.skipped;
        }
        let t3 = Instant::now();
        let dirty = self.fusion.take_dirty_columns();
        self.tiles.update(self.fusion.map(), &dirty)?;
        self.map.walls.clear();
        match self.cfg.walls_within {
            Some(r) => self.tiles.segments_near(pose.x, pose.y, r, &mut self.map.walls),
            None => self.tiles.segments(&mut self.map.walls),
        }
        self.map.extent = Extent::of_points(
            self.map
                .walls
                .iter()
                .flat_map(|s| [s.a, s.b])
                .chain([[pose.x - 1.0, pose.y - 1.0], [pose.x + 1.0, pose.y + 1.0]]),
        )
        .unwrap_or_default();
        self.map.agent = pose;
        self.map.objects.clear();
        if self.objects {
            let k = Intrinsics::vizdoom(w, h);
            for d in dets.iter().filter(|d| d.score >= self.cfg.object_score) {
                let Some(&class) = ObjectClass::ALL.get(d.class) else { continue };
                if let Some((x, y)) = place(&d.bbox, depth, &k, &DepthModel, &pose) {
                    self.map.objects.push(MapObject { class, x, y });
                }
            }
        }
        let t4 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        report.times = StageTimes {
            detect_ms: ms(t0, t1),
            track_ms: ms(t1, t2),
            integrate_ms: ms(t2, t3),
            project_ms: ms(t3, t4),
        };
        self.report = report;
        Ok(&self.map)
    }
}

/// The tracker's settings for a map in its own frame: the defaults, but
/// the Manhattan prior learns its axes from the first walls it sees
/// instead of assuming the level's are the world's x and y (deathmatch's
/// are; the map frame here is the tracker's own, and other levels' walls
/// need not be).
pub fn tracker_config(cfg: &PerceptionConfig, seed: u64) -> TrackerConfig {
    let mut t = TrackerConfig { seed, loop_thread: cfg.loop_thread, ..TrackerConfig::default() };
    if let Some(scan) = t.scan.as_mut() {
        scan.manhattan_frame_deg = None;
    }
    t
}

/// A box as the fusion's mask takes it: left, top, width, height.
fn to_ltwh(b: &BBox) -> [u16; 4] {
    let c = |v: f32| v.max(0.0).min(u16::MAX as f32);
    let (x0, y0) = (c(b.x0).floor(), c(b.y0).floor());
    [x0 as u16, y0 as u16, (c(b.x1).ceil() - x0) as u16, (c(b.y1).ceil() - y0) as u16]
}

impl MapSource for ReconstructedSource {
    fn reset(&mut self, _episode: &EpisodeInfo) -> slamdoom_semmap::Result<()> {
        // The level's sectors are not read: the map starts empty.
        self.turns.reset();
        self.pending = None;
        self.map = SemanticMap::default();
        self.clear_map();
        Ok(())
    }

    fn update(&mut self, obs: &Observation) -> slamdoom_semmap::Result<&SemanticMap> {
        match self.step(obs) {
            Ok(_) => Ok(&self.map),
            Err(e) => Err(slamdoom_semmap::Error::Source(e.to_string())),
        }
    }

    fn set_action(&mut self, action: &str) {
        self.pending = Some(action.to_owned());
    }

    fn map(&self) -> &SemanticMap {
        &self.map
    }
}
