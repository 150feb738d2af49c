//! `slamdoom play`: scripted policies, episode stats, GIF recordings.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use slamdoom_core::Observation;
use slamdoom_doom::policy::{ExplorePolicy, Policy, RandomPolicy};
use slamdoom_doom::{ActionSetKind, Buffers, Env, EnvConfig};
use slamdoom_perception::{PerceptionConfig, new_source};
use slamdoom_semmap::{EpisodeInfo, MapSource, MapSourceKind, NoiseTarget, OracleSource, RenderConfig, Renderer};

use crate::gif_out::{Canvas, GifWriter, depth_colour, label_colour};

/// Which scripted policy drives the player.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PolicyKind {
    /// Uniformly random actions.
    Random,
    /// Walks and turns like a player, avoiding walls by depth.
    Explore,
}

/// Which semantic map to build while playing (see `slamdoom_semmap`).
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum MapArg {
    /// Walls, agent and visible objects from ground truth.
    Oracle,
    /// Walls and agent only.
    OracleLocalisation,
    /// The oracle with one Gaussian offset per step on the agent and objects.
    NoisyPlayerObjects,
    /// The oracle with one Gaussian offset per step on the objects.
    NoisyObjects,
    /// The oracle with the wall vertices jittered once per episode.
    NoisyWalls,
    /// Reconstructed from the camera (detector + SLAM + fusion, no ground
    /// truth); recorded beside the oracle's, both egocentric.
    Rsm,
    /// Reconstructed walls and agent only.
    RsmLocalisation,
}

impl MapArg {
    fn kind(self, sigma: f64) -> MapSourceKind {
        let noisy = |target| MapSourceKind::Noisy { target, sigma };
        match self {
            MapArg::Oracle => MapSourceKind::Oracle,
            MapArg::OracleLocalisation => MapSourceKind::OracleLocalisation,
            MapArg::NoisyPlayerObjects => noisy(NoiseTarget::PlayerObjects),
            MapArg::NoisyObjects => noisy(NoiseTarget::Objects),
            MapArg::NoisyWalls => noisy(NoiseTarget::Walls),
            MapArg::Rsm => MapSourceKind::Reconstructed,
            MapArg::RsmLocalisation => MapSourceKind::ReconstructedLocalisation,
        }
    }
}

/// Arguments of `slamdoom play`.
#[derive(Args, Debug)]
pub struct PlayArgs {
    /// Scenario name (any .cfg the vizdoom wheel ships) or path to a .cfg.
    #[arg(long, default_value = "deathmatch")]
    scenario: String,
    /// Scripted policy.
    #[arg(long, value_enum, default_value = "random")]
    policy: PolicyKind,
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    episodes: u32,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write a GIF of the episodes: FPV | depth | labels, or with --map
    /// FPV | the agent's 84x84 map (scaled up) | the colour map.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Build a semantic map each step (and record it with --record).
    #[arg(long, value_enum)]
    map: Option<MapArg>,
    /// The detector of `--map rsm` (checkpoint directory).
    #[arg(long, default_value = "models/detector")]
    detector: PathBuf,
    /// Standard deviation of the noisy maps' noise, map units.
    #[arg(long, default_value_t = 64.0)]
    noise_sigma: f64,
    /// Draw the maps egocentric (centred on the agent, facing up).
    #[arg(long)]
    egocentric: bool,
    /// Record every n-th step.
    #[arg(long, default_value_t = 2)]
    record_every: u32,
    /// Make the player invulnerable (engine `god` cheat).
    #[arg(long)]
    god: bool,
    /// Stop an episode after this many steps.
    #[arg(long)]
    max_steps: Option<u32>,
    /// Use one action per scenario button instead of the paper's 13.
    #[arg(long)]
    all_buttons: bool,
    /// Frame size, WIDTHxHEIGHT (any resolution the engine renders).
    #[arg(long, default_value = "320x240", value_parser = slamdoom_core::image::parse_wxh)]
    resolution: (usize, usize),
    /// Game tics per step.
    #[arg(long, default_value_t = 4)]
    frame_skip: u32,
    /// Print the stats as JSON.
    #[arg(long)]
    json: bool,
}

/// Panel size in the recording (half the engine's 320x240).
const PW: usize = 160;
const PH: usize = 120;

fn compose(obs: &Observation) -> Canvas {
    let mut c = Canvas::new(PW * 3, PH);
    c.paste_rgb(&obs.rgb, obs.width, obs.height, 0, 0, PW, PH);
    if let Some(d) = &obs.depth {
        c.paste_map(d, obs.width, obs.height, PW, 0, PW, PH, depth_colour);
    }
    if let Some(l) = &obs.labels_buffer {
        c.paste_map(l, obs.width, obs.height, 2 * PW, 0, PW, PH, label_colour);
    }
    c
}

/// Panel side of the maps in a --map recording (the FPV panel is 320x240).
const MAP_PANEL: usize = 240;

/// A semantic map source and its two renderers, for play and recording.
/// A reconstructed source plays beside the oracle (its `truth`), the two
/// recorded side by side.
struct MapView {
    source: Box<dyn MapSource>,
    truth: Option<OracleSource>,
    agent: Renderer,
    people: Renderer,
    gray: Vec<u8>,
    rgb: Vec<u8>,
}

impl MapView {
    fn new(source: Box<dyn MapSource>, reconstructed: bool, egocentric: bool) -> Result<Self> {
        // The reconstructed map's frame is the tracker's own: only the
        // egocentric view lines it up with the oracle's.
        let egocentric = egocentric || reconstructed;
        let agent = Renderer::new(RenderConfig { egocentric, ..RenderConfig::agent() })?;
        let people = Renderer::new(RenderConfig { size: MAP_PANEL, egocentric, ..RenderConfig::people() })?;
        let (gray, rgb) = (vec![0; agent.size() * agent.size()], vec![0; MAP_PANEL * MAP_PANEL * 3]);
        let truth = reconstructed.then(OracleSource::new);
        Ok(Self { source, truth, agent, people, gray, rgb })
    }

    /// Starts an episode from its first observation (which carries the sectors).
    fn reset(&mut self, obs: &Observation) -> Result<()> {
        let info = EpisodeInfo::from_observation(obs).context("the map needs the sectors of the episode")?;
        self.source.reset(&info).context("building the map of the level")?;
        if let Some(t) = self.truth.as_mut() {
            t.reset(&info)?;
        }
        Ok(())
    }

    /// Updates the maps with this observation.
    fn update(&mut self, obs: &Observation) -> Result<()> {
        self.source.update(obs)?;
        if let Some(t) = self.truth.as_mut() {
            t.update(obs)?;
        }
        Ok(())
    }

    /// FPV | agent map (scaled up) | colour map, for the map just updated;
    /// with a reconstructed map, FPV | reconstructed | oracle (colour).
    fn compose(&mut self, obs: &Observation) -> Canvas {
        let map = self.source.map();
        self.people.render_rgb_into(map, &mut self.rgb);
        let mut c = Canvas::new(320 + 2 * MAP_PANEL, MAP_PANEL);
        c.paste_rgb(&obs.rgb, obs.width, obs.height, 0, 0, 320, 240);
        match self.truth.as_ref() {
            Some(t) => {
                c.paste_rgb(&self.rgb, MAP_PANEL, MAP_PANEL, 320, 0, MAP_PANEL, MAP_PANEL);
                self.people.render_rgb_into(t.map(), &mut self.rgb);
            }
            None => {
                self.agent.render_gray_into(map, &mut self.gray);
                let n = self.agent.size();
                c.paste_map(&self.gray, n, n, 320, 0, MAP_PANEL, MAP_PANEL, |v| [v, v, v]);
            }
        }
        c.paste_rgb(&self.rgb, MAP_PANEL, MAP_PANEL, 320 + MAP_PANEL, 0, MAP_PANEL, MAP_PANEL);
        c
    }
}

pub fn run(a: PlayArgs) -> Result<()> {
    let with_map = a.map.is_some();
    let rsm = matches!(a.map, Some(MapArg::Rsm | MapArg::RsmLocalisation));
    let need_depth = matches!(a.policy, PolicyKind::Explore) || (a.record.is_some() && !with_map) || rsm;
    let cfg = EnvConfig {
        scenario: a.scenario.clone(),
        buffers: Buffers {
            depth: need_depth,
            labels: a.record.is_some() || with_map,
            sectors: with_map,
            ..Buffers::default()
        },
        god_mode: a.god,
        width: a.resolution.0,
        height: a.resolution.1,
        frame_skip: a.frame_skip,
        actions: if a.all_buttons { ActionSetKind::AllButtons } else { ActionSetKind::Paper },
        ..EnvConfig::default()
    };
    let mut env = Env::new(cfg).context("starting the engine")?;
    let n = env.num_actions();
    let mut policy: Box<dyn Policy> = match a.policy {
        PolicyKind::Random => Box::new(RandomPolicy::new(n, a.seed)),
        PolicyKind::Explore => Box::new(
            ExplorePolicy::new(env.action_set(), a.seed)
                .context("the explore policy needs forward/turn actions (the paper's action set)")?,
        ),
    };
    let mut view = match a.map {
        Some(m) => {
            let pcfg = PerceptionConfig { detector: a.detector.clone(), ..PerceptionConfig::default() };
            let source =
                new_source(&m.kind(a.noise_sigma), &pcfg, a.frame_skip, a.seed).context("building the map source")?;
            Some(MapView::new(source, rsm, a.egocentric)?)
        }
        None => None,
    };
    let (gw, gh) = if with_map { (320 + 2 * MAP_PANEL, MAP_PANEL) } else { (PW * 3, PH) };
    let mut gif = match &a.record {
        Some(p) => Some(GifWriter::create(p, gw, gh, 4 * a.record_every as u16)?),
        None => None,
    };
    let mut all = Vec::new();
    for ep in 0..a.episodes {
        let mut obs = env.reset(a.seed + ep as u64)?;
        policy.reset();
        if let Some(v) = view.as_mut() {
            v.reset(&obs)?;
        }
        let mut t = 0u32;
        let mut reward = 0.0;
        let mut stopped = false;
        let stats = loop {
            if let Some(v) = view.as_mut() {
                v.update(&obs)?;
            }
            if let Some(g) = gif.as_mut().filter(|_| t.is_multiple_of(a.record_every)) {
                match view.as_mut() {
                    Some(v) => g.push(&v.compose(&obs))?,
                    None => g.push(&compose(&obs))?,
                }
            }
            let action = policy.act(&obs);
            if let Some(v) = view.as_mut() {
                v.source.set_action(&env.action_set().actions[action].name);
            }
            let s = env.step(action)?;
            t += 1;
            reward += s.reward;
            if let Some(st) = s.stats {
                break st;
            }
            if a.max_steps.is_some_and(|m| t >= m) {
                stopped = true;
                break slamdoom_doom::EpisodeStats {
                    steps: t,
                    reward,
                    final_health: s.obs.vars.health,
                    kills: s.obs.vars.kills,
                    ..Default::default()
                };
            }
            obs = s.obs;
        };
        if !a.json {
            println!(
                "episode {ep}: reward {:.2}  kills {}  steps {}  final health {}  {}",
                stats.reward,
                stats.kills,
                stats.steps,
                stats.final_health,
                if stats.died {
                    "died"
                } else if stats.timed_out {
                    "timed out"
                } else if stopped {
                    "stopped (--max-steps)"
                } else {
                    "ended (scenario goal)"
                }
            );
        }
        all.push(stats);
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&all)?);
    }
    if let Some(p) = &a.record {
        drop(gif);
        eprintln!("recorded {}", p.display());
    }
    Ok(())
}
