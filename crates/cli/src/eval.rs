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
use crate::gif_out::{Canvas, GifWriter};
use slamdoom_encode::{Encoder, FrameStack, PLANE};

/// Mean, standard deviation and the mean's 95% confidence interval.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// 95% confidence interval of the mean, [low, high]: Student's t over
    /// the games (mean ± t(0.975, n-1) s / sqrt n, s the sample deviation).
    pub ci95: [f64; 2],
}

impl Stat {
    /// The statistics of a sample.
    pub fn of(v: impl Iterator<Item = f64> + Clone) -> Self {
        let count = v.clone().count();
        let n = count.max(1) as f64;
        let mean = v.clone().sum::<f64>() / n;
        let ss = v.map(|x| (x - mean).powi(2)).sum::<f64>();
        let half = if count > 1 { t975(count as f64 - 1.0) * (ss / (n - 1.0)).sqrt() / n.sqrt() } else { f64::NAN };
        Self { mean, std: (ss / n).sqrt(), ci95: [mean - half, mean + half] }
    }
}

/// The 0.975 quantile of Student's t with `df` degrees of freedom, by the
/// Cornish-Fisher expansion around the normal's 1.959964 (within 0.1% of
/// the tables from 4 degrees of freedom up: 2.7764 at 4, 2.0423 at 30,
/// 1.9842 at 99).
pub fn t975(df: f64) -> f64 {
    let z: f64 = 1.959_963_985;
    let (z3, z5, z7, z9) = (z.powi(3), z.powi(5), z.powi(7), z.powi(9));
    z + (z3 + z) / (4.0 * df)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * df * df)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * df.powi(3))
        + (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z) / (92160.0 * df.powi(4))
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
    evaluate_with_rng(cfg, learner, episodes, eps, seed, seed, record)
}

/// [`evaluate`] with the action RNG seeded apart from the games: the same
/// test games (seeds `seed + i`) played with other random draws.
pub fn evaluate_with_rng(
    cfg: &Config,
    learner: Option<&Learner>,
    episodes: u32,
    eps: f64,
    seed: u64,
    rng_seed: u64,
    record: Option<&Path>,
) -> Result<EvalReport> {
    let mut env = Env::new(cfg.env_config()).context("starting the evaluation engine")?;
    let n = env.num_actions();
    let channels = cfg.input.channels();
    let mut enc = Encoder::new(&cfg.input, cfg.env.frame_skip, seed)?;
    let names: Vec<String> = env.action_set().actions.iter().map(|a| a.name.clone()).collect();
    let mut frame = vec![0u8; enc.frame_bytes()];
    let mut stack = FrameStack::new(cfg.input.stack, channels);
    let mut state = vec![0u8; cfg.in_channels() * PLANE];
    let mut rng = Rng::new(rng_seed ^ 0x6576_616c);
    let mut per = Vec::new();
    let mut gif = match record {
        Some(p) => Some(GifWriter::create(p, 320 + 168 * usize::from(cfg.input.map.is_some()), 240, 8)?),
        None => None,
    };
    for ep in 0..episodes {
        let mut obs = env.reset(seed + ep as u64)?;
        enc.reset(&obs)?;
        enc.encode(&obs, &mut frame)?;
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
            enc.set_action(&names[a]);
            let s = env.step(a)?;
            if let Some(st) = s.stats {
                break st;
            }
            obs = s.obs;
            enc.encode(&obs, &mut frame)?;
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
            "{} episodes: reward {:.3} ± {:.3} (95% CI {:.3} to {:.3}), kills {:.2} ± {:.2}, steps lived {:.1} ± {:.1}",
            rep.episodes,
            rep.reward.mean,
            rep.reward.std,
            rep.reward.ci95[0],
            rep.reward.ci95[1],
            rep.kills.mean,
            rep.kills.std,
            rep.steps.mean,
            rep.steps.std
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_quantiles_and_intervals_known_answers() {
        for (df, table) in [(4.0, 2.7764), (9.0, 2.2622), (30.0, 2.0423), (99.0, 1.9842), (1e9, 1.9600)] {
            assert!((t975(df) - table).abs() / table < 1e-3, "t(0.975, {df}) = {} vs {table}", t975(df));
        }
        // 1..=5: mean 3, sample sd sqrt(2.5), half-width 2.7764 * 1.5811 / 2.2361.
        let s = Stat::of([1.0, 2.0, 3.0, 4.0, 5.0].into_iter());
        assert_eq!(s.mean, 3.0);
        assert!((s.std - 2f64.sqrt()).abs() < 1e-12);
        let half = 2.7764 * 2.5f64.sqrt() / 5f64.sqrt();
        assert!((s.ci95[1] - 3.0 - half).abs() < 3e-3 && (3.0 - s.ci95[0] - half).abs() < 3e-3, "{:?}", s.ci95);
        assert!(Stat::of([2.0].into_iter()).ci95[0].is_nan(), "one game has no interval");
    }
}
