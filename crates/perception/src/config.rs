//! What the reconstructed map is configured by (`[input.perception]` in a
//! training config).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use slamdoom_core::Precision;
use slamdoom_fusion::FusionConfig;

use crate::{Error, Result};

/// Settings of the reconstructed source. Every field has a default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// The detector's checkpoint directory (`model.safetensors` +
    /// `detector.json`, as `slamdoom detect train` writes it; default
    /// `models/detector`, relative to the working directory).
    pub detector: PathBuf,
    /// Detector arithmetic (default `auto`: bf16 where the CPU has it).
    pub precision: Precision,
    /// Average the detector with its mirror image (default false: twice
    /// the cost for about 0.015 of map50, `results/detect.md`).
    pub flip_test: bool,
    /// Boxes scoring at least this mask their pixels out of the tracker's
    /// keypoints and the fusion's depth (default 0.2: a missed mask costs
    /// more than masking a little background).
    pub mask_score: f32,
    /// Boxes scoring at least this become objects on the map (default 0.5:
    /// chosen on deathmatch seed 4, which the reported seeds 1-3 are not;
    /// 0.4 / 0.6 gave precision 0.834 / 0.868 and recall 0.855 / 0.841).
    pub object_score: f32,
    /// At most this many boxes a frame (default 32).
    pub top_k: usize,
    /// Only the walls within this many map units (each way) of the agent
    /// go on the map (default 800: an egocentric view of radius 512 seen at
    /// any heading needs 724). `None`: every wall, for a fixed view.
    pub walls_within: Option<f64>,
    /// The depth fusion.
    pub fusion: FusionConfig,
    /// Run the tracker's loop closing on a thread of its own (default true).
    pub loop_thread: bool,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            detector: PathBuf::from("models/detector"),
            precision: Precision::Auto,
            flip_test: false,
            mask_score: 0.2,
            object_score: 0.5,
            top_k: 32,
            walls_within: Some(800.0),
            fusion: FusionConfig::default(),
            loop_thread: true,
        }
    }
}

impl PerceptionConfig {
    /// Checks the values (the fusion's included).
    pub fn validate(&self) -> Result<()> {
        let unit = 0.0..=1.0;
        if !unit.contains(&self.mask_score) || !unit.contains(&self.object_score) {
            return Err(Error::Config(format!(
                "mask_score and object_score must be in [0, 1], got {} and {}",
                self.mask_score, self.object_score
            )));
        }
        if self.top_k == 0 {
            return Err(Error::Config("top_k must be at least 1".into()));
        }
        if self.walls_within.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
            return Err(Error::Config(format!("walls_within must be positive, got {:?}", self.walls_within)));
        }
        self.fusion.validate()?;
        Ok(())
    }
}
