//! Training: the whole training split held in memory at the network's
//! input size, random batches with flips and brightness jitter, AdamW with
//! a linear warm-up and a cosine decay, checkpoints every N iterations and
//! on request (Ctrl-C), resumable; the losses go to `DIR/train.csv`, with
//! where each iteration's time went (batch, forward, losses, backward).

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use slamdoom_core::Precision;
use slamdoom_core::rng::Rng;
use tch::{Device, Kind, Tensor, nn};

use crate::adamw::AdamW;
use crate::boxes::{BBox, GtBox};
use crate::dataset::{AreaResize, Dataset, Record, Split, downsample_chw, space_to_depth};
use crate::detector::{Detector, DetectorMeta, check_stride};
use crate::error::{Error, Result};
use crate::model::STRIDE;
use crate::roi::RoiTarget;
use crate::target::{LossWeights, Targets, loss, mask_to_grid};

/// Training settings.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Frame pixels per input grid cell (2: 320x240 frames -> a 160x120 grid).
    pub factor: usize,
    /// Feed whole frames, folded into channels (see `CenterNet::new`),
    /// instead of averaging them down.
    pub space_to_depth: bool,
    /// A stride-1 stem on the folded full-resolution input (needs
    /// `space_to_depth`).
    pub stem: bool,
    /// The network's input size (the detection size) when frames are
    /// area-resampled to it by a fractional factor; `None`: frame size /
    /// `factor`. Default 224x168.
    pub input: Option<[usize; 2]>,
    /// Train on random crops of this size from each input-size image
    /// (boxes cut by the crop edge to less than half their area are
    /// ignored); `None`: whole images. Detection runs on whole images, so a
    /// larger `input` with a crop of the old size keeps the training cost
    /// and raises only the inference cost.
    pub crop: Option<[usize; 2]>,
    /// Progressive resizing: the first `early_fraction` of the iterations
    /// train on random crops of this smaller size instead of `crop`
    /// (`None`, the default: `crop` throughout). Measured with the
    /// defaults otherwise (seed 1): a 128x96 network step costs 0.669 of a
    /// 160x120 one in the same `bench detector` call (a whole iteration
    /// ~0.8), so the first half on them takes ~10% out of the first
    /// stage, but map50 fell from 0.9284 to 0.9245 held out (0.9243 →
    /// 0.9203 on the tuning episodes, every class lower;
    /// `results/detect-early-crop-zen5.json`), more than the saved time
    /// buys back in iterations: off.
    pub early_crop: Option<[usize; 2]>,
    /// Share of the iterations, from the first, that train on
    /// `early_crop` (0.5 by default; unused without it).
    pub early_fraction: f64,
    /// Scale augmentation: sizes the training images are resampled to, one
    /// drawn per image, each cropped to `crop` (empty: the input size
    /// only). Default 160x120, 192x144, 224x168 and 256x192 with 160x120
    /// crops, detection at 224x168: the largest scale above the detection
    /// size made map50 0.870 against 0.862 without it
    /// (`results/detect-eval-s256.json`).
    pub scales: Vec<[usize; 2]>,
    /// A dilated context block at stride 16 in a new network (default on).
    pub context: bool,
    /// Output stride of a new network: 4 (the default) or 2.
    pub stride: usize,
    /// Channel width multiplier of a new network (default 1.5).
    pub width: f64,
    /// A new network regresses ln(size) (default false).
    pub log_size: bool,
    /// Images per batch.
    pub batch: usize,
    /// Iterations (batches) in the schedule. Default 26,000: the default
    /// network does not fit its own training frames (map50 0.921 on a
    /// quarter of them against 0.918 held out at 17,500 iterations), and
    /// longer schedules lift both: held out 0.918 / 0.925 / 0.928 at
    /// 17,500 / 23,000 / 26,000, on 20 further episodes 0.911 / 0.920 /
    /// 0.926 (with a 3,000-iteration second stage,
    /// `results/detect-iterations-zen5.json`). 26,000 with a 5,000-iteration
    /// second stage trained in 28.7-31 min, loading included, on a CPU
    /// with native bf16 (AMD Zen 5; the same work, the host's speed
    /// differing by up to 7%), the most the 30-minute target leaves there
    /// (`results/detect-roi-length-zen5.json`,
    /// `results/detect-adamw-roi-bf16-zen5.json`); the default 6,000-iteration
    /// stage adds ~41 s; f32 on an AVX2-only CPU takes over 1.5 h.
    pub iterations: u64,
    /// Peak learning rate.
    pub lr: f64,
    /// Warm-up iterations (linear from 0).
    pub warmup: u64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Mirror images left-right with probability 1/2.
    pub flip: bool,
    /// Brightness factor drawn from [1 - j, 1 + j] per image.
    pub jitter: f32,
    /// Weight of the auxiliary segmentation loss on the labels-buffer
    /// masks (0, the default: off, masks not loaded). Measured at 1.0 with
    /// the default schedule: map50 0.428 against 0.429 without.
    pub seg_weight: f64,
    /// Weight of a GIoU loss (1 - GIoU) on the boxes regressed at the
    /// cells that regress boxes (0: off).
    pub giou_weight: f64,
    /// Weight of the box-quality loss; above 0 a new network gets the
    /// quality head (see `CenterNet::with_quality`), 0: no head. Default
    /// 1: map50 0.886 against 0.870 without the head; weight 2 made 0.884
    /// (`results/detect-quality-power.json`).
    pub quality_weight: f64,
    /// Weigh the quality loss at each cell by the cell's class score
    /// (default false: every cell of a box alike). Measured with the
    /// defaults otherwise: map50 0.888 against 0.886, within the 0.002
    /// between two trainings (`results/detect-quality-power.json`).
    pub quality_by_score: bool,
    /// A new network's box outputs get their own 3x3 layer (see
    /// `CenterNet::with_box_head`; default false).
    pub box_head: bool,
    /// Depthwise separable stride-1 3x3 layers in a new network (see
    /// `model::Arch::separable`; default false).
    pub separable: bool,
    /// A new network reads the depth buffer as a fourth input plane (RGB-D;
    /// needs a dataset with depth and a resampled input; default true).
    /// Brightness jitter leaves it alone. Measured with the defaults
    /// otherwise: map50 0.896 / 0.891 for two seeds against 0.886 / 0.885
    /// for the RGB network (`results/detect-eval-depth-17500.json`,
    /// `detect-eval-depth-seed2.json`); depth steps part objects that
    /// overlap in the image.
    pub depth: bool,
    /// Repeat-factor sampling (Gupta et al. 2019, LVIS): an image is drawn
    /// in proportion to max over its classes of max(1, sqrt(t / f)), f the
    /// share of training images showing that class (0: uniform). Default
    /// 0.3 (hg_weapon images, 10% of the training frames, drawn 1.7 times
    /// as often); 0.5 (2.2 times) made map50 0.887 against 0.886 with the
    /// defaults otherwise (`results/detect-eval-repeat05.json`), within
    /// the 0.0014 by which two seeds of the defaults differ
    /// (`results/detect-eval-seed2.json`).
    pub repeat_threshold: f64,
    /// Decay of an exponential moving average of the weights and
    /// batch-norm statistics (ramped in as d (1 - e^(-i/2000)), as in
    /// YOLOv5): the checkpoint's `model.safetensors` holds the average, the
    /// raw weights go to `train-state.safetensors` for `--resume` (0, the
    /// default: off). Measured with the default schedule at 0.9995: map50
    /// 0.8457 vs 0.8464 for the raw weights of the same run.
    pub ema: f64,
    /// Iterations of the second stage (see [`crate::roi_train`]), trained
    /// after the detector with the detector frozen (0: none). Default
    /// 6,000 (batches of `batch` frames, ~4 min on a CPU with native
    /// bf16): on the 26,000-iteration detector's held-out frames a fresh
    /// stage of 2,000 / 3,000 / 4,000 / 5,000 iterations made map50
    /// 0.9259 / 0.9282 / 0.9297 / 0.9314 (`results/detect-roi-length-zen5.json`),
    /// where a first stage's 1,000 iterations more add ~0.0012 for a third
    /// more time; with the bf16 head, 5,000 → 6,000 made 0.9279 → 0.9284
    /// and 0.9288 → 0.9300 held out for two seeds, 0.9236 → 0.9243 and
    /// 0.9273 → 0.9288 on the tuning episodes, for ~41 s
    /// (`results/detect-roi-6000-zen5.json`). The stage itself: map50 0.8958 → 0.9046 on an earlier
    /// detector (`results/detect-roi.json`).
    pub roi_iterations: u64,
    /// Peak learning rate of the second stage. Default 2e-3: with 5,000
    /// stage iterations on the two 26,000-iteration detectors, 1e-3 / 2e-3
    /// made map50 0.9273 / 0.9293 and 0.9261 / 0.9269 on the 20 tuning
    /// episodes (where it was chosen), 0.9314 / 0.9311 and 0.9278 / 0.9288
    /// held out (`results/detect-roi-length-zen5.json`).
    pub roi_lr: f64,
    /// A new second stage reads the network's input image over each box
    /// too, not only the features (see [`crate::roi::RoiHead::new`]).
    /// Default off: on the default detector map50 0.9046 → 0.9060, 0.9001
    /// → 0.9013 on further episodes, for ~3% more detection time
    /// (`results/detect-roi-pixels.json`, one training each).
    pub roi_pixels: bool,
    /// What a new second stage learns: the IoU (the default) or whether it
    /// reaches 0.5 (see [`crate::roi::RoiTarget`]).
    pub roi_target: RoiTarget,
    /// Checkpoint every this many iterations.
    pub checkpoint_every: u64,
    /// Random seed (batches, augmentation, initial weights).
    pub seed: u64,
    /// Arithmetic of the forward and backward passes (default `auto`: bf16
    /// mixed precision on a CPU with native bf16, f32 elsewhere).
    pub precision: Precision,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            factor: 2,
            space_to_depth: false,
            stem: false,
            input: Some([224, 168]),
            crop: Some([160, 120]),
            early_crop: None,
            early_fraction: 0.5,
            scales: vec![[160, 120], [192, 144], [224, 168], [256, 192]],
            context: true,
            stride: STRIDE as usize,
            width: 1.5,
            log_size: false,
            batch: 16,
            iterations: 26000,
            lr: 2e-3,
            warmup: 300,
            weight_decay: 1e-4,
            flip: true,
            jitter: 0.3,
            seg_weight: 0.0,
            giou_weight: 2.0,
            quality_weight: 1.0,
            quality_by_score: false,
            box_head: false,
            separable: false,
            depth: true,
            repeat_threshold: 0.3,
            ema: 0.0,
            roi_iterations: 6000,
            roi_lr: 2e-3,
            roi_pixels: false,
            roi_target: RoiTarget::default(),
            checkpoint_every: 500,
            seed: 1,
            precision: Precision::default(),
        }
    }
}

/// The description of a detector `cfg` would train from scratch on
/// `frame_width` x `frame_height` frames of `classes` (not yet trained:
/// no iterations, dataset or frames).
pub fn fresh_meta(cfg: &TrainConfig, classes: Vec<String>, frame_width: usize, frame_height: usize) -> DetectorMeta {
    DetectorMeta {
        classes,
        frame_width,
        frame_height,
        factor: cfg.factor,
        space_to_depth: cfg.space_to_depth,
        stem: cfg.stem,
        width: cfg.width,
        log_size: cfg.log_size,
        input: cfg.input,
        context: cfg.context,
        stride: cfg.stride,
        quality: cfg.quality_weight > 0.0,
        box_head: cfg.box_head,
        depth: cfg.depth,
        separable: cfg.separable,
        roi_head: false,
        roi_pixels: false,
        roi_target: RoiTarget::default(),
        roi_iterations: 0,
        decoding: None,
        relations: None,
        iterations: 0,
        planned_iterations: cfg.iterations,
        dataset: String::new(),
        train_frames: 0,
        train_seconds: 0.0,
        last_loss: f64::NAN,
    }
}

/// Progress, reported every `log_every` iterations.
#[derive(Clone, Debug, Serialize)]
pub struct TrainProgress {
    /// Iterations done.
    pub iter: u64,
    /// Iterations planned.
    pub of: u64,
    /// Mean losses over the window: total, heatmap, size, offset,
    /// segmentation, GIoU, box quality.
    pub loss: [f64; 7],
    /// Images per second over the window.
    pub images_per_s: f64,
    /// Learning rate now.
    pub lr: f64,
}

/// Frames decoded in parallel between two progress ticks of
/// [`InMemory::load`].
const LOAD_CHUNK: usize = 256;

/// One frame as [`InMemory::load`] decodes it: its image at each size, and
/// its mask's output-cell classes when masks are loaded.
type LoadedFrame = (Vec<Vec<u8>>, Option<Vec<u8>>);

/// The training images at one input size.
pub struct Level {
    /// `[N, planes, H, W]` bytes.
    pub images: Vec<u8>,
    /// Planes per image: 3 (RGB) or 4 (RGB + depth).
    pub planes: usize,
    /// Image width.
    pub w: usize,
    /// Image height.
    pub h: usize,
    /// Input-grid pixels per frame pixel (the boxes' scale).
    pub box_scale: f32,
}

/// Width, height and box scale (input pixels per frame pixel) of the
/// images [`InMemory::load`] makes of `frame`-sized frames for one entry of
/// its `sizes`: area-resampled to `size`, or averaged down by `reduce`
/// (boxes at `1 / factor`).
pub fn level_geometry(
    frame: (usize, usize),
    size: Option<[usize; 2]>,
    factor: usize,
    reduce: usize,
) -> (usize, usize, f32) {
    match size {
        Some([w, h]) => (w, h, w as f32 / frame.0 as f32),
        None => (frame.0 / reduce, frame.1 / reduce, 1.0 / factor as f32),
    }
}

/// Images as the network takes them, at one or more input sizes, and
/// their boxes.
pub struct InMemory {
    /// The images at each size loaded.
    pub levels: Vec<Level>,
    /// Boxes per image, in frame pixels.
    pub boxes: Vec<Vec<GtBox>>,
    /// Per-image output-cell classes from the masks (empty when not loaded).
    pub grids: Vec<Vec<u8>>,
}

impl InMemory {
    /// Loads the frames of a split: for each entry of `sizes`, averaged
    /// down by `reduce` (`None`; boxes at `1 / factor`) or area-resampled
    /// to that size; with `masks` (the network's output stride), the class
    /// of each output cell (whole factors only); with `depth`, each image's
    /// depth buffer resampled as a fourth plane (resampled sizes only).
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        ds: &Dataset,
        split: Option<Split>,
        factor: usize,
        reduce: usize,
        sizes: &[Option<[usize; 2]>],
        masks: Option<usize>,
        depth: bool,
        mut tick: impl FnMut(usize, usize),
    ) -> Result<Self> {
        if depth && sizes.iter().any(Option::is_none) {
            return Err(Error::Config("a depth input plane needs area-resampled sizes".into()));
        }
        let planes = 3 + usize::from(depth);
        let recs = ds.split(split);
        let frame = (ds.meta.width, ds.meta.height);
        let resizers: Vec<Option<AreaResize>> =
            sizes.iter().map(|z| z.map(|[w, h]| AreaResize::new(frame, (w, h)))).collect();
        let mut levels: Vec<Level> = sizes
            .iter()
            .map(|z| {
                let (w, h, box_scale) = level_geometry(frame, *z, factor, reduce);
                Level { images: Vec::with_capacity(recs.len() * planes * w * h), w, h, box_scale, planes }
            })
            .collect();
        let mut boxes = Vec::with_capacity(recs.len());
        let mut grids = Vec::new();
        let cell = factor * masks.unwrap_or(1);
        // One frame: its image at every size, and its mask's grid.
        let one = |resizers: &mut Vec<Option<AreaResize>>, r: &&Record| -> Result<LoadedFrame> {
            let rgb = ds.load_rgb(r)?;
            let d = if depth { Some(ds.load_depth(r)?) } else { None };
            let mut images = Vec::with_capacity(resizers.len());
            for resize in resizers.iter_mut() {
                let mut chw = Vec::new();
                match resize {
                    Some(z) => {
                        z.apply(&rgb, &mut chw);
                        if let Some(d) = &d {
                            z.append_plane(d, &mut chw);
                        }
                    }
                    None => downsample_chw(&rgb, frame.0, frame.1, reduce, &mut chw),
                }
                images.push(chw);
            }
            let grid = match masks {
                Some(_) => Some(mask_to_grid(&ds.load_mask(r)?, frame.0, frame.1, cell, ds.meta.classes.len())),
                None => None,
            };
            Ok((images, grid))
        };
        // Decoding the PNGs and resampling them is ~45 s for 20,000 RGB-D
        // frames on one core, 2.6% of the default training's 30 minutes:
        // rayon spreads it over the cores, a chunk at a time so that the
        // progress still ticks and the images keep the index's order.
        let mut done = 0;
        for chunk in recs.chunks(LOAD_CHUNK) {
            let loaded: Vec<_> = chunk.par_iter().map_init(|| resizers.clone(), one).collect();
            for (r, got) in chunk.iter().zip(loaded) {
                let (images, grid) = got?;
                for (level, chw) in levels.iter_mut().zip(images) {
                    level.images.extend_from_slice(&chw);
                }
                boxes.push(r.boxes.clone());
                grids.extend(grid);
            }
            done += chunk.len();
            tick(done, recs.len());
        }
        Ok(Self { levels, boxes, grids })
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }

    /// The loaded images of `w` x `h` pixels at box scale `box_scale`
    /// (as [`level_geometry`] gives them) with `planes` planes, if any.
    pub fn level(&self, (w, h, box_scale): (usize, usize, f32), planes: usize) -> Option<&Level> {
        self.levels.iter().find(|l| l.w == w && l.h == h && l.box_scale == box_scale && l.planes == planes)
    }
}

/// File of the raw (not averaged) weights when training keeps an EMA.
pub const RAW_WEIGHTS: &str = "train-state.safetensors";

/// An exponential moving average of every variable of a `VarStore`: each
/// variable (sharing its storage: loading a checkpoint copies into it in
/// place) next to its average.
struct Ema {
    decay: f64,
    updates: u64,
    pairs: Vec<(Tensor, Tensor)>,
}

impl Ema {
    /// Starts the average at the store's values, `updates` already done.
    fn new(vs: &nn::VarStore, decay: f64, updates: u64) -> Self {
        let pairs = vs.variables().into_values().map(|v| (v.shallow_clone(), v.detach().copy())).collect();
        Self { decay, updates, pairs }
    }

    /// One step of the average towards the variables' values.
    fn update(&mut self) {
        self.updates += 1;
        let d = self.decay * (1.0 - (-(self.updates as f64) / 2000.0).exp());
        tch::no_grad(|| {
            for (v, s) in &mut self.pairs {
                // One pass where it can (the same bits as the two
                // operations below).
                if !crate::adamw::blend_into(s, v, d) {
                    let _ = s.g_mul_scalar_(d);
                    let _ = s.g_add_(&(v.detach() * (1.0 - d)));
                }
            }
        });
    }

    /// Exchanges the average and the variables' values.
    fn swap(&mut self) {
        tch::no_grad(|| {
            for (v, s) in &mut self.pairs {
                let live = v.detach().copy();
                v.copy_(s);
                s.copy_(&live);
            }
        });
    }
}

/// Writes the checkpoint: with an EMA, the raw weights to
/// [`RAW_WEIGHTS`] and the average as the model.
fn checkpoint(det: &Detector, dir: &Path, ema: Option<&mut Ema>) -> Result<()> {
    let Some(ema) = ema else { return det.save(dir) };
    let named: Vec<(String, Tensor)> = det.vs.variables().into_iter().map(|(k, v)| (k, v.contiguous())).collect();
    let (tmp, raw) = (dir.join("train-state.tmp.safetensors"), dir.join(RAW_WEIGHTS));
    Tensor::write_safetensors(&named, &tmp)?;
    std::fs::rename(&tmp, &raw).map_err(|e| Error::io(&raw, e))?;
    ema.swap();
    let saved = det.save(dir);
    ema.swap();
    saved
}

/// Cumulative sampling weights of repeat-factor sampling over `boxes` (one
/// list per image) with threshold `t`; `None` when `t` is 0 (uniform).
pub fn repeat_factors(boxes: &[Vec<GtBox>], classes: usize, t: f64) -> Option<Vec<f64>> {
    if t <= 0.0 || boxes.is_empty() {
        return None;
    }
    let shown = |b: &[GtBox], c: usize| b.iter().any(|g| g.class == c && !g.difficult);
    let freq: Vec<f64> =
        (0..classes).map(|c| boxes.iter().filter(|b| shown(b, c)).count() as f64 / boxes.len() as f64).collect();
    let mut acc = 0.0;
    Some(
        boxes
            .iter()
            .map(|b| {
                let r =
                    (0..classes).filter(|&c| shown(b, c)).map(|c| (t / freq[c]).sqrt().max(1.0)).fold(1.0, f64::max);
                acc += r;
                acc
            })
            .collect(),
    )
}

/// Draws an image index: uniform, or by the cumulative weights `cum`.
pub(crate) fn draw(rng: &mut Rng, n: usize, cum: Option<&[f64]>) -> usize {
    match cum {
        Some(c) => {
            let u = rng.unit() * c[c.len() - 1];
            c.partition_point(|&v| v <= u).min(n - 1)
        }
        None => rng.below(n),
    }
}

/// The boxes of an image as seen through a crop whose top-left corner is
/// `(x, y)` and size `(w, h)`, in the crop's pixels: boxes outside it are
/// dropped, boxes cut to less than half their area become difficult
/// (ignored by the loss), the others are clipped to it.
pub fn crop_boxes(boxes: &[GtBox], x: f32, y: f32, w: f32, h: f32) -> Vec<GtBox> {
    boxes
        .iter()
        .filter_map(|g| {
            let b = &g.bbox;
            let c =
                BBox { x0: (b.x0 - x).max(0.0), y0: (b.y0 - y).max(0.0), x1: (b.x1 - x).min(w), y1: (b.y1 - y).min(h) };
            if c.area() <= 0.0 {
                return None;
            }
            let difficult = g.difficult || c.area() < 0.5 * b.area();
            Some(GtBox { bbox: c, difficult, ..g.clone() })
        })
        .collect()
}

/// Learning rate at iteration `i`: linear warm-up, then cosine to 5% of peak.
pub fn lr_at(cfg: &TrainConfig, i: u64) -> f64 {
    if i < cfg.warmup {
        return cfg.lr * (i + 1) as f64 / cfg.warmup as f64;
    }
    let span = cfg.iterations.saturating_sub(cfg.warmup).max(1) as f64;
    let t = ((i - cfg.warmup) as f64 / span).min(1.0);
    cfg.lr * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
}

/// Trains a detector on `ds`'s training split into `dir`. With `resume`, the
/// checkpoint in `dir` continues (AdamW's moments start afresh: they are not
/// saved). Stops early, checkpointing, when `stop` is raised.
pub fn train(
    ds: &Dataset,
    cfg: &TrainConfig,
    dir: &Path,
    resume: bool,
    dev: Device,
    stop: &AtomicBool,
    report: impl FnMut(&TrainProgress),
) -> Result<Detector> {
    train_on(ds, &training_frames(ds, cfg)?, cfg, dir, resume, dev, stop, report)
}

/// The frames [`train_on`] trains `cfg`'s detector on: `ds`'s training
/// split at each of `cfg`'s scales (its input size without scales), with
/// the masks' cell classes when the segmentation loss is on. Checks the
/// settings the loading depends on first.
pub fn training_frames(ds: &Dataset, cfg: &TrainConfig) -> Result<InMemory> {
    // Before the frames load: a wrong setting would only show after them.
    check_config(cfg)?;
    let reduce = if cfg.space_to_depth { 1 } else { cfg.factor };
    let seg = cfg.seg_weight > 0.0;
    let sizes: Vec<Option<[usize; 2]>> =
        if cfg.scales.is_empty() { vec![cfg.input] } else { cfg.scales.iter().copied().map(Some).collect() };
    InMemory::load(ds, Some(Split::Train), cfg.factor, reduce, &sizes, seg.then_some(cfg.stride), cfg.depth, |_, _| {})
}

/// The training input's size (width, height) at iteration `i`: `full` (the
/// crop, or the whole input), or `cfg.early_crop` over the first
/// `cfg.early_fraction` of `cfg.iterations`.
pub fn crop_at(cfg: &TrainConfig, full: (usize, usize), i: u64) -> (usize, usize) {
    match cfg.early_crop {
        Some([w, h]) if (i as f64) < cfg.iterations as f64 * cfg.early_fraction => (w, h),
        _ => full,
    }
}

/// The settings that rule each other out, and the output stride (which
/// would only show in `Detector::new`).
fn check_config(cfg: &TrainConfig) -> Result<()> {
    let seg = cfg.seg_weight > 0.0;
    if (cfg.input.is_some() || cfg.crop.is_some()) && (seg || cfg.space_to_depth) {
        return Err(Error::Config(
            "a resampled input size or crops work with neither space-to-depth nor the segmentation loss".into(),
        ));
    }
    check_stride(cfg.stride)?;
    if !cfg.scales.is_empty() && cfg.crop.is_none() {
        return Err(Error::Config("training at several scales needs a crop size (--crop)".into()));
    }
    if let Some([ew, eh]) = cfg.early_crop {
        match cfg.crop {
            Some([cw, ch]) if ew <= cw && eh <= ch => {}
            _ => {
                return Err(Error::Config(format!(
                    "early crops of {ew}x{eh} need a --crop at least that large (crop {:?})",
                    cfg.crop
                )));
            }
        }
        if !(0.0..=1.0).contains(&cfg.early_fraction) {
            return Err(Error::Config(format!("--early-fraction {} is not in 0..=1", cfg.early_fraction)));
        }
    }
    Ok(())
}

/// [`train`] on frames already loaded by [`training_frames`] (`ds` and
/// `cfg` as they were loaded with), so that the second stage
/// ([`crate::roi_train::train_roi_on`]) can train on them too instead of
/// decoding the frames again.
#[allow(clippy::too_many_arguments)]
pub fn train_on(
    ds: &Dataset,
    data: &InMemory,
    cfg: &TrainConfig,
    dir: &Path,
    resume: bool,
    dev: Device,
    stop: &AtomicBool,
    mut report: impl FnMut(&TrainProgress),
) -> Result<Detector> {
    check_config(cfg)?;
    tch::manual_seed(cfg.seed as i64);
    let seg = cfg.seg_weight > 0.0;
    if seg && data.grids.len() != data.len() {
        return Err(Error::Config("the segmentation loss needs frames loaded with their masks".into()));
    }
    let cells = 2 * STRIDE as usize;
    for [cw, ch] in cfg.crop.iter().chain(&cfg.early_crop).copied() {
        for l in &data.levels {
            if cw > l.w || ch > l.h || cw == 0 || ch == 0 || !cw.is_multiple_of(cells) || !ch.is_multiple_of(cells) {
                return Err(Error::Config(format!(
                    "crop {cw}x{ch} must fit the {}x{} input, both sides whole multiples of {cells}",
                    l.w, l.h
                )));
            }
        }
    }
    if data.is_empty() {
        return Err(Error::Dataset(format!("{} has no training frames", ds.dir.display())));
    }
    let mut det = if resume {
        let mut d = Detector::load(dir, dev)?;
        d.net.unfuse();
        if d.meta.factor != cfg.factor
            || d.meta.space_to_depth != cfg.space_to_depth
            || d.meta.stem != cfg.stem
            || d.meta.width != cfg.width
            || d.meta.log_size != cfg.log_size
            || d.meta.input != cfg.input
            || d.meta.context != cfg.context
            || d.meta.stride != cfg.stride
            || d.meta.quality != (cfg.quality_weight > 0.0)
            || d.meta.box_head != cfg.box_head
            || d.meta.depth != cfg.depth
            || d.meta.separable != cfg.separable
            || d.meta.frame_width != ds.meta.width
        {
            return Err(Error::Checkpoint(
                "the checkpoint was trained at another input size, network width, size encoding or head \
                 (quality head, box head, depth plane, separable layers)"
                    .into(),
            ));
        }
        if d.meta.iterations < cfg.iterations {
            // A per-class decoding was tuned on this network's scores.
            d.meta.decoding = None;
            d.meta.relations = None;
        }
        if d.roi().is_some() && d.meta.iterations < cfg.iterations {
            // A second stage learnt this network's features as they were.
            tracing::warn!("the detector trains further: its second stage is dropped (train it again)");
            d.drop_roi_head();
        }
        d
    } else {
        if dir.join("model.safetensors").exists() {
            return Err(Error::Checkpoint(format!(
                "{} already holds a detector: pass --resume to continue it, or choose another --out",
                dir.display()
            )));
        }
        let mut meta = fresh_meta(cfg, ds.meta.classes.clone(), ds.meta.width, ds.meta.height);
        meta.dataset = ds.dir.display().to_string();
        meta.train_frames = data.len();
        Detector::new(meta, dev)?
    };
    det.meta.planned_iterations = cfg.iterations;
    det.net.set_bf16(cfg.precision.uses_bf16(dev == Device::Cpu));
    let mut opt = AdamW::new(&det.vs, cfg.lr, cfg.weight_decay)?;
    let mut rng = Rng::new(cfg.seed ^ det.meta.iterations.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let b = cfg.batch;
    // The network's training input: the whole input grid, or the crop
    // (the early crop over the first iterations).
    let full = cfg.crop.map_or((det.meta.input_width(), det.meta.input_height()), |[cw, ch]| (cw, ch));
    let stride = det.meta.stride;
    let classes = det.meta.classes.len();
    let c_in = det.meta.in_channels();
    let mut batch = Vec::new();
    let mut flipped = Vec::new();
    let mut folded = Vec::new();
    let mut boxes: Vec<Vec<GtBox>> = vec![Vec::new(); b];
    let mut gains = vec![1f32; b];
    let mut grids: Vec<Vec<u8>> = vec![Vec::new(); if seg { b } else { 0 }];
    let cum = repeat_factors(&data.boxes, classes, cfg.repeat_threshold);
    let log_every = 50;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let csv_path = dir.join("train.csv");
    let fresh = !resume || !csv_path.exists();
    let mut csv = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(!fresh)
        .truncate(fresh)
        .open(&csv_path)
        .map_err(|e| Error::io(&csv_path, e))?;
    if fresh {
        writeln!(
            csv,
            "iter,loss,heatmap,size,offset,segment,giou,quality,images_per_s,lr,prep_ms,forward_ms,loss_ms,step_ms"
        )
        .map_err(|e| Error::io(&csv_path, e))?;
    }
    // The EMA starts from the loaded weights (the average, on resume),
    // then the raw ones are loaded for training.
    let mut ema = (cfg.ema > 0.0).then(|| Ema::new(&det.vs, cfg.ema, det.meta.iterations));
    if resume && ema.is_some() {
        let raw = dir.join(RAW_WEIGHTS);
        if raw.exists() {
            det.vs.load_partial(&raw).map_err(|e| Error::Checkpoint(format!("{}: {e}", raw.display())))?;
        }
    }
    let mut window = ([0f64; 7], 0u32, Instant::now());
    // Where an iteration's time goes (ms summed over the window): making
    // the batch and its targets, the forward pass, the losses, the
    // backward pass with the optimiser step (on a GPU, which runs
    // asynchronously, these split at the points it is waited for).
    let mut split = [0f64; 4];
    let t_start = Instant::now();
    let seconds_before = det.meta.train_seconds;
    while det.meta.iterations < cfg.iterations {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let t_prep = Instant::now();
        let (gw, gh) = crop_at(cfg, full, det.meta.iterations);
        let (oh, ow) = (gh / stride, gw / stride);
        let grid = gh * gw;
        batch.resize(b * c_in * grid, 0);
        for j in 0..b {
            let k = draw(&mut rng, data.len(), cum.as_deref());
            let level = &data.levels[if data.levels.len() > 1 { rng.below(data.levels.len()) } else { 0 }];
            let (w, h, bs) = (level.w, level.h, level.box_scale);
            let img = level.planes * w * h;
            let mut src = &level.images[k * img..(k + 1) * img];
            let scaled = data.boxes[k].iter().map(|g| GtBox { bbox: g.bbox.scaled(bs), ..g.clone() });
            let flip = cfg.flip && rng.unit() < 0.5;
            if flip {
                flipped.resize(img, 0);
                for (drow, srow) in flipped.chunks_exact_mut(w).zip(src.chunks_exact(w)) {
                    drow.iter_mut().zip(srow.iter().rev()).for_each(|(d, s)| *d = *s);
                }
                src = &flipped;
                let grid_w = ds.meta.width as f32 * bs;
                boxes[j] = scaled.map(|g| GtBox { bbox: g.bbox.flipped(grid_w), ..g }).collect();
                if seg {
                    grids[j].clear();
                    for row in data.grids[k].chunks_exact(ow) {
                        grids[j].extend(row.iter().rev());
                    }
                }
            } else {
                boxes[j] = scaled.collect();
                if seg {
                    grids[j].clone_from(&data.grids[k]);
                }
            }
            let dst = &mut batch[j * c_in * grid..(j + 1) * c_in * grid];
            if cfg.crop.is_some() {
                let (x0, y0) = (rng.below(w - gw + 1), rng.below(h - gh + 1));
                for c in 0..level.planes {
                    for y in 0..gh {
                        let s0 = (c * h + y0 + y) * w + x0;
                        dst[(c * gh + y) * gw..(c * gh + y + 1) * gw].copy_from_slice(&src[s0..s0 + gw]);
                    }
                }
                boxes[j] = crop_boxes(&boxes[j], x0 as f32, y0 as f32, gw as f32, gh as f32);
            } else if cfg.space_to_depth {
                space_to_depth(src, w, h, cfg.factor, &mut folded);
                dst.copy_from_slice(&folded);
            } else {
                dst.copy_from_slice(src);
            }
            gains[j] = 1.0 + cfg.jitter * (2.0 * rng.unit() as f32 - 1.0);
        }
        let mut t = Targets::encode(&boxes, classes, oh, ow, stride);
        if seg {
            let g: Vec<&[u8]> = grids.iter().map(|g| g.as_slice()).collect();
            t = t.with_segment(&g);
        }
        let x = Tensor::from_slice(&batch).view([b as i64, c_in as i64, gh as i64, gw as i64]).to_device(dev);
        // Brightness jitter: colour planes only (a depth plane keeps its
        // values).
        let g = Tensor::from_slice(&gains).view([b as i64, 1, 1, 1]);
        let g = if det.meta.depth { Tensor::cat(&[g.repeat([1, 3, 1, 1]), g.ones_like()], 1) } else { g };
        let g = g.to_device(dev);
        let x = (x.to_kind(Kind::Float) * g).clamp(0.0, 255.0);
        let lr = lr_at(cfg, det.meta.iterations);
        opt.set_lr(lr);
        let t_forward = Instant::now();
        let out = det.net.forward(&x, true);
        let t_loss = Instant::now();
        let weights = LossWeights {
            segment: cfg.seg_weight,
            giou: cfg.giou_weight,
            quality: cfg.quality_weight,
            quality_by_score: cfg.quality_by_score,
        };
        let l = loss(&out, &t, weights);
        let total = l.total.double_value(&[]);
        if !total.is_finite() {
            return Err(Error::NonFinite { iter: det.meta.iterations, loss: total });
        }
        let t_step = Instant::now();
        opt.backward_step(&l.total)?;
        if let Some(e) = ema.as_mut() {
            e.update();
        }
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        let t_end = Instant::now();
        for (acc, d) in
            split.iter_mut().zip([ms(t_prep, t_forward), ms(t_forward, t_loss), ms(t_loss, t_step), ms(t_step, t_end)])
        {
            *acc += d;
        }
        det.meta.iterations += 1;
        let wl = &mut window.0;
        wl[0] += total;
        wl[1] += l.heatmap;
        wl[2] += l.size;
        wl[3] += l.offset;
        wl[4] += l.segment;
        wl[5] += l.giou;
        wl[6] += l.quality;
        window.1 += 1;
        let it = det.meta.iterations;
        if it % log_every == 0 || it == cfg.iterations {
            let n = window.1 as f64;
            let mean = window.0.map(|v| v / n);
            let ips = n * b as f64 / window.2.elapsed().as_secs_f64();
            report(&TrainProgress { iter: it, of: cfg.iterations, loss: mean, images_per_s: ips, lr });
            det.meta.last_loss = mean[0];
            let [lt, lh, ls, lo, lg, li, lq] = mean;
            let [tp, tf, tl, ts] = split.map(|v| v / n);
            writeln!(
                csv,
                "{it},{lt:.5},{lh:.5},{ls:.5},{lo:.5},{lg:.5},{li:.5},{lq:.5},{ips:.1},{lr:.3e},{tp:.1},{tf:.1},{tl:.1},{ts:.1}"
            )
            .map_err(|e| Error::io(&csv_path, e))?;
            window = ([0f64; 7], 0, Instant::now());
            split = [0.0; 4];
        }
        if it % cfg.checkpoint_every.max(1) == 0 {
            det.meta.train_seconds = seconds_before + t_start.elapsed().as_secs_f64();
            checkpoint(&det, dir, ema.as_mut())?;
        }
    }
    det.meta.train_seconds = seconds_before + t_start.elapsed().as_secs_f64();
    checkpoint(&det, dir, ema.as_mut())?;
    if let Some(e) = ema.as_mut() {
        // The detector returned is the average, as saved.
        e.swap();
    }
    Ok(det)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeat_factors_oversample_images_of_rare_classes() {
        let g = |class| GtBox {
            class,
            bbox: crate::boxes::BBox { x0: 0.0, y0: 0.0, x1: 8.0, y1: 8.0 },
            pixels: 64,
            difficult: false,
        };
        // Class 1 in 1 image of 4 (f = 0.25), class 0 in all.
        let boxes = vec![vec![g(0)], vec![g(0)], vec![g(0)], vec![g(0), g(1)]];
        assert!(repeat_factors(&boxes, 2, 0.0).is_none());
        let cum = repeat_factors(&boxes, 2, 1.0).expect("weights");
        // r = sqrt(1 / 0.25) = 2 for the last image, 1 for the others.
        assert_eq!(cum, vec![1.0, 2.0, 3.0, 5.0]);
        let mut rng = Rng::new(3);
        let last = (0..10_000).filter(|_| draw(&mut rng, 4, Some(&cum)) == 3).count();
        assert!((last as f64 / 10_000.0 - 0.4).abs() < 0.02, "{last}");
    }

    #[test]
    fn early_crops_cover_the_first_fraction_of_the_iterations() {
        let cfg =
            TrainConfig { iterations: 10, early_crop: Some([128, 96]), early_fraction: 0.3, ..Default::default() };
        let sizes: Vec<(usize, usize)> = (0..10).map(|i| crop_at(&cfg, (160, 120), i)).collect();
        assert_eq!(&sizes[..3], &[(128, 96); 3]);
        assert_eq!(&sizes[3..], &[(160, 120); 7]);
        let none = TrainConfig { iterations: 10, ..Default::default() };
        assert!((0..10).all(|i| crop_at(&none, (160, 120), i) == (160, 120)));
        // Early crops larger than the crop, or a share outside 0..=1, are
        // refused before any frame loads.
        let big = TrainConfig { early_crop: Some([192, 144]), ..Default::default() };
        assert!(check_config(&big).is_err());
        let share = TrainConfig { early_crop: Some([128, 96]), early_fraction: 1.5, ..Default::default() };
        assert!(check_config(&share).is_err());
        assert!(check_config(&TrainConfig { early_crop: Some([128, 96]), ..Default::default() }).is_ok());
    }

    #[test]
    fn crop_drops_outside_boxes_clips_the_cut_and_ignores_halves() {
        let g = |x0, y0, x1, y1| GtBox { class: 2, bbox: BBox { x0, y0, x1, y1 }, pixels: 10, difficult: false };
        // Crop at (10, 5), 20 x 10.
        let out = crop_boxes(
            &[g(12.0, 6.0, 16.0, 10.0), g(0.0, 0.0, 8.0, 8.0), g(26.0, 8.0, 34.0, 12.0), g(8.0, 6.0, 12.0, 10.0)],
            10.0,
            5.0,
            20.0,
            10.0,
        );
        assert_eq!(out.len(), 3, "the box left of the crop is dropped");
        assert_eq!(out[0].bbox, BBox { x0: 2.0, y0: 1.0, x1: 6.0, y1: 5.0 });
        assert!(!out[0].difficult);
        // 26..34 cut at 30: half of its width kept -> clipped, kept.
        assert_eq!(out[1].bbox, BBox { x0: 16.0, y0: 3.0, x1: 20.0, y1: 7.0 });
        assert!(!out[1].difficult);
        // 8..12 cut at 10: half kept, not less -> kept; the test at the
        // threshold is strict.
        assert!(!out[2].difficult);
        let cut = crop_boxes(&[g(7.0, 6.0, 11.0, 10.0)], 10.0, 5.0, 20.0, 10.0);
        assert!(cut[0].difficult, "a quarter left is ignored");
    }

    #[test]
    fn ema_ramps_in_and_swaps_with_the_live_weights() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut w = vs.root().zeros("w", &[2]);
        let mut ema = Ema::new(&vs, 0.9, 1999);
        tch::no_grad(|| w.copy_(&Tensor::from_slice(&[1.0f32, 2.0])));
        ema.update();
        // Update 2000: d = 0.9 (1 - 1/e) = 0.5689; average = (1 - d) w.
        let d = 0.9 * (1.0 - (-1.0f64).exp());
        let avg = Vec::<f32>::try_from(&ema.pairs[0].1).expect("floats");
        assert!((avg[0] as f64 - (1.0 - d)).abs() < 1e-6 && (avg[1] as f64 - 2.0 * (1.0 - d)).abs() < 1e-6, "{avg:?}");
        ema.swap();
        let live = Vec::<f32>::try_from(&w).expect("floats");
        assert_eq!(live, avg, "the store now holds the average");
        assert_eq!(Vec::<f32>::try_from(&ema.pairs[0].1).expect("floats"), vec![1.0, 2.0]);
    }

    #[test]
    fn schedule_warms_up_then_decays_to_five_percent() {
        let cfg = TrainConfig { lr: 1.0, warmup: 10, iterations: 110, ..TrainConfig::default() };
        assert!((lr_at(&cfg, 0) - 0.1).abs() < 1e-12);
        assert!((lr_at(&cfg, 9) - 1.0).abs() < 1e-12);
        assert!((lr_at(&cfg, 10) - 1.0).abs() < 1e-12);
        assert!((lr_at(&cfg, 60) - 0.525).abs() < 1e-12);
        assert!((lr_at(&cfg, 110) - 0.05).abs() < 1e-12);
        assert!((lr_at(&cfg, 500) - 0.05).abs() < 1e-12);
    }
}
