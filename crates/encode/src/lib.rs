//! What a slamdoom agent sees: each observation turned into u8 planes of
//! 84x84 (the grey first-person view, resized by area averaging, and the
//! semantic map rendered from the configured source), and the frame
//! stacks an agent acts on.
//!
//! The trainer, the evaluator and the Python environments all encode
//! through [`Encoder`], so an agent sees the same input wherever it runs.
//!
//! ```
//! use slamdoom_core::Observation;
//! use slamdoom_encode::{Encoder, InputConfig, PLANE};
//! // The FPV alone (a map source would need the episode's sectors on the
//! // first observation, as the engine sends them).
//! let mut enc = Encoder::new(&InputConfig::default(), 4, 1)?;
//! let obs = Observation { width: 320, height: 240, rgb: vec![90; 320 * 240 * 3], ..Observation::default() };
//! enc.reset(&obs)?; // an episode's first observation
//! let mut planes = vec![0u8; enc.frame_bytes()];
//! enc.encode(&obs, &mut planes)?;
//! assert_eq!(planes.len(), PLANE);
//! assert!(planes.iter().all(|&v| v == planes[0]), "a flat frame stays flat");
//! # Ok::<(), slamdoom_encode::Error>(())
//! ```
#![deny(missing_docs)]

use serde::{Deserialize, Serialize};
use slamdoom_core::Observation;
use slamdoom_core::image::{resize_area, rgb_to_gray};
use slamdoom_doom::{Buffers, EnvConfig};
use slamdoom_perception::{EpisodeScorer, EpisodeScores, ReconstructedSource};
use slamdoom_semmap::{EpisodeInfo, MapSource, MapSourceKind, RenderConfig, Renderer};

/// What can go wrong encoding.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The map source could not be built.
    #[error("building the {kind} map source: {source}")]
    Build {
        /// The source's name.
        kind: String,
        /// Why.
        #[source]
        source: Box<slamdoom_perception::Error>,
    },
    /// The reconstructed map refused a frame.
    #[error(transparent)]
    Perception(Box<slamdoom_perception::Error>),
    /// The semantic map layer refused something.
    #[error(transparent)]
    Map(#[from] slamdoom_semmap::Error),
    /// The first observation of an episode carried no sectors.
    #[error("the map needs sectors on an episode's first observation (enable the sectors buffer)")]
    NoSectors,
    /// A thread encoding one game panicked.
    #[error("an encoder thread panicked")]
    Panicked,
}

impl From<slamdoom_perception::Error> for Error {
    fn from(e: slamdoom_perception::Error) -> Self {
        Error::Perception(Box::new(e))
    }
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;

/// The network's input.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputConfig {
    /// Stack the 84x84 grey first-person view (default true; false is the
    /// paper's "OSM (no FPV)").
    pub fpv: bool,
    /// Semantic map source (default none: the DQN baseline). E.g.
    /// `[input.map] kind = "oracle"`.
    pub map: Option<MapSourceKind>,
    /// How the map is drawn for the network (84x84, fixed or egocentric).
    pub render: RenderConfig,
    /// Frames per stack (default 4).
    pub stack: usize,
    /// The reconstructed map's detector and fusion (used only by
    /// `kind = "reconstructed"` and `"reconstructed-localisation"`).
    pub perception: slamdoom_perception::PerceptionConfig,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            fpv: true,
            map: None,
            render: RenderConfig::agent(),
            stack: 4,
            perception: slamdoom_perception::PerceptionConfig::default(),
        }
    }
}

/// Pixels of one 84x84 plane.
pub const PLANE: usize = 84 * 84;

/// The seed of game `slot`'s map source in a run seeded `seed` (the one
/// derivation the trainer and the Python pool share).
pub fn slot_seed(seed: u64, slot: usize) -> u64 {
    seed.wrapping_add(slot as u64 * 7919)
}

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
                let what = |source| Error::Build { kind: kind.name(), source: Box::new(source) };
                let src = match ReconstructedSource::of_kind(kind, &cfg.perception, frame_skip, seed).map_err(what)? {
                    Some(src) => Source::Reconstructed(Box::new(Scored { src, scorer: None, finished: None })),
                    None => Source::Plain(slamdoom_semmap::new_source(kind, seed).map_err(|e| what(e.into()))?),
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
        let info = EpisodeInfo::from_observation(obs).ok_or(Error::NoSectors)?;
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

    /// The agent's pose on the map (the engine's for the ground-truth
    /// sources, the tracked one, in the map's own frame, for the
    /// reconstructed ones); `None` without a map.
    pub fn map_pose(&self) -> Option<slamdoom_core::Pose> {
        match self.map.as_ref()? {
            (Source::Plain(s), _) => Some(s.map().agent),
            (Source::Reconstructed(r), _) => Some(r.src.pose()),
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
    /// Planes stored per step (FPV and/or map).
    pub fn channels(&self) -> usize {
        usize::from(self.fpv) + usize::from(self.map.is_some())
    }

    /// The game `env` with the buffers this input reads switched on and
    /// the rest off: the labels only for a ground-truth map's visible
    /// objects, the depth only for the reconstructed ones, and the sectors
    /// for any map (to start each episode; the reconstructed maps never
    /// read them).
    pub fn env_config(&self, env: &EnvConfig) -> EnvConfig {
        let map = self.map.is_some();
        let rsm = self.map.is_some_and(|m| m.is_reconstructed());
        EnvConfig {
            buffers: Buffers { labels: map && !rsm, sectors: map, depth: rsm, ..Buffers::default() },
            ..env.clone()
        }
    }

    /// The render settings for the network's map plane (always 84x84).
    pub fn input_render(&self) -> slamdoom_semmap::RenderConfig {
        slamdoom_semmap::RenderConfig { size: 84, ..self.render.clone() }
    }
}

/// Runs `f` on every encoder with its item (one per game, in order): on a
/// thread each when `parallel` (the games' encodings side by side, as
/// their engines run), else in turn. The trainer and the Python pool both
/// encode their games through it.
pub fn for_each_encoder<T: Send, R: Send>(
    encoders: &mut [Encoder],
    items: impl IntoIterator<Item = T>,
    parallel: bool,
    f: impl Fn(&mut Encoder, T) -> R + Sync,
) -> Result<Vec<R>> {
    if !parallel || encoders.len() < 2 {
        return Ok(encoders.iter_mut().zip(items).map(|(e, t)| f(e, t)).collect());
    }
    std::thread::scope(|s| {
        let f = &f;
        let handles: Vec<_> = encoders.iter_mut().zip(items).map(|(e, t)| s.spawn(move || f(e, t))).collect();
        handles.into_iter().map(|h| h.join().map_err(|_| Error::Panicked)).collect()
    })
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
        slamdoom_core::stack::write_stack(self.frames.iter().map(Vec::as_slice), self.channels, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stack_is_channel_major_oldest_first_and_starts_full_of_its_first_frame() {
        // Two channels (FPV, map); frames are filled with 10 * t + channel.
        let frame = |t: u8| [vec![10 * t; PLANE], vec![10 * t + 1; PLANE]].concat();
        let mut s = FrameStack::new(3, 2);
        s.reset(&frame(0));
        s.push(&frame(1));
        let mut out = vec![0u8; 3 * 2 * PLANE];
        s.write(&mut out);
        let firsts: Vec<u8> = out.chunks(PLANE).map(|c| c[0]).collect();
        assert_eq!(firsts, vec![0, 0, 10, 1, 1, 11]);
        assert!(out.chunks(PLANE).all(|c| c.iter().all(|&v| v == c[0])));
    }

    #[test]
    fn the_planes_are_the_fpv_then_the_map() {
        let cfg: InputConfig = toml::from_str("fpv = true\n[map]\nkind = 'oracle'\n").expect("parses");
        assert_eq!(cfg.channels(), 2);
        assert_eq!(Encoder::new(&cfg, 4, 1).expect("oracle source").frame_bytes(), 2 * PLANE);
        let fpv_only = InputConfig::default();
        assert_eq!(Encoder::new(&fpv_only, 4, 1).expect("no source").frame_bytes(), PLANE);
        assert!(!Encoder::new(&fpv_only, 4, 1).expect("no source").is_heavy());
    }
}
