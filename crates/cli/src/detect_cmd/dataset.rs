//! `slamdoom detect dataset`: play episodes and write their frames with
//! the labels buffer's boxes and masks.

use std::path::PathBuf;

use anyhow::Result;
use slamdoom_core::image::parse_wxh;
use slamdoom_detect::{Dataset, LabelRule, Split};
use slamdoom_eval::detect_dataset::GenConfig;

use super::bar;

/// Arguments of `slamdoom detect dataset`.
#[derive(clap::Args, Debug)]
pub struct DatasetArgs {
    /// Scenario name or .cfg path.
    #[arg(long, default_value = "deathmatch")]
    scenario: String,
    /// Episodes to play (every --val-every-th is held out).
    #[arg(long, default_value_t = 160)]
    episodes: u32,
    /// Output directory.
    #[arg(long, default_value = "data/det")]
    out: PathBuf,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Keep one frame every this many steps.
    #[arg(long, default_value_t = 4)]
    every: u32,
    /// One episode in this many goes to validation (0: none).
    #[arg(long, default_value_t = 5)]
    val_every: u32,
    /// Stop an episode after this many steps.
    #[arg(long, default_value_t = 1050)]
    max_steps: u32,
    /// Frame size, WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = parse_wxh)]
    resolution: (usize, usize),
    /// Objects with fewer visible pixels are difficult.
    #[arg(long, default_value_t = LabelRule::default().min_pixels)]
    min_pixels: u32,
}

/// Plays the episodes, writes the dataset and says what it holds.
pub fn run(a: DatasetArgs) -> Result<()> {
    let DatasetArgs { scenario, episodes, out, seed, every, val_every, max_steps, resolution, min_pixels } = a;
    let cfg = GenConfig {
        scenario,
        episodes,
        seed,
        every,
        val_every,
        max_steps,
        width: resolution.0,
        height: resolution.1,
        rule: LabelRule { min_pixels, ..LabelRule::default() },
    };
    eprintln!("playing {episodes} episodes of {} into {}", cfg.scenario, out.display());
    let pb = bar(episodes as u64, "episodes");
    let metas = slamdoom_eval::detect_dataset::generate(&cfg, &out, |p| {
        pb.set_position(p.episodes as u64);
        pb.set_message(format!("{} frames, {} boxes", p.frames, p.boxes));
    })?;
    pb.finish_and_clear();
    let ds = Dataset::open(&out)?;
    let count = |s: Split| ds.records.iter().filter(|r| r.split == s).count();
    let boxes: usize = ds.records.iter().map(|r| r.boxes.len()).sum();
    let hard: usize = ds.records.iter().map(|r| r.boxes.iter().filter(|b| b.difficult).count()).sum();
    eprintln!(
        "wrote {}: {} episodes, {} train + {} val frames, {} boxes ({} difficult)",
        out.display(),
        metas.len(),
        count(Split::Train),
        count(Split::Val),
        boxes,
        hard
    );
    Ok(())
}
