//! `slamdoom detect eval`: AP@0.5 per class, map50 and inference time on a
//! dataset's frames, with the decoding and test-time options as flags;
//! optionally a picture of some frames and every frame's detections.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use slamdoom_core::Precision;
use slamdoom_detect::{Dataset, DetectOptions, Detection, Detector, RoiScore, Split, Suppression};

use super::{bar, load_ensemble, parse_precision, parse_size};

/// Arguments of `slamdoom detect eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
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
}

/// Parses two numbers `A,B`.
fn parse_pair(s: &str) -> std::result::Result<(f64, f64), String> {
    let bad = || format!("'{s}': expected two numbers A,B, e.g. 1,2");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    Ok((a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?))
}

impl EvalArgs {
    /// The detector options these arguments choose, each flag checked
    /// with an error that names it.
    fn options(&self) -> Result<DetectOptions> {
        let nms = match (self.nms, self.soft_nms) {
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
        let quality_power = self.quality_power;
        if !(quality_power >= 0.0 && quality_power.is_finite()) {
            anyhow::bail!("--quality-power wants a finite exponent of at least 0, not {quality_power}");
        }
        let roi_score = match (self.roi_power, self.roi_logit) {
            (Some(p), _) if !(p >= 0.0 && p.is_finite()) => {
                anyhow::bail!("--roi-power wants a finite exponent of at least 0, not {p}")
            }
            (Some(p), _) => Some(RoiScore::Power(p)),
            (None, Some((weight, offset))) => {
                let score = RoiScore::Logit { weight, offset };
                score.validate().context("--roi-logit wants a finite weight of at least 0 and a finite offset")?;
                Some(score)
            }
            (None, None) => None,
        };
        Ok(DetectOptions {
            precision: self.precision,
            flip_test: !self.no_flip_test,
            input: self.input,
            extra_sizes: self.extra_sizes.clone(),
            nms,
            quality_power,
            roi_score,
            relations: !self.no_relations,
            vote: self.vote,
        })
    }
}

/// Evaluates the detector (or ensemble) and prints the report.
pub fn run(a: EvalArgs) -> Result<()> {
    tch::set_num_threads(a.threads.max(1) as i32);
    let mut ds = Dataset::open(&a.data)?;
    let split = match (a.all, a.train) {
        (true, _) => None,
        (false, true) => Some(Split::Train),
        (false, false) => Some(Split::Val),
    };
    if a.every > 1 {
        // Every Nth frame of the split, in the index's order; the rest of
        // the records are left out of this evaluation only.
        let mut n = 0u64;
        ds.records.retain(|r| {
            if split.is_some_and(|s| r.split != s) {
                return false;
            }
            n += 1;
            (n - 1).is_multiple_of(a.every)
        });
    }
    let mut det = load_ensemble(&a.model, &a.ensemble)?;
    det.configure(a.options()?)?;
    warn_unused_relations(&det, a.no_relations);
    let pb = bar(ds.split(split).len() as u64, "frames");
    let (rep, dets) = slamdoom_detect::evaluate_detections(&mut det, &ds, split, |i, _| pb.set_position(i as u64))?;
    pb.finish_and_clear();
    if let Some(path) = &a.vis {
        write_vis(&ds, split, &dets, path)?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = &a.dump {
        write_dump(&ds, split, &dets, path)?;
        eprintln!("wrote {}", path.display());
    }
    if a.json {
        let mut j = serde_json::to_value(&rep)?;
        let opts = det.options();
        j["every"] = a.every.into();
        j["precision"] = if det.is_bf16() { "bf16" } else { "f32" }.into();
        j["flip_test"] = opts.flip_test.into();
        j["input"] = serde_json::json!(det.input_size());
        j["extra_sizes"] = serde_json::json!(opts.extra_sizes);
        j["ensemble"] = serde_json::json!(det.partner_names());
        j["vote_iou"] = serde_json::json!(opts.vote);
        j["depth"] = det.meta.depth.into();
        j["quality_power"] = det.quality_power().into();
        let names = &det.meta.classes;
        // One value for every class, else one per class by name.
        let per_class = |v: Vec<serde_json::Value>| match v.first() {
            Some(f) if v.iter().all(|x| x == f) => f.clone(),
            _ => serde_json::Value::Object(names.iter().cloned().zip(v).collect()),
        };
        let scores = det.roi_scores().map(|p| p.iter().map(serde_json::to_value).collect::<Result<Vec<_>, _>>());
        j["roi_score"] = match scores {
            Some(v) => per_class(v?),
            None => serde_json::Value::Null,
        };
        j["roi_iterations"] = det.meta.roi_iterations.into();
        j["nms"] = match (det.class_sigmas(), det.nms()) {
            (Some(s), _) => serde_json::json!({ "soft_sigma": per_class(s.into_iter().map(Into::into).collect()) }),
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

/// Says so when the checkpoint's relational rescoring is left out because
/// it was fitted on another ensemble's candidates.
fn warn_unused_relations(det: &Detector, switched_off: bool) {
    if let Some(r) = &det.meta.relations
        && !switched_off
        && !det.relations_fit_ensemble()
    {
        let with = |p: &[String]| if p.is_empty() { "the detector alone".to_string() } else { p.join(", ") };
        let ours = if det.options().vote.is_some() {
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
fn write_dump(ds: &Dataset, split: Option<Split>, dets: &[Vec<Detection>], path: &Path) -> Result<()> {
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
fn write_vis(ds: &Dataset, split: Option<Split>, dets: &[Vec<Detection>], path: &Path) -> Result<()> {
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
