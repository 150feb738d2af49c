//! Fusion against the real engine (ViZDoom in a worker process): a short
//! explore run with the ground-truth pose reconstructs walls that lie on
//! the oracle's.

use slamdoom_eval::fusion::{EvalConfig, run};

#[test]
fn short_explore_run_puts_walls_where_the_oracle_has_them() {
    let cfg = EvalConfig { steps: 150, seed: 3, ..EvalConfig::default() };
    let png = std::env::temp_dir().join(format!("slamdoom-fusion-test-{}.png", std::process::id()));
    let r = run(&cfg, Some(&png), &mut |_| {}).expect("evaluation runs");
    println!("{}", serde_json::to_string(&r).expect("serialises"));
    let s = r.scores;
    assert!(s.reconstructed_cells > 200 && s.oracle_cells > 200, "{s:?}");
    assert!(s.wall_precision > 0.8, "precision {}", s.wall_precision);
    assert!(s.wall_recall > 0.7, "recall {}", s.wall_recall);
    assert!(s.chamfer_rec_to_oracle < 6.0, "{s:?}");
    assert!(r.blocks > 100 && r.points_per_frame > 10_000.0, "{r:?}");
    // The surface rule agrees with the labels buffer on walls and flats
    // (over 1,000 steps of seeds 1-3: 0.94-0.96 and 0.96).
    assert!(r.surface_wall_recall > 0.9, "{}", r.surface_wall_recall);
    assert!(r.surface_flat_recall > 0.9, "{}", r.surface_flat_recall);
    let meta = std::fs::metadata(&png).expect("png written");
    assert!(meta.len() > 1000);
    std::fs::remove_file(&png).expect("remove png");
}
