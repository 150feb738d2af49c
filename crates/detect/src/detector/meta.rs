//! What a checkpoint says about its network (`detector.json`): the
//! description, its checks, and reading it.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::dataset::{AreaResize, Dataset};
use crate::error::{Error, Result};
use crate::model::STRIDE;
use crate::relate::Relations;
use crate::roi::RoiScore;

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
    /// Frame pixels per cell of the network's input grid (integer), when
    /// frames are averaged down (`input` none).
    pub factor: usize,
    /// Channel width multiplier of the network (1: the default
    /// 16-32-64-128 backbone; checkpoints from before it existed are 1).
    #[serde(default = "one")]
    pub width: f64,
    /// The network's input size (width, height) when frames are
    /// area-resampled to it by a fractional factor (see
    /// [`crate::dataset::AreaResize`]); `None`: frame size / `factor`.
    #[serde(default)]
    pub input: Option<[usize; 2]>,
    /// A dilated context block at stride 16 (see
    /// [`crate::model::Arch::context`]).
    #[serde(default)]
    pub context: bool,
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
    /// A second stage rescoring each candidate box (see
    /// [`crate::roi`]; checkpoints from before it existed have none).
    #[serde(default)]
    pub roi_head: bool,
    /// Training iterations of the second stage done (see
    /// [`crate::roi_train`]).
    #[serde(default)]
    pub roi_iterations: u64,
    /// Decoding chosen for each class by name (`slamdoom detect tune`, see
    /// [`crate::tune`](mod@crate::tune)); `None`: the defaults
    /// ([`super::DEFAULT_DECODING`], [`super::DEFAULT_DECODING_ROI`],
    /// [`super::DEFAULT_ROI_SCORE`]). Cleared when the detector or its
    /// second stage trains further.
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

/// The keys of options measured without gain and removed (see
/// `results/detect.md`), each with the value by which a checkpoint says it
/// did not use the option: checkpoints written before the removal carry
/// them, and they load when every one has that value.
fn removed_options() -> [(&'static str, serde_json::Value); 7] {
    use serde_json::json;
    [
        ("space_to_depth", json!(false)),
        ("stem", json!(false)),
        ("log_size", json!(false)),
        ("separable", json!(false)),
        ("stride", json!(STRIDE)),
        ("roi_pixels", json!(false)),
        ("roi_target", json!("iou")),
    ]
}

impl DetectorMeta {
    /// Reads a checkpoint's `detector.json`. The keys of the options that
    /// were measured without gain and removed (`space_to_depth`, `stem`,
    /// `log_size`, `separable`, `stride`, `roi_pixels`, `roi_target`) are
    /// accepted at the values that describe the detector this crate builds
    /// (off, stride 4, the IoU target); any other value is a clear error.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let bad = |e: String| Error::Checkpoint(format!("{}: {e}", path.display()));
        let mut v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if let Some(fields) = v.as_object_mut() {
            for (key, off) in removed_options() {
                match fields.remove(key) {
                    Some(got) if got != off => {
                        return Err(bad(format!(
                            "`{key}` is {got}: this detector uses an option that was measured without gain and \
                             removed (results/detect.md); only detectors with `{key}` {off} load now"
                        )));
                    }
                    _ => {}
                }
            }
        }
        serde_json::from_value(v).map_err(|e| bad(e.to_string()))
    }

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
    pub(crate) fn resizer(&self) -> Option<AreaResize> {
        self.input.map(|[w, h]| AreaResize::new((self.frame_width, self.frame_height), (w, h)))
    }

    /// Frame pixels per input pixel (fractional with a resampled `input`).
    pub fn scale(&self) -> f32 {
        self.frame_width as f32 / self.input_width() as f32
    }
    /// Frame pixels per output cell.
    pub fn cell(&self) -> f32 {
        self.scale() * STRIDE as f32
    }

    /// Input planes of the network (3, 4 with depth).
    pub fn in_channels(&self) -> usize {
        3 + usize::from(self.depth)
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

    /// Checks that the input is a whole number of output cells, the depth
    /// plane has a resampled input, and the decoding and relations fit the
    /// classes and the second stage.
    pub fn validate(&self) -> Result<()> {
        if !(0.25..=4.0).contains(&self.width) {
            return Err(Error::Config(format!("network width {} is outside 0.25-4", self.width)));
        }
        if self.depth && self.input.is_none() {
            return Err(Error::Config("a depth input plane needs an area-resampled input size (--input)".into()));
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
        let cells = 2 * STRIDE as usize;
        if let Some([w, h]) = self.input {
            let (sx, sy) = (self.frame_width as f64 / w as f64, self.frame_height as f64 / h as f64);
            if w == 0
                || h == 0
                || w > self.frame_width
                || h > self.frame_height
                || (sx - sy).abs() > 0.01 * sx
                || !w.is_multiple_of(cells)
                || !h.is_multiple_of(cells)
            {
                return Err(Error::Config(format!(
                    "input {w}x{h} does not fit {}x{} frames (no larger, the same aspect ratio, both sides whole \
                     multiples of {cells})",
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `detector.json` as the published detector (`models/detector`) has
    /// it: written before the removals, with every removed option's key
    /// at its off value.
    const PUBLISHED: &str = r#"{
      "classes": ["monster", "health", "hg_weapon", "hg_ammo", "other"],
      "frame_width": 320, "frame_height": 240, "factor": 2,
      "space_to_depth": false, "width": 1.5, "log_size": false, "stem": false,
      "input": [224, 168], "context": true, "stride": 4, "quality": true, "box_head": false,
      "depth": true, "separable": false, "roi_head": true, "roi_pixels": false,
      "roi_target": "iou", "roi_iterations": 6000, "iterations": 26000,
      "planned_iterations": 26000, "dataset": "/root/data/det", "train_frames": 20073,
      "train_seconds": 3340.4, "last_loss": 1.35
    }"#;

    fn read(text: &str) -> Result<DetectorMeta> {
        static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("slamdoom-meta-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("detector.json");
        std::fs::write(&path, text).expect("write");
        let meta = DetectorMeta::read(&path);
        let _ = std::fs::remove_dir_all(&dir);
        meta
    }

    #[test]
    fn removed_options_load_at_their_off_values_and_are_refused_on() {
        let meta = read(PUBLISHED).expect("the published detector's description");
        assert_eq!((meta.input, meta.depth, meta.roi_head, meta.roi_iterations), (Some([224, 168]), true, true, 6000));
        meta.validate().expect("valid");
        // Written again, the removed keys are gone, and it reads back.
        let written = serde_json::to_value(&meta).expect("json");
        for (key, _) in removed_options() {
            assert!(written.get(key).is_none(), "{key} written");
        }
        read(&written.to_string()).expect("a description without the removed keys");
        for (key, on) in [
            ("space_to_depth", "true"),
            ("stem", "true"),
            ("log_size", "true"),
            ("separable", "true"),
            ("stride", "2"),
            ("roi_pixels", "true"),
            ("roi_target", "\"hit\""),
        ] {
            let text = PUBLISHED.replacen(&format!("\"{key}\": "), &format!("\"{key}\": {on}, \"was_{key}\": "), 1);
            let e = read(&text).expect_err(key).to_string();
            assert!(e.contains(&format!("`{key}` is {on}")) && e.contains("removed"), "{e}");
        }
    }
}
