//! Evaluation: AP@0.5 per class and their mean on a dataset's held-out
//! frames, and the time of one detection on one core.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::Serialize;

use crate::ap::{Detection, mean_ap};
use crate::boxes::GtBox;
use crate::dataset::{Dataset, Split};
use crate::detector::Detector;
use crate::error::{Error, Result};

/// Detections kept per image for the AP (VOC-style evaluations keep the
/// low-scoring tail: it only adds recall).
pub const EVAL_TOP_K: usize = 100;
/// Lowest score kept for the AP.
pub const EVAL_MIN_SCORE: f32 = 0.01;

/// What `slamdoom detect eval --json` prints.
#[derive(Debug, Serialize)]
pub struct EvalReport {
    /// Mean of the per-class APs at IoU 0.5 (classes with ground truth).
    pub map50: f64,
    /// AP@0.5 per class (`null`: no ground truth of that class).
    pub ap50: BTreeMap<String, Option<f64>>,
    /// Non-difficult objects per class.
    pub positives: BTreeMap<String, usize>,
    /// AP@0.5 with every class merged into one (localisation alone: the
    /// gap to `map50` is class confusion).
    pub ap50_class_agnostic: f64,
    /// Mean per-class AP at IoU 0.3 (the gap to `map50` is box precision:
    /// objects found, boxes too loose for IoU 0.5).
    pub map30: f64,
    /// Class-agnostic AP at IoU 0.3.
    pub ap30_class_agnostic: f64,
    /// At the operating point (score >= 0.3): recall of non-difficult
    /// objects by visible box area in frame pixels, and precision.
    pub at_03: OperatingPoint,
    /// Difficult objects (ignored) in the frames.
    pub difficult: usize,
    /// Frames evaluated.
    pub images: usize,
    /// Which frames: "val", "train" or "all".
    pub split: String,
    /// Dataset directory.
    pub data: String,
    /// Median milliseconds of one detection (downsampling, network,
    /// decoding) on one frame, batch 1.
    pub infer_ms: f64,
    /// 95th percentile of the same.
    pub infer_ms_p95: f64,
    /// Torch threads during the timing.
    pub threads: i32,
    /// Training iterations of the checkpoint.
    pub iterations: u64,
}

/// Recall by object size and precision at one score threshold.
#[derive(Debug, Serialize)]
pub struct OperatingPoint {
    /// Recall of boxes under 100 pixels of area.
    pub recall_small: f64,
    /// Recall of boxes of 100-400 pixels.
    pub recall_medium: f64,
    /// Recall of boxes over 400 pixels.
    pub recall_large: f64,
    /// Share of detections at the threshold that match an object (or a
    /// difficult one) of their class at IoU 0.5.
    pub precision: f64,
}

/// Greedy matching at one threshold (best score first, IoU >= 0.5, class
/// aware), summarised by size.
fn operating_point(gts: &[&[GtBox]], dets: &[Vec<Detection>], min_score: f32) -> OperatingPoint {
    let (mut found, mut total) = ([0usize; 3], [0usize; 3]);
    let (mut tp, mut n) = (0usize, 0usize);
    for (g, d) in gts.iter().zip(dets) {
        let mut used = vec![false; g.len()];
        let mut d: Vec<&Detection> = d.iter().filter(|d| d.score >= min_score).collect();
        d.sort_by(|a, b| b.score.total_cmp(&a.score));
        for det in d {
            n += 1;
            let best = (0..g.len())
                .filter(|&j| g[j].class == det.class && !used[j])
                .map(|j| (det.bbox.iou(&g[j].bbox), j))
                .max_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((o, j)) = best
                && o >= 0.5
            {
                used[j] = true;
                tp += 1;
            }
        }
        for (j, b) in g.iter().enumerate().filter(|(_, b)| !b.difficult) {
            let a = b.bbox.area();
            let k = if a < 100.0 {
                0
            } else if a <= 400.0 {
                1
            } else {
                2
            };
            total[k] += 1;
            found[k] += usize::from(used[j]);
        }
    }
    let r = |k: usize| if total[k] == 0 { f64::NAN } else { found[k] as f64 / total[k] as f64 };
    OperatingPoint {
        recall_small: r(0),
        recall_medium: r(1),
        recall_large: r(2),
        precision: if n == 0 { f64::NAN } else { tp as f64 / n as f64 },
    }
}

/// Evaluates `det` on the frames of `split` (`None`: all) of `ds`.
pub fn evaluate(
    det: &mut Detector,
    ds: &Dataset,
    split: Option<Split>,
    tick: impl FnMut(usize, usize),
) -> Result<EvalReport> {
    evaluate_detections(det, ds, split, tick).map(|(r, _)| r)
}

/// [`evaluate`], also returning the detections of each evaluated frame (in
/// the order of `ds.split(split)`).
pub fn evaluate_detections(
    det: &mut Detector,
    ds: &Dataset,
    split: Option<Split>,
    mut tick: impl FnMut(usize, usize),
) -> Result<(EvalReport, Vec<Vec<Detection>>)> {
    det.meta.check_frames(ds)?;
    let recs = ds.split(split);
    if recs.is_empty() {
        return Err(Error::Dataset(format!("{} has no frames in that split", ds.dir.display())));
    }
    let mut dets: Vec<Vec<Detection>> = Vec::with_capacity(recs.len());
    let mut times = Vec::with_capacity(recs.len());
    for (i, r) in recs.iter().enumerate() {
        let rgb = ds.load_rgb(r)?;
        let depth = if det.meta.depth { Some(ds.load_depth(r)?) } else { None };
        let t0 = Instant::now();
        let d = det.detect(&rgb, depth.as_deref(), ds.meta.width, ds.meta.height, EVAL_TOP_K, EVAL_MIN_SCORE)?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        dets.push(d);
        tick(i + 1, recs.len());
    }
    let gts: Vec<&[GtBox]> = recs.iter().map(|r| r.boxes.as_slice()).collect();
    let pairs: Vec<(&[GtBox], &[Detection])> = gts.iter().copied().zip(dets.iter().map(|d| d.as_slice())).collect();
    let names = &det.meta.classes;
    let (per, map50) = mean_ap(&pairs, names.len(), 0.5);
    let merged_g: Vec<Vec<GtBox>> =
        gts.iter().map(|g| g.iter().map(|b| GtBox { class: 0, ..b.clone() }).collect()).collect();
    let merged_d: Vec<Vec<Detection>> =
        dets.iter().map(|d| d.iter().map(|x| Detection { class: 0, ..*x }).collect()).collect();
    let merged: Vec<(&[GtBox], &[Detection])> =
        merged_g.iter().map(|g| g.as_slice()).zip(merged_d.iter().map(|d| d.as_slice())).collect();
    let agnostic = crate::ap::class_ap(&merged, 0, 0.5).ap.unwrap_or(f64::NAN);
    let (_, map30) = mean_ap(&pairs, names.len(), 0.3);
    let agnostic30 = crate::ap::class_ap(&merged, 0, 0.3).ap.unwrap_or(f64::NAN);
    // The first detections warm caches and allocate: time the rest.
    let warm = times.len().min(5);
    let mut t = times[warm..].to_vec();
    if t.is_empty() {
        t = times.clone();
    }
    t.sort_by(f64::total_cmp);
    let q = |f: f64| t[((t.len() - 1) as f64 * f).round() as usize];
    let report = EvalReport {
        map50,
        ap50: names.iter().cloned().zip(per.iter().map(|c| c.ap)).collect(),
        positives: names.iter().cloned().zip(per.iter().map(|c| c.positives)).collect(),
        ap50_class_agnostic: agnostic,
        map30,
        ap30_class_agnostic: agnostic30,
        at_03: operating_point(&gts, &dets, 0.3),
        difficult: recs.iter().map(|r| r.boxes.iter().filter(|b| b.difficult).count()).sum(),
        images: recs.len(),
        split: split.map_or("all", Split::name).into(),
        data: ds.dir.display().to_string(),
        infer_ms: q(0.5),
        infer_ms_p95: q(0.95),
        threads: tch::get_num_threads(),
        iterations: det.meta.iterations,
    };
    Ok((report, dets))
}
