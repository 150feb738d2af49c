//! Evaluation: the paper's metrics (mean reward and steps lived over test
//! games), plus kills, with per-episode values; optional GIF recording.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use slamdoom_agent::learner::Learner;
use slamdoom_core::rng::Rng;
use slamdoom_doom::{Env, EpisodeStats};

use crate::config::Config;
use crate::encode::{Encoder, FrameStack, PLANE};
use crate::gif_out::{Canvas, GifWriter};

/// Mean and standard deviation.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
}

impl Stat {
    fn of(v: impl Iterator<Item = f64> + Clone) -> Self {
        let n = v.clone().count().max(1) as f64;
        let mean = v.clone().sum::<f64>() / n;
        let var = v.map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        Self { mean, std: var.sqrt() }
    }
}

/// Result of an evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// "greedy" (with `epsilon`) or "random".
    pub policy: String,
    /// Exploration during evaluation.
    pub epsilon: f64,
    /// Episodes played.
    pub episodes: usize,
    /// Episode reward (the configured reward).
    pub reward: Stat,
    /// Kills per episode.
    pub kills: Stat,
    /// Steps lived per episode.
    pub steps: Stat,
    /// Every episode.
    pub per_episode: Vec<EpisodeStats>,
}

/// Plays `episodes` games with the learner (epsilon-greedy) or, without one,
/// uniformly random actions. Seeds are `seed + i`. With `record`, the first
/// episode is written as a GIF (FPV | agent map when the input has one).
pub fn evaluate(
    cfg: &Config,
    learner: Option<&Learner>,
    episodes: u32,
    eps: f64,
    seed: u64,
    record: Option<&Path>,
) -> Result<EvalReport> {
    let mut env = Env::new(cfg.env_config()).context("starting the evaluation engine")?;
    let n = env.num_actions();
    let channels = cfg.input.channels();
    let mut enc = Encoder::new(&cfg.input, seed)?;
    let mut frame = vec![0u8; enc.frame_bytes()];
    let mut stack = FrameStack::new(cfg.input.stack, channels);
    let mut state = vec![0u8; cfg.in_channels() * PLANE];
    let mut rng = Rng::new(seed ^ 0x6576_616c);
    let mut per = Vec::new();
    let mut gif = match record {
        Some(p) => Some(GifWriter::create(p, 320 + 168 * usize::from(cfg.input.map.is_some()), 240, 8)?),
        None => None,
    };
    for ep in 0..episodes {
        let mut obs = env.reset(seed + ep as u64)?;
        enc.reset(&obs)?;
        enc.encode(&obs, &mut frame);
        stack.reset(&frame);
        let stats = loop {
            let a = match learner {
                Some(l) if rng.unit() >= eps => {
                    stack.write(&mut state);
                    l.greedy(&state, 1).0[0]
                }
                _ => rng.below(n),
            };
            if let (Some(g), 0) = (gif.as_mut(), ep) {
                g.push(&record_frame(&obs, &frame, channels, cfg.input.fpv))?;
            }
            let s = env.step(a)?;
            if let Some(st) = s.stats {
                break st;
            }
            obs = s.obs;
            enc.encode(&obs, &mut frame);
            stack.push(&frame);
        };
        per.push(stats);
    }
    Ok(EvalReport {
        policy: if learner.is_some() { "greedy".into() } else { "random".into() },
        epsilon: if learner.is_some() { eps } else { 1.0 },
        episodes: per.len(),
        reward: Stat::of(per.iter().map(|s| s.reward)),
        kills: Stat::of(per.iter().map(|s| s.kills)),
        steps: Stat::of(per.iter().map(|s| s.steps as f64)),
        per_episode: per,
    })
}

/// FPV (full size) beside the agent's 84x84 map plane scaled x2.
fn record_frame(obs: &slamdoom_core::Observation, frame: &[u8], channels: usize, fpv: bool) -> Canvas {
    let has_map = channels > usize::from(fpv);
    let mut c = Canvas::new(320 + 168 * usize::from(has_map), 240);
    c.paste_rgb(&obs.rgb, obs.width, obs.height, 0, 0, 320, 240);
    if has_map {
        let off = if fpv { PLANE } else { 0 };
        c.paste_map(&frame[off..off + PLANE], 84, 84, 320, 36, 168, 168, |v| [v, v, v]);
    }
    c
}

/// Arguments of `slamdoom eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Run directory with config.toml and model.safetensors.
    #[arg(long, required_unless_present = "config")]
    pub run: Option<PathBuf>,
    /// With `--policy random`: the experiment config to play (no run needed).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `greedy` (the trained agent) or `random` (the paper's random-play row).
    #[arg(long, default_value = "greedy")]
    pub policy: String,
    /// Test games.
    #[arg(long, default_value_t = 100)]
    pub episodes: u32,
    /// Exploration (the paper's test epsilon, 0.05).
    #[arg(long, default_value_t = 0.05)]
    pub eps: f64,
    /// Seed of the first game.
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// Also write the JSON report here (default <run>/eval.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Record the first game as a GIF.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Print the JSON report.
    #[arg(long)]
    pub json: bool,
    /// auto, cpu or cuda.
    #[arg(long, default_value = "auto")]
    pub device: String,
}

/// Runs `slamdoom eval`.
pub fn run(a: EvalArgs) -> Result<()> {
    let dev = crate::train::device(&a.device)?;
    let (cfg, learner) = match (a.policy.as_str(), &a.run) {
        ("random", _) => {
            let cfg = match (&a.config, &a.run) {
                (Some(c), _) => Config::load(c)?,
                (None, Some(r)) => Config::load(&r.join("config.toml"))?,
                (None, None) => Config::default(),
            };
            (cfg, None)
        }
        ("greedy", Some(run)) => {
            let (cfg, l) = crate::train::load_run(run, dev)?;
            (cfg, Some(l))
        }
        ("greedy", None) => anyhow::bail!("--policy greedy needs --run DIR"),
        (p, _) => anyhow::bail!("unknown policy '{p}' (greedy or random)"),
    };
    tch::set_num_threads(crate::train::torch_threads(&cfg));
    let rep = evaluate(&cfg, learner.as_ref(), a.episodes, a.eps, a.seed, a.record.as_deref())?;
    let text = serde_json::to_string_pretty(&rep)?;
    let out = a.out.clone().or_else(|| a.run.as_ref().map(|r| r.join("eval.json")));
    if let Some(p) = out {
        std::fs::write(&p, &text).with_context(|| format!("writing {}", p.display()))?;
        eprintln!("wrote {}", p.display());
    }
    if a.json {
        println!("{text}");
    } else {
        println!(
            "{} episodes: reward {:.3} ± {:.3}, kills {:.2} ± {:.2}, steps lived {:.1} ± {:.1}",
            rep.episodes, rep.reward.mean, rep.reward.std, rep.kills.mean, rep.kills.std, rep.steps.mean, rep.steps.std
        );
    }
    Ok(())
}
