//! Plays episodes and writes a detection dataset labelled by the engine
//! (`slamdoom detect dataset`): the detector's data, made where the engine is.
//!
//! Episode `i` is played with seed `seed + i`: two of every three with the
//! `explore` walker (10% of its steps replaced by random actions, so it also
//! looks around), the third with uniformly random actions; even episodes
//! invulnerable (the `god` cheat: full-length episodes in which monsters
//! spawn and fight), odd ones mortal (damage flashes, deaths). Every
//! `val_every`-th episode is held out for validation, so no episode is split.

use slamdoom_core::rng::Rng;
use slamdoom_doom::policy::{ExplorePolicy, Policy, RandomPolicy};
use slamdoom_doom::{Buffers, Env, EnvConfig};

use slamdoom_detect::boxes::LabelRule;
use slamdoom_detect::dataset::{EpisodeMeta, Split, Writer};

use crate::{Error, Result};

/// What to play and keep.
#[derive(Clone, Debug)]
pub struct GenConfig {
    /// Scenario name or `.cfg` path.
    pub scenario: String,
    /// Episodes to play.
    pub episodes: u32,
    /// Seed of the first episode.
    pub seed: u64,
    /// Keep one frame every this many steps.
    pub every: u32,
    /// Every this many episodes, one goes to validation (0: none).
    pub val_every: u32,
    /// Stop an episode after this many steps.
    pub max_steps: u32,
    /// Frame size.
    pub width: usize,
    /// Frame size.
    pub height: usize,
    /// Which boxes are difficult.
    pub rule: LabelRule,
}

impl Default for GenConfig {
    fn default() -> Self {
        Self {
            scenario: "deathmatch".into(),
            episodes: 80,
            seed: 1,
            every: 4,
            val_every: 5,
            max_steps: 1050,
            width: 320,
            height: 240,
            rule: LabelRule::default(),
        }
    }
}

/// Progress after each episode.
#[derive(Clone, Debug)]
pub struct GenProgress {
    /// Episodes done.
    pub episodes: u32,
    /// Frames written so far.
    pub frames: usize,
    /// Boxes written so far (difficult included).
    pub boxes: usize,
}

/// Plays the episodes into `out`; returns the episodes' metadata.
pub fn generate(
    cfg: &GenConfig,
    out: &std::path::Path,
    mut progress: impl FnMut(&GenProgress),
) -> Result<Vec<EpisodeMeta>> {
    if cfg.every == 0 || cfg.episodes == 0 || cfg.max_steps == 0 {
        return Err(Error::Config("episodes, every and max_steps must be positive".into()));
    }
    let mut writer = Writer::create(out, cfg.rule)?;
    let env_cfg = |god: bool| EnvConfig {
        scenario: cfg.scenario.clone(),
        width: cfg.width,
        height: cfg.height,
        buffers: Buffers { depth: true, labels: true, objects: false, sectors: false },
        god_mode: god,
        ..EnvConfig::default()
    };
    // One game per mode, started when first needed.
    let mut envs: [Option<Env>; 2] = [None, None];
    let mut metas = Vec::new();
    let mut boxes = 0usize;
    for i in 0..cfg.episodes {
        let seed = cfg.seed + i as u64;
        let god = i % 2 == 0;
        let split = if cfg.val_every > 0 && i % cfg.val_every == cfg.val_every - 1 { Split::Val } else { Split::Train };
        let slot = usize::from(!god);
        if envs[slot].is_none() {
            envs[slot] = Some(Env::new(env_cfg(god))?);
        }
        let env = envs[slot].as_mut().ok_or_else(|| Error::Config("no game".into()))?;
        let set = env.action_set().clone();
        let n = env.num_actions();
        let random = i % 3 == 2;
        let mut explore = if random { None } else { ExplorePolicy::new(&set, seed) };
        let mut rand = RandomPolicy::new(n, seed ^ 0x5eed);
        let mut coin = Rng::new(seed.wrapping_mul(0x9e37_79b9));
        let mut obs = env.reset(seed)?;
        let (mut steps, mut frames) = (0u32, 0u32);
        loop {
            if steps % cfg.every == 0 {
                boxes += writer.write(&obs, split, seed, steps)?.len();
                frames += 1;
            }
            let a = match explore.as_mut() {
                Some(p) if coin.unit() >= 0.1 => p.act(&obs),
                _ => rand.act(&obs),
            };
            let st = env.step(a)?;
            steps += 1;
            if st.done || steps >= cfg.max_steps {
                break;
            }
            obs = st.obs;
        }
        let policy = if random { "random" } else { "explore" };
        metas.push(EpisodeMeta { seed, split, policy: policy.into(), god, steps, frames });
        progress(&GenProgress { episodes: i + 1, frames: writer.frames, boxes });
    }
    let meta = writer.meta(&cfg.scenario, cfg.width, cfg.height, cfg.every, metas.clone());
    writer.finish(&meta)?;
    Ok(metas)
}
