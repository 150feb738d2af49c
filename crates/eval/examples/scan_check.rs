//! Diagnostic: the horizon-row scan against a wall map built at the
//! engine's poses. Drives the explore policy, inserts each frame's scan at
//! the true pose, and aligns the next frame's scan from a start displaced
//! by (dx, dy, dyaw); prints the median error after alignment and the
//! median point-to-map distance at the true pose.
//! `cargo run --release -p slamdoom-eval --example scan_check`

use slamdoom_core::pose::wrap_angle;
use slamdoom_core::{Intrinsics, Pose};
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_slam::Frame;
use slamdoom_slam::depth::DepthModel;
use slamdoom_slam::scan::{ScanConfig, ScanMap, extract, to_world};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = EnvConfig {
        buffers: Buffers { depth: true, labels: true, ..Buffers::default() },
        god_mode: true,
        ..EnvConfig::default()
    };
    let mut env = Env::new(cfg)?;
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, 1).ok_or("no explore actions")?;
    let mut obs = env.reset(1)?;
    if std::env::var("TURN").is_ok() {
        // Scan-only odometry through a held turn: each scan aligned to the
        // map of the earlier ones at the estimated poses.
        let left = set.index_of("turn_left").ok_or("no turn_left")?;
        let fwd = set.index_of("forward").ok_or("no forward")?;
        for _ in 0..3 {
            obs = env.step(fwd)?.obs;
        }
        let sc = ScanConfig::default();
        let mut map = ScanMap::new(sc);
        let mut k = Intrinsics::vizdoom(obs.width, obs.height);
        if let Some(fx) = std::env::var("FX").ok().and_then(|v| v.parse().ok()) {
            k.fx = fx;
        }
        let dm = DepthModel::for_rows(obs.height);
        let mut est = obs.pose;
        map.insert(&extract(&Frame::from_observation(&obs)?, &k, &dm, &sc), &est);
        let mut turned = 0.0;
        let map0: Vec<[f64; 2]> =
            extract(&Frame::from_observation(&obs)?, &k, &dm, &sc).iter().map(|b| to_world(&obs.pose, *b)).collect();
        let pose0 = obs.pose;
        // (bin of |u - cx|, sum of range ratio, count)
        let mut bins = [(0.0f64, 0usize); 8];
        for i in 0..26 {
            let prev = obs.pose;
            obs = env.step(left)?.obs;
            let dy = wrap_angle(obs.pose.yaw - prev.yaw);
            turned += dy;
            let scan = extract(&Frame::from_observation(&obs)?, &k, &dm, &sc);
            if i < 6 {
                // Each point against the first frame's points on the same bearing
                // (same viewpoint): range ratio by image column.
                for b in &scan {
                    let w = to_world(&obs.pose, *b);
                    let bear = (w[1] - pose0.y).atan2(w[0] - pose0.x);
                    let r = (w[0] - pose0.x).hypot(w[1] - pose0.y);
                    let near = map0
                        .iter()
                        .map(|q| {
                            let bq = (q[1] - pose0.y).atan2(q[0] - pose0.x);
                            (wrap_angle(bq - bear).abs(), (q[0] - pose0.x).hypot(q[1] - pose0.y))
                        })
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    if let Some((db, r0)) = near
                        && db < 0.3f64.to_radians()
                        && (r - r0).abs() < 30.0
                    {
                        let u = k.cx - b[1] * k.fx / b[0];
                        let bin = (((u - k.cx).abs() / 20.0) as usize).min(7);
                        bins[bin].0 += r - r0;
                        bins[bin].1 += 1;
                    }
                }
            }
            let start = Pose { yaw: est.yaw + dy, ..est };
            let al = map.align(&scan, &start, sc.predicted_prior);
            est = al.pose;
            map.insert(&scan, &est);
            println!(
                "{i}: true turn {:.3} yaw err {:.3} deg pos err {:.2} matches {}/{}",
                dy.to_degrees(),
                wrap_angle(est.yaw - obs.pose.yaw).to_degrees(),
                (est.x - obs.pose.x).hypot(est.y - obs.pose.y),
                al.matches,
                al.points
            );
        }
        println!("turned {:.1} deg", turned.to_degrees());
        for (i, b) in bins.iter().enumerate() {
            println!(
                "|u-cx| {}-{}: mean range difference {:.2} over {}",
                i * 20,
                i * 20 + 20,
                b.0 / b.1.max(1) as f64,
                b.1
            );
        }
        return Ok(());
    }
    let sc = ScanConfig::default();
    let mut map = ScanMap::new(sc);
    let (mut pos_err, mut yaw_err, mut dist) = (Vec::new(), Vec::new(), Vec::new());
    let mut body_err: Vec<[f64; 2]> = Vec::new();
    for step in 0..400 {
        let f = Frame::from_observation(&obs)?;
        let k = Intrinsics::vizdoom(obs.width, obs.height);
        let scan = extract(&f, &k, &DepthModel::for_rows(obs.height), &sc);
        let truth = obs.pose;
        if !map.is_empty() {
            let off: f64 = std::env::var("OFF").ok().and_then(|v| v.parse().ok()).unwrap_or(1.0);
            let start = Pose {
                x: truth.x + 6.0 * off,
                y: truth.y - 4.0 * off,
                yaw: truth.yaw + (2.0 * off).to_radians(),
                ..truth
            };
            let al = map.align(&scan, &start, sc.predicted_prior);
            pos_err.push(((al.pose.x - truth.x).powi(2) + (al.pose.y - truth.y).powi(2)).sqrt());
            let (c, s) = (truth.yaw.cos(), truth.yaw.sin());
            let (ex, ey) = (al.pose.x - truth.x, al.pose.y - truth.y);
            body_err.push([ex * c + ey * s, -ex * s + ey * c]);
            yaw_err.push(wrap_angle(al.pose.yaw - truth.yaw).to_degrees().abs());
            let pts = map.points();
            for b in scan.iter().step_by(8) {
                let p = to_world(&truth, *b);
                let d = pts.iter().map(|q| (q[0] - p[0]).hypot(q[1] - p[1])).fold(f64::INFINITY, f64::min);
                dist.push(d);
            }
            if step % 50 == 0 {
                println!("step {step}: {} points, al {:?}", scan.len(), al);
            }
        }
        map.insert(&scan, &truth);
        obs = env.step(policy.act(&obs))?.obs;
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2], v[v.len() * 9 / 10])
    };
    let n = body_err.len() as f64;
    let mf = body_err.iter().map(|e| e[0]).sum::<f64>() / n;
    let ml = body_err.iter().map(|e| e[1]).sum::<f64>() / n;
    println!("mean error in the body frame: forward {mf:.2}, left {ml:.2}");
    println!("position error after alignment: median/p90 {:?}", med(&mut pos_err));
    println!("yaw error after alignment (deg): median/p90 {:?}", med(&mut yaw_err));
    println!("scan point to nearest map cell at the true pose: median/p90 {:?}", med(&mut dist));
    env.close();
    Ok(())
}
