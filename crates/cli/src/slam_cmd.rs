//! `slamdoom slam ...`: the RGB-D SLAM evaluation against ground truth.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use slamdoom_slam::eval::{self, EvalConfig};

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
        /// Print the report as JSON (otherwise a short summary).
        #[arg(long)]
        json: bool,
        /// Draw both trajectories over the level's walls into this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Do not hand the tracker the action's yaw prior (an ablation).
        #[arg(long)]
        no_hint: bool,
        /// Track with features only: no scan matching of the horizon rows
        /// against the wall map (an ablation).
        #[arg(long)]
        no_scan: bool,
    },
}

/// Runs a `slam` subcommand.
pub fn run(cmd: SlamCmd) -> Result<()> {
    match cmd {
        SlamCmd::Eval { scenario, steps, seed, json, png, no_hint, no_scan } => {
            let mut cfg =
                EvalConfig { scenario, steps, seed, png: png.clone(), use_hint: !no_hint, ..EvalConfig::default() };
            if no_scan {
                cfg.tracker.scan = None;
            }
            let rep = eval::run(&cfg).context("slam evaluation")?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rep)?);
            } else {
                println!(
                    "ate_rmse {:.1}  rpe_trans {:.2}  rpe_rot {:.2} deg  tracked {:.3}  track {:.2} ms (p95 {:.2})  extract {:.2} ms",
                    rep.trajectory.ate_rmse,
                    rep.trajectory.rpe_trans,
                    rep.trajectory.rpe_rot_deg,
                    rep.tracked_fraction,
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
