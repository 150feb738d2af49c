//! `slamdoom slam ...`: the RGB-D SLAM evaluation against ground truth.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use slamdoom_eval::slam::{self, EvalConfig};
use slamdoom_slam::TrackerConfig;

use crate::config::read_toml;

/// What to do with SLAM.
#[derive(Subcommand, Debug)]
pub enum SlamCmd {
    /// Drive the explore policy (god mode, one long episode), track every
    /// frame, and score the trajectory against the engine's pose.
    Eval {
        /// Scenario.
        #[arg(long, default_value = "deathmatch")]
        scenario: String,
        /// Steps after the first frame.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Episode and policy seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Several seeds (e.g. `1-5` or `1,3,7`) instead of --seed: one run
        /// each, then the mean and standard deviation of every figure (the
        /// runs are chaotic: one seed says little). With --png, seed S draws
        /// into FILE-seedS.png.
        #[arg(long, conflicts_with = "seed")]
        seeds: Option<String>,
        /// Print the report as JSON (otherwise a short summary).
        #[arg(long)]
        json: bool,
        /// Draw both trajectories over the level's walls into this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Tracker settings from this TOML file: the fields of
        /// `slamdoom_slam::TrackerConfig`, its sub-configs as tables (e.g.
        /// `radius = 20.0`, `[scan]` `min_matches = 25`). A field left out
        /// keeps its default, `false` turns an optional setting off (e.g.
        /// `alias_check = false`), `{}` turns one on with its defaults (e.g.
        /// `collide = {}`), and an unknown key is an error. The other flags
        /// apply on top of the file (e.g. --no-scan).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Do not hand the tracker the action's yaw prior (an ablation).
        #[arg(long)]
        no_hint: bool,
        /// Track with features only: no scan matching of the horizon rows
        /// against the wall map (an ablation).
        #[arg(long)]
        no_scan: bool,
        /// No loop closing (an ablation).
        #[arg(long)]
        no_loops: bool,
        /// Each wall keypoint's own depth byte instead of the sub-byte
        /// depth of a line fitted along its row (an ablation).
        #[arg(long)]
        byte_depth: bool,
        /// Run loop queries on the tracking thread instead of a thread of
        /// their own (same poses; for timing).
        #[arg(long)]
        inline_loops: bool,
        /// No loops closed by the walls (the recent horizon-row scans
        /// matched against an earlier visit's; an ablation).
        #[arg(long)]
        no_wall_loops: bool,
        /// Print one line per frame to stderr: the error against the
        /// engine's pose and what each stage of the tracker did (with
        /// --seed; for finding where a run goes wrong).
        #[arg(long, conflicts_with = "seeds")]
        trace: bool,
    },
}

/// Runs a `slam` subcommand.
pub fn run(cmd: SlamCmd) -> Result<()> {
    match cmd {
        SlamCmd::Eval {
            scenario,
            steps,
            seed,
            seeds,
            json,
            png,
            config,
            no_hint,
            no_scan,
            no_loops,
            byte_depth,
            inline_loops,
            no_wall_loops,
            trace,
        } => {
            let mut cfg =
                EvalConfig { scenario, steps, seed, png: png.clone(), use_hint: !no_hint, ..EvalConfig::default() };
            if let Some(path) = &config {
                cfg.tracker = read_toml::<TrackerConfig>(path, "tracker config")?;
            }
            if no_scan {
                cfg.tracker.scan = None;
            }
            if no_loops {
                cfg.tracker.loops = None;
            }
            if byte_depth {
                cfg.tracker.plane_depth = false;
            }
            if inline_loops {
                cfg.tracker.loop_thread = false;
            }
            if no_wall_loops {
                cfg.tracker.wall_loops = None;
            }
            if let Some(list) = seeds {
                return run_seeds(&cfg, &parse_seeds(&list)?, json);
            }
            let rep = slam::run_with(&cfg, |step, r, o| {
                if trace {
                    eprintln!("{}", slam::trace_line(step, r, o));
                }
            })
            .context("slam evaluation")?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rep)?);
            } else {
                println!(
                    "ate_rmse {:.1}  rpe_trans {:.2}  rpe_rot {:.2} deg  bad steps {} turns {}  tracked {:.3}  loops {}  track {:.2} ms (p95 {:.2})  extract {:.2} ms",
                    rep.trajectory.ate_rmse,
                    rep.trajectory.rpe_trans,
                    rep.trajectory.rpe_rot_deg,
                    rep.trajectory.bad_steps,
                    rep.trajectory.bad_turns,
                    rep.tracked_fraction,
                    rep.loop_closures,
                    rep.track_ms_median,
                    rep.track_ms_p95,
                    rep.extract_bench_ms_median
                );
            }
            if let Some(p) = png {
                eprintln!("wrote {}", p.display());
            }
            Ok(())
        }
    }
}

/// Seeds from `a-b` or `a,b,c`.
pub(crate) fn parse_seeds(list: &str) -> Result<Vec<u64>> {
    let bad = || anyhow::anyhow!("--seeds wants a range like 1-5 or a list like 1,3,7, not '{list}'");
    let seeds: Vec<u64> = if let Some((a, b)) = list.split_once('-') {
        let (a, b): (u64, u64) = (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
        if a > b {
            return Err(bad());
        }
        (a..=b).collect()
    } else {
        list.split(',').map(|s| s.trim().parse().map_err(|_| bad())).collect::<Result<_>>()?
    };
    if seeds.is_empty() { Err(bad()) } else { Ok(seeds) }
}

/// One evaluation per seed, then mean and standard deviation of each
/// numeric figure of the reports.
fn run_seeds(base: &EvalConfig, seeds: &[u64], json: bool) -> Result<()> {
    let mut reports = Vec::new();
    for &seed in seeds {
        let png = base.png.as_ref().map(|p| {
            let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            p.with_file_name(format!("{stem}-seed{seed}.png"))
        });
        let cfg = EvalConfig { seed, png, ..base.clone() };
        eprintln!("[slam eval] seed {seed} ({} of {})", reports.len() + 1, seeds.len());
        let rep = slam::run(&cfg).with_context(|| format!("slam evaluation, seed {seed}"))?;
        eprintln!(
            "[slam eval] seed {seed}: ate_rmse {:.1}, tracked {:.3}",
            rep.trajectory.ate_rmse, rep.tracked_fraction
        );
        reports.push(serde_json::to_value(&rep)?);
    }
    let mut summary = serde_json::Map::new();
    if let Some(first) = reports.first().and_then(|r| r.as_object()) {
        for key in first.keys() {
            let vals: Vec<f64> = reports.iter().filter_map(|r| r.get(key).and_then(|v| v.as_f64())).collect();
            if vals.len() != reports.len() || key == "seed" || key == "steps" {
                continue;
            }
            let n = vals.len() as f64;
            let mean = vals.iter().sum::<f64>() / n;
            let std = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            summary.insert(key.clone(), serde_json::json!({ "mean": mean, "std": std }));
        }
    }
    let out = serde_json::json!({ "seeds": seeds, "summary": summary, "runs": reports });
    if json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        let get = |k: &str| {
            summary.get(k).map_or((f64::NAN, f64::NAN), |v| {
                (v["mean"].as_f64().unwrap_or(f64::NAN), v["std"].as_f64().unwrap_or(f64::NAN))
            })
        };
        let ((a, sa), (t, st)) = (get("ate_rmse"), get("tracked_fraction"));
        println!("{} seeds: ate_rmse {a:.1} ± {sa:.1}  tracked {t:.3} ± {st:.3}", seeds.len());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_seeds;
    use crate::config::parse_toml;
    use slamdoom_slam::TrackerConfig;

    #[test]
    fn a_tracker_config_with_one_field_parses_and_an_unknown_key_is_refused() {
        let cfg = parse_toml::<TrackerConfig>("radius = 20.0\n").expect("one field");
        assert_eq!(cfg, TrackerConfig { radius: 20.0, ..TrackerConfig::default() });
        let e = format!("{:#}", parse_toml::<TrackerConfig>("radiuss = 20.0\n").expect_err("unknown key"));
        assert!(e.contains("unknown field `radiuss`"), "{e}");
    }

    #[test]
    fn seeds_parse_as_ranges_and_lists_and_bad_input_says_so() {
        assert_eq!(parse_seeds("1-5").expect("range"), vec![1, 2, 3, 4, 5]);
        assert_eq!(parse_seeds("2, 7,9").expect("list"), vec![2, 7, 9]);
        for bad in ["5-1", "a-3", "1,,2", ""] {
            let e = parse_seeds(bad).expect_err(bad).to_string();
            assert!(e.contains("--seeds"), "{e}");
        }
    }
}
