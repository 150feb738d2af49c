//! How a detector detects: the inference options ([`DetectOptions`]) and
//! [`Detector::configure`], which checks and applies them.

use serde::{Deserialize, Serialize};
use slamdoom_core::Precision;
use tch::Device;

use crate::error::{Error, Result};
use crate::roi::RoiScore;
use crate::target::Suppression;

use super::Detector;
use super::decode::DEFAULT_QUALITY_POWER;
use super::tta::InputSize;

/// The inference options of a [`Detector`] ([`Detector::configure`]); the
/// defaults are how a loaded detector detects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectOptions {
    /// Inference arithmetic (default f32, as loading leaves a detector;
    /// `auto`: bf16 mixed precision on a CPU with native bf16). A change
    /// folds the batch norms again in the new type.
    pub precision: Precision,
    /// Flip test: the frame and its mirror image in one batch of two,
    /// merged by [`crate::model::Outputs::merge_flipped`]. On by default:
    /// measured with the 160-episode model on 4,887 held-out frames, map50
    /// 0.798 -> 0.815 for 3.1 -> 3.8 ms.
    pub flip_test: bool,
    /// Detect at this input size WxH (frames area-resampled to it; `None`,
    /// the default: the size the detector was trained for). A fully
    /// convolutional network takes any size that is a whole number of
    /// cells; one trained on crops at several scales is meant for that
    /// (see `TrainConfig::scales`).
    pub input: Option<[usize; 2]>,
    /// A multi-scale test: detect at these input sizes WxH too (frames
    /// area-resampled to each), pooling every size's candidates before the
    /// second stage's rescoring and the suppression, one network pass (or
    /// flip pair) a size more. Empty (the default): `input` only.
    pub extra_sizes: Vec<[usize; 2]>,
    /// The decoding of every class (`None`, the default: the checkpoint's
    /// per-class one, else the default for the detector, see
    /// [`Detector::nms`]).
    pub nms: Option<Suppression>,
    /// Exponent of the box quality in the detection score (see
    /// [`crate::model::Outputs::rescored`]; 0: the heatmap alone; no
    /// effect on a detector without the quality head). Default
    /// [`DEFAULT_QUALITY_POWER`].
    pub quality_power: f64,
    /// How the second stage's IoU enters every class's detection score
    /// (`None`, the default: the per-class decoding's, else
    /// [`super::DEFAULT_ROI_SCORE`]); a scoring chosen here leaves the
    /// relations out.
    pub roi_score: Option<RoiScore>,
    /// Whether the checkpoint's relational rescoring ([`crate::relate`])
    /// is used (default true; `false`: the second stage's scoring alone, as
    /// before it was fitted).
    pub relations: bool,
    /// The IoU at which an ensemble's detectors vote on each candidate
    /// ([`super::vote`]) after the rescoring and before the suppression
    /// (`None`, the default: their candidates are pooled as they are; no
    /// effect without partners).
    pub vote: Option<f32>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            precision: Precision::F32,
            flip_test: true,
            input: None,
            extra_sizes: Vec::new(),
            nms: None,
            quality_power: DEFAULT_QUALITY_POWER,
            roi_score: None,
            relations: true,
            vote: None,
        }
    }
}

impl DetectOptions {
    /// Checks the numbers: a greedy NMS IoU in 0..=1, a Soft-NMS σ above 0,
    /// a finite quality exponent of at least 0, a valid second-stage
    /// scoring, a vote's IoU in (0, 1].
    pub fn validate(&self) -> Result<()> {
        match self.nms {
            Some(Suppression::Greedy { iou }) if !(0.0..=1.0).contains(&iou) => {
                return Err(Error::Config(format!("greedy NMS at IoU {iou} (0..=1)")));
            }
            Some(Suppression::Soft { sigma }) if !(sigma > 0.0 && sigma.is_finite()) => {
                return Err(Error::Config(format!("Soft-NMS sigma {sigma} (above 0)")));
            }
            _ => {}
        }
        if !(self.quality_power >= 0.0 && self.quality_power.is_finite()) {
            return Err(Error::Config(format!("quality exponent {} (finite, at least 0)", self.quality_power)));
        }
        if let Some(s) = &self.roi_score {
            s.validate()?;
        }
        if let Some(t) = self.vote.filter(|t| !(t.is_finite() && *t > 0.0 && *t <= 1.0)) {
            return Err(Error::Config(format!("a vote's IoU must lie in (0, 1], not {t}")));
        }
        Ok(())
    }
}

impl Detector {
    /// Detects as `opts` say from now on (see [`DetectOptions`] for each
    /// option); an ensemble's partners take its precision, flip test,
    /// decoding and quality exponent. Fails, changing nothing, on options
    /// out of range or an input size the network cannot take.
    pub fn configure(&mut self, opts: DetectOptions) -> Result<()> {
        opts.validate()?;
        let mut sizes = vec![InputSize::of(&self.meta, opts.input)?];
        for &size in &opts.extra_sizes {
            sizes.push(InputSize::of(&self.meta, Some(size))?);
        }
        self.sizes = sizes;
        self.share_options(&opts);
        self.opts = opts;
        Ok(())
    }

    /// The options in use ([`Detector::configure`]).
    pub fn options(&self) -> &DetectOptions {
        &self.opts
    }

    /// Takes the options an ensemble's partners share with the detector
    /// that leads it (`opts`, checked): its precision, flip test, decoding
    /// and quality exponent; the partner's own size and scoring stay.
    pub(super) fn share_options(&mut self, opts: &DetectOptions) {
        let bf16 = opts.precision.uses_bf16(self.vs.device() == Device::Cpu);
        if bf16 != self.net.is_bf16() {
            // Folded again in the new type.
            self.net.set_bf16(bf16);
            self.net.fuse();
        }
        self.opts.precision = opts.precision;
        self.opts.flip_test = opts.flip_test;
        self.opts.nms = opts.nms;
        self.opts.quality_power = opts.quality_power;
        for p in &mut self.partners {
            p.share_options(opts);
        }
    }
}
