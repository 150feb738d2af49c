//! Diagnostic: how far wall pixels back-projected at the engine's pose land
//! from the level's walls, with each pixel's own depth byte and with the
//! sub-byte depth of `depth::wall_plane_depth`. Drives the explore policy
//! (god mode) and samples every 4th pixel of every 4th row that the
//! tracker's depth rules accept as a wall.
//! `cargo run --release -p slamdoom-eval --example depth_check -- [STEPS] [SEED]`
//! prints JSON: median, p90 and mean distance (map units) for both.

use slamdoom_core::Intrinsics;
use slamdoom_doom::Buffers;
use slamdoom_eval::explore::ExploreRun;
use slamdoom_semmap::{Segment, walls_from_sectors};
use slamdoom_slam::depth::{DepthModel, KeypointDepth, Surface, wall_plane_depth};
use slamdoom_slam::metrics::percentile;
use slamdoom_slam::solve::{body_to_world, camera_to_body};

fn stats(mut d: Vec<f64>) -> serde_json::Value {
    let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
    let (median, p90) = (percentile(&mut d, 0.5), percentile(&mut d, 0.9));
    serde_json::json!({ "n": d.len(), "median": median, "p90": p90, "mean": mean })
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let steps: usize = args.first().map(|s| s.parse()).transpose()?.unwrap_or(300);
    let seed: u64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let mut run = ExploreRun::start(Buffers { depth: true, labels: true, objects: false, sectors: true }, seed)?;
    let mut walls: Vec<Segment> = Vec::new();
    let (mut raw, mut plane, mut moved) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        let Some(obs) = run.next_frame()? else { break };
        if walls.is_empty() {
            walls = obs.sectors.as_deref().map(walls_from_sectors).unwrap_or_default();
        }
        let nearest = |p: [f64; 3]| walls.iter().map(|s| s.distance_to([p[0], p[1]])).fold(f64::INFINITY, f64::min);
        let k = Intrinsics::vizdoom(obs.width, obs.height);
        let model = DepthModel::for_rows(obs.height);
        let (w, h) = (obs.width, obs.height);
        let depth = obs.depth.as_deref().ok_or("no depth buffer")?;
        let labels = obs.labels_buffer.as_deref();
        for v in (4..h - 4).step_by(4) {
            for u in (4..w - 4).step_by(4) {
                let Some((z, Surface::Wall)) = model.at(depth, labels, w, u, v) else { continue };
                let Some(zp) = wall_plane_depth(&model, depth, labels, w, u as f64, v) else { continue };
                let world = |z: f64| body_to_world(&obs.pose, camera_to_body(k.back_project(u as f64, v as f64, z)));
                raw.push(nearest(world(z)));
                plane.push(nearest(world(zp)));
                moved.push((zp - z).abs());
            }
        }
    }
    run.close();
    let report = serde_json::json!({
        "steps": steps, "seed": seed,
        "raw_byte": stats(raw), "plane_fit": stats(plane), "depth_change": stats(moved),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
