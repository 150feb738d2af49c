//! Observation -> the network's per-step planes, and frame stacks for acting.

use anyhow::{Context, Result};
use slamdoom_core::Observation;
use slamdoom_core::image::{resize_area, rgb_to_gray};
use slamdoom_perception::{EpisodeScorer, EpisodeScores, ReconstructedSource};
use slamdoom_semmap::{EpisodeInfo, MapSource, Renderer};

use crate::config::InputConfig;

/// Pixels of one 84x84 plane.
pub const PLANE: usize = 84 * 84;

/// Where the map plane comes from.
enum Source {
    /// Any source, behind the trait.
    Plain(Box<dyn MapSource>),
    /// The reconstructed map, with its episode scored against the ground
    /// truth the observations carry (for the logs only: the source never
    /// reads it).
    Reconstructed(Box<Scored>),
}

/// A reconstructed source and the scores of its episodes.
struct Scored {
    src: ReconstructedSource,
    scorer: Option<EpisodeScorer>,
    finished: Option<EpisodeScores>,
}

/// Turns observations into u8 planes: grey FPV (resized by area averaging)
/// and/or the rendered semantic map.
pub struct Encoder {
    fpv: bool,
    map: Option<(Source, Renderer)>,
    gray: Vec<u8>,
}

impl Encoder {
    /// An encoder for this input; `frame_skip` is the env's (the
    /// reconstructed map's motion prior needs it), `seed` drives noisy and
    /// reconstructed map sources.
    pub fn new(cfg: &InputConfig, frame_skip: u32, seed: u64) -> Result<Self> {
        let map = match &cfg.map {
            Some(kind) => {
                let what = || format!("building the {} map source", kind.name());
                let src = match ReconstructedSource::of_kind(kind, &cfg.perception, frame_skip, seed)
                    .with_context(what)?
                {
                    Some(src) => Source::Reconstructed(Box::new(Scored { src, scorer: None, finished: None })),
                    None => Source::Plain(
                        slamdoom_perception::new_source(kind, &cfg.perception, frame_skip, seed).with_context(what)?,
                    ),
                };
                Some((src, Renderer::new(cfg.input_render())?))
            }
            None => None,
        };
        Ok(Self { fpv: cfg.fpv, map, gray: Vec::new() })
    }

    /// Bytes per step.
    pub fn frame_bytes(&self) -> usize {
        PLANE * (usize::from(self.fpv) + usize::from(self.map.is_some()))
    }

    /// Call with the first observation of every episode.
    pub fn reset(&mut self, obs: &Observation) -> Result<()> {
        let Some((src, _)) = self.map.as_mut() else { return Ok(()) };
        let info =
            EpisodeInfo::from_observation(obs).context("the map needs sectors on an episode's first observation")?;
        match src {
            Source::Plain(s) => s.reset(&info)?,
            Source::Reconstructed(r) => {
                if let Some(sc) = r.scorer.take().filter(|sc| sc.frames() > 0) {
                    r.finished = Some(sc.finish(&r.src));
                }
                r.scorer = EpisodeScorer::new(obs);
                r.src.reset(&info)?;
            }
        }
        Ok(())
    }

    /// The scores of the reconstructed map's last finished episode, once
    /// (`None` for other sources, or when none finished since the last call).
    pub fn take_scores(&mut self) -> Option<EpisodeScores> {
        match self.map.as_mut() {
            Some((Source::Reconstructed(r), _)) => r.finished.take(),
            _ => None,
        }
    }

    /// The action about to be taken (its name): the next observation
    /// encoded is its outcome (the reconstructed map's motion prior).
    pub fn set_action(&mut self, name: &str) {
        match self.map.as_mut() {
            Some((Source::Plain(s), _)) => s.set_action(name),
            Some((Source::Reconstructed(r), _)) => r.src.set_action(name),
            None => {}
        }
    }

    /// Whether encoding does real work per frame (a reconstructed map), so
    /// that a trainer with several games encodes them in parallel.
    pub fn is_heavy(&self) -> bool {
        matches!(self.map, Some((Source::Reconstructed(_), _)))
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
            let m = match src {
                Source::Plain(s) => s.update(obs)?,
                Source::Reconstructed(r) => {
                    r.src.step(obs)?;
                    if let Some(sc) = r.scorer.as_mut() {
                        sc.observe(&r.src, obs);
                    }
                    r.src.map()
                }
            };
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
