//! Training the second stage ([`crate::roi`]) on a trained detector's own
//! candidates, the detector frozen.
//!
//! Each iteration draws a batch of training frames at the detection size
//! (whole frames, mirrored with probability 1/2, drawn by repeat factor as
//! the detector's training draws them), runs the frozen detector as
//! detection does (batch norms folded, scores rescored by the box quality)
//! and takes, per frame, the best [`TOP_CELLS`] cells' boxes (the
//! candidates Soft-NMS would rank) plus every non-difficult object's box
//! with its edges jittered by up to [`JITTER`] of its size (so that
//! well-placed boxes are seen from the first iteration). The head learns
//! on those ([`crate::roi::loss`]: each box's IoU with its object) with
//! AdamW on its own variables, the learning rate warmed up over 100
//! iterations and then cosine-decayed.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::Serialize;
use slamdoom_core::rng::Rng;
use tch::{Device, Tensor};

use crate::adamw::AdamW;
use crate::boxes::{BBox, GtBox};
use crate::dataset::{Dataset, Split};
use crate::detector::{DEFAULT_DECODING, Detector};
use crate::error::{Error, Result};
use crate::model::STRIDE;
use crate::roi::{self, RoiBox};
use crate::target::candidates;
use crate::train::{InMemory, TrainConfig, draw, level_geometry, lr_at, repeat_factors};

/// Candidate cells per training frame (128 made map50 0.9027 against
/// 0.9046, `results/detect-roi.json`).
pub const TOP_CELLS: usize = 64;
/// Largest jitter of an object's edges, relative to its width or height.
pub const JITTER: f32 = 0.15;
/// Lowest candidate score taken (the evaluation's floor).
const MIN_SCORE: f32 = 0.01;

/// Progress of the second stage, reported every 50 iterations.
#[derive(Clone, Debug, Serialize)]
pub struct RoiProgress {
    /// Iterations done.
    pub iter: u64,
    /// Iterations planned.
    pub of: u64,
    /// Mean cross-entropy to the stage's target over the window.
    pub loss: f64,
    /// Boxes per frame in the window.
    pub boxes_per_image: f64,
    /// Frames per second over the window.
    pub images_per_s: f64,
    /// Learning rate now.
    pub lr: f64,
}

/// Trains `det`'s second stage (adding one if it has none) for
/// `cfg.roi_iterations` iterations in all on `ds`'s training frames,
/// checkpointing `det` into `dir` every `cfg.checkpoint_every` and at the
/// end. Stops early, checkpointing, when `stop` is raised; a second call
/// continues where the first stopped.
pub fn train_roi(
    ds: &Dataset,
    cfg: &TrainConfig,
    dir: &Path,
    det: &mut Detector,
    dev: Device,
    stop: &AtomicBool,
    report: impl FnMut(&RoiProgress),
) -> Result<()> {
    train_roi_on(ds, None, cfg, dir, det, dev, stop, report)
}

/// [`train_roi`] on `frames`, `ds`'s training frames as the detector's
/// training loaded them ([`crate::train::training_frames`]), when they
/// hold the detection size (the default scales do): decoding the frames
/// again took ~16 s of the default training's 30 minutes. Without them, or
/// without that size, the frames load at the detection size.
#[allow(clippy::too_many_arguments)]
pub fn train_roi_on(
    ds: &Dataset,
    frames: Option<&InMemory>,
    cfg: &TrainConfig,
    dir: &Path,
    det: &mut Detector,
    dev: Device,
    stop: &AtomicBool,
    mut report: impl FnMut(&RoiProgress),
) -> Result<()> {
    if det.roi().is_none() {
        det.add_roi_head()?;
    }
    det.meta.check_frames(ds)?;
    // The size the frames would load at here.
    let geometry = level_geometry((ds.meta.width, ds.meta.height), det.meta.input, det.meta.factor);
    let (w, h, _) = geometry;
    let planes = 3 + usize::from(det.meta.depth);
    let loaded;
    let (data, level) = match frames.and_then(|f| f.level(geometry, planes).map(|l| (f, l))) {
        Some(got) => got,
        None => {
            loaded =
                InMemory::load(ds, Some(Split::Train), det.meta.factor, &[det.meta.input], det.meta.depth, |_, _| {})?;
            (&loaded, &loaded.levels[0])
        }
    };
    if data.is_empty() {
        return Err(Error::Dataset(format!("{} has no training frames", ds.dir.display())));
    }
    det.net.fuse();
    let power = det.quality_power().unwrap_or(0.0);
    let Some(r) = det.roi() else { return Err(Error::Config("no second stage".into())) };
    let mut opt = AdamW::new(&r.vs, cfg.roi_lr, cfg.weight_decay)?;
    let sched = TrainConfig { iterations: cfg.roi_iterations, lr: cfg.roi_lr, warmup: 100, ..cfg.clone() };
    let mut rng = Rng::new(cfg.seed ^ 0x0051_0e57 ^ det.meta.roi_iterations.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let bs = level.box_scale;
    let img = planes * w * h;
    let b = cfg.batch.max(1);
    let stride = STRIDE as f32;
    let classes = det.meta.classes.len();
    let cum = repeat_factors(&data.boxes, classes, cfg.repeat_threshold);
    let mut batch = vec![0u8; b * img];
    let mut gts: Vec<Vec<GtBox>> = vec![Vec::new(); b];
    let frame_w = ds.meta.width as f32 * bs;
    let mut window = (0f64, 0u32, 0usize, Instant::now());
    let (t_start, seconds_before) = (Instant::now(), det.meta.train_seconds);
    if det.meta.roi_iterations < cfg.roi_iterations {
        // A decoding tuned on the stage's scores as they were.
        det.meta.decoding = None;
        det.meta.relations = None;
    }
    while det.meta.roi_iterations < cfg.roi_iterations {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        for j in 0..b {
            let k = draw(&mut rng, data.len(), cum.as_deref());
            let src = &level.images[k * img..(k + 1) * img];
            let dst = &mut batch[j * img..(j + 1) * img];
            let flip = rng.unit() < 0.5;
            if flip {
                for (drow, srow) in dst.chunks_exact_mut(w).zip(src.chunks_exact(w)) {
                    drow.iter_mut().zip(srow.iter().rev()).for_each(|(d, s)| *d = *s);
                }
            } else {
                dst.copy_from_slice(src);
            }
            // Ground truth in output cells.
            gts[j] = data.boxes[k]
                .iter()
                .map(|g| {
                    let bb = g.bbox.scaled(bs);
                    let bb = if flip { bb.flipped(frame_w) } else { bb };
                    GtBox { bbox: bb.scaled(1.0 / stride), ..g.clone() }
                })
                .collect();
        }
        let x = Tensor::from_slice(&batch).view([b as i64, planes as i64, h as i64, w as i64]).to_device(dev);
        let out = tch::no_grad(|| det.net.forward(&x, false)).rescored(power);
        let Some(features) = out.features.as_ref() else {
            return Err(Error::Config("the network gives no features for a second stage".into()));
        };
        let mut boxes = Vec::new();
        for (j, g) in gts.iter().enumerate() {
            // Any box-NMS decoding takes the same best cells (its σ is unused here).
            let cands = candidates(&out, j as i64, TOP_CELLS / 4, MIN_SCORE, 1.0, DEFAULT_DECODING);
            boxes.extend(cands.into_iter().map(|d| RoiBox { image: j, class: d.class, bbox: d.bbox }));
            for o in g.iter().filter(|o| !o.difficult) {
                let (ow, oh) = (o.bbox.width(), o.bbox.height());
                let mut jit = |side: f32| (2.0 * rng.unit() as f32 - 1.0) * JITTER * side;
                let bbox = BBox {
                    x0: o.bbox.x0 + jit(ow),
                    y0: o.bbox.y0 + jit(oh),
                    x1: o.bbox.x1 + jit(ow),
                    y1: o.bbox.y1 + jit(oh),
                };
                if bbox.x1 > bbox.x0 && bbox.y1 > bbox.y0 {
                    boxes.push(RoiBox { image: j, class: o.class, bbox });
                }
            }
        }
        let lr = lr_at(&sched, det.meta.roi_iterations);
        opt.set_lr(lr);
        let bce = if boxes.is_empty() {
            0.0
        } else {
            let Some(r) = det.roi() else { return Err(Error::Config("no second stage".into())) };
            let ro = r.head.forward(features, &boxes);
            let (total, bce) = roi::loss(&ro, &boxes, &gts);
            if !bce.is_finite() {
                return Err(Error::NonFinite { iter: det.meta.roi_iterations, loss: bce });
            }
            opt.backward_step(&total)?;
            bce
        };
        det.meta.roi_iterations += 1;
        window.0 += bce;
        window.1 += 1;
        window.2 += boxes.len();
        let it = det.meta.roi_iterations;
        if it.is_multiple_of(50) || it == cfg.roi_iterations {
            let n = window.1 as f64;
            report(&RoiProgress {
                iter: it,
                of: cfg.roi_iterations,
                loss: window.0 / n,
                boxes_per_image: window.2 as f64 / (n * b as f64),
                images_per_s: n * b as f64 / window.3.elapsed().as_secs_f64(),
                lr,
            });
            window = (0.0, 0, 0, Instant::now());
        }
        if it.is_multiple_of(cfg.checkpoint_every.max(1)) {
            det.meta.train_seconds = seconds_before + t_start.elapsed().as_secs_f64();
            det.save(dir)?;
        }
    }
    det.meta.train_seconds = seconds_before + t_start.elapsed().as_secs_f64();
    det.save(dir)
}
