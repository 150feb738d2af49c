//! Study: the two per-pixel wall/flat rules against the labels buffer
//! (vizdoom 1.3: 0 walls, 1 floors and ceilings). The tracker's rule
//! (`slamdoom_slam::depth`): a pixel is a wall when the pixels one row
//! above and below hold the same byte; the fusion's
//! (`slamdoom_fusion::depth::classify`): when the pixel `gap` rows above
//! or below holds its own byte. Drives the explore policy (god mode) and
//! counts every pixel with a usable byte (not 0, under the wall
//! saturation) of every 2nd row and column.
//! `cargo run --release -p slamdoom-eval --example surface_rules -- [STEPS] [SEED]`
//! prints JSON: for each rule, the share of wall pixels called walls and
//! of flat pixels called flats, near (byte under 16, ~120 units) and far.

use slamdoom_core::depth::WALL_SATURATION;
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};

/// Counts of one rule: [near, far] x (walls, walls called walls, flats,
/// flats called flats).
#[derive(Default, Clone, Copy)]
struct Tally([[usize; 4]; 2]);

impl Tally {
    fn add(&mut self, near: bool, label: u8, wall: bool) {
        let t = &mut self.0[usize::from(!near)];
        match label {
            0 => {
                t[0] += 1;
                t[1] += usize::from(wall);
            }
            1 => {
                t[2] += 1;
                t[3] += usize::from(!wall);
            }
            _ => {}
        }
    }

    fn json(&self) -> serde_json::Value {
        let share = |a: usize, b: usize| a as f64 / b.max(1) as f64;
        let part = |t: &[usize; 4]| {
            serde_json::json!({
                "walls": t[0], "wall_recall": share(t[1], t[0]),
                "flats": t[2], "flat_recall": share(t[3], t[2]),
                "accuracy": share(t[1] + t[3], t[0] + t[2]),
            })
        };
        let all: [usize; 4] = std::array::from_fn(|i| self.0[0][i] + self.0[1][i]);
        serde_json::json!({ "near": part(&self.0[0]), "far": part(&self.0[1]), "all": part(&all) })
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let steps: usize = args.first().map(|s| s.parse()).transpose()?.unwrap_or(200);
    let seed: u64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let cfg = EnvConfig {
        buffers: Buffers { depth: true, labels: true, objects: false, sectors: false },
        god_mode: true,
        ..EnvConfig::default()
    };
    let mut env = Env::new(cfg)?;
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, seed).ok_or("no explore actions")?;
    let mut obs = env.reset(seed)?;
    // The tracker's rule, the fusion's at gaps 1, 2 (its default) and 3,
    // then the tracker's at rows 2, 3 and 4 either side.
    let mut tallies = [Tally::default(); 7];
    for step in 0..steps {
        if step > 0 {
            let s = env.step(policy.act(&obs))?;
            if s.done {
                break;
            }
            obs = s.obs;
        }
        let (w, h) = (obs.width, obs.height);
        let depth = obs.depth.as_deref().ok_or("no depth buffer")?;
        let labels = obs.labels_buffer.as_deref().ok_or("no labels buffer")?;
        let cy = (h as f64 - 1.0) / 2.0;
        for v in (4..h - 4).step_by(2) {
            for u in (1..w - 1).step_by(2) {
                let i = v * w + u;
                let d = depth[i];
                if d == 0 || d >= WALL_SATURATION {
                    continue;
                }
                let near = d < 16;
                tallies[0].add(near, labels[i], depth[i - w] == depth[i + w]);
                for (t, g) in tallies[4..].iter_mut().zip([2usize, 3, 4]) {
                    t.add(near, labels[i], depth[i - g * w] == depth[i + g * w]);
                }
                for (t, gap) in tallies[1..4].iter_mut().zip([1usize, 2, 3]) {
                    let wall = slamdoom_fusion::depth::classify(depth, w, h, u, v, gap, cy)
                        == Some(slamdoom_fusion::depth::Surface::Wall);
                    t.add(near, labels[i], wall);
                }
            }
        }
    }
    env.close();
    let report = serde_json::json!({
        "steps": steps, "seed": seed,
        "tracker_rule": tallies[0].json(),
        "fusion_rule_gap1": tallies[1].json(),
        "fusion_rule_gap2": tallies[2].json(),
        "fusion_rule_gap3": tallies[3].json(),
        "tracker_rule_gap2": tallies[4].json(),
        "tracker_rule_gap3": tallies[5].json(),
        "tracker_rule_gap4": tallies[6].json(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
