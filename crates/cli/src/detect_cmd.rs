//! `slamdoom detect ...`: dataset generation, training and evaluation of the
//! object detector (crate `slamdoom-detect`).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use slamdoom_core::Precision;
use slamdoom_detect::{Dataset, DetectorMeta, GenConfig, LabelRule, Split, Suppression, TrainConfig};

use slamdoom_core::image::parse_wxh;

/// The detector's subcommands.
#[derive(Subcommand, Debug)]
pub enum DetectCmd {
    /// Play episodes and write frames with boxes and masks from the labels buffer.
    Dataset {
        /// Scenario name or .cfg path.
        #[arg(long, default_value = "deathmatch")]
        scenario: String,
        /// Episodes to play (every --val-every-th is held out).
        #[arg(long, default_value_t = 160)]
        episodes: u32,
        /// Output directory.
        #[arg(long, default_value = "data/det")]
        out: PathBuf,
        /// Seed of the first episode.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Keep one frame every this many steps.
        #[arg(long, default_value_t = 4)]
        every: u32,
        /// One episode in this many goes to validation (0: none).
        #[arg(long, default_value_t = 5)]
        val_every: u32,
        /// Stop an episode after this many steps.
        #[arg(long, default_value_t = 1050)]
        max_steps: u32,
        /// Frame size, WIDTHxHEIGHT.
        #[arg(long, default_value = "320x240", value_parser = parse_wxh)]
        resolution: (usize, usize),
        /// Objects with fewer visible pixels are difficult.
        #[arg(long, default_value_t = LabelRule::default().min_pixels)]
        min_pixels: u32,
    },
    /// Train the detector on a dataset's training episodes.
    Train(TrainArgs),
    /// AP@0.5 per class, map50 and inference time on held-out frames.
    Eval {
        /// Dataset directory.
        #[arg(long, default_value = "data/det")]
        data: PathBuf,
        /// Checkpoint directory.
        #[arg(long, default_value = slamdoom_detect::DEFAULT_DIR)]
        model: PathBuf,
        /// Evaluate every frame of the dataset, not only its validation episodes
        /// (for a dataset made from another scenario).
        #[arg(long)]
        all: bool,
        /// Evaluate the dataset's training frames instead of its validation
        /// episodes (how well the detector fits what it learnt from: a gap
        /// to the held-out map50 is overfitting, none is underfitting).
        #[arg(long, conflicts_with = "all")]
        train: bool,
        /// Evaluate every Nth of those frames only (a quick look at a large
        /// split; 1: all of them).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
        every: u64,
        /// Torch threads for the timed detections.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Write a PNG of 8 evaluated frames: ground truth white (difficult
        /// grey), detections scoring >= 0.3 in their class colour.
        #[arg(long)]
        vis: Option<PathBuf>,
        /// Write every evaluated frame's detections (score >= 0.01, at most
        /// 100) as JSON lines `{"frame": ..., "detections": [...]}`, for
        /// error analysis.
        #[arg(long)]
        dump: Option<PathBuf>,
        /// Decoding: greedy per-class box NMS at this IoU (0.5 was the
        /// default before Soft-NMS), or 0 for CenterNet's 3x3 heatmap peaks
        /// only (default: Gaussian Soft-NMS, see --soft-nms).
        #[arg(long, conflicts_with = "soft_nms")]
        nms: Option<f32>,
        /// Decoding: Gaussian Soft-NMS of this sigma for every class (the
        /// default: the checkpoint's per-class sigmas from `detect tune`,
        /// else 0.3 for a detector with a second stage, 0.5 for one
        /// without).
        #[arg(long)]
        soft_nms: Option<f32>,
        /// Detect at this input size WxH (frames area-resampled to it)
        /// instead of the one the detector was trained for.
        #[arg(long, value_parser = parse_size)]
        input: Option<[usize; 2]>,
        /// Multi-scale test: detect at these input sizes WxH too (comma
        /// separated, e.g. 192x144,256x192), every size's candidates pooled
        /// before rescoring and suppression; one network pass (or flip
        /// pair) a size more.
        #[arg(long, value_parser = parse_size, value_delimiter = ',')]
        extra_sizes: Vec<[usize; 2]>,
        /// Ensemble test: the candidates of these further checkpoints
        /// (comma separated; each at its own input size, with its own
        /// second stage) pooled with the model's before its rescoring and
        /// suppression; their networks' passes more.
        #[arg(long, value_delimiter = ',')]
        ensemble: Vec<PathBuf>,
        /// Fuse the ensemble's candidates by a vote at this IoU (each
        /// candidate's score averaged with its best match of each other
        /// detector, weighted boxes fusion's rule; its box their
        /// score-weighted mean) instead of pooling them as they are.
        #[arg(long, requires = "ensemble")]
        vote: Option<f32>,
        /// Exponent of the box quality in the detection score, for a
        /// detector trained with the quality head (score = heatmap x
        /// quality^P; 0: the heatmap alone).
        #[arg(long, default_value_t = slamdoom_detect::DEFAULT_QUALITY_POWER)]
        quality_power: f64,
        /// Second-stage scoring for every class, for a detector trained with
        /// one: score x IoU^P (0: scores kept). Default: the checkpoint's
        /// per-class decoding from `detect tune`, else the odds form of
        /// --roi-logit 1,2.
        #[arg(long, conflicts_with = "roi_logit")]
        roi_power: Option<f64>,
        /// Second-stage scoring for every class, WEIGHT,OFFSET:
        /// sigmoid(logit score + WEIGHT x logit IoU + OFFSET) (the default
        /// is 1,2; 0,0 keeps the scores).
        #[arg(long, value_parser = parse_pair)]
        roi_logit: Option<(f64, f64)>,
        /// No flip test (on by default: the frame and its mirror image are
        /// detected together, their heatmaps and box sizes averaged).
        #[arg(long)]
        no_flip_test: bool,
        /// Leave out the checkpoint's relational rescoring (`detect tune
        /// --relations`): the second stage's scoring alone.
        #[arg(long)]
        no_relations: bool,
        /// Inference arithmetic: f32, bf16 (mixed) or auto (bf16 on a CPU
        /// with native bf16).
        #[arg(long, default_value = "auto", value_parser = parse_precision)]
        precision: Precision,
    },
    /// Choose each class's Soft-NMS sigma and second-stage power on frames
    /// apart from the held-out ones, and write them into the checkpoint
    /// (`detect eval` then decodes with them).
    Tune {
        /// Dataset directory of tuning frames, e.g. `slamdoom detect dataset
        /// --seed 1001 --episodes 20 --val-every 0 --out data/det-tune`
        /// (episodes neither training nor the held-out split holds).
        #[arg(long, default_value = "data/det-tune")]
        data: PathBuf,
        /// Checkpoint directory.
        #[arg(long, default_value = slamdoom_detect::DEFAULT_DIR)]
        model: PathBuf,
        /// Tune on the dataset's validation episodes only, not on all its
        /// frames.
        #[arg(long)]
        val: bool,
        /// Soft-NMS sigmas to try, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = slamdoom_detect::TuneGrid::default().sigmas)]
        sigmas: Vec<f32>,
        /// Second-stage powers to try (score x IoU^P), comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = slamdoom_detect::TuneGrid::POWERS)]
        powers: Vec<f64>,
        /// Second-stage logit offsets to try (sigmoid(logit score + logit
        /// IoU + OFFSET)), comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = slamdoom_detect::TuneGrid::OFFSETS)]
        offsets: Vec<f64>,
        /// Fit the relational rescoring instead (a small MLP scoring each
        /// candidate from its neighbours' boxes and scores, applied after
        /// the second stage; see the detect crate's `relate` module) and
        /// choose its offset; the sigmas are left as they are.
        #[arg(long)]
        relations: bool,
        /// Offsets of the relational rescoring's logit to try,
        /// comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = [-1.0f32, 0.0, 1.0, 2.0])]
        relation_offsets: Vec<f32>,
        /// Passes of the relational rescoring's fit over the candidates.
        #[arg(long, default_value_t = 16)]
        relation_epochs: usize,
        /// Ensemble: the candidates of these further checkpoints (comma
        /// separated) pooled with the model's, as `detect eval
        /// --ensemble`; a relational rescoring fitted on them applies only
        /// with the same ensemble; the grid of decodings only with
        /// --dry-run (a written decoding would apply to the detector
        /// alone too).
        #[arg(long, value_delimiter = ',')]
        ensemble: Vec<PathBuf>,
        /// Print the choice and the scores without writing the checkpoint.
        #[arg(long)]
        dry_run: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Arguments of `slamdoom detect train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Dataset directory.
    #[arg(long, default_value = "data/det")]
    data: PathBuf,
    /// Checkpoint directory.
    #[arg(long, default_value = slamdoom_detect::DEFAULT_DIR)]
    out: PathBuf,
    /// Iterations (batches of --batch images).
    #[arg(long, default_value_t = TrainConfig::default().iterations)]
    iterations: u64,
    /// Images per batch.
    #[arg(long, default_value_t = TrainConfig::default().batch)]
    batch: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    lr: f64,
    /// Frame pixels per input pixel (2: 320x240 -> 160x120).
    #[arg(long, default_value_t = TrainConfig::default().factor)]
    factor: usize,
    /// Detection size WxH: frames are area-resampled to it (default
    /// 224x168). `--input none` averages them down by --factor instead
    /// (with `--scales none --crop none`).
    #[arg(long, value_parser = parse_opt_size)]
    input: Option<MaybeSize>,
    /// Train on random WxH crops of each (rescaled) image: the training
    /// cost of the crop, detection at --input (default 160x120; `none`:
    /// whole images).
    #[arg(long, value_parser = parse_opt_size)]
    crop: Option<MaybeSize>,
    /// Progressive resizing: train the first --early-fraction of the
    /// iterations on smaller random WxH crops (e.g. 128x96; default: none,
    /// --crop throughout).
    #[arg(long, value_parser = parse_size)]
    early_crop: Option<[usize; 2]>,
    /// Share of the iterations, from the first, on --early-crop.
    #[arg(long, default_value_t = TrainConfig::default().early_fraction)]
    early_fraction: f64,
    /// Scale augmentation: sizes WxH, each training image resampled to one
    /// of them, then cropped to --crop (default 160x120,192x144,224x168,256x192;
    /// `none`: the --input size only).
    #[arg(long, value_parser = parse_opt_size, value_delimiter = ',')]
    scales: Option<Vec<MaybeSize>>,
    /// No dilated context block at stride 16 (on by default).
    #[arg(long)]
    no_context: bool,
    /// Give the box outputs (sizes, offsets, box quality) their own 3x3
    /// layer beside the heatmap's (a decoupled head).
    #[arg(long)]
    box_head: bool,
    /// Depthwise separable stride-1 3x3 layers (a depthwise 3x3 and a
    /// pointwise 1x1): 2.2x faster detection in f32, but map50 0.58
    /// against 0.75 at 4,000 iterations (results/detect-screens-avx2.json).
    #[arg(long)]
    separable: bool,
    /// RGB only: no depth-buffer input plane (by default the network reads
    /// the depth buffer as a fourth plane, which needs a dataset written
    /// with depth and the depth buffer at detection; space-to-depth, the
    /// stem and the segmentation loss are RGB only).
    #[arg(long)]
    no_depth: bool,
    /// Output stride of the heatmaps: 4, or 2 for a finer grid that keeps
    /// apart objects of one class whose centres lie a few pixels apart.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u8).range(2..=4))]
    stride: u8,
    /// Feed whole frames folded into channels (space-to-depth) instead of
    /// averaging them down by --factor (slower: 9.9 vs 7.3 ms per frame).
    #[arg(long)]
    space_to_depth: bool,
    /// A stride-1 3x3 stem on the full-resolution frame folded into
    /// channels (implies --space-to-depth).
    #[arg(long)]
    stem: bool,
    /// Channel width multiplier of the network (1: 16-32-64-128; compute
    /// grows with its square).
    #[arg(long, default_value_t = TrainConfig::default().width)]
    width: f64,
    /// Regress ln(box size) instead of the size in cells (a relative error,
    /// as IoU counts it).
    #[arg(long)]
    log_size: bool,
    /// Weight of the auxiliary segmentation loss on the masks (0: off).
    #[arg(long, default_value_t = TrainConfig::default().seg_weight)]
    seg_weight: f64,
    /// Weight of a GIoU loss on the regressed boxes (0: off).
    #[arg(long, default_value_t = TrainConfig::default().giou_weight)]
    giou_weight: f64,
    /// Weight of the box-quality loss: above 0 the network gets a head
    /// that predicts each cell's box IoU, used to rescore detections (0: no
    /// head, the detectors before it).
    #[arg(long, default_value_t = TrainConfig::default().quality_weight)]
    quality_weight: f64,
    /// Weigh the quality loss at each cell by the cell's class score (the
    /// cells decoding ranks), not every cell of a box alike.
    #[arg(long)]
    quality_by_score: bool,
    /// Repeat-factor sampling threshold t: images of classes shown in
    /// fewer than a share t of the training images are drawn more often
    /// (0: uniform).
    #[arg(long, default_value_t = TrainConfig::default().repeat_threshold)]
    repeat_threshold: f64,
    /// Decay of an exponential moving average of the weights, saved as
    /// the model (0: off; the raw weights go to train-state.safetensors).
    #[arg(long, default_value_t = TrainConfig::default().ema)]
    ema: f64,
    /// Iterations of the second stage (a head that rescores each candidate
    /// box by the IoU it reads in the box's features), trained after the
    /// detector with the detector frozen (0: none). With --resume on a
    /// finished detector, only this stage trains.
    #[arg(long, default_value_t = TrainConfig::default().roi_iterations)]
    roi_iterations: u64,
    /// Peak learning rate of the second stage.
    #[arg(long, default_value_t = TrainConfig::default().roi_lr)]
    roi_lr: f64,
    /// A new second stage reads the input image over each box too (8x8
    /// samples of every plane), not only the features.
    #[arg(long)]
    roi_pixels: bool,
    /// What a new second stage learns about each box: iou (its IoU with
    /// the best object of its class) or hit (whether that IoU reaches 0.5).
    #[arg(long, default_value = "iou", value_parser = parse_roi_target)]
    roi_target: slamdoom_detect::RoiTarget,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Continue the checkpoint in --out.
    #[arg(long)]
    resume: bool,
    /// Torch threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// cpu, cuda or auto.
    #[arg(long, default_value = "auto")]
    device: String,
    /// Training arithmetic: f32, bf16 (mixed) or auto (bf16 on a CPU with
    /// native bf16).
    #[arg(long, default_value = "auto", value_parser = parse_precision)]
    precision: Precision,
}

/// Parses a size WxH.
pub fn parse_size(s: &str) -> std::result::Result<[usize; 2], String> {
    slamdoom_core::image::parse_wxh(s).map(|(w, h)| [w, h])
}

/// A size WxH, or `none`.
#[derive(Clone, Copy, Debug)]
pub struct MaybeSize(pub Option<[usize; 2]>);

/// Parses a size WxH or `none`.
pub fn parse_opt_size(s: &str) -> std::result::Result<MaybeSize, String> {
    if s == "none" { Ok(MaybeSize(None)) } else { parse_size(s).map(|v| MaybeSize(Some(v))) }
}

/// Parses two numbers `A,B`.
pub fn parse_pair(s: &str) -> std::result::Result<(f64, f64), String> {
    let bad = || format!("'{s}': expected two numbers A,B, e.g. 1,2");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    Ok((a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?))
}

/// Parses a second stage's target: `iou` or `hit`.
pub fn parse_roi_target(s: &str) -> std::result::Result<slamdoom_detect::RoiTarget, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("unknown second-stage target '{s}' (iou or hit)"))
}

/// Parses f32, bf16 or auto.
pub fn parse_precision(s: &str) -> std::result::Result<Precision, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("'{s}': expected f32, bf16 or auto"))
}

impl TrainArgs {
    /// The training settings these arguments choose.
    fn config(&self) -> TrainConfig {
        let d = TrainConfig::default();
        // Space-to-depth and the segmentation loss take whole frames at a
        // whole factor: no resampling, crops or scales unless asked for.
        let plain = self.space_to_depth || self.stem || self.seg_weight > 0.0;
        TrainConfig {
            iterations: self.iterations,
            batch: self.batch,
            lr: self.lr,
            factor: self.factor,
            space_to_depth: self.space_to_depth || self.stem,
            stem: self.stem,
            input: self.input.map_or(if plain { None } else { d.input }, |m| m.0),
            crop: self.crop.map_or(if plain { None } else { d.crop }, |m| m.0),
            early_crop: self.early_crop,
            early_fraction: self.early_fraction,
            scales: match &self.scales {
                Some(v) => v.iter().filter_map(|m| m.0).collect(),
                None if plain => Vec::new(),
                None => d.scales.clone(),
            },
            context: !self.no_context,
            stride: self.stride as usize,
            width: self.width,
            log_size: self.log_size,
            seg_weight: self.seg_weight,
            giou_weight: self.giou_weight,
            quality_weight: self.quality_weight,
            quality_by_score: self.quality_by_score,
            box_head: self.box_head,
            separable: self.separable,
            depth: !self.no_depth && !plain,
            repeat_threshold: self.repeat_threshold,
            seed: self.seed,
            ema: self.ema,
            roi_iterations: self.roi_iterations,
            roi_lr: self.roi_lr,
            roi_pixels: self.roi_pixels,
            roi_target: self.roi_target,
            precision: self.precision,
            ..TrainConfig::default()
        }
    }
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let tpl = format!("{what} {{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {{per_sec}} {{msg}}");
    pb.set_style(ProgressStyle::with_template(&tpl).unwrap_or_else(|_| ProgressStyle::default_bar()));
    pb
}

/// Runs a detect subcommand; `stop` is raised by Ctrl-C.
pub fn run(cmd: DetectCmd, stop: &AtomicBool) -> Result<()> {
    match cmd {
        DetectCmd::Dataset { scenario, episodes, out, seed, every, val_every, max_steps, resolution, min_pixels } => {
            let cfg = GenConfig {
                scenario,
                episodes,
                seed,
                every,
                val_every,
                max_steps,
                width: resolution.0,
                height: resolution.1,
                rule: LabelRule { min_pixels, ..LabelRule::default() },
            };
            eprintln!("playing {episodes} episodes of {} into {}", cfg.scenario, out.display());
            let pb = bar(episodes as u64, "episodes");
            let metas = slamdoom_detect::generate(&cfg, &out, |p| {
                pb.set_position(p.episodes as u64);
                pb.set_message(format!("{} frames, {} boxes", p.frames, p.boxes));
            })?;
            pb.finish_and_clear();
            let ds = Dataset::open(&out)?;
            let count = |s: Split| ds.records.iter().filter(|r| r.split == s).count();
            let boxes: usize = ds.records.iter().map(|r| r.boxes.len()).sum();
            let hard: usize = ds.records.iter().map(|r| r.boxes.iter().filter(|b| b.difficult).count()).sum();
            eprintln!(
                "wrote {}: {} episodes, {} train + {} val frames, {} boxes ({} difficult)",
                out.display(),
                metas.len(),
                count(Split::Train),
                count(Split::Val),
                boxes,
                hard
            );
            Ok(())
        }
        DetectCmd::Train(a) => {
            if a.threads > 0 {
                tch::set_num_threads(a.threads as i32);
            }
            let dev = crate::train::device(&a.device)?;
            let ds = Dataset::open(&a.data)?;
            let cfg = a.config();
            let (data, out, iterations, batch, resume) = (&a.data, &a.out, a.iterations, a.batch, a.resume);
            eprintln!(
                "training on {} ({} train frames) into {}, {} iterations of {} images, {} torch threads",
                data.display(),
                ds.split(Some(Split::Train)).len(),
                out.display(),
                iterations,
                batch,
                tch::get_num_threads()
            );
            eprintln!("loading the training frames");
            let frames = slamdoom_detect::training_frames(&ds, &cfg)?;
            let pb = bar(iterations, "iterations");
            let mut det = slamdoom_detect::train_on(&ds, &frames, &cfg, out, resume, dev, stop, |p| {
                pb.set_position(p.iter);
                let [t, h, s, o, g, iou, q] = p.loss;
                let line = format!(
                    "loss {t:.3} (heat {h:.3} size {s:.3} off {o:.3} seg {g:.3} giou {iou:.3} quality {q:.3}) {:.0} \
                     img/s lr {:.1e}",
                    p.images_per_s, p.lr
                );
                if pb.is_hidden() && p.iter % 500 == 0 {
                    eprintln!("[detect train] {}/{} {line}", p.iter, p.of);
                }
                pb.set_message(line);
            })?;
            pb.finish_and_clear();
            let stage1_done = det.meta.iterations >= det.meta.planned_iterations;
            if stage1_done && cfg.roi_iterations > det.meta.roi_iterations && !stop.load(Ordering::Relaxed) {
                eprintln!(
                    "second stage: {} iterations of {batch} frames, the detector frozen, {} target",
                    cfg.roi_iterations,
                    cfg.roi_target.name()
                );
                let pb = bar(cfg.roi_iterations, "second stage");
                slamdoom_detect::train_roi_on(&ds, Some(&frames), &cfg, out, &mut det, dev, stop, |p| {
                    pb.set_position(p.iter);
                    let line = format!(
                        "loss {:.3} {:.0} boxes/frame {:.0} img/s lr {:.1e}",
                        p.loss, p.boxes_per_image, p.images_per_s, p.lr
                    );
                    if pb.is_hidden() && p.iter % 500 == 0 {
                        eprintln!("[detect train roi] {}/{} {line}", p.iter, p.of);
                    }
                    pb.set_message(line);
                })?;
                pb.finish_and_clear();
            }
            let m: &DetectorMeta = &det.meta;
            eprintln!(
                "{} at iteration {}/{} after {:.0} s (loss {:.3}){}",
                out.display(),
                m.iterations,
                m.planned_iterations,
                m.train_seconds,
                m.last_loss,
                if m.iterations < m.planned_iterations { ": interrupted, continue with --resume" } else { "" }
            );
            if m.roi_head {
                let left =
                    if m.roi_iterations < cfg.roi_iterations { ": interrupted, continue with --resume" } else { "" };
                eprintln!("second stage at iteration {}/{}{left}", m.roi_iterations, cfg.roi_iterations);
            }
            Ok(())
        }
        DetectCmd::Eval {
            data,
            model,
            all,
            train,
            every,
            threads,
            json,
            vis,
            dump,
            nms,
            soft_nms,
            input,
            extra_sizes,
            ensemble,
            vote,
            quality_power,
            roi_power,
            roi_logit,
            no_flip_test,
            no_relations,
            precision,
        } => {
            tch::set_num_threads(threads.max(1) as i32);
            let mut ds = Dataset::open(&data)?;
            let split = match (all, train) {
                (true, _) => None,
                (false, true) => Some(Split::Train),
                (false, false) => Some(Split::Val),
            };
            if every > 1 {
                // Every Nth frame of the split, in the index's order; the
                // rest of the records are left out of this evaluation only.
                let mut n = 0u64;
                ds.records.retain(|r| {
                    if split.is_some_and(|s| r.split != s) {
                        return false;
                    }
                    n += 1;
                    (n - 1).is_multiple_of(every)
                });
            }
            let mut det = load_ensemble(&model, &ensemble)?;
            det.set_precision(precision);
            det.set_input(input)?;
            det.set_extra_sizes(&extra_sizes)?;
            det.set_vote(vote)?;
            let how = match (nms, soft_nms) {
                (Some(iou), _) if !(0.0..=1.0).contains(&iou) => {
                    anyhow::bail!("--nms wants an IoU in 0..=1 (0: heatmap peaks only), not {iou}")
                }
                (Some(0.0), _) => Some(Suppression::Peaks),
                (Some(iou), _) => Some(Suppression::Greedy { iou }),
                (None, Some(sigma)) if !(sigma > 0.0 && sigma.is_finite()) => {
                    anyhow::bail!("--soft-nms wants a Gaussian sigma above 0, not {sigma}")
                }
                (None, Some(sigma)) => Some(Suppression::Soft { sigma }),
                (None, None) => None,
            };
            if let Some(how) = how {
                det.set_nms(how);
            }
            if !(quality_power >= 0.0 && quality_power.is_finite()) {
                anyhow::bail!("--quality-power wants a finite exponent of at least 0, not {quality_power}");
            }
            det.set_quality_power(quality_power);
            if let Some(roi_power) = roi_power {
                if !(roi_power >= 0.0 && roi_power.is_finite()) {
                    anyhow::bail!("--roi-power wants a finite exponent of at least 0, not {roi_power}");
                }
                det.set_roi_power(roi_power);
            }
            if let Some((weight, offset)) = roi_logit {
                let score = slamdoom_detect::RoiScore::Logit { weight, offset };
                score.validate().context("--roi-logit wants a finite weight of at least 0 and a finite offset")?;
                det.set_roi_score(score);
            }
            if no_flip_test {
                det.set_flip_test(false);
            }
            if no_relations {
                det.set_relations(false);
            }
            warn_unused_relations(&det, no_relations);
            let pb = bar(ds.split(split).len() as u64, "frames");
            let (rep, dets) =
                slamdoom_detect::evaluate_detections(&mut det, &ds, split, |i, _| pb.set_position(i as u64))?;
            pb.finish_and_clear();
            if let Some(path) = vis {
                write_vis(&ds, split, &dets, &path)?;
                eprintln!("wrote {}", path.display());
            }
            if let Some(path) = dump {
                write_dump(&ds, split, &dets, &path)?;
                eprintln!("wrote {}", path.display());
            }
            if json {
                let mut j = serde_json::to_value(&rep)?;
                j["every"] = every.into();
                j["precision"] = if det.is_bf16() { "bf16" } else { "f32" }.into();
                j["flip_test"] = det.flip_test().into();
                j["input"] = serde_json::json!([det.meta.input_width(), det.meta.input_height()]);
                j["extra_sizes"] = serde_json::json!(det.extra_sizes());
                j["ensemble"] = serde_json::json!(det.partner_names());
                j["vote_iou"] = serde_json::json!(det.vote_iou());
                j["stride"] = det.meta.stride.into();
                j["depth"] = det.meta.depth.into();
                j["quality_power"] = det.quality_power().into();
                let names = &det.meta.classes;
                // One value for every class, else one per class by name.
                let per_class = |v: Vec<serde_json::Value>| match v.first() {
                    Some(f) if v.iter().all(|x| x == f) => f.clone(),
                    _ => serde_json::Value::Object(names.iter().cloned().zip(v).collect()),
                };
                let scores =
                    det.roi_scores().map(|p| p.iter().map(serde_json::to_value).collect::<Result<Vec<_>, _>>());
                j["roi_score"] = match scores {
                    Some(v) => per_class(v?),
                    None => serde_json::Value::Null,
                };
                j["roi_iterations"] = det.meta.roi_iterations.into();
                j["roi_pixels"] = det.meta.roi_pixels.into();
                j["roi_target"] = det.meta.roi_target.name().into();
                j["nms"] = match (det.class_sigmas(), det.nms()) {
                    (Some(s), _) => {
                        serde_json::json!({ "soft_sigma": per_class(s.into_iter().map(Into::into).collect()) })
                    }
                    (None, Suppression::Peaks) => "peaks".into(),
                    (None, Suppression::Greedy { iou }) => iou.into(),
                    (None, Suppression::Soft { sigma }) => serde_json::json!({ "soft_sigma": sigma }),
                };
                j["tuned_decoding"] = det.meta.decoding.is_some().into();
                // The relational rescoring in use: its offset, else null.
                j["relations_offset"] = det.relations().map(|r| r.offset).into();
                println!("{}", serde_json::to_string_pretty(&j)?);
            } else {
                println!("map50 {:.4} on {} frames ({})", rep.map50, rep.images, rep.split);
                for (k, v) in &rep.ap50 {
                    let ap = v.map_or("-".to_string(), |a| format!("{a:.4}"));
                    println!("  {k:<10} AP50 {ap}  ({} objects)", rep.positives[k]);
                }
                let o = &rep.at_03;
                println!(
                    "class-agnostic AP50 {:.4}; at score 0.3: recall small {:.3} medium {:.3} large {:.3}, precision {:.3}",
                    rep.ap50_class_agnostic, o.recall_small, o.recall_medium, o.recall_large, o.precision
                );
                println!("infer {:.2} ms median, {:.2} p95, {} thread(s)", rep.infer_ms, rep.infer_ms_p95, rep.threads);
            }
            Ok(())
        }
        DetectCmd::Tune {
            data,
            model,
            val,
            sigmas,
            powers,
            offsets,
            relations,
            relation_offsets,
            relation_epochs,
            ensemble,
            dry_run,
            json,
        } => {
            if !ensemble.is_empty() && !relations && !dry_run {
                // A per-class decoding is not tagged with the ensemble it
                // was chosen on, so written into the checkpoint it would
                // decode the detector alone too.
                anyhow::bail!(
                    "detect tune --ensemble chooses a decoding for pooled candidates, which the checkpoint cannot \
                     tell from its own: add --dry-run to score the grid, or --relations to fit a rescoring tagged \
                     with the ensemble"
                );
            }
            let ds = Dataset::open(&data)?;
            let mut det = load_ensemble(&model, &ensemble)?;
            det.set_precision(Precision::Auto);
            if relations {
                let split = if val { Some(Split::Val) } else { None };
                let frames = ds.split(split).len();
                eprintln!(
                    "fitting the relational rescoring of {} on {frames} frames of {}",
                    model.display(),
                    data.display()
                );
                let pb = bar((frames + relation_offsets.len() + 2) as u64, "frames, then the fit and offsets");
                let (rel, rep) = slamdoom_detect::fit_relations(
                    &mut det,
                    &ds,
                    split,
                    &relation_offsets,
                    relation_epochs,
                    |i, _| pb.set_position(i as u64),
                )?;
                pb.finish_and_clear();
                if json {
                    println!("{}", serde_json::to_string_pretty(&rep)?);
                } else {
                    println!("map50 on {} frames ({}): before {:.4}", rep.images, rep.split, rep.before_map50);
                    for p in &rep.offsets {
                        println!("  relations, offset {:>4}: {:.4}", p.offset, p.map50);
                    }
                    println!(
                        "  chosen offset {} ({} candidates, {} passes)",
                        rep.chosen_offset, rep.candidates, rep.epochs
                    );
                }
                if dry_run {
                    eprintln!("dry run: {} left as it was", model.display());
                } else {
                    det.meta.relations = Some(rel);
                    det.meta.validate()?;
                    det.meta.write(&model)?;
                    eprintln!("wrote the relational rescoring into {}", model.join("detector.json").display());
                }
                return Ok(());
            }
            let grid = slamdoom_detect::TuneGrid::new(sigmas, &powers, &offsets);
            let split = if val { Some(Split::Val) } else { None };
            let same = std::fs::canonicalize(&data).ok() == std::fs::canonicalize(&det.meta.dataset).ok();
            if same {
                eprintln!(
                    "warning: {} is the detector's training dataset: {}",
                    data.display(),
                    if val {
                        "its held-out episodes then score a decoding chosen on them"
                    } else {
                        "its training frames score the second stage too well"
                    }
                );
            }
            let frames = ds.split(split).len();
            eprintln!("tuning the decoding of {} on {frames} frames of {}", model.display(), data.display());
            let points = grid.sigmas.len() * if det.roi().is_some() { grid.scores.len() } else { 1 };
            let pb = bar((frames + points + 2) as u64, "frames, then settings");
            let rep = slamdoom_detect::tune(&mut det, &ds, split, &grid, |i, _| pb.set_position(i as u64))?;
            pb.finish_and_clear();
            if !dry_run {
                det.meta.decoding = Some(rep.chosen.clone());
                det.meta.validate()?;
                det.meta.write(&model)?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&rep)?);
            } else {
                let b = &rep.uniform_best;
                let power = |p: Option<slamdoom_detect::RoiScore>| match p {
                    None => "-".to_string(),
                    Some(slamdoom_detect::RoiScore::Power(p)) => format!("x IoU^{p}"),
                    Some(slamdoom_detect::RoiScore::Logit { weight, offset }) => format!("logit {weight},{offset}"),
                };
                println!("map50 on {} frames ({}): before {:.4}", rep.images, rep.split, rep.before_map50);
                println!(
                    "  best setting for all classes: sigma {} scoring {}: {:.4}",
                    b.soft_sigma,
                    power(b.roi_score),
                    b.map50
                );
                println!("  chosen per class: {:.4}", rep.chosen_map50);
                for (k, c) in &rep.chosen {
                    let ap = rep.chosen_ap50[k].map_or("-".to_string(), |a| format!("{a:.4}"));
                    println!(
                        "    {k:<10} sigma {:<5} scoring {:<12} AP50 {ap}",
                        c.soft_sigma,
                        power(det.roi().map(|_| c.roi_score))
                    );
                }
            }
            if dry_run {
                eprintln!("dry run: {} left as it was", model.display());
            } else {
                eprintln!("wrote the per-class decoding into {}", model.join("detector.json").display());
            }
            Ok(())
        }
    }
}

/// Loads the detector in `model` and, for an ensemble test, the further
/// ones in `partners` (see `Detector::add_partner`).
fn load_ensemble(model: &std::path::Path, partners: &[PathBuf]) -> Result<slamdoom_detect::Detector> {
    let load = |dir: &std::path::Path| {
        slamdoom_detect::Detector::load(dir, tch::Device::Cpu)
            .with_context(|| format!("loading the detector from {}", dir.display()))
    };
    let mut det = load(model)?;
    for dir in partners {
        det.add_partner(load(dir)?).with_context(|| format!("adding {} to the ensemble", dir.display()))?;
    }
    Ok(det)
}

/// Says so when the checkpoint's relational rescoring is left out because
/// it was fitted on another ensemble's candidates.
fn warn_unused_relations(det: &slamdoom_detect::Detector, switched_off: bool) {
    if let Some(r) = &det.meta.relations
        && !switched_off
        && !det.relations_fit_ensemble()
    {
        let with = |p: &[String]| if p.is_empty() { "the detector alone".to_string() } else { p.join(", ") };
        let ours = if det.vote_iou().is_some() {
            format!("{} fused by a vote", with(&det.partner_names()))
        } else {
            with(&det.partner_names())
        };
        eprintln!(
            "warning: the checkpoint's relational rescoring was fitted with {} pooled in, not {ours}: left out",
            with(&r.partners)
        );
    }
}

/// One JSON line per evaluated frame: its file and its detections.
fn write_dump(
    ds: &Dataset,
    split: Option<Split>,
    dets: &[Vec<slamdoom_detect::Detection>],
    path: &std::path::Path,
) -> Result<()> {
    use std::io::Write;
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    for (r, d) in ds.split(split).iter().zip(dets) {
        let line = serde_json::json!({ "frame": r.frame, "detections": d });
        writeln!(out, "{line}").with_context(|| format!("writing {}", path.display()))?;
    }
    out.flush().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Eight frames spread over the evaluated ones (those with objects to
/// find, if any), annotated, tiled 4 x 2.
fn write_vis(
    ds: &Dataset,
    split: Option<Split>,
    dets: &[Vec<slamdoom_detect::Detection>],
    path: &std::path::Path,
) -> Result<()> {
    let recs = ds.split(split);
    let mut with: Vec<usize> = (0..recs.len()).filter(|&i| recs[i].boxes.iter().any(|b| !b.difficult)).collect();
    if with.is_empty() {
        with = (0..recs.len()).collect();
    }
    let n = with.len().min(8);
    let (w, h) = (ds.meta.width, ds.meta.height);
    let mut tiles = Vec::with_capacity(n);
    for k in 0..n {
        let i = with[k * with.len() / n.max(1)];
        let rgb = ds.load_rgb(recs[i])?;
        tiles.push(slamdoom_detect::vis::annotate(&rgb, w, h, &recs[i].boxes, &dets[i], 0.3));
    }
    let (img, gw, gh) = slamdoom_detect::vis::grid(&tiles, w, h, 4);
    image::save_buffer(path, &img, gw as u32, gh as u32, image::ExtendedColorType::Rgb8)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
