//! `slamdoom perception ...` and `slamdoom bench perception`: the
//! reconstructed map scored against ground truth, and its speed.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use serde::Serialize;
use slamdoom_core::{Observation, Pose};
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_perception::score::anchor;
use slamdoom_perception::{EpisodeScorer, EpisodeScores, PerceptionConfig, ReconstructedSource};
use slamdoom_semmap::{EpisodeInfo, MapObject, MapSource, RenderConfig, Renderer, SemanticMap, level_extent};

/// What to run.
#[derive(Subcommand, Debug)]
pub enum PerceptionCmd {
    /// Drive the explore policy (god mode, one long episode, as `slam eval`
    /// does), build the reconstructed map from the camera alone and score
    /// it against the oracle's: trajectory, walls, objects, stage timings;
    /// one JSON object per seed.
    Eval {
        /// Scenario name (any .cfg the vizdoom wheel ships) or path to a .cfg.
        #[arg(long, default_value = "deathmatch")]
        scenario: String,
        /// Steps to play.
        #[arg(long, default_value_t = 1000)]
        steps: usize,
        /// Episode seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Several seeds (e.g. `1-3`), one run each, and their means.
        #[arg(long)]
        seeds: Option<String>,
        /// The source's settings: a TOML file of `[input.perception]`'s
        /// fields (detector, thresholds, fusion; unknown keys refused).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Detector checkpoint directory (default: the config's, else
        /// models/detector).
        #[arg(long)]
        detector: Option<PathBuf>,
        /// Boxes scoring at least this become objects on the map (default:
        /// the source's, 0.5).
        #[arg(long)]
        object_score: Option<f32>,
        /// Print each run's report as one JSON line (and, for several seeds,
        /// a last line of means); otherwise a short summary per run.
        #[arg(long)]
        json: bool,
        /// Write the oracle map and the reconstructed one side by side.
        #[arg(long)]
        png: Option<PathBuf>,
    },
}

/// One evaluation run's scores.
#[derive(Clone, Debug, Serialize)]
pub struct PerceptionReport {
    /// Scenario.
    pub scenario: String,
    /// Episode seed.
    pub seed: u64,
    /// Steps played.
    pub steps: usize,
    /// Trajectory, walls and objects against the ground truth.
    #[serde(flatten)]
    pub scores: EpisodeScores,
    /// Median ms of the detector.
    pub detect_ms: f64,
    /// Median ms of the labels and the tracker.
    pub track_ms: f64,
    /// Median ms of the fusion.
    pub integrate_ms: f64,
    /// Median ms of the incremental projection and the objects.
    pub project_ms: f64,
    /// Median ms of rendering the agent's 84x84 egocentric map.
    pub render_ms: f64,
    /// Median ms of the whole source per frame (render included).
    pub total_ms: f64,
    /// Ms of one full re-projection of the final map (what the incremental
    /// projection replaces per frame).
    pub full_project_ms: f64,
    /// The incremental wall grid equals the full projection at the end.
    pub incremental_equals_full: bool,
}

/// One run in a line, for a reader: the scores and the per-stage ms.
fn summary_line(r: &PerceptionReport) -> String {
    let s = &r.scores;
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |v| format!("{v:.p$}"));
    format!(
        "seed {}: ate_rmse {:.1}  wall_iou {:.3} (P {:.3} R {:.3})  chamfer {:.1}  objects P {} R {} err {}  \
         ms: detect {:.1} track {:.1} integrate {:.1} project {:.1} render {:.2} total {:.1}",
        r.seed,
        s.ate_rmse,
        s.wall_iou,
        s.wall_precision,
        s.wall_recall,
        s.chamfer,
        opt(s.object_precision, 3),
        opt(s.object_recall, 3),
        opt(s.object_error, 1),
        r.detect_ms,
        r.track_ms,
        r.integrate_ms,
        r.project_ms,
        r.render_ms,
        r.total_ms
    )
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The environment the evaluation plays: god mode, one long episode, and
/// every buffer (the ground truth is for the scores; the source reads only
/// RGB and depth).
fn eval_env(scenario: &str, steps: usize) -> EnvConfig {
    EnvConfig {
        scenario: scenario.into(),
        buffers: Buffers { depth: true, labels: true, objects: false, sectors: true },
        god_mode: true,
        episode_timeout: Some((steps as u32 + 50) * 4 + 100),
        ..EnvConfig::default()
    }
}

/// Runs one evaluation.
pub fn evaluate(
    scenario: &str,
    steps: usize,
    seed: u64,
    cfg: &PerceptionConfig,
    png: Option<&Path>,
) -> Result<PerceptionReport> {
    let mut env = Env::new(eval_env(scenario, steps)).context("starting the engine")?;
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, seed).context("the explore policy needs the paper's action set")?;
    let mut src = ReconstructedSource::new(cfg, true, env.config().frame_skip, seed)?;
    let mut render = Renderer::new(RenderConfig { egocentric: true, ..RenderConfig::agent() })?;
    let mut plane = vec![0u8; 84 * 84];
    let mut obs = env.reset(seed)?;
    let mut scorer = EpisodeScorer::new(&obs).context("the engine sent no sectors")?;
    let sectors = obs.sectors.clone().context("the engine sent no sectors")?;
    src.reset(&EpisodeInfo::new(sectors.clone()))?;
    let (mut det, mut trk, mut int, mut prj, mut ren, mut tot) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let start = obs.pose;
    let pb = indicatif::ProgressBar::new(steps as u64 + 1);
    pb.set_style(
        indicatif::ProgressStyle::with_template("perception eval {elapsed_precise} [{bar:30}] {pos}/{len} frames")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    for step in 0..=steps {
        if step > 0 {
            let a = policy.act(&obs);
            src.set_action(&set.actions[a].name);
            let s = env.step(a)?;
            if s.done {
                bail!("the episode ended at step {step} (god mode should keep it going)");
            }
            obs = s.obs;
        }
        let t0 = Instant::now();
        src.step(&obs)?;
        let t1 = Instant::now();
        render.render_gray_into(src.map(), &mut plane);
        let t2 = Instant::now();
        scorer.observe(&src, &obs);
        let rep = src.report().clone();
        if std::env::var_os("SLAMDOOM_PERCEPTION_DEBUG").is_some() {
            debug_frame(step, &src, &obs, &start);
        }
        det.push(rep.times.detect_ms);
        trk.push(rep.times.track_ms);
        int.push(rep.times.integrate_ms);
        prj.push(rep.times.project_ms);
        ren.push((t2 - t1).as_secs_f64() * 1e3);
        tot.push((t2 - t0).as_secs_f64() * 1e3);
        pb.inc(1);
    }
    pb.finish_and_clear();
    env.close();
    let (full_project_ms, incremental_equals_full) = src.time_full_projection()?;
    if let Some(p) = png {
        write_side_by_side(&src, &scorer, &sectors, &obs.pose, p)?;
    }
    Ok(PerceptionReport {
        scenario: scenario.into(),
        seed,
        steps,
        scores: scorer.finish(&src),
        detect_ms: median(&mut det),
        track_ms: median(&mut trk),
        integrate_ms: median(&mut int),
        project_ms: median(&mut prj),
        render_ms: median(&mut ren),
        total_ms: median(&mut tot),
        full_project_ms,
        incremental_equals_full,
    })
}

/// `SLAMDOOM_PERCEPTION_DEBUG`: the held height against the truth, and
/// the labels made from depth against the engine's buffer.
fn debug_frame(step: usize, src: &ReconstructedSource, obs: &Observation, start: &Pose) {
    let rep = src.report();
    eprintln!(
        "{step} z {:.2} truth z {:.2} fused {} tracked {}",
        src.pose().z,
        obs.pose.z - start.z,
        rep.fused,
        rep.tracked
    );
    if let Some(buf) = obs.labels_buffer.as_deref() {
        let mut c = [[0usize; 2]; 2];
        for (&t, &m) in buf.iter().zip(src.labels()) {
            if t <= 1 && m <= 1 {
                c[t as usize][m as usize] += 1;
            }
        }
        eprintln!("  wall->wall {} wall->flat {} flat->wall {} flat->flat {}", c[0][0], c[0][1], c[1][0], c[1][1]);
    }
}

/// The oracle map (left) and the reconstructed one moved into the world by
/// its first pose (right), the whole level north up in both, 512 px each.
fn write_side_by_side(
    src: &ReconstructedSource,
    scorer: &EpisodeScorer,
    sectors: &slamdoom_core::Sectors,
    truth: &Pose,
    out: &Path,
) -> Result<()> {
    let extent = level_extent(sectors).unwrap_or_default();
    let anchor_pose = &scorer.anchor();
    let oracle = scorer.oracle_walls();
    let moved: Vec<slamdoom_semmap::Segment> = src
        .all_walls()
        .iter()
        .map(|s| {
            let a = anchor(anchor_pose, &Pose { x: s.a[0], y: s.a[1], z: 0.0, yaw: 0.0 });
            let b = anchor(anchor_pose, &Pose { x: s.b[0], y: s.b[1], z: 0.0, yaw: 0.0 });
            slamdoom_semmap::Segment::new([a.x, a.y], [b.x, b.y])
        })
        .collect();
    let objects = |m: &SemanticMap| -> Vec<MapObject> { m.objects.iter().map(|o| scorer.to_world(o)).collect() };
    let left = SemanticMap { extent, walls: oracle.to_vec(), agent: *truth, objects: Vec::new() };
    let right =
        SemanticMap { extent, walls: moved, agent: anchor(anchor_pose, &src.pose()), objects: objects(src.map()) };
    let mut r = Renderer::new(RenderConfig { size: 512, arrow_px: 30.0, blob_px: 9, ..RenderConfig::people() })?;
    let (a, b) = (r.render_rgb(&left), r.render_rgb(&right));
    let (w, h) = (a.width * 2 + 8, a.height);
    let mut img = image::RgbImage::from_pixel(w as u32, h as u32, image::Rgb([255, 255, 255]));
    for (img_x, pic) in [(0usize, &a), (a.width + 8, &b)] {
        for y in 0..pic.height {
            for x in 0..pic.width {
                let i = 3 * (y * pic.width + x);
                img.put_pixel(
                    (img_x + x) as u32,
                    y as u32,
                    image::Rgb([pic.data[i], pic.data[i + 1], pic.data[i + 2]]),
                );
            }
        }
    }
    img.save(out).with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

/// Runs a `slamdoom perception` command.
pub fn run(cmd: PerceptionCmd) -> Result<()> {
    match cmd {
        PerceptionCmd::Eval { scenario, steps, seed, seeds, config, detector, object_score, json, png } => {
            let mut cfg = match &config {
                Some(p) => crate::config::read_toml::<PerceptionConfig>(p, "perception config")?,
                None => PerceptionConfig::default(),
            };
            if let Some(d) = detector {
                cfg.detector = d;
            }
            if let Some(s) = object_score {
                cfg.object_score = s;
            }
            let list = match seeds {
                Some(s) => crate::slam_cmd::parse_seeds(&s)?,
                None => vec![seed],
            };
            let mut reports = Vec::new();
            for &s in &list {
                let png = png.as_ref().map(|p| if list.len() > 1 { with_seed(p, s) } else { p.clone() });
                let r = evaluate(&scenario, steps, s, &cfg, png.as_deref())?;
                if json {
                    println!("{}", serde_json::to_string(&r)?);
                } else {
                    println!("{}", summary_line(&r));
                }
                reports.push(r);
            }
            if reports.len() > 1 {
                let mean = |f: fn(&PerceptionReport) -> f64| reports.iter().map(f).sum::<f64>() / reports.len() as f64;
                let j = serde_json::json!({
                    "scenario": scenario,
                    "seeds": list,
                    "steps": steps,
                    "mean": {
                        "ate_rmse": mean(|r| r.scores.ate_rmse),
                        "wall_iou": mean(|r| r.scores.wall_iou),
                        "wall_precision": mean(|r| r.scores.wall_precision),
                        "wall_recall": mean(|r| r.scores.wall_recall),
                        "chamfer": mean(|r| r.scores.chamfer),
                        "object_precision": mean(|r| r.scores.object_precision.unwrap_or(f64::NAN)),
                        "object_recall": mean(|r| r.scores.object_recall.unwrap_or(f64::NAN)),
                        "object_error": mean(|r| r.scores.object_error.unwrap_or(f64::NAN)),
                        "total_ms": mean(|r| r.total_ms),
                    }
                });
                if json {
                    println!("{}", serde_json::to_string(&j)?);
                } else {
                    let m = &j["mean"];
                    let f = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
                    println!(
                        "mean of {} seeds: ate_rmse {:.1}  wall_iou {:.3} (P {:.3} R {:.3})  chamfer {:.1}  objects P {:.3} R {:.3} err {:.1}  total {:.1} ms",
                        list.len(),
                        f("ate_rmse"),
                        f("wall_iou"),
                        f("wall_precision"),
                        f("wall_recall"),
                        f("chamfer"),
                        f("object_precision"),
                        f("object_recall"),
                        f("object_error"),
                        f("total_ms")
                    );
                }
            }
            Ok(())
        }
    }
}

fn with_seed(p: &Path, seed: u64) -> PathBuf {
    let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("perception");
    p.with_file_name(format!("{stem}-seed{seed}.png"))
}

/// `slamdoom bench perception`: the whole source for `games` games at once,
/// each on its own thread beside its engine (as training runs them).
pub fn bench(steps: usize, games: usize, detector: &Path, scenario: &str) -> Result<serde_json::Value> {
    let cfg = PerceptionConfig { detector: detector.to_path_buf(), ..PerceptionConfig::default() };
    tch::set_num_threads(1);
    let t0 = Instant::now();
    let results: Vec<Result<Vec<[f64; 5]>>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..games)
            .map(|g| {
                let cfg = &cfg;
                s.spawn(move || -> Result<Vec<[f64; 5]>> {
                    let seed = 1 + g as u64;
                    let mut env = Env::new(EnvConfig {
                        buffers: Buffers { depth: true, labels: false, objects: false, sectors: true },
                        ..eval_env(scenario, steps)
                    })?;
                    let set = env.action_set().clone();
                    let mut policy = ExplorePolicy::new(&set, seed).context("explore policy")?;
                    let mut src = ReconstructedSource::new(cfg, true, env.config().frame_skip, seed)?;
                    let mut render = Renderer::new(RenderConfig { egocentric: true, ..RenderConfig::agent() })?;
                    let mut plane = vec![0u8; 84 * 84];
                    let mut obs = env.reset(seed)?;
                    let mut times = Vec::with_capacity(steps);
                    for step in 0..steps {
                        if step > 0 {
                            let a = policy.act(&obs);
                            src.set_action(&set.actions[a].name);
                            obs = env.step(a)?.obs;
                        }
                        src.step(&obs)?;
                        let t = Instant::now();
                        render.render_gray_into(src.map(), &mut plane);
                        let r = src.report().times;
                        times.push([
                            r.detect_ms,
                            r.track_ms,
                            r.integrate_ms,
                            r.project_ms,
                            t.elapsed().as_secs_f64() * 1e3,
                        ]);
                    }
                    env.close();
                    Ok(times)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a game thread panicked"))))
            .collect()
    });
    let wall = t0.elapsed().as_secs_f64();
    let mut all = Vec::new();
    for r in results {
        all.extend(r?);
    }
    let col = |k: usize| {
        let mut v: Vec<f64> = all.iter().map(|t| t[k]).collect();
        crate::bench::round3(median(&mut v))
    };
    let j = serde_json::json!({
        "scenario": scenario,
        "games": games,
        "steps_per_game": steps,
        "torch_threads": 1,
        "images": all.len(),
        "wall_s": crate::bench::round3(wall),
        "images_per_s": crate::bench::round3(all.len() as f64 / wall),
        "note": "engine stepping included in wall time; per-stage figures are medians per frame",
        "detect_ms": col(0),
        "track_ms": col(1),
        "integrate_ms": col(2),
        "project_ms": col(3),
        "render_ms": col(4),
    });
    Ok(j)
}
