//! Training: the whole training split held in memory at the network's
//! input size, random batches with flips and brightness jitter, AdamW with
//! a linear warm-up and a cosine decay, checkpoints every N iterations and
//! on request (Ctrl-C), resumable; the losses go to `DIR/train.csv`, with
//! where each iteration's time went (batch, forward, losses, backward).
//!
//! Options measured without gain and removed (`results/detect.md`):
//! space-to-depth input and its full-resolution stem, output stride 2,
//! separable layers, ln(size) regression, the auxiliary segmentation
//! loss, the quality loss weighed by class score, smaller early crops, an
//! exponential moving average of the weights, and second stages reading
//! pixels or learning a hit target.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use slamdoom_core::Precision;
use slamdoom_core::rng::Rng;
use tch::{Device, Kind, Tensor};

use crate::adamw::AdamW;
use crate::boxes::{BBox, GtBox};
use crate::dataset::{AreaResize, Dataset, Record, Split, downsample_chw};
use crate::detector::{Detector, DetectorMeta};
use crate::error::{Error, Result};
use crate::model::STRIDE;
use crate::target::{LossWeights, Targets, loss};

/// Training settings (`slamdoom detect train --config FILE` reads them
/// from TOML: a field left out keeps its default, an unknown one is an
/// error).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Frame pixels per input grid cell (2: 320x240 frames -> a 160x120
    /// grid) when frames are averaged down (`input` none).
    pub factor: usize,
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
    /// Scale augmentation: sizes the training images are resampled to, one
    /// drawn per image, each cropped to `crop` (empty: the input size
    /// only). Default 160x120, 192x144, 224x168 and 256x192 with 160x120
    /// crops, detection at 224x168: the largest scale above the detection
    /// size made map50 0.870 against 0.862 without it
    /// (`results/detect-eval-s256.json`).
    pub scales: Vec<[usize; 2]>,
    /// A dilated context block at stride 16 in a new network (default on).
    pub context: bool,
    /// Channel width multiplier of a new network (default 1.5).
    pub width: f64,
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
    /// Weight of a GIoU loss (1 - GIoU) on the boxes regressed at the
    /// cells that regress boxes (0: off).
    pub giou_weight: f64,
    /// Weight of the box-quality loss; above 0 a new network gets the
    /// quality head (see `CenterNet::with_quality`), 0: no head. Default
    /// 1: map50 0.886 against 0.870 without the head; weight 2 made 0.884
    /// (`results/detect-quality-power.json`).
    pub quality_weight: f64,
    /// A new network's box outputs get their own 3x3 layer (see
    /// `CenterNet::with_box_head`; default false).
    pub box_head: bool,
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
            input: Some([224, 168]),
            crop: Some([160, 120]),
            scales: vec![[160, 120], [192, 144], [224, 168], [256, 192]],
            context: true,
            width: 1.5,
            batch: 16,
            iterations: 26000,
            lr: 2e-3,
            warmup: 300,
            weight_decay: 1e-4,
            flip: true,
            jitter: 0.3,
            giou_weight: 2.0,
            quality_weight: 1.0,
            box_head: false,
            depth: true,
            repeat_threshold: 0.3,
            roi_iterations: 6000,
            roi_lr: 2e-3,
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
        width: cfg.width,
        input: cfg.input,
        context: cfg.context,
        quality: cfg.quality_weight > 0.0,
        box_head: cfg.box_head,
        depth: cfg.depth,
        roi_head: false,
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
    /// Mean losses over the window: total, heatmap, size, offset, GIoU,
    /// box quality.
    pub loss: [f64; 6],
    /// Images per second over the window.
    pub images_per_s: f64,
    /// Learning rate now.
    pub lr: f64,
}

/// Frames decoded in parallel between two progress ticks of
/// [`InMemory::load`].
const LOAD_CHUNK: usize = 256;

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
/// its `sizes`: area-resampled to `size`, or averaged down by `factor`.
pub fn level_geometry(frame: (usize, usize), size: Option<[usize; 2]>, factor: usize) -> (usize, usize, f32) {
    match size {
        Some([w, h]) => (w, h, w as f32 / frame.0 as f32),
        None => (frame.0 / factor, frame.1 / factor, 1.0 / factor as f32),
    }
}

/// Images as the network takes them, at one or more input sizes, and
/// their boxes.
pub struct InMemory {
    /// The images at each size loaded.
    pub levels: Vec<Level>,
    /// Boxes per image, in frame pixels.
    pub boxes: Vec<Vec<GtBox>>,
}

impl InMemory {
    /// Loads the frames of a split: for each entry of `sizes`, averaged
    /// down by `factor` (`None`) or area-resampled to that size; with
    /// `depth`, each image's depth buffer resampled as a fourth plane
    /// (resampled sizes only).
    pub fn load(
        ds: &Dataset,
        split: Option<Split>,
        factor: usize,
        sizes: &[Option<[usize; 2]>],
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
                let (w, h, box_scale) = level_geometry(frame, *z, factor);
                Level { images: Vec::with_capacity(recs.len() * planes * w * h), w, h, box_scale, planes }
            })
            .collect();
        let mut boxes = Vec::with_capacity(recs.len());
        // One frame: its image at every size.
        let one = |resizers: &mut Vec<Option<AreaResize>>, r: &&Record| -> Result<Vec<Vec<u8>>> {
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
                    None => downsample_chw(&rgb, frame.0, frame.1, factor, &mut chw),
                }
                images.push(chw);
            }
            Ok(images)
        };
        // Decoding the PNGs and resampling them is ~45 s for 20,000 RGB-D
        // frames on one core, 2.6% of the default training's 30 minutes:
        // rayon spreads it over the cores, a chunk at a time so that the
        // progress still ticks and the images keep the index's order.
        let mut done = 0;
        for chunk in recs.chunks(LOAD_CHUNK) {
            let loaded: Vec<_> = chunk.par_iter().map_init(|| resizers.clone(), one).collect();
            for (r, got) in chunk.iter().zip(loaded) {
                for (level, chw) in levels.iter_mut().zip(got?) {
                    level.images.extend_from_slice(&chw);
                }
                boxes.push(r.boxes.clone());
            }
            done += chunk.len();
            tick(done, recs.len());
        }
        Ok(Self { levels, boxes })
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
/// split at each of `cfg`'s scales (its input size without scales). Checks
/// the settings the loading depends on first.
pub fn training_frames(ds: &Dataset, cfg: &TrainConfig) -> Result<InMemory> {
    // Before the frames load: a wrong setting would only show after them.
    check_config(cfg)?;
    let sizes: Vec<Option<[usize; 2]>> =
        if cfg.scales.is_empty() { vec![cfg.input] } else { cfg.scales.iter().copied().map(Some).collect() };
    InMemory::load(ds, Some(Split::Train), cfg.factor, &sizes, cfg.depth, |_, _| {})
}

/// The settings that rule each other out (checked before any frame
/// loads).
fn check_config(cfg: &TrainConfig) -> Result<()> {
    if !cfg.scales.is_empty() && cfg.crop.is_none() {
        return Err(Error::Config("training at several scales needs a crop size (--crop)".into()));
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
    let cells = 2 * STRIDE as usize;
    if let Some([cw, ch]) = cfg.crop {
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
            || d.meta.width != cfg.width
            || d.meta.input != cfg.input
            || d.meta.context != cfg.context
            || d.meta.quality != (cfg.quality_weight > 0.0)
            || d.meta.box_head != cfg.box_head
            || d.meta.depth != cfg.depth
            || d.meta.frame_width != ds.meta.width
        {
            return Err(Error::Checkpoint(
                "the checkpoint was trained at another input size, network width or head (context block, \
                 quality head, box head, depth plane)"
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
    // The network's training input: the crop, or the whole input grid.
    let (gw, gh) = cfg.crop.map_or((det.meta.input_width(), det.meta.input_height()), |[cw, ch]| (cw, ch));
    let stride = STRIDE as usize;
    let (oh, ow) = (gh / stride, gw / stride);
    let grid = gh * gw;
    let classes = det.meta.classes.len();
    let c_in = det.meta.in_channels();
    let mut batch = vec![0; b * c_in * grid];
    let mut flipped = Vec::new();
    let mut boxes: Vec<Vec<GtBox>> = vec![Vec::new(); b];
    let mut gains = vec![1f32; b];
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
        writeln!(csv, "iter,loss,heatmap,size,offset,giou,quality,images_per_s,lr,prep_ms,forward_ms,loss_ms,step_ms")
            .map_err(|e| Error::io(&csv_path, e))?;
    }
    let mut window = ([0f64; 6], 0u32, Instant::now());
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
            } else {
                boxes[j] = scaled.collect();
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
            } else {
                dst.copy_from_slice(src);
            }
            gains[j] = 1.0 + cfg.jitter * (2.0 * rng.unit() as f32 - 1.0);
        }
        let t = Targets::encode(&boxes, classes, oh, ow, stride);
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
        let l = loss(&out, &t, LossWeights { giou: cfg.giou_weight, quality: cfg.quality_weight });
        let total = l.total.double_value(&[]);
        if !total.is_finite() {
            return Err(Error::NonFinite { iter: det.meta.iterations, loss: total });
        }
        let t_step = Instant::now();
        opt.backward_step(&l.total)?;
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
        wl[4] += l.giou;
        wl[5] += l.quality;
        window.1 += 1;
        let it = det.meta.iterations;
        if it % log_every == 0 || it == cfg.iterations {
            let n = window.1 as f64;
            let mean = window.0.map(|v| v / n);
            let ips = n * b as f64 / window.2.elapsed().as_secs_f64();
            report(&TrainProgress { iter: it, of: cfg.iterations, loss: mean, images_per_s: ips, lr });
            det.meta.last_loss = mean[0];
            let [lt, lh, ls, lo, li, lq] = mean;
            let [tp, tf, tl, ts] = split.map(|v| v / n);
            writeln!(
                csv,
                "{it},{lt:.5},{lh:.5},{ls:.5},{lo:.5},{li:.5},{lq:.5},{ips:.1},{lr:.3e},{tp:.1},{tf:.1},{tl:.1},{ts:.1}"
            )
            .map_err(|e| Error::io(&csv_path, e))?;
            window = ([0f64; 6], 0, Instant::now());
            split = [0.0; 4];
        }
        if it % cfg.checkpoint_every.max(1) == 0 {
            det.meta.train_seconds = seconds_before + t_start.elapsed().as_secs_f64();
            det.save(dir)?;
        }
    }
    det.meta.train_seconds = seconds_before + t_start.elapsed().as_secs_f64();
    det.save(dir)?;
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
