//! Projection settings compared on one fusion per seed:
//! `cargo run --release -p slamdoom-eval --example project_sweep -- STEPS SEEDS`
//! (SEEDS like `1-5`) fuses each seed's run once at the ground-truth pose,
//! then projects and scores it under a grid of [`ProjectConfig`] values
//! (band, floor window, thinning) and prints one JSON line per setting
//! with its per-seed IoU and chamfer and their means.

use slamdoom_doom::Env;
use slamdoom_eval::fusion::{EvalConfig, Fused, fuse};
use slamdoom_fusion::ProjectConfig;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args.get(1).map_or(Ok(1000), |s| s.parse())?;
    let seeds = args.get(2).map_or("1-3", String::as_str);
    let (a, b) = seeds.split_once('-').unwrap_or((seeds, seeds));
    let (a, b): (u64, u64) = (a.parse()?, b.parse()?);
    let mut runs: Vec<(u64, Fused)> = Vec::new();
    for seed in a..=b {
        let cfg = EvalConfig { steps, seed, ..EvalConfig::default() };
        let mut env = Env::new(cfg.env_config())?;
        runs.push((seed, fuse(&mut env, &cfg, &mut |_| {})?));
        eprintln!("fused seed {seed}");
    }
    let base = ProjectConfig::default();
    let mut grid = Vec::new();
    for (lo, hi) in
        [(40.0, 56.0), (50.0, 56.0), (52.0, 56.0), (50.0, 60.0), (52.0, 60.0), (54.0, 60.0), (50.0, 64.0), (56.0, 64.0)]
    {
        for floor_radius in [1, 2, 3] {
            for (rel, rad) in [(0.5, 2), (0.3, 2), (0.2, 2)] {
                grid.push(ProjectConfig {
                    min_above_floor: lo,
                    max_above_floor: hi,
                    floor_radius,
                    relative_evidence: rel,
                    suppress_radius: rad,
                    ..base.clone()
                });
            }
        }
    }
    for p in &grid {
        let mut per_seed = Vec::new();
        let (mut iou, mut chamfer) = (0.0, 0.0);
        for (seed, f) in &runs {
            let s = f.score_with(p, 1)?;
            iou += s.wall_iou;
            chamfer += s.chamfer;
            per_seed.push(serde_json::json!({"seed": seed, "iou": s.wall_iou, "chamfer": s.chamfer,
                "precision": s.wall_precision, "recall": s.wall_recall}));
        }
        let n = runs.len().max(1) as f64;
        println!(
            "{}",
            serde_json::json!({"project": p, "mean_iou": iou / n, "mean_chamfer": chamfer / n, "seeds": per_seed})
        );
    }
    Ok(())
}
