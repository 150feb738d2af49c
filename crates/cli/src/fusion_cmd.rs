//! `slamdoom fusion ...`: the depth-fusion evaluations.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use slamdoom_eval::fusion::{EvalConfig, MaskMode, PoseSource};

/// Where the poses come from.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PoseArg {
    /// The engine's ground-truth pose (the fusion alone; `perception eval`
    /// scores it at the tracked pose).
    Gt,
}

/// Which pixels to mask before fusing.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum MaskArg {
    /// Objects from the labels buffer (the oracle mask).
    OracleMask,
    /// Nothing masked.
    None,
}

/// What to run.
#[derive(Subcommand, Debug)]
pub enum FusionCmd {
    /// Drive the explore policy, fuse depth into the voxel map at the given
    /// poses, and score its top-down walls against the oracle's (IoU,
    /// precision, recall, chamfer) with timings; one JSON object.
    Eval {
        /// Scenario name (any .cfg the vizdoom wheel ships) or path to a .cfg.
        #[arg(long, default_value = "deathmatch")]
        scenario: String,
        /// Pose source.
        #[arg(long, value_enum, default_value = "gt")]
        pose: PoseArg,
        /// Masking of objects.
        #[arg(long, value_enum, default_value = "oracle-mask")]
        mask: MaskArg,
        /// Frames to fuse (across episodes; the map persists).
        #[arg(long, default_value_t = 1000)]
        steps: usize,
        /// Seed of the first episode and of the policy.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Voxel side, map units.
        #[arg(long, default_value_t = 4.0)]
        voxel: f64,
        /// Print the report as JSON (otherwise `key: value` lines).
        #[arg(long)]
        json: bool,
        /// Write a PNG of reconstructed (red) vs oracle (grey) walls, both yellow.
        #[arg(long)]
        png: Option<PathBuf>,
    },
}

pub fn run(cmd: FusionCmd) -> Result<()> {
    match cmd {
        FusionCmd::Eval { scenario, pose, mask, steps, seed, voxel, json, png } => {
            let mut cfg = EvalConfig {
                scenario,
                steps,
                seed,
                pose: match pose {
                    PoseArg::Gt => PoseSource::GroundTruth,
                },
                mask: match mask {
                    MaskArg::OracleMask => MaskMode::OracleLabels,
                    MaskArg::None => MaskMode::None,
                },
                ..EvalConfig::default()
            };
            cfg.fusion.voxel.voxel_size = voxel;
            let pb = ProgressBar::new(steps as u64);
            pb.set_style(
                ProgressStyle::with_template("fusion eval {bar:30} {pos}/{len} frames {elapsed}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            let report = slamdoom_eval::fusion::run(&cfg, png.as_deref(), &mut |n| pb.set_position(n as u64))
                .context("fusion evaluation")?;
            pb.finish_and_clear();
            if let Some(p) = &png {
                eprintln!("wrote {}", p.display());
            }
            crate::report::print(&serde_json::to_value(&report)?, json)
        }
    }
}
