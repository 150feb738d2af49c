//! Study: two per-pixel wall/flat rules against the labels buffer
//! (vizdoom 1.3: 0 walls, 1 floors and ceilings), the question that chose
//! the one rule `slamdoom_core::depth::classify`. The tracker's rule (now
//! `classify`): a pixel is a wall when the pixels `gap` rows above and
//! below hold the same byte (`tracker_rule` at 1 row, `tracker_rule_gapG`
//! at G); the fusion's before (`fusion_rule_gapG`, written out below):
//! when the pixel `gap` rows above or below holds its own byte. Drives the
//! explore policy (god mode) and
//! counts every pixel with a usable byte (not 0, under the wall
//! saturation) of every 2nd row and column.
//! `cargo run --release -p slamdoom-eval --example surface_rules -- [STEPS] [SEED]`
//! prints JSON: for each rule, the share of wall pixels called walls and
//! of flat pixels called flats, near (byte under 16, ~120 units) and far.

use slamdoom_core::depth::{Surface, WALL_SATURATION, classify};
use slamdoom_doom::Buffers;
use slamdoom_eval::explore::ExploreRun;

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
    let mut run = ExploreRun::start(Buffers { depth: true, labels: true, objects: false, sectors: false }, seed)?;
    // The tracker's rule, the fusion's at gaps 1, 2 (its default) and 3,
    // then the tracker's at rows 2, 3 and 4 either side.
    let mut tallies = [Tally::default(); 7];
    for _ in 0..steps {
        let Some(obs) = run.next_frame()? else { break };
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
                let wall = |gap| classify(depth, w, h, u, v, gap, cy) == Some(Surface::Wall);
                tallies[0].add(near, labels[i], wall(1));
                for (t, g) in tallies[4..].iter_mut().zip([2usize, 3, 4]) {
                    t.add(near, labels[i], wall(g));
                }
                for (t, g) in tallies[1..4].iter_mut().zip([1usize, 2, 3]) {
                    t.add(near, labels[i], depth[i - g * w] == d || depth[i + g * w] == d);
                }
            }
        }
    }
    run.close();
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
