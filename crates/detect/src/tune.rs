//! Choosing the decoding of each class on frames apart from the held-out
//! ones (`slamdoom detect tune`): its Soft-NMS σ and how the second
//! stage's IoU enters its scores ([`RoiScore`]).
//!
//! Why per class: a box decays only boxes of its own class
//! ([`crate::target::suppress_per_class`]) and a class's scoring rescales
//! only its own scores, so each class's detections, and its AP, depend on
//! its own two settings alone (but for the cap of [`EVAL_TOP_K`]
//! detections a frame, which is why the chosen decoding is scored again
//! as a whole: [`TuneReport::chosen_map50`]). The classes differ: the
//! stage's IoU ranks crowded monsters differently from isolated pickups.
//!
//! How: one pass of the network over the frames keeps each frame's
//! candidates and the stage's IoU of each ([`Detector::scored_candidates`]);
//! every grid point is then decoded from those, as
//! [`Detector::detect`] decodes at that setting, and scored. The network
//! runs once, not once per grid point.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::ap::{Detection, mean_ap};
use crate::boxes::GtBox;
use crate::dataset::{Dataset, Record, Split};
use crate::detector::{Candidates, ClassDecoding, DEFAULT_ROI_SCORE, Detector};
use crate::error::{Error, Result};
use crate::eval::{EVAL_MIN_SCORE, EVAL_TOP_K};
use crate::relate::{self, FitFrame, Relations};
use crate::roi::{self, RoiScore};
use crate::target::{Suppression, suppress_per_class};

/// The settings tried: every σ with every scoring.
#[derive(Clone, Debug, Serialize)]
pub struct TuneGrid {
    /// Soft-NMS σ values.
    pub sigmas: Vec<f32>,
    /// How the second stage's IoU enters the scores (ignored for a detector
    /// without one).
    pub scores: Vec<RoiScore>,
}

impl TuneGrid {
    /// The powers tried by default ([`RoiScore::Power`]).
    pub const POWERS: [f64; 6] = [0.0, 0.25, 0.5, 0.75, 1.0, 1.5];
    /// The offsets tried by default ([`RoiScore::Logit`] at weight 1).
    pub const OFFSETS: [f64; 4] = [0.0, 1.0, 2.0, 3.0];

    /// The grid of these σ values, powers and logit offsets (weight 1).
    pub fn new(sigmas: Vec<f32>, powers: &[f64], offsets: &[f64]) -> Self {
        let logit = |&offset: &f64| RoiScore::Logit { weight: 1.0, offset };
        Self { sigmas, scores: powers.iter().map(|&p| RoiScore::Power(p)).chain(offsets.iter().map(logit)).collect() }
    }
}

impl Default for TuneGrid {
    fn default() -> Self {
        Self::new(vec![0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7], &Self::POWERS, &Self::OFFSETS)
    }
}

impl TuneGrid {
    /// Checks that there is something to try and every value is usable.
    pub fn validate(&self) -> Result<()> {
        if self.sigmas.is_empty() || self.scores.is_empty() {
            return Err(Error::Config("the tuning grid needs at least one sigma and one scoring".into()));
        }
        for &s in &self.sigmas {
            ClassDecoding { soft_sigma: s, roi_score: DEFAULT_ROI_SCORE }.validate()?;
        }
        self.scores.iter().try_for_each(RoiScore::validate)
    }
}

/// One setting of the grid, applied to every class, and its scores.
#[derive(Clone, Debug, Serialize)]
pub struct GridPoint {
    /// Soft-NMS σ.
    pub soft_sigma: f32,
    /// How the stage's IoU enters the scores (`None`: no second stage).
    pub roi_score: Option<RoiScore>,
    /// Mean AP@0.5.
    pub map50: f64,
    /// AP@0.5 per class (`null`: no ground truth of that class).
    pub ap50: BTreeMap<String, Option<f64>>,
}

/// What `slamdoom detect tune --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct TuneReport {
    /// Every grid point with one setting for all classes.
    pub grid: Vec<GridPoint>,
    /// The best of those.
    pub uniform_best: GridPoint,
    /// The decoding chosen per class: the grid point of its best AP (a
    /// class without ground truth here keeps the detector's setting).
    pub chosen: BTreeMap<String, ClassDecoding>,
    /// AP@0.5 per class with the chosen decoding, decoded as a whole.
    pub chosen_ap50: BTreeMap<String, Option<f64>>,
    /// Mean AP@0.5 with the chosen decoding (on the frames it was chosen
    /// on, so no held-out figure: evaluate it on other frames).
    pub chosen_map50: f64,
    /// Mean AP@0.5 with the decoding the detector had before.
    pub before_map50: f64,
    /// Frames scored.
    pub images: usize,
    /// Which frames: "val" or "all".
    pub split: String,
    /// Dataset directory.
    pub data: String,
}

/// One frame's candidates and the stage's IoU of each.
struct Cached {
    cands: Vec<Detection>,
    ious: Option<Vec<f32>>,
}

/// Decodes every cached frame with σ and stage scoring per class, as
/// [`Detector::detect`] does.
fn decode_all(cache: &[Cached], sigmas: &[f32], scores: Option<&[RoiScore]>) -> Vec<Vec<Detection>> {
    cache
        .iter()
        .map(|f| {
            let mut c = f.cands.clone();
            if let (Some(q), Some(p)) = (&f.ious, scores) {
                roi::rescore(&mut c, q, p);
            }
            suppress_per_class(c, EVAL_TOP_K, EVAL_MIN_SCORE, sigmas)
        })
        .collect()
}

/// The frames of `split` (`None`: all) of `ds` that tuning `det` reads,
/// its class names and each class's Soft-NMS σ now; an error for frames
/// the detector does not fit, no frames, or a decoding other than
/// Soft-NMS.
fn tuning_frames<'a>(
    det: &Detector,
    ds: &'a Dataset,
    split: Option<Split>,
) -> Result<(Vec<&'a Record>, Vec<String>, Vec<f32>)> {
    det.meta.check_frames(ds)?;
    let Suppression::Soft { sigma: uniform } = det.nms() else {
        return Err(Error::Config("tuning chooses Soft-NMS settings: leave the decoding at its default".into()));
    };
    let recs = ds.split(split);
    if recs.is_empty() {
        return Err(Error::Dataset(format!("{} has no frames in that split", ds.dir.display())));
    }
    let names = det.meta.classes.clone();
    let sigmas = det.class_sigmas().unwrap_or_else(|| vec![uniform; names.len()]);
    Ok((recs, names, sigmas))
}

/// Runs `det` once over the frames `recs` of `ds`, keeping each frame's
/// candidates and the second stage's IoU of each; `tick(done)` counts the
/// frames.
fn cache_candidates(
    det: &mut Detector,
    ds: &Dataset,
    recs: &[&Record],
    mut tick: impl FnMut(usize),
) -> Result<Vec<Cached>> {
    let mut cache = Vec::with_capacity(recs.len());
    for (i, r) in recs.iter().enumerate() {
        let rgb = ds.load_rgb(r)?;
        let depth = if det.meta.depth { Some(ds.load_depth(r)?) } else { None };
        let Candidates { dets: cands, ious, .. } = det.scored_candidates(
            &rgb,
            depth.as_deref(),
            ds.meta.width,
            ds.meta.height,
            EVAL_TOP_K,
            EVAL_MIN_SCORE,
            true,
        )?;
        cache.push(Cached { cands, ious });
        tick(i + 1);
    }
    Ok(cache)
}

/// mean AP@0.5 and AP per class of `dets` against `gts`.
fn score(gts: &[&[GtBox]], dets: &[Vec<Detection>], names: &[String]) -> (f64, BTreeMap<String, Option<f64>>) {
    let pairs: Vec<(&[GtBox], &[Detection])> = gts.iter().copied().zip(dets.iter().map(|d| d.as_slice())).collect();
    let (per, m) = mean_ap(&pairs, names.len(), 0.5);
    (m, names.iter().cloned().zip(per.iter().map(|c| c.ap)).collect())
}

/// Tunes `det`'s decoding per class on the frames of `split` (`None`:
/// all) of `ds`, leaving `det` as it was: the caller writes
/// [`TuneReport::chosen`] into [`crate::DetectorMeta::decoding`] if it
/// wants it. `tick(done, total)` counts the frames, then the grid points.
pub fn tune(
    det: &mut Detector,
    ds: &Dataset,
    split: Option<Split>,
    grid: &TuneGrid,
    mut tick: impl FnMut(usize, usize),
) -> Result<TuneReport> {
    grid.validate()?;
    let (recs, names, before_sigmas) = tuning_frames(det, ds, split)?;
    let before_scores = det.roi_scores();
    let staged = before_scores.is_some();
    let scorings: Vec<Option<RoiScore>> =
        if staged { grid.scores.iter().copied().map(Some).collect() } else { vec![None] };
    let total = recs.len() + grid.sigmas.len() * scorings.len() + 2;
    let cache = cache_candidates(det, ds, &recs, |i| tick(i, total))?;
    let gts: Vec<&[GtBox]> = recs.iter().map(|r| r.boxes.as_slice()).collect();
    let mut done = recs.len();
    let (before_map50, _) = score(&gts, &decode_all(&cache, &before_sigmas, before_scores.as_deref()), &names);
    done += 1;
    tick(done, total);
    let mut points = Vec::with_capacity(grid.sigmas.len() * scorings.len());
    for &sigma in &grid.sigmas {
        for &scoring in &scorings {
            let p = scoring.map(|p| vec![p; names.len()]);
            let (map50, ap50) = score(&gts, &decode_all(&cache, &vec![sigma; names.len()], p.as_deref()), &names);
            points.push(GridPoint { soft_sigma: sigma, roi_score: scoring, map50, ap50 });
            done += 1;
            tick(done, total);
        }
    }
    let uniform_best = points
        .iter()
        .filter(|p| p.map50.is_finite())
        .max_by(|a, b| a.map50.total_cmp(&b.map50))
        .cloned()
        .ok_or_else(|| Error::Dataset(format!("{} has no objects to tune on", ds.dir.display())))?;
    let mut chosen = BTreeMap::new();
    for (c, name) in names.iter().enumerate() {
        let best = points
            .iter()
            .filter_map(|p| p.ap50.get(name).copied().flatten().map(|ap| (ap, p)))
            .fold(None::<(f64, &GridPoint)>, |b, x| if b.is_none_or(|b| x.0 > b.0) { Some(x) } else { b });
        let kept = before_scores.as_ref().and_then(|p| p.get(c).copied()).unwrap_or(DEFAULT_ROI_SCORE);
        let d = match best {
            Some((_, p)) => ClassDecoding { soft_sigma: p.soft_sigma, roi_score: p.roi_score.unwrap_or(kept) },
            None => ClassDecoding { soft_sigma: before_sigmas[c], roi_score: kept },
        };
        chosen.insert(name.clone(), d);
    }
    let sigmas: Vec<f32> = names.iter().map(|n| chosen[n].soft_sigma).collect();
    let p: Vec<RoiScore> = names.iter().map(|n| chosen[n].roi_score).collect();
    let (chosen_map50, chosen_ap50) = score(&gts, &decode_all(&cache, &sigmas, staged.then_some(&p[..])), &names);
    tick(total, total);
    Ok(TuneReport {
        grid: points,
        uniform_best,
        chosen,
        chosen_ap50,
        chosen_map50,
        before_map50,
        images: recs.len(),
        split: split.map_or("all", Split::name).into(),
        data: ds.dir.display().to_string(),
    })
}

/// The relational rescoring's map50 at one offset on the fitting frames.
#[derive(Clone, Debug, Serialize)]
pub struct OffsetPoint {
    /// Added to the rescoring's logit.
    pub offset: f32,
    /// Mean AP@0.5 on the fitting frames.
    pub map50: f64,
}

/// What `slamdoom detect tune --relations --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct RelationsReport {
    /// Each offset tried, on the frames it was fitted on.
    pub offsets: Vec<OffsetPoint>,
    /// The best of those: the one kept.
    pub chosen_offset: f32,
    /// Mean AP@0.5 at it (on the fitting frames: evaluate it on others).
    pub chosen_map50: f64,
    /// AP@0.5 per class at it.
    pub chosen_ap50: BTreeMap<String, Option<f64>>,
    /// Mean AP@0.5 with the detector's scoring before, on the same frames.
    pub before_map50: f64,
    /// Candidates fitted on.
    pub candidates: usize,
    /// Passes over them.
    pub epochs: usize,
    /// Frames fitted on.
    pub images: usize,
    /// Which frames: "val" or "all".
    pub split: String,
    /// Dataset directory.
    pub data: String,
    /// The ensemble's further detectors whose candidates were pooled with
    /// the detector's (empty: the detector alone).
    pub partners: Vec<String>,
}

/// Fits `det`'s relational rescoring ([`crate::relate`]) on the frames of
/// `split` (`None`: all) of `ds` and chooses its offset among `offsets`
/// there (the detector's Soft-NMS σ per class kept), leaving `det` as it
/// was: the caller writes the result into
/// [`crate::DetectorMeta::relations`] if it wants it. `tick(done, total)`
/// counts the frames, then the fit and the offsets.
pub fn fit_relations(
    det: &mut Detector,
    ds: &Dataset,
    split: Option<Split>,
    offsets: &[f32],
    epochs: usize,
    mut tick: impl FnMut(usize, usize),
) -> Result<(Relations, RelationsReport)> {
    if det.roi().is_none() {
        return Err(Error::Config(
            "the relations rescoring reads a second stage's IoUs: this detector has none".into(),
        ));
    }
    if offsets.is_empty() || offsets.iter().any(|o| !o.is_finite()) {
        return Err(Error::Config("the relations rescoring needs at least one finite offset to try".into()));
    }
    let (recs, names, sigmas) = tuning_frames(det, ds, split)?;
    let total = recs.len() + offsets.len() + 2;
    // The candidates before any relational rescoring: the stage's scoring
    // as the detector had it, for the comparison.
    let before_scores = det.roi_scores();
    let cache = cache_candidates(det, ds, &recs, |i| tick(i, total))?;
    let gts: Vec<&[GtBox]> = recs.iter().map(|r| r.boxes.as_slice()).collect();
    let (before_map50, _) = score(&gts, &decode_all(&cache, &sigmas, before_scores.as_deref()), &names);
    let ious: Vec<&[f32]> = cache.iter().map(|f| f.ious.as_deref().unwrap_or(&[])).collect();
    let frames: Vec<FitFrame> =
        cache.iter().zip(&ious).zip(&gts).map(|((f, &ious), &gts)| FitFrame { cands: &f.cands, ious, gts }).collect();
    let mut rel = relate::fit(&frames, names.len(), epochs, 0x005e_1a7e)?;
    rel.partners = det.partner_names();
    tick(recs.len() + 1, total);
    let logits: Vec<Vec<f32>> =
        frames.iter().map(|f| rel.logits(&relate::features(f.cands, f.ious, names.len()))).collect();
    let mut points: Vec<(OffsetPoint, BTreeMap<String, Option<f64>>)> = Vec::with_capacity(offsets.len());
    for (i, &offset) in offsets.iter().enumerate() {
        let dets: Vec<Vec<Detection>> = cache
            .iter()
            .zip(&logits)
            .map(|(f, z)| {
                let mut c = f.cands.clone();
                for (d, &z) in c.iter_mut().zip(z) {
                    d.score = relate::sigmoid(z + offset);
                }
                suppress_per_class(c, EVAL_TOP_K, EVAL_MIN_SCORE, &sigmas)
            })
            .collect();
        let (map50, ap50) = score(&gts, &dets, &names);
        points.push((OffsetPoint { offset, map50 }, ap50));
        tick(recs.len() + 2 + i, total);
    }
    let best = points
        .iter()
        .filter(|p| p.0.map50.is_finite())
        .max_by(|a, b| a.0.map50.total_cmp(&b.0.map50))
        .cloned()
        .ok_or_else(|| Error::Dataset(format!("{} has no objects to tune on", ds.dir.display())))?;
    rel.offset = best.0.offset;
    tick(total, total);
    let report = RelationsReport {
        offsets: points.into_iter().map(|p| p.0).collect(),
        chosen_offset: best.0.offset,
        chosen_map50: best.0.map50,
        chosen_ap50: best.1,
        before_map50,
        candidates: frames.iter().map(|f| f.cands.len()).sum(),
        epochs,
        images: recs.len(),
        split: split.map_or("all", Split::name).into(),
        data: ds.dir.display().to_string(),
        partners: rel.partners.clone(),
    };
    Ok((rel, report))
}
