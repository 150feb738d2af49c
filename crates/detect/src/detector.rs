//! A trained detector: network, its input geometry, checkpoint files, and
//! detection on raw engine frames.
//!
//! A checkpoint directory holds `model.safetensors` (weights, batch-norm
//! statistics included) and `detector.json` ([`DetectorMeta`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use slamdoom_core::Precision;
use tch::{Device, Tensor, nn};

use crate::ap::Detection;
use crate::boxes::BBox;
use crate::dataset::{AreaResize, Dataset, downsample_chw, space_to_depth};
use crate::error::{Error, Result};
use crate::model::{Arch, CenterNet, Outputs, STRIDE, weights_channels_last};
use crate::relate::Relations;
use crate::roi::{self, RoiHead, RoiScore, RoiTarget};
use crate::target::{Suppression, candidates, suppress, suppress_per_class};

/// Where `train` writes and `eval` looks by default.
pub const DEFAULT_DIR: &str = "runs/detector";

/// What a checkpoint says about its network.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DetectorMeta {
    /// Class names in index order.
    pub classes: Vec<String>,
    /// Frame width the detector expects.
    pub frame_width: usize,
    /// Frame height the detector expects.
    pub frame_height: usize,
    /// Frame pixels per cell of the network's input grid (integer).
    pub factor: usize,
    /// The network reads whole frames and folds each `factor x factor`
    /// block into channels (space-to-depth) instead of averaging it.
    #[serde(default)]
    pub space_to_depth: bool,
    /// Channel width multiplier of the network (1: the default
    /// 16-32-64-128 backbone; checkpoints from before it existed are 1).
    #[serde(default = "one")]
    pub width: f64,
    /// The network regresses ln(size) (see `CenterNet::set_log_size`).
    #[serde(default)]
    pub log_size: bool,
    /// A stride-1 3x3 convolution on the folded full-resolution input
    /// before the backbone (needs `space_to_depth`; see `CenterNet`).
    #[serde(default)]
    pub stem: bool,
    /// The network's input size (width, height) when frames are
    /// area-resampled to it by a fractional factor (see
    /// [`crate::dataset::AreaResize`]); `None`: frame size / `factor`.
    #[serde(default)]
    pub input: Option<[usize; 2]>,
    /// A dilated context block at stride 16 (see `CenterNet::with_options`).
    #[serde(default)]
    pub context: bool,
    /// Output stride of the network, 4 or 2 (see `CenterNet::with_options`;
    /// checkpoints from before it existed are 4).
    #[serde(default = "default_stride")]
    pub stride: usize,
    /// A box-quality head (see `CenterNet::with_quality`; checkpoints from
    /// before it existed have none).
    #[serde(default)]
    pub quality: bool,
    /// The box outputs have their own 3x3 layer (see
    /// `CenterNet::with_box_head`; checkpoints from before it existed have
    /// none).
    #[serde(default)]
    pub box_head: bool,
    /// The network reads the depth buffer as a fourth input plane (RGB-D:
    /// depth steps part objects that overlap in the image; checkpoints
    /// from before it existed read RGB only).
    #[serde(default)]
    pub depth: bool,
    /// Stride-1 3x3 layers are depthwise separable (see
    /// `model::Arch::separable`; checkpoints from before it existed have
    /// full convolutions).
    #[serde(default)]
    pub separable: bool,
    /// A second stage rescoring each candidate box (see
    /// [`crate::roi`]; checkpoints from before it existed have none).
    #[serde(default)]
    pub roi_head: bool,
    /// The second stage reads the network's input image over each box too
    /// (see [`crate::roi::RoiHead::new`]; checkpoints from before it
    /// existed read the features only).
    #[serde(default)]
    pub roi_pixels: bool,
    /// What the second stage learned to say about a box (see
    /// [`crate::roi::RoiTarget`]; checkpoints from before it existed
    /// learned the IoU).
    #[serde(default)]
    pub roi_target: RoiTarget,
    /// Training iterations of the second stage done (see
    /// [`crate::roi_train`]).
    #[serde(default)]
    pub roi_iterations: u64,
    /// Decoding chosen for each class by name (`slamdoom detect tune`, see
    /// [`crate::tune`](mod@crate::tune)); `None`: the defaults ([`DEFAULT_DECODING`],
    /// [`DEFAULT_DECODING_ROI`], [`DEFAULT_ROI_SCORE`]). Cleared when the
    /// detector or its second stage trains further.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decoding: Option<BTreeMap<String, ClassDecoding>>,
    /// The relational rescoring of the candidates after the second stage
    /// (`slamdoom detect tune --relations`, see [`crate::relate`]);
    /// `None`: none. Cleared with the decoding.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relations: Option<Relations>,
    /// Training iterations done.
    pub iterations: u64,
    /// Iterations planned (the schedule's length).
    pub planned_iterations: u64,
    /// Dataset it was trained on.
    pub dataset: String,
    /// Training frames.
    pub train_frames: usize,
    /// Seconds spent training (all sessions).
    pub train_seconds: f64,
    /// Mean total loss over the last logged window.
    pub last_loss: f64,
}

/// The decoding of one class (see [`DetectorMeta::decoding`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClassDecoding {
    /// σ of the Gaussian Soft-NMS among the class's boxes.
    pub soft_sigma: f32,
    /// How the second stage's IoU enters the class's scores (unused
    /// without a second stage).
    pub roi_score: RoiScore,
}

impl ClassDecoding {
    /// Checks that σ is above 0 and the power at least 0, both finite.
    pub fn validate(&self) -> Result<()> {
        if !(self.soft_sigma > 0.0 && self.soft_sigma.is_finite()) {
            return Err(Error::Config(format!("Soft-NMS sigma {} (above 0)", self.soft_sigma)));
        }
        self.roi_score.validate()
    }
}

fn one() -> f64 {
    1.0
}

fn default_stride() -> usize {
    STRIDE as usize
}

/// The output strides the network has: 4 and 2.
pub(crate) fn check_stride(stride: usize) -> Result<()> {
    if stride == 2 || stride == 4 { Ok(()) } else { Err(Error::Config(format!("output stride {stride} (2 or 4)"))) }
}

impl DetectorMeta {
    /// Width of the network's input grid (frame width / factor, or the
    /// resampled `input` size).
    pub fn input_width(&self) -> usize {
        self.input.map_or(self.frame_width / self.factor.max(1), |i| i[0])
    }
    /// Height of the network's input grid.
    pub fn input_height(&self) -> usize {
        self.input.map_or(self.frame_height / self.factor.max(1), |i| i[1])
    }
    /// The resampler of a resampled `input` (`None` otherwise).
    fn resizer(&self) -> Option<AreaResize> {
        self.input.map(|[w, h]| AreaResize::new((self.frame_width, self.frame_height), (w, h)))
    }

    /// Frame pixels per input pixel (fractional with a resampled `input`).
    pub fn scale(&self) -> f32 {
        self.frame_width as f32 / self.input_width() as f32
    }
    /// Frame pixels per output cell.
    pub fn cell(&self) -> f32 {
        self.scale() * self.stride as f32
    }
    /// The factor frames are averaged down by before the network (1 with
    /// space-to-depth: the network takes them whole).
    pub fn reduce(&self) -> usize {
        if self.space_to_depth { 1 } else { self.factor }
    }

    /// Input planes of the network (3, 4 with depth, or 3 factor² with
    /// space-to-depth).
    pub fn in_channels(&self) -> usize {
        if self.space_to_depth { 3 * self.factor * self.factor } else { 3 + usize::from(self.depth) }
    }

    /// Planes of the input image the second stage reads: all of
    /// [`Self::in_channels`] with `roi_pixels`, else none.
    pub fn roi_planes(&self) -> i64 {
        if self.roi_pixels { self.in_channels() as i64 } else { 0 }
    }

    /// Writes `detector.json` into checkpoint directory `dir` atomically (a
    /// temporary file, then a rename), leaving the weights as they are.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let tmp = dir.join("detector.json.tmp");
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::Checkpoint(e.to_string()))?;
        std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
        let to = dir.join("detector.json");
        std::fs::rename(&tmp, &to).map_err(|e| Error::io(&to, e))
    }

    /// Checks that `ds`'s frames have the size the detector takes.
    pub fn check_frames(&self, ds: &Dataset) -> Result<()> {
        if (ds.meta.width, ds.meta.height) == (self.frame_width, self.frame_height) {
            return Ok(());
        }
        Err(Error::Dataset(format!(
            "{} has {}x{} frames; the detector takes {}x{}",
            ds.dir.display(),
            ds.meta.width,
            ds.meta.height,
            self.frame_width,
            self.frame_height
        )))
    }

    /// Checks that the input is a whole number of output cells.
    pub fn validate(&self) -> Result<()> {
        if !(0.25..=4.0).contains(&self.width) {
            return Err(Error::Config(format!("network width {} is outside 0.25-4", self.width)));
        }
        check_stride(self.stride)?;
        if self.depth && (self.space_to_depth || self.input.is_none()) {
            return Err(Error::Config(
                "a depth input plane needs an area-resampled input size (--input), not space-to-depth".into(),
            ));
        }
        if self.roi_head && self.space_to_depth {
            return Err(Error::Config("the second stage needs a detector on averaged or resampled frames".into()));
        }
        if let Some(r) = &self.relations {
            if !self.roi_head {
                return Err(Error::Config(
                    "the relations rescoring reads a second stage's IoUs: this detector has none".into(),
                ));
            }
            r.validate(self.classes.len())?;
        }
        if let Some(d) = &self.decoding {
            let (missing, unknown) = (
                self.classes.iter().filter(|c| !d.contains_key(*c)).cloned().collect::<Vec<_>>(),
                d.keys().filter(|k| !self.classes.contains(k)).cloned().collect::<Vec<_>>(),
            );
            if !missing.is_empty() || !unknown.is_empty() {
                return Err(Error::Config(format!(
                    "the per-class decoding lacks {missing:?} and has unknown classes {unknown:?} (classes: {:?})",
                    self.classes
                )));
            }
            for (class, c) in d {
                c.validate().map_err(|e| Error::Config(format!("decoding of {class}: {e}")))?;
            }
        }
        if self.stem && !self.space_to_depth {
            return Err(Error::Config("the full-resolution stem needs space-to-depth input".into()));
        }
        let cells = 2 * STRIDE as usize;
        if let Some([w, h]) = self.input {
            let (sx, sy) = (self.frame_width as f64 / w as f64, self.frame_height as f64 / h as f64);
            if self.space_to_depth
                || w == 0
                || h == 0
                || w > self.frame_width
                || h > self.frame_height
                || (sx - sy).abs() > 0.01 * sx
                || !w.is_multiple_of(cells)
                || !h.is_multiple_of(cells)
            {
                return Err(Error::Config(format!(
                    "input {w}x{h} does not fit {}x{} frames (no larger, the same aspect ratio, both sides whole \
                     multiples of {cells}, not with space-to-depth)",
                    self.frame_width, self.frame_height
                )));
            }
            return Ok(());
        }
        if self.factor == 0
            || !self.frame_width.is_multiple_of(self.factor)
            || !self.frame_height.is_multiple_of(self.factor)
            || !self.input_width().is_multiple_of(cells)
            || !self.input_height().is_multiple_of(cells)
        {
            return Err(Error::Config(format!(
                "input {}x{} / {} does not fit the network (both sides whole multiples of {cells})",
                self.frame_width, self.frame_height, self.factor
            )));
        }
        Ok(())
    }
}

/// A detector ready to run.
pub struct Detector {
    /// Its variables.
    pub vs: nn::VarStore,
    /// The network.
    pub net: CenterNet,
    /// Its geometry and history.
    pub meta: DetectorMeta,
    /// Decoding chosen with [`Detector::set_nms`] (`None`: the default for
    /// the detector, see [`Detector::nms`]).
    nms: Option<Suppression>,
    /// Exponent of the box quality in the detection score (see
    /// [`crate::model::Outputs::rescored`]; unused without the head).
    quality_power: f64,
    /// Flip test: the frame and its mirror image in one batch of two,
    /// merged by [`crate::model::Outputs::merge_flipped`]. On by default
    /// (not with space-to-depth): measured with the 160-episode model on
    /// 4,887 held-out frames, map50 0.798 -> 0.815 for 3.1 -> 3.8 ms.
    flip_test: bool,
    /// The second stage, when the checkpoint has one.
    roi: Option<Roi>,
    /// How the second stage's IoU enters every class's detection score,
    /// set by [`Detector::set_roi_score`] (`None`: the per-class
    /// decoding's, else [`DEFAULT_ROI_SCORE`]).
    roi_score: Option<RoiScore>,
    /// Whether the checkpoint's relational rescoring is used (on by
    /// default; [`Detector::set_relations`]).
    use_relations: bool,
    chw: Vec<u8>,
    s2d: Vec<u8>,
    resize: Option<AreaResize>,
    /// Further input sizes a multi-scale test detects at
    /// ([`Detector::set_extra_sizes`]; empty by default).
    extra: Vec<ExtraSize>,
    /// The checkpoint directory it was loaded from, as given to
    /// [`Detector::load`] (`None`: built in memory).
    dir: Option<PathBuf>,
    /// Further detectors of an ensemble test, whose candidates are pooled
    /// with this one's ([`Detector::add_partner`]; none by default).
    partners: Vec<Detector>,
    /// The IoU at which an ensemble's detectors vote on each candidate
    /// ([`Detector::set_vote`]; `None`: their candidates are pooled).
    vote: Option<f32>,
}

/// A frame's candidates before the rescoring and the suppression
/// ([`Detector::scored_candidates`]).
#[derive(Clone, Debug)]
pub struct Candidates {
    /// The candidate boxes: the detector's own (its further sizes
    /// included), then each ensemble partner's.
    pub dets: Vec<Detection>,
    /// The second stage's IoU of each, when asked for and every detector
    /// has a stage.
    pub ious: Option<Vec<f32>>,
    /// How many of `dets` each detector gave, in order (one entry without
    /// partners): the blocks an ensemble's vote ([`vote`]) matches across.
    pub blocks: Vec<usize>,
}

/// One further input size of a multi-scale test: the detector's
/// description at that size and its resampler, swapped in for the
/// detector's own while it detects at that size.
struct ExtraSize {
    meta: DetectorMeta,
    resize: Option<AreaResize>,
}

/// The second stage and its variables, kept apart from the detector's so
/// that training it leaves the detector as it was (saved in the same file,
/// under `roi.`).
pub struct Roi {
    /// Its variables.
    pub vs: nn::VarStore,
    /// The head.
    pub head: RoiHead,
}

impl Roi {
    /// A fresh head for `net`'s features on `dev`, reading `pixels` planes
    /// of the input image too (0: none).
    fn new(net: &CenterNet, dev: Device, pixels: i64) -> Self {
        let vs = nn::VarStore::new(dev);
        let head = RoiHead::new(&(vs.root() / "roi"), net.head_channels(), net.classes(), pixels);
        Self { vs, head }
    }
}

/// How the second stage's IoU enters a detection's score by default: the
/// odds of heatmap × quality times the stage's odds times e² (see
/// [`RoiScore::Logit`]), then Soft-NMS at σ 0.3 ([`DEFAULT_DECODING_ROI`]).
///
/// Chosen on 20 episodes that neither training nor the held-out split
/// holds (`/tmp/dettune`), from candidates dumped once
/// (`examples/dump_candidates.rs`, `scripts/detect_decoding_study.py`;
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
    /// A freshly initialised detector.
    pub fn new(meta: DetectorMeta, dev: Device) -> Result<Self> {
        meta.validate()?;
        let vs = nn::VarStore::new(dev);
        let arch = Arch {
            width: meta.width,
            stem: meta.stem,
            context: meta.context,
            stride: meta.stride as i64,
            separable: meta.separable,
        };
        let mut net = CenterNet::with_options(&vs.root(), meta.classes.len() as i64, meta.in_channels() as i64, &arch);
        net.set_log_size(meta.log_size);
        if meta.quality {
            net = net.with_quality(&vs.root());
        }
        if meta.box_head {
            net = net.with_box_head(&vs.root());
        }
        weights_channels_last(&vs);
        let flip_test = !meta.space_to_depth;
        let resize = meta.resizer();
        let roi = meta.roi_head.then(|| Roi::new(&net, dev, meta.roi_planes()));
        Ok(Self {
            vs,
            net,
            meta,
            nms: None,
            quality_power: DEFAULT_QUALITY_POWER,
            flip_test,
            roi,
            roi_score: None,
            use_relations: true,
            chw: Vec::new(),
            s2d: Vec::new(),
            resize,
            extra: Vec::new(),
            dir: None,
            partners: Vec::new(),
            vote: None,
        })
    }

    /// Loads a checkpoint directory, batch norms folded for inference.
    pub fn load(dir: &Path, dev: Device) -> Result<Self> {
        let (w, m) = (dir.join("model.safetensors"), dir.join("detector.json"));
        if !w.exists() || !m.exists() {
            return Err(Error::Checkpoint(format!(
                "no detector in {} (model.safetensors + detector.json): train one with `slamdoom detect train`",
                dir.display()
            )));
        }
        let meta: DetectorMeta = serde_json::from_str(&std::fs::read_to_string(&m).map_err(|e| Error::io(&m, e))?)
            .map_err(|e| Error::Checkpoint(format!("{}: {e}", m.display())))?;
        let mut d = Self::new(meta, dev)?;
        // The auxiliary segmentation head is used in training only:
        // checkpoints from before it existed load without it.
        let missing = d.vs.load_partial(&w).map_err(|e| Error::Checkpoint(format!("{}: {e}", w.display())))?;
        let mut missing: Vec<String> = missing.into_iter().filter(|k| !k.starts_with("seg.")).collect();
        if let Some(r) = &mut d.roi {
            missing.extend(r.vs.load_partial(&w).map_err(|e| Error::Checkpoint(format!("{}: {e}", w.display())))?);
        }
        if !missing.is_empty() {
            return Err(Error::Checkpoint(format!("{} lacks {} (another network?)", w.display(), missing.join(", "))));
        }
        d.net.fuse();
        d.dir = Some(dir.to_path_buf());
        Ok(d)
    }

    /// Adds a further detector to an ensemble test: `other`'s candidates
    /// for each frame (at its own input size, with its own second stage's
    /// IoUs) are pooled with this one's before the rescoring and the
    /// suppression, which stay this detector's. The precision, flip test,
    /// decoding and quality exponent set on this detector afterwards are
    /// set on the partners too. Fails, adding nothing, on a detector of
    /// other classes or frames, or one that lacks the second stage (or the
    /// depth input) this one's rescoring needs.
    pub fn add_partner(&mut self, other: Detector) -> Result<()> {
        let (a, b) = (&self.meta, &other.meta);
        let name = other.dir_name();
        if a.classes != b.classes {
            return Err(Error::Config(format!(
                "the ensemble's detectors must find the same classes: {:?} against {name}'s {:?}",
                a.classes, b.classes
            )));
        }
        if (a.frame_width, a.frame_height) != (b.frame_width, b.frame_height) {
            return Err(Error::Config(format!(
                "the ensemble's detectors must take the same frames: {}x{} against {name}'s {}x{}",
                a.frame_width, a.frame_height, b.frame_width, b.frame_height
            )));
        }
        if self.roi.is_some() != other.roi.is_some() {
            return Err(Error::Config(format!(
                "the ensemble's detectors must all have a second stage or none ({name} {})",
                if other.roi.is_some() { "has one" } else { "has none" }
            )));
        }
        if b.depth && !a.depth {
            return Err(Error::Config(format!("{name} reads the depth buffer, which this detector is not given")));
        }
        self.partners.push(other);
        Ok(())
    }

    /// The names of the ensemble's further detectors
    /// ([`Detector::add_partner`]): their checkpoint directories.
    pub fn partner_names(&self) -> Vec<String> {
        self.partners.iter().map(Detector::dir_name).collect()
    }

    /// The checkpoint directory this detector was loaded from, or
    /// `(in memory)`.
    pub fn dir_name(&self) -> String {
        self.dir.as_ref().map_or_else(|| "(in memory)".to_string(), |d| d.display().to_string())
    }

    /// Fuses an ensemble's candidates by a vote ([`vote`]) at this IoU
    /// after the rescoring and before the suppression, instead of pooling
    /// them as they are (`None`, the default; no effect without partners).
    pub fn set_vote(&mut self, iou: Option<f32>) -> Result<()> {
        if let Some(t) = iou.filter(|t| !(t.is_finite() && *t > 0.0 && *t <= 1.0)) {
            return Err(Error::Config(format!("a vote's IoU must lie in (0, 1], not {t}")));
        }
        self.vote = iou;
        Ok(())
    }

    /// The IoU of the ensemble's vote ([`Detector::set_vote`]).
    pub fn vote_iou(&self) -> Option<f32> {
        self.vote
    }

    /// Whether the checkpoint's relational rescoring, if it has one, was
    /// fitted on the candidates of this detector's ensemble (or of the
    /// detector alone, without partners), pooled as they are: else
    /// [`Detector::relations`] leaves it out. It is fitted on pooled
    /// candidates (`detect tune --relations`), so an ensemble's vote
    /// ([`Detector::set_vote`]) leaves it out too (held out 0.9251 with
    /// the vote alone, 0.9041 with both: `results/detect-eval-ensemble-vote-relations.json`).
    pub fn relations_fit_ensemble(&self) -> bool {
        self.meta
            .relations
            .as_ref()
            .is_none_or(|r| self.same_partners(&r.partners) && (self.vote.is_none() || self.partners.is_empty()))
    }

    /// Whether relations fitted with the partners `fitted` fit this
    /// detector's ensemble: the same checkpoints (compared by their
    /// canonical paths where they exist), in the same order.
    fn same_partners(&self, fitted: &[String]) -> bool {
        let canon = |p: &str| std::fs::canonicalize(p).unwrap_or_else(|_| PathBuf::from(p));
        let ours = self.partner_names();
        ours.len() == fitted.len() && ours.iter().zip(fitted).all(|(a, b)| a == b || canon(a) == canon(b))
    }

    /// Chooses the inference arithmetic (loading picks f32); the batch
    /// norms are folded again in the new type.
    pub fn set_precision(&mut self, p: Precision) {
        self.net.set_bf16(p.uses_bf16(self.vs.device() == Device::Cpu));
        self.net.fuse();
        self.partners.iter_mut().for_each(|d| d.set_precision(p));
    }

    /// Chooses the decoding of every class (instead of the default or the
    /// per-class one, see [`Detector::nms`]).
    pub fn set_nms(&mut self, how: Suppression) {
        self.nms = Some(how);
        self.partners.iter_mut().for_each(|d| d.set_nms(how));
    }

    /// Sets the exponent of the box quality in the detection score (0: the
    /// heatmap alone; no effect on a detector without the quality head).
    pub fn set_quality_power(&mut self, power: f64) {
        self.quality_power = power;
        self.partners.iter_mut().for_each(|d| d.set_quality_power(power));
    }

    /// The exponent of the box quality in the score, `None` for a detector
    /// without the quality head.
    pub fn quality_power(&self) -> Option<f64> {
        self.net.has_quality().then_some(self.quality_power)
    }

    /// Turns the flip test on or off (it needs the averaged input, not
    /// space-to-depth: a folded frame does not mirror by its columns).
    pub fn set_flip_test(&mut self, on: bool) {
        self.flip_test = on && !self.meta.space_to_depth;
        self.partners.iter_mut().for_each(|d| d.set_flip_test(on));
    }

    /// Detects at another input size (area-resampled; `None`: the size it
    /// was trained for). A fully convolutional network takes any size that
    /// is a whole number of cells; one trained on crops at several scales
    /// is meant for that (see `TrainConfig::scales`).
    pub fn set_input(&mut self, input: Option<[usize; 2]>) -> Result<()> {
        let Some([w, h]) = input else { return Ok(()) };
        let meta = DetectorMeta { input: Some([w, h]), ..self.meta.clone() };
        meta.validate()?;
        self.resize = meta.resizer();
        self.meta = meta;
        Ok(())
    }

    /// Detects at these input sizes WxH too (frames area-resampled to
    /// each), pooling every size's candidates before the second stage's
    /// rescoring and the suppression: a multi-scale test, one network pass
    /// (or flip pair) a size more. Empty (the default): the detector's own
    /// size only. Set after [`Detector::set_input`]. Fails, changing
    /// nothing, on a size the network cannot take or a detector that does
    /// not resample its frames.
    pub fn set_extra_sizes(&mut self, sizes: &[[usize; 2]]) -> Result<()> {
        let mut extra = Vec::with_capacity(sizes.len());
        for &[w, h] in sizes {
            if self.meta.space_to_depth {
                return Err(Error::Config("a multi-scale test needs a detector that resamples its frames".into()));
            }
            let meta = DetectorMeta { input: Some([w, h]), ..self.meta.clone() };
            meta.validate()?;
            extra.push(ExtraSize { resize: meta.resizer(), meta });
        }
        self.extra = extra;
        Ok(())
    }

    /// The further input sizes of a multi-scale test
    /// ([`Detector::set_extra_sizes`]).
    pub fn extra_sizes(&self) -> Vec<[usize; 2]> {
        self.extra.iter().map(|e| [e.meta.input_width(), e.meta.input_height()]).collect()
    }

    /// Swaps the `i`th further size's geometry and resampler with the
    /// detector's own (twice: back as it was).
    fn swap_size(&mut self, i: usize) {
        let e = &mut self.extra[i];
        std::mem::swap(&mut self.meta, &mut e.meta);
        std::mem::swap(&mut self.resize, &mut e.resize);
    }

    /// Whether the flip test is on.
    pub fn flip_test(&self) -> bool {
        self.flip_test
    }

    /// The decoding in use: the one given to [`Detector::set_nms`], else
    /// [`DEFAULT_DECODING_ROI`] for a detector with a second stage and
    /// [`DEFAULT_DECODING`] for one without, unless the checkpoint has a
    /// per-class decoding: then Soft-NMS at each class's σ
    /// ([`Detector::class_sigmas`]).
    pub fn nms(&self) -> Suppression {
        self.nms.unwrap_or(if self.roi.is_some() { DEFAULT_DECODING_ROI } else { DEFAULT_DECODING })
    }

    /// The checkpoint's decoding of class `class`, if it has one.
    fn class_decoding(&self, class: usize) -> Option<ClassDecoding> {
        self.meta.decoding.as_ref()?.get(self.meta.classes.get(class)?).copied()
    }

    /// The Soft-NMS σ of each class when the checkpoint's per-class
    /// decoding is in use (it has one and [`Detector::set_nms`] chose
    /// none), else `None` ([`Detector::nms`] decodes every class).
    pub fn class_sigmas(&self) -> Option<Vec<f32>> {
        if self.nms.is_some() || self.meta.decoding.is_none() {
            return None;
        }
        let Suppression::Soft { sigma: default } = self.nms() else { return None };
        Some((0..self.meta.classes.len()).map(|c| self.class_decoding(c).map_or(default, |d| d.soft_sigma)).collect())
    }

    /// Whether detections compute in bf16.
    pub fn is_bf16(&self) -> bool {
        self.net.is_bf16()
    }

    /// Writes the checkpoint atomically (temporary files, then renames).
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let tmp_w = dir.join("model.tmp.safetensors");
        // The weights are channels-last in memory: safetensors wants them
        // contiguous (the logical NCHW order, which loading copies back).
        let second = self.roi.iter().flat_map(|r| r.vs.variables());
        let named: Vec<(String, Tensor)> =
            self.vs.variables().into_iter().chain(second).map(|(k, v)| (k, v.contiguous())).collect();
        Tensor::write_safetensors(&named, &tmp_w)?;
        let w = dir.join("model.safetensors");
        std::fs::rename(&tmp_w, &w).map_err(|e| Error::io(&w, e))?;
        self.meta.write(dir)
    }

    /// Detects objects in an RGB24 engine frame; boxes in frame pixels,
    /// best first, at most `k`, scoring at least `min_score`. `depth` is
    /// the frame's depth buffer (`width * height` bytes), needed by a
    /// detector trained with depth ([`DetectorMeta::depth`]) and unused by
    /// others.
    pub fn detect(
        &mut self,
        rgb: &[u8],
        depth: Option<&[u8]>,
        width: usize,
        height: usize,
        k: usize,
        min_score: f32,
    ) -> Result<Vec<Detection>> {
        let scores = self.roi_scores();
        let with_iou = self.relations().is_some() || scores.as_ref().is_some_and(|p| p.iter().any(RoiScore::uses_iou));
        let Candidates { dets: mut c, ious, blocks } =
            self.scored_candidates(rgb, depth, width, height, k, min_score, with_iou)?;
        match (ious, self.relations(), scores) {
            (Some(q), Some(r), _) => r.rescore(&mut c, &q),
            (Some(q), None, Some(p)) => roi::rescore(&mut c, &q, &p),
            _ => {}
        }
        if let Some(iou) = self.vote {
            vote(&mut c, &blocks, iou);
        }
        Ok(match self.class_sigmas() {
            Some(sigmas) => suppress_per_class(c, k, min_score, &sigmas),
            None => suppress(c, k, min_score, self.nms()),
        })
    }

    /// The candidates [`Detector::detect`] rescores and suppresses for one
    /// frame (see [`crate::target::candidates`]; boxes in frame pixels),
    /// and, with `with_iou` on a detector with a second stage, the stage's
    /// IoU of each ([`roi::ious`]) by which `detect` rescores them. With a
    /// multi-scale test ([`Detector::set_extra_sizes`]), those of the
    /// detector's own size first, then those of each further size (at most
    /// `k` a size); with an ensemble ([`Detector::add_partner`]), then
    /// each partner's ([`Candidates::blocks`] counts them).
    #[allow(clippy::too_many_arguments)]
    pub fn scored_candidates(
        &mut self,
        rgb: &[u8],
        depth: Option<&[u8]>,
        width: usize,
        height: usize,
        k: usize,
        min_score: f32,
        with_iou: bool,
    ) -> Result<Candidates> {
        let mut c = Vec::new();
        let mut ious = Some(Vec::new());
        // Size 0 is the detector's own; size i > 0 the (i-1)th further one,
        // swapped in for the pass and back out after it.
        for size in 0..=self.extra.len() {
            if size > 0 {
                self.swap_size(size - 1);
            }
            let found = self.run_network(rgb, depth, width, height).and_then(|(out, x)| {
                let cell = self.meta.cell();
                let c = candidates(&out, 0, k, min_score, cell, self.nms());
                let ious = match (&self.roi, &out.features) {
                    (Some(r), Some(f)) if with_iou => Some(roi::ious(&r.head, f, Some(&x), &c, cell)?),
                    _ => None,
                };
                Ok((c, ious))
            });
            if size > 0 {
                self.swap_size(size - 1);
            }
            let (more_c, more_ious) = found?;
            pool(&mut c, &mut ious, more_c, more_ious);
        }
        let mut blocks = vec![c.len()];
        for p in &mut self.partners {
            let more = p.scored_candidates(rgb, depth, width, height, k, min_score, with_iou)?;
            blocks.push(more.dets.len());
            pool(&mut c, &mut ious, more.dets, more.ious);
        }
        Ok(Candidates { dets: c, ious, blocks })
    }

    /// The second stage, if the detector has one.
    pub fn roi(&self) -> Option<&Roi> {
        self.roi.as_ref()
    }

    /// Gives the detector a fresh, untrained second stage (replacing any),
    /// reading the input image over each box too when `pixels` is true.
    /// Fails, changing nothing, on a detector that cannot have one.
    pub fn add_roi_head(&mut self, pixels: bool) -> Result<()> {
        let meta = DetectorMeta {
            roi_head: true,
            roi_pixels: pixels,
            roi_iterations: 0,
            decoding: None,
            relations: None,
            ..self.meta.clone()
        };
        meta.validate()?;
        self.roi = Some(Roi::new(&self.net, self.vs.device(), meta.roi_planes()));
        self.meta = meta;
        Ok(())
    }

    /// Removes the second stage (its training no longer fits a detector
    /// trained further).
    pub fn drop_roi_head(&mut self) {
        self.roi = None;
        self.meta.roi_head = false;
        self.meta.roi_pixels = false;
        self.meta.roi_target = RoiTarget::default();
        self.meta.roi_iterations = 0;
        self.meta.decoding = None;
        self.meta.relations = None;
    }

    /// Sets the exponent of the second stage's IoU in every class's
    /// detection score (`score × IoU^power`, [`RoiScore::Power`]; 0: scores
    /// kept), instead of the per-class decoding's or the default.
    pub fn set_roi_power(&mut self, power: f64) {
        self.roi_score = Some(RoiScore::Power(power));
    }

    /// Sets how the second stage's IoU enters every class's detection
    /// score, instead of the per-class decoding's or the default.
    pub fn set_roi_score(&mut self, score: RoiScore) {
        self.roi_score = Some(score);
    }

    /// Uses the checkpoint's relational rescoring ([`crate::relate`]) or
    /// not (`false`: the second stage's scoring alone, as before it was
    /// fitted).
    pub fn set_relations(&mut self, on: bool) {
        self.use_relations = on;
    }

    /// The relational rescoring [`Detector::detect`] applies: the
    /// checkpoint's, unless switched off ([`Detector::set_relations`]),
    /// replaced by a scoring set with [`Detector::set_roi_score`] or
    /// [`Detector::set_roi_power`], or fitted on other candidates than this
    /// detector's ensemble gives ([`Detector::relations_fit_ensemble`]:
    /// another ensemble's, or pooled ones where it votes).
    pub fn relations(&self) -> Option<&Relations> {
        self.roi.as_ref()?;
        let r = self.meta.relations.as_ref()?;
        (self.use_relations && self.roi_score.is_none() && self.relations_fit_ensemble()).then_some(r)
    }

    /// How the second stage's IoU enters each class's score: as given to
    /// [`Detector::set_roi_score`], else the checkpoint's per-class
    /// decoding's, else [`DEFAULT_ROI_SCORE`]; `None` for a detector
    /// without a second stage.
    pub fn roi_scores(&self) -> Option<Vec<RoiScore>> {
        self.roi.as_ref()?;
        Some(
            (0..self.meta.classes.len())
                .map(|c| {
                    self.roi_score.or_else(|| self.class_decoding(c).map(|d| d.roi_score)).unwrap_or(DEFAULT_ROI_SCORE)
                })
                .collect(),
        )
    }

    /// The dense outputs [`Detector::detect`] decodes, for one RGB24 engine
    /// frame (and its depth buffer, for a detector trained with depth): a
    /// batch of one, flip test merged, scores rescored by the box quality;
    /// at the detector's own input size (a multi-scale test's further
    /// sizes are not run here).
    /// One output cell spans [`DetectorMeta::cell`] frame pixels.
    pub fn outputs(&mut self, rgb: &[u8], depth: Option<&[u8]>, width: usize, height: usize) -> Result<Outputs> {
        Ok(self.run_network(rgb, depth, width, height)?.0)
    }

    /// [`Self::outputs`] and the network's input they came from (the frame,
    /// not its mirror: `[1, planes, H, W]` bytes), which a second stage
    /// reading pixels samples.
    fn run_network(
        &mut self,
        rgb: &[u8],
        depth: Option<&[u8]>,
        width: usize,
        height: usize,
    ) -> Result<(Outputs, Tensor)> {
        if (width, height) != (self.meta.frame_width, self.meta.frame_height) || rgb.len() != width * height * 3 {
            return Err(Error::Config(format!(
                "the detector takes {}x{} RGB frames, got {width}x{height} ({} bytes)",
                self.meta.frame_width,
                self.meta.frame_height,
                rgb.len()
            )));
        }
        let depth = match (self.meta.depth, depth) {
            (false, _) => None,
            (true, Some(d)) if d.len() == width * height => Some(d),
            (true, Some(d)) => {
                return Err(Error::Config(format!(
                    "the depth buffer has {} bytes, the {width}x{height} frame needs {}",
                    d.len(),
                    width * height
                )));
            }
            (true, None) => {
                return Err(Error::Config("this detector was trained with depth: give it the depth buffer".into()));
            }
        };
        match &mut self.resize {
            Some(r) => {
                r.apply(rgb, &mut self.chw);
                if let Some(d) = depth {
                    r.append_plane(d, &mut self.chw);
                }
            }
            None => downsample_chw(rgb, width, height, self.meta.reduce(), &mut self.chw),
        }
        let input = if self.meta.space_to_depth {
            space_to_depth(&self.chw, width, height, self.meta.factor, &mut self.s2d);
            &self.s2d
        } else {
            &self.chw
        };
        let (iw, ih) = (self.meta.input_width() as i64, self.meta.input_height() as i64);
        let c = self.meta.in_channels() as i64;
        let x = Tensor::from_slice(input).view([1, c, ih, iw]).to_device(self.vs.device());
        let out = tch::no_grad(|| {
            if self.flip_test {
                self.net.forward(&Tensor::cat(&[&x, &x.flip([3])], 0), false).merge_flipped()
            } else {
                self.net.forward(&x, false)
            }
        });
        Ok((out.rescored(self.quality_power), x))
    }
}

/// Fuses an ensemble's candidates as weighted boxes fusion does
/// (Solovyev et al. 2019), one candidate at a time: `blocks` gives how
/// many consecutive candidates each of the M detectors gave. Each
/// candidate is matched, in every other detector's block, to the
/// candidate of its class it overlaps most, if that IoU reaches `iou`;
/// its score becomes the sum of its own and its matches' scores over M (a
/// box only one detector finds keeps 1/M of its score), its box the
/// score-weighted mean of its own and its matches' boxes. Every candidate
/// stays: the duplicates the vote leaves are for the suppression.
///
/// # Panics
/// If `blocks` holds more candidates than `c`.
pub fn vote(c: &mut [Detection], blocks: &[usize], iou: f32) {
    if blocks.len() < 2 {
        return;
    }
    let mut starts = Vec::with_capacity(blocks.len() + 1);
    starts.push(0);
    for n in blocks {
        starts.push(starts[starts.len() - 1] + n);
    }
    let before: Vec<Detection> = c.to_vec();
    let m = blocks.len() as f32;
    for (g, w) in starts.windows(2).enumerate() {
        for i in w[0]..w[1] {
            let d = &before[i];
            let (mut score, mut weight) = (d.score, d.score);
            let mut b = [d.bbox.x0 * d.score, d.bbox.y0 * d.score, d.bbox.x1 * d.score, d.bbox.y1 * d.score];
            for (h, other) in starts.windows(2).enumerate() {
                if h == g {
                    continue;
                }
                let best = before[other[0]..other[1]]
                    .iter()
                    .filter(|o| o.class == d.class)
                    .map(|o| (o.bbox.iou(&d.bbox), o))
                    .max_by(|a, b| a.0.total_cmp(&b.0));
                if let Some((overlap, o)) = best
                    && overlap >= iou
                {
                    score += o.score;
                    weight += o.score;
                    for (v, e) in b.iter_mut().zip([o.bbox.x0, o.bbox.y0, o.bbox.x1, o.bbox.y1]) {
                        *v += e * o.score;
                    }
                }
            }
            if weight > 0.0 {
                c[i].bbox = BBox { x0: b[0] / weight, y0: b[1] / weight, x1: b[2] / weight, y1: b[3] / weight };
            }
            c[i].score = score / m;
        }
    }
}

/// Appends one pass's candidates and IoUs to the pooled ones (the IoUs
/// become `None` once a pass has none).
fn pool(c: &mut Vec<Detection>, ious: &mut Option<Vec<f32>>, more_c: Vec<Detection>, more_ious: Option<Vec<f32>>) {
    c.extend(more_c);
    *ious = match (ious.take(), more_ious) {
        (Some(mut q), Some(more_q)) => {
            q.extend(more_q);
            Some(q)
        }
        _ => None,
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small detector's description: 64x48 frames averaged by 2, or
    /// folded into channels with `space_to_depth`.
    fn meta(space_to_depth: bool) -> DetectorMeta {
        DetectorMeta {
            classes: vec!["a".into(), "b".into()],
            frame_width: 64,
            frame_height: 48,
            factor: 2,
            space_to_depth,
            width: 0.25,
            log_size: false,
            stem: false,
            input: None,
            context: false,
            stride: STRIDE as usize,
            quality: true,
            box_head: false,
            depth: false,
            separable: false,
            roi_head: false,
            roi_pixels: false,
            roi_target: RoiTarget::default(),
            roi_iterations: 0,
            decoding: None,
            relations: None,
            iterations: 0,
            planned_iterations: 0,
            dataset: String::new(),
            train_frames: 0,
            train_seconds: 0.0,
            last_loss: f64::NAN,
        }
    }

    #[test]
    fn the_default_decoding_follows_the_second_stage_until_one_is_chosen() {
        let mut det = Detector::new(meta(false), Device::Cpu).expect("a detector");
        assert_eq!(det.nms(), DEFAULT_DECODING);
        det.add_roi_head(false).expect("a second stage");
        assert_eq!(det.nms(), DEFAULT_DECODING_ROI);
        assert_ne!(DEFAULT_DECODING_ROI, DEFAULT_DECODING);
        let greedy = Suppression::Greedy { iou: 0.5 };
        det.set_nms(greedy);
        assert_eq!(det.nms(), greedy);
        det.drop_roi_head();
        assert_eq!(det.nms(), greedy, "a chosen decoding stays");
    }

    #[test]
    fn a_multi_scale_test_pools_the_candidates_of_every_size() {
        let mut det = Detector::new(meta(false), Device::Cpu).expect("a detector");
        let (w, h) = (64, 48);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let cands = |d: &mut Detector| d.scored_candidates(&rgb, None, w, h, 30, 0.0, false).expect("candidates").dets;
        let own = cands(&mut det);
        det.set_extra_sizes(&[[64, 48]]).expect("a further size");
        assert_eq!(det.extra_sizes(), vec![[64, 48]]);
        let pooled = cands(&mut det);
        assert_eq!(det.meta.input, None, "the detector's own size is back");
        assert_eq!((det.meta.input_width(), det.meta.input_height()), (32, 24));
        det.set_extra_sizes(&[]).expect("no further size");
        det.set_input(Some([64, 48])).expect("the frame size");
        let other = cands(&mut det);
        assert!(!own.is_empty() && !other.is_empty());
        assert_ne!(own, other, "the two sizes see different boxes");
        assert_eq!(pooled.len(), own.len() + other.len());
        assert_eq!(&pooled[..own.len()], own.as_slice(), "the own size's candidates first");
        assert_eq!(&pooled[own.len()..], other.as_slice(), "then the further size's");
    }

    #[test]
    fn an_ensemble_pools_its_partners_candidates_after_its_own() {
        let (w, h) = (64, 48);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let found = |d: &mut Detector| d.scored_candidates(&rgb, None, w, h, 30, 0.0, true).expect("candidates");
        let cands = |d: &mut Detector| {
            let c = found(d);
            (c.dets, c.ious)
        };
        let mut det = Detector::new(meta(false), Device::Cpu).expect("a detector");
        let mut other = Detector::new(meta(false), Device::Cpu).expect("another");
        det.add_roi_head(false).expect("a second stage");
        other.add_roi_head(false).expect("a second stage");
        let (own, own_q) = cands(&mut det);
        let (theirs, their_q) = cands(&mut other);
        assert_ne!(own, theirs, "two initialisations see different boxes");
        det.add_partner(other).expect("a partner");
        assert_eq!(det.partner_names(), vec!["(in memory)".to_string()]);
        assert_eq!(found(&mut det).blocks, vec![own.len(), theirs.len()], "each detector's count");
        let (pooled, pooled_q) = cands(&mut det);
        assert_eq!(pooled.len(), own.len() + theirs.len());
        assert_eq!(&pooled[..own.len()], own.as_slice(), "the detector's own candidates first");
        assert_eq!(&pooled[own.len()..], theirs.as_slice(), "then the partner's");
        let (own_q, their_q, pooled_q) = (own_q.expect("ious"), their_q.expect("ious"), pooled_q.expect("ious"));
        assert_eq!(pooled_q, [own_q, their_q].concat(), "each candidate with its own stage's IoU");
        det.set_flip_test(false);
        assert!(det.partners.iter().all(|p| !p.flip_test()), "settings reach the partners");
    }

    #[test]
    fn a_vote_averages_matched_scores_and_boxes_over_the_ensemble() {
        let d = |class, score, x0, x1| Detection { class, score, bbox: BBox { x0, y0: 0.0, x1, y1: 10.0 } };
        let mut c = vec![d(0, 0.8, 0.0, 10.0), d(0, 0.4, 20.0, 30.0), d(0, 0.6, 1.0, 11.0), d(1, 0.9, 0.0, 10.0)];
        vote(&mut c, &[2, 2], 0.5);
        let close = |a: f32, b: f32| (a - b).abs() < 1e-5;
        // IoU of the first with the third: 90 / 110 = 0.818, a match.
        assert!(close(c[0].score, 0.7) && close(c[2].score, 0.7), "{c:?}");
        assert!(close(c[0].bbox.x0, 0.6 / 1.4) && close(c[0].bbox.x1, 14.6 / 1.4), "{:?}", c[0].bbox);
        assert_eq!(c[0].bbox, c[2].bbox, "both ends of a match fuse to one box");
        assert!(close(c[1].score, 0.2) && c[1].bbox.x0 == 20.0, "unmatched: half its score, its box");
        assert!(close(c[3].score, 0.45), "another class is no match");
        let mut c = vec![d(0, 0.8, 0.0, 10.0), d(0, 0.6, 1.0, 11.0)];
        vote(&mut c, &[1, 1], 0.9);
        assert!(close(c[0].score, 0.4) && close(c[1].score, 0.3), "below the vote's IoU: no match");
        let mut one = vec![d(0, 0.8, 0.0, 10.0)];
        vote(&mut one, &[1], 0.5);
        assert!(close(one[0].score, 0.8), "a detector alone does not vote");
        let mut det = Detector::new(meta(false), Device::Cpu).expect("a detector");
        assert!(det.set_vote(Some(0.0)).is_err() && det.set_vote(Some(1.5)).is_err() && det.vote_iou().is_none());
        det.set_vote(Some(0.55)).expect("a vote");
        assert_eq!(det.vote_iou(), Some(0.55));
    }

    #[test]
    fn an_ensemble_refuses_partners_that_do_not_fit_and_relations_fitted_on_another() {
        let mut det = Detector::new(meta(false), Device::Cpu).expect("a detector");
        det.add_roi_head(false).expect("a second stage");
        let other_classes = DetectorMeta { classes: vec!["a".into()], ..meta(false) };
        let e = det.add_partner(Detector::new(other_classes, Device::Cpu).expect("a detector")).expect_err("classes");
        assert!(e.to_string().contains("same classes"), "{e}");
        let e = det.add_partner(Detector::new(meta(false), Device::Cpu).expect("a detector")).expect_err("no stage");
        assert!(e.to_string().contains("second stage"), "{e}");
        assert!(det.partner_names().is_empty(), "nothing added");
        let f = crate::relate::BASE_FEATURES + 2;
        let one = crate::relate::Dense { inputs: f, outputs: 1, weight: vec![0.0; f], bias: vec![0.0] };
        let fitted_with = |partners: Vec<String>| Relations {
            classes: 2,
            mean: vec![0.0; f],
            scale: vec![1.0; f],
            layers: vec![one.clone()],
            offset: 0.0,
            frames: 1,
            partners,
        };
        det.meta.relations = Some(fitted_with(Vec::new()));
        assert!(det.relations().is_some() && det.relations_fit_ensemble(), "fitted on the detector alone");
        det.meta.relations = Some(fitted_with(vec!["runs/elsewhere".into()]));
        assert!(det.relations().is_none() && !det.relations_fit_ensemble(), "fitted on an ensemble");
        let mut partner = Detector::new(meta(false), Device::Cpu).expect("a detector");
        partner.add_roi_head(false).expect("a second stage");
        det.add_partner(partner).expect("a partner");
        assert!(det.relations().is_none(), "fitted on another ensemble");
        det.meta.relations = Some(fitted_with(vec!["(in memory)".into()]));
        assert!(det.relations().is_some(), "fitted on this one");
        det.set_vote(Some(0.55)).expect("a vote");
        assert!(det.relations().is_none() && !det.relations_fit_ensemble(), "fitted on pooled candidates, not a vote");
    }

    #[test]
    fn a_multi_scale_test_refuses_sizes_the_frames_do_not_fit() {
        let mut det = Detector::new(meta(false), Device::Cpu).expect("a detector");
        det.set_extra_sizes(&[[64, 48]]).expect("a further size");
        assert!(det.set_extra_sizes(&[[32, 32]]).is_err(), "another aspect ratio");
        assert!(det.set_extra_sizes(&[[128, 96]]).is_err(), "larger than the frames");
        assert_eq!(det.extra_sizes(), vec![[64, 48]], "nothing changed");
        let mut s2d = Detector::new(meta(true), Device::Cpu).expect("a space-to-depth detector");
        assert!(s2d.set_extra_sizes(&[[32, 24]]).is_err(), "no resampler");
    }

    #[test]
    fn a_second_stage_needs_averaged_or_resampled_frames() {
        let mut det = Detector::new(meta(true), Device::Cpu).expect("a space-to-depth detector");
        let e = det.add_roi_head(true).expect_err("no second stage on space-to-depth input");
        assert!(e.to_string().contains("second stage"), "{e}");
        assert!(det.roi().is_none() && !det.meta.roi_head && !det.meta.roi_pixels, "nothing changed");
        let loaded = DetectorMeta { roi_head: true, ..meta(true) };
        assert!(loaded.validate().is_err(), "nor in a checkpoint's description");
    }
}
