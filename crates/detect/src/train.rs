//! Training: the whole training split held in memory at the network's
//! input size, random batches with flips and brightness jitter, AdamW with
//! a linear warm-up and a cosine decay, checkpoints every N iterations and
//! on request (Ctrl-C), resumable; the losses go to `DIR/train.csv`.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use slamdoom_core::Precision;
use slamdoom_core::rng::Rng;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

use crate::boxes::GtBox;
use crate::dataset::{Dataset, Split, downsample_chw, space_to_depth};
use crate::detector::{Detector, DetectorMeta};
use crate::error::{Error, Result};
use crate::model::STRIDE;
use crate::target::{Targets, loss, mask_to_grid};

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
    /// Channel width multiplier of a new network (default 1.5).
    pub width: f64,
    /// A new network regresses ln(size) (default false).
    pub log_size: bool,
    /// Images per batch.
    pub batch: usize,
    /// Iterations (batches) in the schedule.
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
    /// Repeat-factor sampling (Gupta et al. 2019, LVIS): an image is drawn
    /// in proportion to max over its classes of max(1, sqrt(t / f)), f the
    /// share of training images showing that class (0: uniform).
    pub repeat_threshold: f64,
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
            width: 1.5,
            log_size: false,
            batch: 16,
            iterations: 22000,
            lr: 2e-3,
            warmup: 300,
            weight_decay: 1e-4,
            flip: true,
            jitter: 0.3,
            seg_weight: 0.0,
            giou_weight: 2.0,
            repeat_threshold: 0.3,
            checkpoint_every: 500,
            seed: 1,
            precision: Precision::default(),
        }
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
    /// segmentation, GIoU.
    pub loss: [f64; 6],
    /// Images per second over the window.
    pub images_per_s: f64,
    /// Learning rate now.
    pub lr: f64,
}

/// Images as the network takes them and boxes on its input grid.
pub struct InMemory {
    /// `[N, 3, H, W]` bytes.
    pub images: Vec<u8>,
    /// Boxes per image, in input-grid pixels (frame pixels / factor).
    pub boxes: Vec<Vec<GtBox>>,
    /// Per-image output-cell classes from the masks (empty when not loaded).
    pub grids: Vec<Vec<u8>>,
    /// Image width.
    pub w: usize,
    /// Image height.
    pub h: usize,
}

impl InMemory {
    /// Loads the frames of a split, averaged down by `reduce`, with boxes
    /// scaled by `1 / factor`, and, with `masks`, the class of each output
    /// cell.
    pub fn load(
        ds: &Dataset,
        split: Option<Split>,
        factor: usize,
        reduce: usize,
        masks: bool,
        mut tick: impl FnMut(usize, usize),
    ) -> Result<Self> {
        let recs = ds.split(split);
        let (w, h) = (ds.meta.width / reduce, ds.meta.height / reduce);
        let mut images = Vec::with_capacity(recs.len() * 3 * w * h);
        let mut boxes = Vec::with_capacity(recs.len());
        let mut grids = Vec::new();
        let cell = factor * STRIDE as usize;
        let mut chw = Vec::new();
        let s = 1.0 / factor as f32;
        for (i, r) in recs.iter().enumerate() {
            let rgb = ds.load_rgb(r)?;
            downsample_chw(&rgb, ds.meta.width, ds.meta.height, reduce, &mut chw);
            images.extend_from_slice(&chw);
            boxes.push(r.boxes.iter().map(|b| GtBox { bbox: b.bbox.scaled(s), ..b.clone() }).collect());
            if masks {
                let m = ds.load_mask(r)?;
                grids.push(mask_to_grid(&m, ds.meta.width, ds.meta.height, cell, ds.meta.classes.len()));
            }
            tick(i + 1, recs.len());
        }
        Ok(Self { images, boxes, grids, w, h })
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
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
fn draw(rng: &mut Rng, n: usize, cum: Option<&[f64]>) -> usize {
    match cum {
        Some(c) => {
            let u = rng.unit() * c[c.len() - 1];
            c.partition_point(|&v| v <= u).min(n - 1)
        }
        None => rng.below(n),
    }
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
    mut report: impl FnMut(&TrainProgress),
) -> Result<Detector> {
    tch::manual_seed(cfg.seed as i64);
    let reduce = if cfg.space_to_depth { 1 } else { cfg.factor };
    let seg = cfg.seg_weight > 0.0;
    let data = InMemory::load(ds, Some(Split::Train), cfg.factor, reduce, seg, |_, _| {})?;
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
            || d.meta.frame_width != ds.meta.width
        {
            return Err(Error::Checkpoint(
                "the checkpoint was trained at another input size, network width or size encoding".into(),
            ));
        }
        d
    } else {
        if dir.join("model.safetensors").exists() {
            return Err(Error::Checkpoint(format!(
                "{} already holds a detector: pass --resume to continue it, or choose another --out",
                dir.display()
            )));
        }
        let meta = DetectorMeta {
            classes: ds.meta.classes.clone(),
            frame_width: ds.meta.width,
            frame_height: ds.meta.height,
            factor: cfg.factor,
            space_to_depth: cfg.space_to_depth,
            stem: cfg.stem,
            width: cfg.width,
            log_size: cfg.log_size,
            iterations: 0,
            planned_iterations: cfg.iterations,
            dataset: ds.dir.display().to_string(),
            train_frames: data.len(),
            train_seconds: 0.0,
            last_loss: f64::NAN,
        };
        Detector::new(meta, dev)?
    };
    det.meta.planned_iterations = cfg.iterations;
    det.net.set_bf16(cfg.precision.uses_bf16(dev == Device::Cpu));
    let mut opt = nn::AdamW { wd: cfg.weight_decay, ..Default::default() }.build(&det.vs, cfg.lr)?;
    let mut rng = Rng::new(cfg.seed ^ det.meta.iterations.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let (w, h, b) = (data.w, data.h, cfg.batch);
    let img = 3 * w * h;
    let (oh, ow) = (ds.meta.height / cfg.factor / STRIDE as usize, ds.meta.width / cfg.factor / STRIDE as usize);
    let grid_w = (ds.meta.width / cfg.factor) as f32;
    let classes = det.meta.classes.len();
    let c_in = det.meta.in_channels();
    let grid = (ds.meta.height / cfg.factor) * (ds.meta.width / cfg.factor);
    let mut batch = vec![0u8; b * c_in * grid];
    let mut flipped = vec![0u8; img];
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
        writeln!(csv, "iter,loss,heatmap,size,offset,segment,giou,images_per_s,lr")
            .map_err(|e| Error::io(&csv_path, e))?;
    }
    let mut window = ([0f64; 6], 0u32, Instant::now());
    let t_start = Instant::now();
    let seconds_before = det.meta.train_seconds;
    while det.meta.iterations < cfg.iterations {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        for j in 0..b {
            let k = draw(&mut rng, data.len(), cum.as_deref());
            let mut src = &data.images[k * img..(k + 1) * img];
            let flip = cfg.flip && rng.unit() < 0.5;
            if flip {
                for (drow, srow) in flipped.chunks_exact_mut(w).zip(src.chunks_exact(w)) {
                    drow.iter_mut().zip(srow.iter().rev()).for_each(|(d, s)| *d = *s);
                }
                src = &flipped;
                boxes[j] = data.boxes[k].iter().map(|g| GtBox { bbox: g.bbox.flipped(grid_w), ..g.clone() }).collect();
                if seg {
                    grids[j].clear();
                    for row in data.grids[k].chunks_exact(ow) {
                        grids[j].extend(row.iter().rev());
                    }
                }
            } else {
                boxes[j] = data.boxes[k].clone();
                if seg {
                    grids[j].clone_from(&data.grids[k]);
                }
            }
            let dst = &mut batch[j * c_in * grid..(j + 1) * c_in * grid];
            if cfg.space_to_depth {
                space_to_depth(src, w, h, cfg.factor, &mut folded);
                dst.copy_from_slice(&folded);
            } else {
                dst.copy_from_slice(src);
            }
            gains[j] = 1.0 + cfg.jitter * (2.0 * rng.unit() as f32 - 1.0);
        }
        let mut t = Targets::encode(&boxes, classes, oh, ow);
        if seg {
            let g: Vec<&[u8]> = grids.iter().map(|g| g.as_slice()).collect();
            t = t.with_segment(&g);
        }
        let (gh, gw) = ((ds.meta.height / cfg.factor) as i64, (ds.meta.width / cfg.factor) as i64);
        let x = Tensor::from_slice(&batch).view([b as i64, c_in as i64, gh, gw]).to_device(dev);
        let g = Tensor::from_slice(&gains).view([b as i64, 1, 1, 1]).to_device(dev);
        let x = (x.to_kind(Kind::Float) * g).clamp(0.0, 255.0);
        let lr = lr_at(cfg, det.meta.iterations);
        opt.set_lr(lr);
        let out = det.net.forward(&x, true);
        let l = loss(&out, &t, cfg.seg_weight, cfg.giou_weight);
        let total = l.total.double_value(&[]);
        if !total.is_finite() {
            return Err(Error::NonFinite { iter: det.meta.iterations, loss: total });
        }
        opt.backward_step(&l.total);
        det.meta.iterations += 1;
        let wl = &mut window.0;
        wl[0] += total;
        wl[1] += l.heatmap;
        wl[2] += l.size;
        wl[3] += l.offset;
        wl[4] += l.segment;
        wl[5] += l.giou;
        window.1 += 1;
        let it = det.meta.iterations;
        if it % log_every == 0 || it == cfg.iterations {
            let n = window.1 as f64;
            let mean = window.0.map(|v| v / n);
            let ips = n * b as f64 / window.2.elapsed().as_secs_f64();
            report(&TrainProgress { iter: it, of: cfg.iterations, loss: mean, images_per_s: ips, lr });
            det.meta.last_loss = mean[0];
            let [lt, lh, ls, lo, lg, li] = mean;
            writeln!(csv, "{it},{lt:.5},{lh:.5},{ls:.5},{lo:.5},{lg:.5},{li:.5},{ips:.1},{lr:.3e}")
                .map_err(|e| Error::io(&csv_path, e))?;
            window = ([0f64; 6], 0, Instant::now());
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
