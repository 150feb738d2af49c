//! The SLAM evaluation against the engine's ground truth: drive the
//! explore policy, track every frame, score the trajectory
//! ([`slamdoom_slam::metrics`] defines the figures).
//!
//! One long episode: god mode and an episode timeout past the run's end,
//! so the steps are consecutive. Should an episode end anyway, the next
//! one starts at an unknown pose ([`Tracker::kidnapped`]): its first frame
//! is relocalised against the keyframes of the earlier ones or, failing
//! that, anchored to ground truth (counted in `anchored_episodes`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_semmap::{Segment, walls_from_sectors};
use slamdoom_slam::TurnModel;
use slamdoom_slam::metrics::{percentile, score};
use slamdoom_slam::{Frame, TrackOutput, TrackState, Tracker, TrackerConfig};

pub use slamdoom_slam::metrics::{FrameRecord, Metrics};

use crate::{Error, Result};

/// What to evaluate.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalConfig {
    /// Scenario (default `deathmatch`).
    pub scenario: String,
    /// Steps after the first frame (default 2000).
    pub steps: usize,
    /// Episode seed (the policy gets the same seed).
    pub seed: u64,
    /// God mode (default on: one long episode).
    pub god_mode: bool,
    /// Hand the tracker the action's yaw prior (default on).
    pub use_hint: bool,
    /// Where to draw both trajectories over the level's walls.
    pub png: Option<PathBuf>,
    /// Tracker settings.
    pub tracker: TrackerConfig,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            scenario: "deathmatch".into(),
            steps: 2000,
            seed: 1,
            god_mode: true,
            use_hint: true,
            png: None,
            tracker: TrackerConfig::default(),
        }
    }
}

/// The evaluation's numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Scenario.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// Steps taken.
    pub steps: usize,
    /// Whether god mode was on.
    pub god_mode: bool,
    /// Whether the action's yaw prior was used.
    pub use_hint: bool,
    /// Episodes the steps spanned (each start after the first relocalised
    /// or, failing that, anchored to ground truth).
    pub episodes: usize,
    /// Trajectory errors against ground truth, flattened into the JSON
    /// (`path_length`, `ate_rmse`, `ate_max`, `final_error`, `z_rmse`,
    /// `yaw_rmse_deg`, `rpe_trans`, `rpe_rot_deg`).
    #[serde(flatten)]
    pub trajectory: Metrics,
    /// Fraction of frames tracked (state `Ok` after the frame).
    pub tracked_fraction: f64,
    /// Times the local map was rebuilt after losing track.
    pub reinitialisations: usize,
    /// Frames whose pose came from relocalisation (lost frames, episode
    /// starts).
    pub relocalisations: usize,
    /// Episodes after the first whose start could not be relocalised and
    /// was anchored to ground truth.
    pub anchored_episodes: usize,
    /// Loop closures: frames that matched a keyframe far back along the
    /// path within a plausible drift and added a loop edge.
    pub loop_closures: usize,
    /// Mean position correction of those loops, map units.
    pub loop_correction_mean: f64,
    /// Loops closed by the walls (`TrackerConfig::wall_loops`).
    pub wall_loops: usize,
    /// Mean position correction of those, map units.
    pub wall_loop_correction_mean: f64,
    /// Steps whose engine yaw change differed (by over 0.06°) from the
    /// action's ([`slamdoom_slam::hint::TurnModel`]): a check on the yaw prior,
    /// whether or not the tracker was given it.
    pub yaw_hint_misses: usize,
    /// Frames whose feature position was blended with Doom's physics
    /// (`TrackerConfig::physics_blend`).
    pub blended_frames: usize,
    /// Accepted scan alignments dropped as beyond the physics' reach
    /// (`TrackerConfig::scan_reach`).
    pub scan_out_of_reach: usize,
    /// Rebuilt local maps the scan moved (`TrackerConfig::check_rebuilt_map`).
    pub rebuilt_maps_moved: usize,
    /// Loop detections the walls refused (`LoopConfig::wall_check`, `LoopConfig::visit_ratio`).
    pub loops_refused_by_walls: usize,
    /// Wall-loop tries made (a keyframe every few frames with an earlier
    /// visit near it).
    pub wall_loop_tries: usize,
    /// Median and longest milliseconds of a try (on whichever thread it
    /// ran) and of applying it.
    pub wall_loop_ms_median: f64,
    /// See `wall_loop_ms_median`.
    pub wall_loop_ms_max: f64,
    /// Frames whose yaw a streak of Manhattan readings set right
    /// (`ScanConfig::manhattan_streak`).
    pub yaw_resets: usize,
    /// Whether loop closing was on.
    pub loop_closing: bool,
    /// Loop queries run (a keyframe every few frames).
    pub loop_queries: usize,
    /// Whether loop queries ran on a thread of their own
    /// (`TrackerConfig::loop_thread`; otherwise inside `track`).
    pub loop_thread: bool,
    /// Median ms of a loop query (database search, RANSAC, and the graph
    /// optimisation when it closed a loop), on whichever thread it ran.
    pub loop_ms_median: f64,
    /// Longest loop query or closure, ms.
    pub loop_ms_max: f64,
    /// Keyframes inserted.
    pub keyframes: usize,
    /// Median ms of one `track` call (extraction included), one thread.
    pub track_ms_median: f64,
    /// 95th percentile ms of one `track` call.
    pub track_ms_p95: f64,
    /// Longest `track` call, ms.
    pub track_ms_max: f64,
    /// Whether wall keypoints took the sub-byte depth of a line fitted
    /// along their row (`TrackerConfig::plane_depth`).
    pub plane_depth: bool,
    /// Whether floor and ceiling keypoints had a depth fitted along their
    /// column (`TrackerConfig::floor_depth`).
    pub floor_depth: bool,
    /// Median ms of ORB extraction inside the loop.
    pub extract_ms_median: f64,
    /// Median ms of ORB extraction re-run back to back on every 10th frame
    /// (3 passes), away from the engine's interleaving.
    pub extract_bench_ms_median: f64,
    /// Median keypoints per frame.
    pub features_median: f64,
    /// Median keypoints with a usable depth per frame.
    pub with_depth_median: f64,
    /// Median inliers per tracked frame.
    pub inliers_median: f64,
    /// Whether scan matching against the wall map was on.
    pub scan_matching: bool,
    /// Frames whose scan alignment was accepted.
    pub scan_accepted_fraction: f64,
    /// Median scan points per frame.
    pub scan_points_median: f64,
}

/// Runs the evaluation (starts the engine).
pub fn run(cfg: &EvalConfig) -> Result<EvalReport> {
    run_with(cfg, |_, _, _| {})
}

/// One line on a tracked frame, for `slam eval --trace`: the step, the
/// position and yaw error against the engine, both poses, the state, and
/// what each stage of the tracker did (features, depth, matches, inliers,
/// keyframe, scan, loops, the physics' checks) with the call's time.
pub fn trace_line(step: usize, r: &FrameRecord, o: &TrackOutput) -> String {
    let err = (r.estimate.x - r.truth.x).hypot(r.estimate.y - r.truth.y);
    let yaw = slamdoom_core::pose::wrap_angle(r.estimate.yaw - r.truth.yaw).to_degrees();
    let physics = o.physics_step.map(|d| format!("{:.1},{:.1}", d[0], d[1])).unwrap_or_default();
    format!(
        "{step} err {err:.1} yaw {yaw:.2} truth {:.1},{:.1},{:.3} est {:.1},{:.1} {:?} feats {} depth {} \
         matches {} inliers {} kf {} scan {}/{} {} loop {} {:.1} pending {:?} refused {:?} wall {:?} \
         alias {:?} collided {} blockers {} reach {} moved {:?} phys {physics} ms {:.1}",
        r.truth.x,
        r.truth.y,
        r.truth.yaw.to_degrees(),
        r.estimate.x,
        r.estimate.y,
        o.state,
        o.features,
        o.with_depth,
        o.matches,
        o.inliers,
        o.keyframe,
        o.scan_matches,
        o.scan_points,
        o.scan_accepted,
        o.loop_closed,
        o.loop_correction,
        o.loop_pending,
        o.loop_refused,
        o.wall_loop,
        o.alias,
        o.collided,
        o.blockers,
        o.out_of_reach,
        o.rebuilt_moved,
        o.total_ms
    )
}

/// [`run`], calling `on_frame(step, record, tracker output)` after every
/// frame (for logs and plots).
pub fn run_with(cfg: &EvalConfig, mut on_frame: impl FnMut(usize, &FrameRecord, &TrackOutput)) -> Result<EvalReport> {
    let env_cfg = EnvConfig {
        scenario: cfg.scenario.clone(),
        buffers: Buffers { depth: true, labels: true, objects: false, sectors: true },
        god_mode: cfg.god_mode,
        // Past the run's end (4 tics a step, default skip), so one episode.
        episode_timeout: cfg.god_mode.then_some((cfg.steps as u32 + 50) * 4 + 100),
        ..EnvConfig::default()
    };
    let mut env = Env::new(env_cfg)?;
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, cfg.seed).ok_or(Error::NoExploreActions)?;
    let mut turns = TurnModel::new(env.config().frame_skip);
    let mut obs = env.reset(cfg.seed)?;
    let walls: Vec<Segment> = obs.sectors.as_deref().map(walls_from_sectors).unwrap_or_default();
    let mut tracker = Tracker::new(cfg.tracker, obs.width, obs.height, obs.pose);
    let mut records = Vec::with_capacity(cfg.steps + 1);
    let (mut track_ms, mut extract_ms, mut feats, mut depths, mut inliers) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut reinit, mut keyframes, mut episode, mut scan_ok) = (0, 0, 0, 0usize);
    let (mut relocs, mut anchored, mut yaw_resets) = (0usize, 0usize, 0usize);
    let mut loop_corrections = Vec::new();
    let mut wall_corrections = Vec::new();
    let mut wall_ms = Vec::new();
    let mut yaw_hint_misses = 0usize;
    let mut blended_frames = 0usize;
    let (mut scan_out_of_reach, mut rebuilt_maps_moved, mut loops_refused_by_walls) = (0usize, 0usize, 0usize);
    let mut loop_ms = Vec::new();
    let mut scan_pts = Vec::new();
    let mut kept_gray: Vec<Vec<u8>> = Vec::new();
    let mut gray = Vec::new();
    for step in 0..=cfg.steps {
        let hint = if step == 0 {
            None
        } else {
            let a = policy.act(&obs);
            let h = turns.hint(&set.actions[a].name);
            let s = env.step(a)?;
            if s.done {
                episode += 1;
                obs = env.reset(cfg.seed + episode as u64)?;
                policy.reset();
                turns.reset();
                tracker.kidnapped();
                None
            } else {
                let turned = slamdoom_core::pose::wrap_angle(s.obs.pose.yaw - obs.pose.yaw);
                yaw_hint_misses += usize::from((turned - h.dyaw).abs() > 1e-3);
                obs = s.obs;
                cfg.use_hint.then_some(h)
            }
        };
        let frame = Frame::from_observation(&obs)?;
        let mut out = tracker.track(&frame, hint)?;
        if out.state == TrackState::Unknown {
            anchored += 1;
            tracker.anchor(obs.pose);
            out = tracker.track(&frame, None)?;
        }
        relocs += usize::from(out.relocalised);
        if out.loop_closed {
            loop_corrections.push(out.loop_correction);
        }
        wall_corrections.extend(out.wall_loop);
        wall_ms.extend(out.wall_loop_ms);
        blended_frames += usize::from(out.physics_blended);
        scan_out_of_reach += usize::from(out.out_of_reach);
        rebuilt_maps_moved += usize::from(out.rebuilt_moved.is_some());
        loops_refused_by_walls += usize::from(out.loop_refused.is_some());
        loop_ms.extend(out.loop_ms);
        track_ms.push(out.total_ms);
        extract_ms.push(out.extract_ms);
        feats.push(out.features as f64);
        depths.push(out.with_depth as f64);
        if out.state == TrackState::Ok {
            inliers.push(out.inliers as f64);
        }
        reinit += usize::from(out.reinitialised);
        yaw_resets += usize::from(out.yaw_reset);
        scan_ok += usize::from(out.scan_accepted);
        scan_pts.push(out.scan_points as f64);
        keyframes += usize::from(out.keyframe);
        if step % 10 == 0 {
            slamdoom_core::image::rgb_to_gray(&obs.rgb, &mut gray);
            kept_gray.push(gray.clone());
        }
        let rec = FrameRecord { episode, truth: obs.pose, estimate: out.pose, tracked: out.state == TrackState::Ok };
        on_frame(step, &rec, &out);
        records.push(rec);
    }
    // A loop query or wall-loop try the last frame started on its thread.
    let settled = tracker.settle_loop();
    if let Some(event) = settled.features {
        loop_corrections.extend(event.closed);
        loop_ms.push(event.ms);
    }
    if let Some(event) = settled.walls {
        wall_corrections.extend(event.closed);
        wall_ms.push(event.ms);
    }
    let (w, h) = (obs.width, obs.height);
    env.close();
    let frames: Vec<_> = kept_gray.into_iter().map(|g| (g, w, h)).collect();
    let bench = slamdoom_slam::orb_bench::time_extraction(&frames, cfg.tracker.orb);
    if let Some(path) = &cfg.png {
        draw_trajectories(&records, &walls, path)?;
    }
    let m = score(&records);
    Ok(EvalReport {
        scenario: cfg.scenario.clone(),
        seed: cfg.seed,
        steps: cfg.steps,
        god_mode: cfg.god_mode,
        use_hint: cfg.use_hint,
        episodes: episode + 1,
        trajectory: m,
        tracked_fraction: records.iter().filter(|r| r.tracked).count() as f64 / records.len().max(1) as f64,
        reinitialisations: reinit,
        relocalisations: relocs,
        anchored_episodes: anchored,
        loop_closures: loop_corrections.len(),
        loop_correction_mean: loop_corrections.iter().sum::<f64>() / loop_corrections.len().max(1) as f64,
        wall_loops: wall_corrections.len(),
        wall_loop_correction_mean: wall_corrections.iter().sum::<f64>() / wall_corrections.len().max(1) as f64,
        yaw_hint_misses,
        blended_frames,
        scan_out_of_reach,
        rebuilt_maps_moved,
        loops_refused_by_walls,
        wall_loop_tries: wall_ms.len(),
        wall_loop_ms_max: wall_ms.iter().copied().fold(0.0, f64::max),
        wall_loop_ms_median: percentile(&mut wall_ms, 0.5),
        yaw_resets,
        loop_closing: cfg.tracker.loops.is_some(),
        loop_queries: loop_ms.len(),
        loop_thread: cfg.tracker.loop_thread,
        loop_ms_max: loop_ms.iter().copied().fold(0.0, f64::max),
        loop_ms_median: percentile(&mut loop_ms, 0.5),
        keyframes,
        track_ms_median: percentile(&mut track_ms, 0.5),
        track_ms_p95: percentile(&mut track_ms, 0.95),
        track_ms_max: track_ms.iter().copied().fold(0.0, f64::max),
        plane_depth: cfg.tracker.plane_depth,
        floor_depth: cfg.tracker.floor_depth,
        extract_ms_median: percentile(&mut extract_ms, 0.5),
        extract_bench_ms_median: bench.map_or(0.0, |b| b.extract_ms_median),
        features_median: percentile(&mut feats, 0.5),
        with_depth_median: percentile(&mut depths, 0.5),
        inliers_median: percentile(&mut inliers, 0.5),
        scan_matching: cfg.tracker.scan.is_some(),
        scan_accepted_fraction: scan_ok as f64 / records.len().max(1) as f64,
        scan_points_median: percentile(&mut scan_pts, 0.5),
    })
}

/// Draws the walls (grey), the ground truth (green) and the estimate (red;
/// orange where the frame was not tracked) into a PNG.
pub fn draw_trajectories(records: &[FrameRecord], walls: &[Segment], path: &Path) -> Result<()> {
    let mut xs: Vec<f64> = records.iter().flat_map(|r| [r.truth.x, r.estimate.x]).collect();
    let mut ys: Vec<f64> = records.iter().flat_map(|r| [r.truth.y, r.estimate.y]).collect();
    for s in walls {
        xs.extend([s.a[0], s.b[0]]);
        ys.extend([s.a[1], s.b[1]]);
    }
    let (x0, x1) = xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, &v| (a.0.min(v), a.1.max(v)));
    let (y0, y1) = ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, &v| (a.0.min(v), a.1.max(v)));
    let span = (x1 - x0).max(y1 - y0).max(1.0);
    let size = 800u32;
    let margin = 20.0;
    let s = (size as f64 - 2.0 * margin) / span;
    let (wpx, hpx) = (((x1 - x0) * s + 2.0 * margin) as u32 + 1, ((y1 - y0) * s + 2.0 * margin) as u32 + 1);
    let mut img = image::RgbImage::from_pixel(wpx, hpx, image::Rgb([255, 255, 255]));
    let to_px = |x: f64, y: f64| ((x - x0) * s + margin, (y1 - y) * s + margin);
    for w in walls {
        let (a, b) = (to_px(w.a[0], w.a[1]), to_px(w.b[0], w.b[1]));
        line(&mut img, a, b, [120, 120, 120], 2);
    }
    for p in records.windows(2).filter(|p| p[0].episode == p[1].episode) {
        let (a, b) = (to_px(p[0].truth.x, p[0].truth.y), to_px(p[1].truth.x, p[1].truth.y));
        line(&mut img, a, b, [0, 170, 0], 2);
    }
    for p in records.windows(2).filter(|p| p[0].episode == p[1].episode) {
        let (a, b) = (to_px(p[0].estimate.x, p[0].estimate.y), to_px(p[1].estimate.x, p[1].estimate.y));
        line(&mut img, a, b, if p[1].tracked { [220, 0, 0] } else { [255, 150, 0] }, 1);
    }
    if let Some(r) = records.first() {
        let (cx, cy) = to_px(r.truth.x, r.truth.y);
        for dy in -4..=4 {
            for dx in -4..=4 {
                put(&mut img, cx + dx as f64, cy + dy as f64, [0, 0, 255]);
            }
        }
    }
    img.save(path).map_err(|source| Error::Image { path: path.to_path_buf(), source })
}

fn put(img: &mut image::RgbImage, x: f64, y: f64, c: [u8; 3]) {
    if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, image::Rgb(c));
    }
}

fn line(img: &mut image::RgbImage, a: (f64, f64), b: (f64, f64), c: [u8; 3], width: i32) {
    let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        for d in 0..width {
            put(img, x + d as f64, y, c);
            put(img, x, y + d as f64, c);
        }
    }
}
