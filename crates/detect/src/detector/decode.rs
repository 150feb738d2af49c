//! Decoding a frame's candidates into detections: the default decodings
//! (with their measurements), the per-class ones a checkpoint may carry,
//! the second stage's rescoring, an ensemble's vote and the suppression.

use crate::ap::Detection;
use crate::relate::Relations;
use crate::roi::{self, RoiScore};
use crate::target::{Suppression, suppress, suppress_per_class};

use super::meta::ClassDecoding;
use super::{Candidates, Detector, vote};

/// How the second stage's IoU enters a detection's score by default: the
/// odds of heatmap × quality times the stage's odds times e² (see
/// [`RoiScore::Logit`]), then Soft-NMS at σ 0.3 ([`DEFAULT_DECODING_ROI`]).
///
/// Chosen on 20 episodes that neither training nor the held-out split
/// holds (`/tmp/dettune`), from candidates dumped once
/// (`examples/dump_candidates.rs`, `studies/detect_decoding_study.py`;
/// `results/detect-roi-logit.json`): map50 0.9050 with `score × IoU^0.5`
/// (the best power there, [`RoiScore::Power`]), 0.9055 / 0.9107 /
/// **0.9122** / 0.9087 with offsets 0 / 1 / 2 / 3 at weight 1, 0.9116 at
/// weights 0.75 and 1.25; then held out 0.9109 → **0.9140**, every class
/// up. Why the offset, which leaves the order before suppression as it
/// is, helps is measured, not derived: it makes Soft-NMS harsher on
/// duplicates of confident boxes (without a stage it does not help:
/// 0.8895 → 0.8882 at offset 2).
pub const DEFAULT_ROI_SCORE: RoiScore = RoiScore::Logit { weight: 1.0, offset: 2.0 };

/// Default decoding of a detector without a second stage: Gaussian
/// Soft-NMS at the paper's σ = 0.5 (see [`DEFAULT_DECODING_ROI`] for one
/// with it).
///
/// Measured on 4,887 held-out frames. With the 80-episode model: map50
/// 0.620 with 3x3 peaks (CenterNet's decoding, which drops one of two
/// objects in neighbouring cells: a quarter of the objects have a
/// same-class neighbour within one cell), 0.683 / 0.710 / 0.713 / 0.711
/// with greedy box NMS at IoU 0.3 / 0.5 / 0.6 / 0.7 (`detect eval --nms`),
/// so greedy NMS at 0.5 was the default. Half of the held-out objects
/// overlap another of their class (piles of pickups, monsters in a crowd),
/// and greedy NMS removes the weaker of two boxes that overlap by more
/// than its IoU; with the current default detector Soft-NMS makes 0.862
/// of greedy NMS's 0.850 (`results/detect-soft-sigma.json`).
pub const DEFAULT_DECODING: Suppression = Suppression::Soft { sigma: 0.5 };

/// Default decoding of a detector with a second stage: Gaussian Soft-NMS
/// at σ = 0.3.
///
/// The stage scores a duplicate box of an object about as high as the box
/// it duplicates (both fit the object), where the heatmap alone scored the
/// cells off an object's centre lower, so duplicates want the stronger
/// decay of a narrower Gaussian. Chosen on the 20 unseen tuning episodes
/// of `results/detect-roi.json`, then checked on the held-out frames
/// (`results/detect-soft-sigma-roi.json`): map50 0.9048 / **0.9050** /
/// 0.9001 / 0.8914 at σ 0.25 / 0.3 / 0.5 / 0.7 there, and 0.9046 →
/// **0.9109** held out at 0.3 against 0.5, every class up (hg_weapon
/// 0.843 → 0.860, monster 0.904 → 0.913).
///
/// With the odds scoring of [`DEFAULT_ROI_SCORE`] σ 0.3 is still the best
/// there at offset 2 (0.9114 / **0.9122** / 0.9120 at σ 0.25 / 0.3 / 0.4;
/// σ 0.5 with offset 3 ties it: `results/detect-roi-logit.json`).
pub const DEFAULT_DECODING_ROI: Suppression = Suppression::Soft { sigma: 0.3 };

/// Default exponent of the box quality in the score of a detector with the
/// quality head (score = heatmap × quality^power). Measured with the
/// default detector on 4,887 held-out frames: map50 0.867 / 0.881 /
/// **0.886** / 0.884 at powers 0 / 0.5 / 1 / 2
/// (`results/detect-quality-power.json`).
pub const DEFAULT_QUALITY_POWER: f64 = 1.0;

impl Detector {
    /// The decoding in use: the one the options choose
    /// ([`super::DetectOptions::nms`]), else [`DEFAULT_DECODING_ROI`] for a
    /// detector with a second stage and [`DEFAULT_DECODING`] for one
    /// without, unless the checkpoint has a per-class decoding: then
    /// Soft-NMS at each class's σ ([`Detector::class_sigmas`]).
    pub fn nms(&self) -> Suppression {
        self.opts.nms.unwrap_or(if self.roi.is_some() { DEFAULT_DECODING_ROI } else { DEFAULT_DECODING })
    }

    /// The checkpoint's decoding of class `class`, if it has one.
    fn class_decoding(&self, class: usize) -> Option<ClassDecoding> {
        self.meta.decoding.as_ref()?.get(self.meta.classes.get(class)?).copied()
    }

    /// The Soft-NMS σ of each class when the checkpoint's per-class
    /// decoding is in use (it has one and the options choose no
    /// decoding), else `None` ([`Detector::nms`] decodes every class).
    pub fn class_sigmas(&self) -> Option<Vec<f32>> {
        if self.opts.nms.is_some() || self.meta.decoding.is_none() {
            return None;
        }
        let Suppression::Soft { sigma: default } = self.nms() else { return None };
        Some((0..self.meta.classes.len()).map(|c| self.class_decoding(c).map_or(default, |d| d.soft_sigma)).collect())
    }

    /// The relational rescoring [`Detector::detect`] applies: the
    /// checkpoint's, unless the options switch it off
    /// ([`super::DetectOptions::relations`]) or choose a second-stage
    /// scoring ([`super::DetectOptions::roi_score`]), or it was fitted on
    /// other candidates than this detector's ensemble gives
    /// ([`Detector::relations_fit_ensemble`]: another ensemble's, or
    /// pooled ones where it votes).
    pub fn relations(&self) -> Option<&Relations> {
        self.roi.as_ref()?;
        let r = self.meta.relations.as_ref()?;
        (self.opts.relations && self.opts.roi_score.is_none() && self.relations_fit_ensemble()).then_some(r)
    }

    /// How the second stage's IoU enters each class's score: as the
    /// options choose ([`super::DetectOptions::roi_score`]), else the
    /// checkpoint's per-class decoding's, else [`DEFAULT_ROI_SCORE`];
    /// `None` for a detector without a second stage.
    pub fn roi_scores(&self) -> Option<Vec<RoiScore>> {
        self.roi.as_ref()?;
        Some(
            (0..self.meta.classes.len())
                .map(|c| {
                    self.opts
                        .roi_score
                        .or_else(|| self.class_decoding(c).map(|d| d.roi_score))
                        .unwrap_or(DEFAULT_ROI_SCORE)
                })
                .collect(),
        )
    }

    /// Whether [`Detector::decode`] reads the second stage's IoU of each
    /// candidate (the relations or a scoring that uses it).
    pub(super) fn needs_ious(&self) -> bool {
        self.relations().is_some() || self.roi_scores().is_some_and(|p| p.iter().any(RoiScore::uses_iou))
    }

    /// One frame's detections from its candidates ([`Detector::scored_candidates`]
    /// with the IoUs [`Detector::needs_ious`] asks for): rescored by the
    /// relations or the second stage's scoring, fused by the ensemble's
    /// vote if it has one, then suppressed (at most `k`, scoring at least
    /// `min_score`, best first).
    pub(super) fn decode(&self, c: Candidates, k: usize, min_score: f32) -> Vec<Detection> {
        let Candidates { dets: mut c, ious, blocks } = c;
        match (ious, self.relations(), self.roi_scores()) {
            (Some(q), Some(r), _) => r.rescore(&mut c, &q),
            (Some(q), None, Some(p)) => roi::rescore(&mut c, &q, &p),
            _ => {}
        }
        if let Some(iou) = self.opts.vote {
            vote(&mut c, &blocks, iou);
        }
        match self.class_sigmas() {
            Some(sigmas) => suppress_per_class(c, k, min_score, &sigmas),
            None => suppress(c, k, min_score, self.nms()),
        }
    }
}
