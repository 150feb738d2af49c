//! Observation -> the network's per-step planes, and frame stacks for acting.

use anyhow::{Context, Result};
use slamdoom_core::Observation;
use slamdoom_core::image::{resize_area, rgb_to_gray};
use slamdoom_semmap::{EpisodeInfo, MapSource, Renderer};

use crate::config::InputConfig;

/// Pixels of one 84x84 plane.
pub const PLANE: usize = 84 * 84;

/// Turns observations into u8 planes: grey FPV (resized by area averaging)
/// and/or the rendered semantic map.
pub struct Encoder {
    fpv: bool,
    map: Option<(Box<dyn MapSource>, Renderer)>,
    gray: Vec<u8>,
    heavy: bool,
}

impl Encoder {
    /// An encoder for this input; `frame_skip` is the env's (the
    /// reconstructed map's motion prior needs it), `seed` drives noisy and
    /// reconstructed map sources.
    pub fn new(cfg: &InputConfig, frame_skip: u32, seed: u64) -> Result<Self> {
        let map = match &cfg.map {
            Some(kind) => Some((
                slamdoom_perception::new_source(kind, &cfg.perception, frame_skip, seed)
                    .with_context(|| format!("building the {} map source", kind.name()))?,
                Renderer::new(cfg.input_render())?,
            )),
            None => None,
        };
        let heavy = cfg.map.is_some_and(|m| m.is_reconstructed());
        Ok(Self { fpv: cfg.fpv, map, gray: Vec::new(), heavy })
    }

    /// Bytes per step.
    pub fn frame_bytes(&self) -> usize {
        PLANE * (usize::from(self.fpv) + usize::from(self.map.is_some()))
    }

    /// Call with the first observation of every episode.
    pub fn reset(&mut self, obs: &Observation) -> Result<()> {
        if let Some((src, _)) = self.map.as_mut() {
            let info = EpisodeInfo::from_observation(obs)
                .context("the map needs sectors on an episode's first observation")?;
            src.reset(&info)?;
        }
        Ok(())
    }

    /// The action about to be taken (its name): the next observation
    /// encoded is its outcome (the reconstructed map's motion prior).
    pub fn set_action(&mut self, name: &str) {
        if let Some((src, _)) = self.map.as_mut() {
            src.set_action(name);
        }
    }

    /// Whether encoding does real work per frame (a reconstructed map), so
    /// that a trainer with several games encodes them in parallel.
    pub fn is_heavy(&self) -> bool {
        self.heavy
    }

    /// Writes the planes of `obs` into `out` (`frame_bytes()` long).
    pub fn encode(&mut self, obs: &Observation, out: &mut [u8]) -> Result<()> {
        let mut off = 0;
        if self.fpv {
            rgb_to_gray(&obs.rgb, &mut self.gray);
            out[..PLANE].copy_from_slice(&resize_area(&self.gray, obs.width, obs.height, 84, 84));
            off = PLANE;
        }
        if let Some((src, r)) = self.map.as_mut() {
            let m = src.update(obs)?;
            r.render_gray_into(m, &mut out[off..off + PLANE]);
        }
        Ok(())
    }
}

impl InputConfig {
    /// The render settings for the network's map plane (always 84x84).
    pub fn input_render(&self) -> slamdoom_semmap::RenderConfig {
        slamdoom_semmap::RenderConfig { size: 84, ..self.render.clone() }
    }
}

/// The last `stack` frames of one game, laid out as the replay lays out a
/// state (channel-major, oldest first), for acting.
pub struct FrameStack {
    frames: Vec<Vec<u8>>,
    channels: usize,
}

impl FrameStack {
    /// A stack of `stack` frames of `channels` planes.
    pub fn new(stack: usize, channels: usize) -> Self {
        Self { frames: vec![vec![0; channels * PLANE]; stack], channels }
    }

    /// Starts an episode: every position holds its first frame.
    pub fn reset(&mut self, frame: &[u8]) {
        for f in &mut self.frames {
            f.copy_from_slice(frame);
        }
    }

    /// Pushes the newest frame.
    pub fn push(&mut self, frame: &[u8]) {
        self.frames.rotate_left(1);
        if let Some(last) = self.frames.last_mut() {
            last.copy_from_slice(frame);
        }
    }

    /// Writes the state into `out` (`stack * channels * PLANE` bytes).
    pub fn write(&self, out: &mut [u8]) {
        let stack = self.frames.len();
        for c in 0..self.channels {
            for (k, f) in self.frames.iter().enumerate() {
                let dst = (c * stack + k) * PLANE;
                out[dst..dst + PLANE].copy_from_slice(&f[c * PLANE..(c + 1) * PLANE]);
            }
        }
    }
}
