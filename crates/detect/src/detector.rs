//! A trained detector: network, checkpoint files, and detection on raw
//! engine frames.
//!
//! A checkpoint directory holds `model.safetensors` (weights, batch-norm
//! statistics included) and `detector.json` ([`DetectorMeta`], described
//! and checked in `detector/meta.rs`). How a detector detects is its
//! [`DetectOptions`] (`detector/options.rs`); the flip test and the
//! multi-scale test are in `detector/tta.rs`, the decoding of a frame's
//! candidates and its defaults in `detector/decode.rs`, ensembles in
//! `detector/ensemble.rs`.

mod decode;
mod ensemble;
mod meta;
mod options;
mod tta;

use std::path::{Path, PathBuf};

use tch::{Device, Tensor, nn};

use crate::ap::Detection;
use crate::dataset::downsample_chw;
use crate::error::{Error, Result};
use crate::model::{Arch, CenterNet, Outputs, weights_channels_last};
use crate::roi::{self, RoiHead};
use crate::target::candidates;

pub use decode::{DEFAULT_DECODING, DEFAULT_DECODING_ROI, DEFAULT_QUALITY_POWER, DEFAULT_ROI_SCORE};
pub use ensemble::vote;
pub use meta::{ClassDecoding, DEFAULT_DIR, DetectorMeta};
pub use options::DetectOptions;
use tta::InputSize;

/// A detector ready to run.
pub struct Detector {
    /// Its variables.
    pub vs: nn::VarStore,
    /// The network.
    pub net: CenterNet,
    /// Its geometry and history, as the checkpoint says.
    pub meta: DetectorMeta,
    /// How it detects ([`Detector::configure`]).
    opts: DetectOptions,
    /// The second stage, when the checkpoint has one.
    roi: Option<Roi>,
    /// The input sizes it detects at: its own (the options' `input`, else
    /// the trained one), then a multi-scale test's further ones.
    sizes: Vec<InputSize>,
    /// The network's input, reused from frame to frame.
    chw: Vec<u8>,
    /// The checkpoint directory it was loaded from, as given to
    /// [`Detector::load`] (`None`: built in memory).
    dir: Option<PathBuf>,
    /// Further detectors of an ensemble test, whose candidates are pooled
    /// with this one's ([`Detector::add_partner`]; none by default).
    partners: Vec<Detector>,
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
    /// A fresh head for `net`'s features on `dev`.
    fn new(net: &CenterNet, dev: Device) -> Self {
        let vs = nn::VarStore::new(dev);
        let head = RoiHead::new(&(vs.root() / "roi"), net.head_channels(), net.classes());
        Self { vs, head }
    }
}

impl Detector {
    /// A freshly initialised detector, detecting with the default
    /// [`DetectOptions`].
    pub fn new(meta: DetectorMeta, dev: Device) -> Result<Self> {
        meta.validate()?;
        let vs = nn::VarStore::new(dev);
        let arch = Arch { width: meta.width, context: meta.context };
        let mut net = CenterNet::with_options(&vs.root(), meta.classes.len() as i64, meta.in_channels() as i64, &arch);
        if meta.quality {
            net = net.with_quality(&vs.root());
        }
        if meta.box_head {
            net = net.with_box_head(&vs.root());
        }
        weights_channels_last(&vs);
        let roi = meta.roi_head.then(|| Roi::new(&net, dev));
        let sizes = vec![InputSize::of(&meta, None)?];
        Ok(Self {
            vs,
            net,
            meta,
            opts: DetectOptions::default(),
            roi,
            sizes,
            chw: Vec::new(),
            dir: None,
            partners: Vec::new(),
        })
    }

    /// Loads a checkpoint directory, batch norms folded for inference (in
    /// f32, the default [`DetectOptions`]).
    pub fn load(dir: &Path, dev: Device) -> Result<Self> {
        let (w, m) = (dir.join("model.safetensors"), dir.join("detector.json"));
        if !w.exists() || !m.exists() {
            return Err(Error::Checkpoint(format!(
                "no detector in {} (model.safetensors + detector.json): train one with `slamdoom detect train`",
                dir.display()
            )));
        }
        let mut d = Self::new(DetectorMeta::read(&m)?, dev)?;
        let mut missing = d.vs.load_partial(&w).map_err(|e| Error::Checkpoint(format!("{}: {e}", w.display())))?;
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

    /// Whether detections compute in bf16.
    pub fn is_bf16(&self) -> bool {
        self.net.is_bf16()
    }

    /// The input size WxH the detector detects at (a multi-scale test's
    /// further sizes aside).
    pub fn input_size(&self) -> [usize; 2] {
        [self.sizes[0].w, self.sizes[0].h]
    }

    /// The exponent of the box quality in the score, `None` for a detector
    /// without the quality head.
    pub fn quality_power(&self) -> Option<f64> {
        self.net.has_quality().then_some(self.opts.quality_power)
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
        let with_iou = self.needs_ious();
        let c = self.scored_candidates(rgb, depth, width, height, k, min_score, with_iou)?;
        Ok(self.decode(c, k, min_score))
    }

    /// The candidates [`Detector::detect`] rescores and suppresses for one
    /// frame (see [`crate::target::candidates`]; boxes in frame pixels),
    /// and, with `with_iou` on a detector with a second stage, the stage's
    /// IoU of each ([`roi::ious`]) by which `detect` rescores them. With a
    /// multi-scale test ([`DetectOptions::extra_sizes`]), those of the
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
        for size in 0..self.sizes.len() {
            let out = self.run_network(size, rgb, depth, width, height)?;
            let cell = self.sizes[size].cell;
            let more_c = candidates(&out, 0, k, min_score, cell, self.nms());
            let more_ious = match (&self.roi, &out.features) {
                (Some(r), Some(f)) if with_iou => Some(roi::ious(&r.head, f, &more_c, cell)?),
                _ => None,
            };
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

    /// The dense outputs [`Detector::detect`] decodes, for one RGB24 engine
    /// frame (and its depth buffer, for a detector trained with depth): a
    /// batch of one, flip test merged, scores rescored by the box quality;
    /// at the detector's own input size (a multi-scale test's further
    /// sizes are not run here). One output cell spans
    /// [`Detector::cell`] frame pixels.
    pub fn outputs(&mut self, rgb: &[u8], depth: Option<&[u8]>, width: usize, height: usize) -> Result<Outputs> {
        self.run_network(0, rgb, depth, width, height)
    }

    /// Frame pixels per output cell at the detector's own input size.
    pub fn cell(&self) -> f32 {
        self.sizes[0].cell
    }

    /// [`Self::outputs`] at input size `size` (0: the detector's own, then
    /// the multi-scale test's further ones).
    fn run_network(
        &mut self,
        size: usize,
        rgb: &[u8],
        depth: Option<&[u8]>,
        width: usize,
        height: usize,
    ) -> Result<Outputs> {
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
        let at = &mut self.sizes[size];
        match &mut at.resize {
            Some(r) => {
                r.apply(rgb, &mut self.chw);
                if let Some(d) = depth {
                    r.append_plane(d, &mut self.chw);
                }
            }
            None => downsample_chw(rgb, width, height, self.meta.factor, &mut self.chw),
        }
        let (iw, ih) = (at.w as i64, at.h as i64);
        let c = self.meta.in_channels() as i64;
        let x = Tensor::from_slice(&self.chw).view([1, c, ih, iw]).to_device(self.vs.device());
        Ok(tta::forward(&self.net, &x, self.opts.flip_test).rescored(self.opts.quality_power))
    }

    /// The second stage, if the detector has one.
    pub fn roi(&self) -> Option<&Roi> {
        self.roi.as_ref()
    }

    /// Gives the detector a fresh, untrained second stage (replacing any).
    /// Fails, changing nothing, on a detector that cannot have one.
    pub fn add_roi_head(&mut self) -> Result<()> {
        let meta =
            DetectorMeta { roi_head: true, roi_iterations: 0, decoding: None, relations: None, ..self.meta.clone() };
        meta.validate()?;
        self.roi = Some(Roi::new(&self.net, self.vs.device()));
        self.meta = meta;
        Ok(())
    }

    /// Removes the second stage (its training no longer fits a detector
    /// trained further).
    pub fn drop_roi_head(&mut self) {
        self.roi = None;
        self.meta.roi_head = false;
        self.meta.roi_iterations = 0;
        self.meta.decoding = None;
        self.meta.relations = None;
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
pub(crate) mod tests {
    use super::*;
    use crate::target::Suppression;

    /// A small detector's description: 64x48 frames averaged by 2.
    pub(crate) fn meta() -> DetectorMeta {
        DetectorMeta {
            classes: vec!["a".into(), "b".into()],
            frame_width: 64,
            frame_height: 48,
            factor: 2,
            width: 0.25,
            input: None,
            context: false,
            quality: true,
            box_head: false,
            depth: false,
            roi_head: false,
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

    /// A frame of `meta()`'s size with some texture.
    pub(crate) fn frame() -> Vec<u8> {
        (0..64 * 48 * 3).map(|i| (i * 37 % 251) as u8).collect()
    }

    #[test]
    fn the_default_decoding_follows_the_second_stage_until_one_is_chosen() {
        let mut det = Detector::new(meta(), Device::Cpu).expect("a detector");
        assert_eq!(det.nms(), DEFAULT_DECODING);
        det.add_roi_head().expect("a second stage");
        assert_eq!(det.nms(), DEFAULT_DECODING_ROI);
        assert_ne!(DEFAULT_DECODING_ROI, DEFAULT_DECODING);
        let greedy = Suppression::Greedy { iou: 0.5 };
        det.configure(DetectOptions { nms: Some(greedy), ..DetectOptions::default() }).expect("greedy NMS");
        assert_eq!(det.nms(), greedy);
        det.drop_roi_head();
        assert_eq!(det.nms(), greedy, "a chosen decoding stays");
    }

    #[test]
    fn options_out_of_range_are_refused_and_change_nothing() {
        let mut det = Detector::new(meta(), Device::Cpu).expect("a detector");
        det.configure(DetectOptions { input: Some([64, 48]), ..DetectOptions::default() }).expect("the frame size");
        let before = det.options().clone();
        for bad in [
            DetectOptions { nms: Some(Suppression::Greedy { iou: 2.0 }), ..DetectOptions::default() },
            DetectOptions { nms: Some(Suppression::Soft { sigma: 0.0 }), ..DetectOptions::default() },
            DetectOptions { quality_power: -1.0, ..DetectOptions::default() },
            DetectOptions { vote: Some(1.5), ..DetectOptions::default() },
            DetectOptions { roi_score: Some(crate::RoiScore::Power(f64::NAN)), ..DetectOptions::default() },
            DetectOptions { extra_sizes: vec![[32, 32]], ..DetectOptions::default() },
        ] {
            assert!(det.configure(bad.clone()).is_err(), "{bad:?}");
            assert_eq!(det.options(), &before, "nothing changed");
            assert_eq!(det.input_size(), [64, 48]);
        }
        // Back to the trained size.
        det.configure(DetectOptions::default()).expect("defaults");
        assert_eq!(det.input_size(), [32, 24]);
        // Serde: a field given, the others default; an unknown one refused.
        let o: DetectOptions = serde_json::from_str(r#"{"flip_test": false}"#).expect("one field");
        assert_eq!(o, DetectOptions { flip_test: false, ..DetectOptions::default() });
        assert!(serde_json::from_str::<DetectOptions>(r#"{"flip": false}"#).is_err());
    }
}
