//! Median time of integrating one synthetic 320x240 frame (a room seen
//! from a turning camera) and of projecting the map:
//! `cargo run --release -p slamdoom-fusion --example bench_integrate`.

use std::time::Instant;

use slamdoom_core::Pose;
use slamdoom_fusion::{DepthFrame, Fusion, FusionConfig, Mask};

fn main() -> Result<(), slamdoom_fusion::Error> {
    let (w, h) = (320usize, 240usize);
    let mut depth = vec![40u8; w * h];
    for v in 0..h {
        let dv = v as f64 - 119.5;
        let plane = if dv > 0.0 { 41.0 * 192.0 / dv } else { 87.0 * 192.0 / -dv };
        if plane < 293.0 {
            let d = ((plane - 14.794) / 7.1431).round().clamp(1.0, 255.0) as u8;
            depth[v * w..(v + 1) * w].iter_mut().for_each(|p| *p = d);
        }
    }
    let mut fusion = Fusion::new(FusionConfig::default())?;
    let mut times = Vec::new();
    for i in 0..400 {
        let pose = Pose { x: (i % 50) as f64 * 3.0, y: 0.0, z: 0.0, yaw: i as f64 * 0.05 };
        let frame = DepthFrame { depth: &depth, width: w, height: h, pose };
        let t = Instant::now();
        fusion.integrate(&frame, Mask::None)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let mut bp = Vec::new();
    let cfg = slamdoom_fusion::BackProjectConfig::default();
    for i in 0..100 {
        let pose = Pose { x: (i % 50) as f64 * 3.0, y: 0.0, z: 0.0, yaw: i as f64 * 0.05 };
        let frame = DepthFrame { depth: &depth, width: w, height: h, pose };
        let t = Instant::now();
        let n = slamdoom_fusion::back_project(&frame, Mask::None, &cfg)?.0.len();
        bp.push((t.elapsed().as_secs_f64() * 1e3, n));
    }
    bp.sort_by(|a, b| a.0.total_cmp(&b.0));
    println!("back-projection alone (serial, collecting {} points): median {:.3} ms", bp[50].1, bp[50].0);
    let t = Instant::now();
    let g = fusion.project()?;
    println!(
        "integrate median {:.3} ms (p10 {:.3}, p90 {:.3}), {} blocks; project {:.2} ms, {} wall cells; {} threads",
        times[200],
        times[40],
        times[360],
        fusion.map().len(),
        t.elapsed().as_secs_f64() * 1e3,
        g.wall_count(),
        rayon::current_num_threads()
    );
    Ok(())
}
