//! `slamdoom detect ...`: dataset generation, training, evaluation and
//! tuning of the object detector (crate `slamdoom-detect`), a module per
//! subcommand; the parsers and helpers they share are here.

mod dataset;
mod eval;
mod train;
mod tune;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use slamdoom_core::Precision;
use slamdoom_detect::Detector;

/// The detector's subcommands.
#[derive(Subcommand, Debug)]
pub enum DetectCmd {
    /// Play episodes and write frames with boxes and masks from the labels buffer.
    Dataset(dataset::DatasetArgs),
    /// Train the detector on a dataset's training episodes.
    Train(train::TrainArgs),
    /// AP@0.5 per class, map50 and inference time on held-out frames.
    Eval(eval::EvalArgs),
    /// Choose each class's Soft-NMS sigma and second-stage power on frames
    /// apart from the held-out ones, and write them into the checkpoint
    /// (`detect eval` then decodes with them).
    Tune(tune::TuneArgs),
}

/// Runs a detect subcommand; `stop` is raised by Ctrl-C.
pub fn run(cmd: DetectCmd, stop: &AtomicBool) -> Result<()> {
    match cmd {
        DetectCmd::Dataset(a) => dataset::run(a),
        DetectCmd::Train(a) => train::run(a, stop),
        DetectCmd::Eval(a) => eval::run(a),
        DetectCmd::Tune(a) => tune::run(a),
    }
}

/// Parses a size WxH.
pub fn parse_size(s: &str) -> std::result::Result<[usize; 2], String> {
    slamdoom_core::image::parse_wxh(s).map(|(w, h)| [w, h])
}

/// A size WxH, or `none`.
#[derive(Clone, Copy, Debug)]
pub struct MaybeSize(pub Option<[usize; 2]>);

/// Parses a size WxH or `none`.
pub fn parse_opt_size(s: &str) -> std::result::Result<MaybeSize, String> {
    if s == "none" { Ok(MaybeSize(None)) } else { parse_size(s).map(|v| MaybeSize(Some(v))) }
}

/// Parses f32, bf16 or auto.
pub fn parse_precision(s: &str) -> std::result::Result<Precision, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("'{s}': expected f32, bf16 or auto"))
}

/// A progress bar of `len` steps named `what`.
fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let tpl = format!("{what} {{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {{per_sec}} {{msg}}");
    pb.set_style(ProgressStyle::with_template(&tpl).unwrap_or_else(|_| ProgressStyle::default_bar()));
    pb
}

/// Loads the detector in `model` and, for an ensemble test, the further
/// ones in `partners` (see `Detector::add_partner`).
fn load_ensemble(model: &Path, partners: &[PathBuf]) -> Result<Detector> {
    let load = |dir: &Path| {
        Detector::load(dir, tch::Device::Cpu).with_context(|| format!("loading the detector from {}", dir.display()))
    };
    let mut det = load(model)?;
    for dir in partners {
        det.add_partner(load(dir)?).with_context(|| format!("adding {} to the ensemble", dir.display()))?;
    }
    Ok(det)
}
