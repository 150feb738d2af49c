//! `slamdoom play`: scripted policies, episode stats, GIF recordings.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use slamdoom_core::Observation;
use slamdoom_doom::policy::{ExplorePolicy, Policy, RandomPolicy};
use slamdoom_doom::{ActionSetKind, Buffers, Env, EnvConfig};

use crate::gif_out::{Canvas, GifWriter, depth_colour, label_colour};

/// Which scripted policy drives the player.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PolicyKind {
    /// Uniformly random actions.
    Random,
    /// Walks and turns like a player, avoiding walls by depth.
    Explore,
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
    /// Write a GIF of the episodes: FPV | depth | labels.
    #[arg(long)]
    record: Option<PathBuf>,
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

pub fn run(a: PlayArgs) -> Result<()> {
    let need_depth = matches!(a.policy, PolicyKind::Explore) || a.record.is_some();
    let cfg = EnvConfig {
        scenario: a.scenario.clone(),
        buffers: Buffers { depth: need_depth, labels: a.record.is_some(), ..Buffers::default() },
        god_mode: a.god,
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
    let mut gif = match &a.record {
        Some(p) => Some(GifWriter::create(p, PW * 3, PH, 4 * a.record_every as u16)?),
        None => None,
    };
    let mut all = Vec::new();
    for ep in 0..a.episodes {
        let mut obs = env.reset(a.seed + ep as u64)?;
        policy.reset();
        let mut t = 0u32;
        let stats = loop {
            if let Some(g) = gif.as_mut().filter(|_| t.is_multiple_of(a.record_every)) {
                g.push(&compose(&obs))?;
            }
            let s = env.step(policy.act(&obs))?;
            t += 1;
            if let Some(st) = s.stats {
                break st;
            }
            if a.max_steps.is_some_and(|m| t >= m) {
                let mut st = slamdoom_doom::EpisodeStats { steps: t, ..Default::default() };
                st.final_health = s.obs.vars.health;
                st.kills = s.obs.vars.kills;
                break st;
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
                } else {
                    "stopped"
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
