//! Map sources: what turns observations into a [`SemanticMap`], chosen by
//! config ([`MapSourceKind`], [`new_source`]).

use std::collections::HashMap;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use slamdoom_core::{Observation, Sectors};

use crate::map::{MapObject, SemanticMap};
use crate::walls::{level_extent, walls_from_sectors};
use crate::{Error, Result};

/// What a source learns at the start of an episode.
#[derive(Clone, Debug)]
pub struct EpisodeInfo {
    /// The level's geometry (the env sends it on an episode's first
    /// observation when `Buffers::sectors` is on).
    pub sectors: Arc<Sectors>,
}

impl EpisodeInfo {
    /// Episode information from the level's sectors.
    pub fn new(sectors: Arc<Sectors>) -> Self {
        Self { sectors }
    }

    /// The episode information carried by an episode's first observation;
    /// `None` on later observations or when sectors are not enabled.
    pub fn from_observation(obs: &Observation) -> Option<Self> {
        obs.sectors.clone().map(Self::new)
    }
}

/// Something that builds a semantic map, one observation at a time.
///
/// Object-safe and `Send`: a trainer holds a `Box<dyn MapSource>` chosen by
/// config and may move it to a worker thread; it never knows which source
/// it has.
pub trait MapSource: Send {
    /// Starts an episode on a level. Fails with [`Error::NoGeometry`] when
    /// the level has no lines.
    fn reset(&mut self, episode: &EpisodeInfo) -> Result<()>;

    /// Takes one observation and returns the map after it. Only a source
    /// that processes the frame itself can fail (a buffer it needs is
    /// missing, its model failed); the oracle ones never do.
    fn update(&mut self, obs: &Observation) -> Result<&SemanticMap>;

    /// The action the agent takes next (its name in the action set): the
    /// observation passed to the next `update` is its outcome. Sources that
    /// track the agent's motion use it as a motion prior; the others
    /// ignore it (the default).
    fn set_action(&mut self, _action: &str) {}

    /// The map as of the last `update` (or `reset`).
    fn map(&self) -> &SemanticMap;
}

/// The objects of `obs` that are visible in its frame, classified, at their
/// world positions (appended to `out`).
///
/// From the engine's label list, skipping labels without a class. The
/// engine also lists some fully occluded objects, whose label value never
/// reaches the labels buffer: when the buffer is there, only labels whose
/// value appears in it are kept.
pub fn visible_objects(obs: &Observation, out: &mut Vec<MapObject>) {
    let mut present = [true; 256];
    if let Some(buf) = &obs.labels_buffer {
        present = [false; 256];
        for &v in buf {
            present[v as usize] = true;
        }
    }
    out.extend(
        obs.labels
            .iter()
            .filter(|l| present[l.value as usize])
            .filter_map(|l| l.class.map(|class| MapObject { class, x: l.position[0] as f64, y: l.position[1] as f64 })),
    );
}

/// Ground truth from the game: walls from the sector lines
/// ([`walls_from_sectors`]), the player's pose from the engine, and (unless
/// localisation-only) the objects visible in the current frame
/// ([`visible_objects`]).
#[derive(Clone, Debug)]
pub struct OracleSource {
    map: SemanticMap,
    objects: bool,
}

impl OracleSource {
    /// The full oracle: walls, agent and visible objects.
    pub fn new() -> Self {
        Self { map: SemanticMap::default(), objects: true }
    }

    /// The localisation-only oracle: walls and agent, no objects.
    pub fn localisation() -> Self {
        Self { map: SemanticMap::default(), objects: false }
    }
}

impl Default for OracleSource {
    fn default() -> Self {
        Self::new()
    }
}

impl MapSource for OracleSource {
    fn reset(&mut self, episode: &EpisodeInfo) -> Result<()> {
        let extent = level_extent(&episode.sectors).ok_or(Error::NoGeometry)?;
        self.map = SemanticMap { extent, walls: walls_from_sectors(&episode.sectors), ..SemanticMap::default() };
        Ok(())
    }

    fn update(&mut self, obs: &Observation) -> Result<&SemanticMap> {
        self.map.agent = obs.pose;
        self.map.objects.clear();
        if self.objects {
            visible_objects(obs, &mut self.map.objects);
        }
        Ok(&self.map)
    }

    fn map(&self) -> &SemanticMap {
        &self.map
    }
}

/// Which part of the oracle map the noisy source perturbs (the paper's
/// three NOSM rows).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseTarget {
    /// NOSM (player/objects): one Gaussian offset per step, added to the
    /// agent's position and to every object's alike, so they stay put
    /// relative to each other but move against the walls (the paper: "the
    /// same Gaussian noise to the agent's and all objects' positions").
    #[default]
    PlayerObjects,
    /// NOSM (objects): one Gaussian offset per step added to every object's
    /// position; the agent is exact.
    Objects,
    /// NOSM (walls): every wall vertex moved by its own Gaussian offset,
    /// drawn once per episode. A vertex shared by several walls moves once,
    /// so the walls stay connected.
    Walls,
}

/// The oracle with Gaussian noise on one part of the map. Offsets are
/// per-axis normal with standard deviation `sigma` (map units); headings are
/// never perturbed. `sigma = 0` gives exactly the oracle's map.
#[derive(Clone, Debug)]
pub struct NoisySource {
    oracle: OracleSource,
    target: NoiseTarget,
    sigma: f64,
    rng: ChaCha8Rng,
    map: SemanticMap,
}

impl NoisySource {
    /// A noisy oracle; `seed` fixes the noise sequence. Fails when `sigma` is
    /// negative or not finite.
    pub fn new(target: NoiseTarget, sigma: f64, seed: u64) -> Result<Self> {
        if !sigma.is_finite() || sigma < 0.0 {
            return Err(Error::Config(format!("noise sigma must be finite and >= 0, got {sigma}")));
        }
        Ok(Self {
            oracle: OracleSource::new(),
            target,
            sigma,
            rng: ChaCha8Rng::seed_from_u64(seed),
            map: SemanticMap::default(),
        })
    }

    fn offset(&mut self) -> [f64; 2] {
        let dx: f64 = self.rng.sample(StandardNormal);
        let dy: f64 = self.rng.sample(StandardNormal);
        [self.sigma * dx, self.sigma * dy]
    }
}

impl MapSource for NoisySource {
    fn reset(&mut self, episode: &EpisodeInfo) -> Result<()> {
        self.oracle.reset(episode)?;
        self.map = self.oracle.map().clone();
        if self.target == NoiseTarget::Walls {
            let key = |p: [f64; 2]| ((p[0] + 0.0).to_bits(), (p[1] + 0.0).to_bits());
            let mut moved: HashMap<(u64, u64), [f64; 2]> = HashMap::new();
            let mut walls = std::mem::take(&mut self.map.walls);
            for w in &mut walls {
                for p in [&mut w.a, &mut w.b] {
                    let d = match moved.get(&key(*p)) {
                        Some(d) => *d,
                        None => {
                            let d = self.offset();
                            moved.insert(key(*p), d);
                            d
                        }
                    };
                    *p = [p[0] + d[0], p[1] + d[1]];
                }
            }
            self.map.walls = walls;
        }
        Ok(())
    }

    fn update(&mut self, obs: &Observation) -> Result<&SemanticMap> {
        let truth = self.oracle.update(obs)?;
        self.map.agent = truth.agent;
        self.map.objects.clear();
        self.map.objects.extend_from_slice(&truth.objects);
        let d = match self.target {
            NoiseTarget::PlayerObjects | NoiseTarget::Objects => self.offset(),
            NoiseTarget::Walls => return Ok(&self.map),
        };
        if self.target == NoiseTarget::PlayerObjects {
            self.map.agent.x += d[0];
            self.map.agent.y += d[1];
        }
        for o in &mut self.map.objects {
            o.x += d[0];
            o.y += d[1];
        }
        Ok(&self.map)
    }

    fn map(&self) -> &SemanticMap {
        &self.map
    }
}

fn default_sigma() -> f64 {
    64.0
}

/// Which map source to build: the config form of the sources here.
///
/// In TOML: `kind = "oracle"`, `kind = "oracle-localisation"`, or
/// `kind = "noisy"` with `target` and `sigma`. (FPV-only runs have no map
/// source at all: the trainer holds an `Option<MapSourceKind>`.)
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MapSourceKind {
    /// Walls, agent and visible objects from ground truth (the paper's OSM).
    #[default]
    Oracle,
    /// Walls and agent only (the paper's OSM (localisation)).
    OracleLocalisation,
    /// The oracle with Gaussian noise (the paper's NOSM rows).
    Noisy {
        /// What the noise moves (default `player-objects`).
        #[serde(default)]
        target: NoiseTarget,
        /// Per-axis standard deviation of the noise, map units (default 64,
        /// four player radii, about 3 pixels of the 84x84 deathmatch map;
        /// the paper only says "a significant amount").
        #[serde(default = "default_sigma")]
        sigma: f64,
    },
    /// Built from the agent's own camera, no ground truth: detector, RGB-D
    /// SLAM and depth fusion (the paper's RSM). Built by the
    /// `slamdoom-perception` crate's factory, not [`new_source`].
    Reconstructed,
    /// Reconstructed walls and agent only (the paper's RSM
    /// (localisation)).
    ReconstructedLocalisation,
}

impl MapSourceKind {
    /// Whether the agent's own perception builds this map (it needs the
    /// depth buffer and a detector).
    pub fn is_reconstructed(&self) -> bool {
        matches!(self, MapSourceKind::Reconstructed | MapSourceKind::ReconstructedLocalisation)
    }

    /// Short name for logs and run names, e.g. `noisy-walls`.
    pub fn name(&self) -> String {
        match self {
            MapSourceKind::Oracle => "oracle".into(),
            MapSourceKind::OracleLocalisation => "oracle-localisation".into(),
            MapSourceKind::Noisy { target, .. } => match target {
                NoiseTarget::PlayerObjects => "noisy-player-objects".into(),
                NoiseTarget::Objects => "noisy-objects".into(),
                NoiseTarget::Walls => "noisy-walls".into(),
            },
            MapSourceKind::Reconstructed => "reconstructed".into(),
            MapSourceKind::ReconstructedLocalisation => "reconstructed-localisation".into(),
        }
    }
}

/// Builds the ground-truth source a config names; `seed` fixes any
/// randomness it has. The reconstructed kinds need a detector and a
/// tracker, which this crate does not know: they are built by
/// `slamdoom_perception::new_source`, and refused here.
pub fn new_source(kind: &MapSourceKind, seed: u64) -> Result<Box<dyn MapSource>> {
    Ok(match *kind {
        MapSourceKind::Oracle => Box::new(OracleSource::new()),
        MapSourceKind::OracleLocalisation => Box::new(OracleSource::localisation()),
        MapSourceKind::Noisy { target, sigma } => Box::new(NoisySource::new(target, sigma, seed)?),
        MapSourceKind::Reconstructed | MapSourceKind::ReconstructedLocalisation => {
            return Err(Error::Config(format!(
                "the {} map is built by slamdoom_perception::new_source (detector + SLAM + fusion)",
                kind.name()
            )));
        }
    })
}

#[cfg(test)]
mod tests {
    use slamdoom_core::{Label, Line, ObjectClass, Pose, Sector};

    use super::*;

    /// A square room with a pillar, and an L of two walls sharing a vertex.
    fn level() -> EpisodeInfo {
        let l = |x1: f32, y1: f32, x2: f32, y2: f32| Line { x1, y1, x2, y2, blocking: true };
        let room = Sector {
            floor: 0.0,
            ceiling: 128.0,
            lines: vec![
                l(0.0, 0.0, 512.0, 0.0),
                l(512.0, 0.0, 512.0, 512.0),
                l(512.0, 512.0, 0.0, 512.0),
                l(0.0, 512.0, 0.0, 0.0),
                l(200.0, 200.0, 260.0, 200.0),
                l(260.0, 200.0, 260.0, 260.0),
            ],
        };
        EpisodeInfo::new(Arc::new(vec![room]))
    }

    fn label(value: u8, name: &str, x: f32, y: f32) -> Label {
        Label {
            value,
            object_id: value as u32,
            name: name.into(),
            class: ObjectClass::classify(name),
            bbox: [0, 0, 1, 1],
            position: [x, y, 0.0],
        }
    }

    /// Observation `t` of a synthetic episode: the agent walks, objects in view.
    fn obs(t: usize) -> Observation {
        Observation {
            pose: Pose { x: 100.0 + t as f64, y: 50.0, z: 0.0, yaw: 0.01 * t as f64 },
            labels: vec![
                label(1, "Medikit", 300.0, 100.0 + t as f32),
                label(2, "DoomPlayer", 10.0, 10.0),
                label(3, "ShotgunGuy", 400.0, 400.0),
            ],
            ..Observation::default()
        }
    }

    #[test]
    fn oracle_draws_walls_agent_and_classified_labels() {
        let mut s = OracleSource::new();
        s.reset(&level()).expect("level has lines");
        let m = s.update(&obs(3)).expect("update").clone();
        assert_eq!(m.walls.len(), 6);
        assert_eq!(m.agent, obs(3).pose);
        assert_eq!(
            m.objects,
            vec![
                MapObject { class: ObjectClass::HealthPack, x: 300.0, y: 103.0 },
                MapObject { class: ObjectClass::Monster, x: 400.0, y: 400.0 },
            ]
        );
        assert_eq!((m.extent.min_x, m.extent.max_y), (0.0, 512.0));
        let mut loc = OracleSource::localisation();
        loc.reset(&level()).expect("reset");
        let ml = loc.update(&obs(3)).expect("update");
        assert!(ml.objects.is_empty());
        assert_eq!((&ml.walls, ml.agent), (&m.walls, m.agent));
    }

    #[test]
    fn occluded_labels_are_not_drawn_when_the_buffer_is_there() {
        let mut o = obs(0);
        // Only value 3 (the monster) reaches the buffer.
        o.labels_buffer = Some(vec![0, 0, 3, 3, 0, 255]);
        let mut out = Vec::new();
        visible_objects(&o, &mut out);
        assert_eq!(out, vec![MapObject { class: ObjectClass::Monster, x: 400.0, y: 400.0 }]);
    }

    #[test]
    fn empty_level_is_a_typed_error() {
        let mut s = OracleSource::new();
        let e = s.reset(&EpisodeInfo::new(Arc::new(Vec::new())));
        assert!(matches!(e, Err(Error::NoGeometry)));
        assert!(matches!(NoisySource::new(NoiseTarget::Walls, -1.0, 0), Err(Error::Config(_))));
        assert!(matches!(NoisySource::new(NoiseTarget::Walls, f64::NAN, 0), Err(Error::Config(_))));
    }

    #[test]
    fn zero_sigma_equals_the_oracle_exactly() {
        for target in [NoiseTarget::PlayerObjects, NoiseTarget::Objects, NoiseTarget::Walls] {
            let mut oracle = OracleSource::new();
            let mut noisy = NoisySource::new(target, 0.0, 7).expect("valid");
            for _episode in 0..3 {
                oracle.reset(&level()).expect("reset");
                noisy.reset(&level()).expect("reset");
                for t in 0..20 {
                    assert_eq!(
                        noisy.update(&obs(t)).expect("update"),
                        oracle.update(&obs(t)).expect("update"),
                        "{target:?} step {t}"
                    );
                }
            }
        }
    }

    fn std_dev(v: &[f64]) -> f64 {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    }

    #[test]
    fn player_object_noise_is_one_shared_offset_with_the_configured_sigma() {
        let sigma = 40.0;
        let mut s = NoisySource::new(NoiseTarget::PlayerObjects, sigma, 1).expect("valid");
        s.reset(&level()).expect("reset");
        let (mut dx, mut dy) = (Vec::new(), Vec::new());
        for t in 0..5000 {
            let truth = obs(t % 50);
            let m = s.update(&truth).expect("update");
            let (ax, ay) = (m.agent.x - truth.pose.x, m.agent.y - truth.pose.y);
            assert_eq!(m.agent.yaw, truth.pose.yaw, "headings are exact");
            // Every object moved by the agent's offset (up to rounding).
            assert_eq!(m.objects.len(), 2);
            let (ox, oy) = (m.objects[0].x - 300.0, m.objects[0].y - (100.0 + (t % 50) as f64));
            assert!((ox - ax).abs() < 1e-9 && (oy - ay).abs() < 1e-9, "same offset for agent and objects");
            assert!((m.objects[1].x - 400.0 - ax).abs() < 1e-9);
            dx.push(ax);
            dy.push(ay);
        }
        for (axis, v) in [("x", &dx), ("y", &dy)] {
            let sd = std_dev(v);
            assert!((sd / sigma - 1.0).abs() < 0.1, "{axis}: std {sd} vs sigma {sigma}");
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            assert!(mean.abs() < 3.0 * sigma / (v.len() as f64).sqrt() + 1e-9, "{axis}: mean {mean}");
        }
        // Offsets change from step to step.
        assert!(dx.windows(2).all(|w| w[0] != w[1]));
    }

    #[test]
    fn object_noise_leaves_the_agent_exact() {
        let sigma = 25.0;
        let mut s = NoisySource::new(NoiseTarget::Objects, sigma, 2).expect("valid");
        s.reset(&level()).expect("reset");
        let mut d = Vec::new();
        for t in 0..4000 {
            let truth = obs(0);
            let m = s.update(&truth).expect("update");
            assert_eq!(m.agent, truth.pose);
            assert_eq!(m.walls.len(), 6);
            let off = m.objects[0].x - 300.0;
            assert!((m.objects[1].x - 400.0 - off).abs() < 1e-9, "step {t}: one offset for all objects");
            d.push(off);
            d.push(m.objects[0].y - 100.0);
        }
        let sd = std_dev(&d);
        assert!((sd / sigma - 1.0).abs() < 0.1, "std {sd} vs sigma {sigma}");
    }

    #[test]
    fn wall_noise_moves_vertices_once_per_episode_with_the_configured_sigma() {
        let sigma = 12.0;
        let mut s = NoisySource::new(NoiseTarget::Walls, sigma, 3).expect("valid");
        let mut oracle = OracleSource::new();
        oracle.reset(&level()).expect("reset");
        let truth = oracle.map().walls.clone();
        let mut d = Vec::new();
        let mut first_walls = Vec::new();
        for episode in 0..400 {
            s.reset(&level()).expect("reset");
            let walls = s.map().walls.clone();
            // Constant within the episode; agent and objects exact.
            for t in 0..3 {
                let m = s.update(&obs(t)).expect("update");
                assert_eq!(m.walls, walls);
                assert_eq!(m.agent, obs(t).pose);
                assert_eq!(m.objects, oracle.update(&obs(t)).expect("update").objects);
            }
            // Shared vertices move together: the walls stay connected.
            assert_eq!(walls[0].b, walls[1].a);
            assert_eq!(walls[3].b, walls[0].a);
            assert_eq!(walls[4].b, walls[5].a);
            if episode == 0 {
                first_walls = walls.clone();
            } else if episode == 1 {
                assert_ne!(walls, first_walls, "a new draw each episode");
            }
            // One sample per distinct vertex (each wall's first end point).
            for (w, t) in walls.iter().zip(&truth) {
                d.push(w.a[0] - t.a[0]);
                d.push(w.a[1] - t.a[1]);
            }
        }
        let sd = std_dev(&d);
        assert!((sd / sigma - 1.0).abs() < 0.1, "std {sd} vs sigma {sigma}");
    }

    #[test]
    fn same_seed_same_noise() {
        let run = |seed| {
            let mut s = NoisySource::new(NoiseTarget::PlayerObjects, 10.0, seed).expect("valid");
            s.reset(&level()).expect("reset");
            (0..10).map(|t| s.update(&obs(t)).expect("update").agent).collect::<Vec<_>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    #[test]
    fn kinds_parse_from_toml_and_build_boxed_sources() {
        let parse = |s: &str| toml::from_str::<MapSourceKind>(s);
        assert_eq!(parse("kind = \"oracle\"").expect("oracle"), MapSourceKind::Oracle);
        assert_eq!(parse("kind = \"oracle-localisation\"").expect("loc"), MapSourceKind::OracleLocalisation);
        assert_eq!(
            parse("kind = \"noisy\"\ntarget = \"walls\"\nsigma = 20.0").expect("noisy"),
            MapSourceKind::Noisy { target: NoiseTarget::Walls, sigma: 20.0 }
        );
        assert_eq!(
            parse("kind = \"noisy\"").expect("defaults"),
            MapSourceKind::Noisy { target: NoiseTarget::PlayerObjects, sigma: 64.0 }
        );
        assert!(parse("kind = \"noisy\"\nsigmaa = 2.0").is_err(), "unknown fields are rejected");
        assert_eq!(parse("kind = \"reconstructed\"").expect("rsm"), MapSourceKind::Reconstructed);
        assert_eq!(
            parse("kind = \"reconstructed-localisation\"").expect("rsm-loc"),
            MapSourceKind::ReconstructedLocalisation
        );
        assert!(new_source(&MapSourceKind::Reconstructed, 1).is_err(), "built by the perception crate");
        let json = serde_json::to_string(&MapSourceKind::Noisy { target: NoiseTarget::Objects, sigma: 3.0 })
            .expect("serialises");
        assert_eq!(json, r#"{"kind":"noisy","target":"objects","sigma":3.0}"#);

        fn assert_send<T: Send + ?Sized>() {}
        assert_send::<dyn MapSource>();
        for kind in [
            MapSourceKind::Oracle,
            MapSourceKind::OracleLocalisation,
            MapSourceKind::Noisy { target: NoiseTarget::Objects, sigma: 5.0 },
        ] {
            let mut src = new_source(&kind, 1).expect("builds");
            src.reset(&level()).expect("reset");
            let n = src.update(&obs(0)).expect("update").objects.len();
            assert_eq!(n, if kind == MapSourceKind::OracleLocalisation { 0 } else { 2 }, "{}", kind.name());
            assert_eq!(src.map().walls.len(), 6);
        }
        let bad = MapSourceKind::Noisy { target: NoiseTarget::Walls, sigma: -2.0 };
        assert!(new_source(&bad, 0).is_err());
        assert_eq!(bad.name(), "noisy-walls");
    }
}
