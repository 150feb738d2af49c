//! Diagnostic: fits the horizontal focal length from pure turns with the
//! engine's yaw as truth. Matches ORB features (level 0 only, mutual best
//! Hamming) between consecutive frames of a held turn and finds the fx for
//! which the bearing change of the matches equals the engine's yaw change.
//! `cargo run --release -p slamdoom-eval --example fit_fx`

use slamdoom_core::pose::wrap_angle;
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_slam::orb::{OrbConfig, OrbExtractor, hamming};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg =
        EnvConfig { buffers: Buffers { depth: true, ..Buffers::default() }, god_mode: true, ..EnvConfig::default() };
    let mut env = Env::new(cfg)?;
    let set = env.action_set().clone();
    let left = set.index_of("turn_left").ok_or("no turn_left")?;
    let fwd = set.index_of("forward").ok_or("no forward")?;
    let mut orb = OrbExtractor::new(OrbConfig::default());
    let mut pairs: Vec<(f64, f64, f64)> = Vec::new(); // (u1, u2, dyaw)
    let mut gray = Vec::new();
    for seed in [1u64, 2, 3] {
        let mut obs = env.reset(seed)?;
        for _ in 0..3 {
            obs = env.step(fwd)?.obs;
        }
        slamdoom_core::image::rgb_to_gray(&obs.rgb, &mut gray);
        let mut prev = (orb.extract(&gray, obs.width, obs.height), obs.pose);
        for _ in 0..26 {
            obs = env.step(left)?.obs;
            slamdoom_core::image::rgb_to_gray(&obs.rgb, &mut gray);
            let cur = (orb.extract(&gray, obs.width, obs.height), obs.pose);
            let dyaw = wrap_angle(cur.1.yaw - prev.1.yaw);
            let (a, b) = (&prev.0, &cur.0);
            for (i, ka) in a.keypoints.iter().enumerate().filter(|(_, k)| k.level == 0 && k.y < 150.0) {
                let best = |from: usize, xs: &slamdoom_slam::orb::Features, ys: &slamdoom_slam::orb::Features| {
                    ys.keypoints
                        .iter()
                        .enumerate()
                        .filter(|(_, k)| k.level == 0 && (k.y - xs.keypoints[from].y).abs() < 3.0)
                        .min_by_key(|(j, _)| hamming(&xs.descriptors[from], &ys.descriptors[*j]))
                        .map(|(j, _)| (j, hamming(&xs.descriptors[from], &ys.descriptors[j])))
                };
                let Some((j, d)) = best(i, a, b) else { continue };
                if d > 30 || best(j, b, a).map(|x| x.0) != Some(i) {
                    continue;
                }
                pairs.push((ka.x as f64, b.keypoints[j].x as f64, dyaw));
            }
            prev = cur;
        }
    }
    let cx = 159.5;
    let mut best = (f64::INFINITY, 0.0);
    let mut fx = 150.0;
    while fx <= 175.0 {
        let mut e: Vec<f64> =
            pairs.iter().map(|&(u1, u2, dy)| (((cx - u2) / fx).atan() - ((cx - u1) / fx).atan() + dy).abs()).collect();
        e.sort_by(f64::total_cmp);
        let med = e[e.len() / 2];
        if med < best.0 {
            best = (med, fx);
        }
        fx += 0.25;
    }
    // Signed mean residual at fx = 160 and at the best fx (inliers only).
    for f in [160.0, best.1] {
        let r: Vec<f64> = pairs
            .iter()
            .map(|&(u1, u2, dy)| ((cx - u2) / f).atan() - ((cx - u1) / f).atan() + dy)
            .filter(|r| r.abs() < 0.02)
            .collect();
        println!(
            "fx {f}: {} inlier pairs, mean bearing residual {:.4} deg",
            r.len(),
            (r.iter().sum::<f64>() / r.len() as f64).to_degrees()
        );
    }
    println!("{} pairs; best fx {} (median |residual| {:.4} deg)", pairs.len(), best.1, best.0.to_degrees());
    env.close();
    Ok(())
}
