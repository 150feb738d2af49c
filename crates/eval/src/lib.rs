//! Evaluation harnesses that drive the engine: each starts ViZDoom, walks
//! the explore policy through a level and scores an algorithm crate's
//! output against the engine's ground truth.
//!
//! - [`slam`]: tracks every frame with `slamdoom_slam`'s [`Tracker`](slamdoom_slam::Tracker)
//!   and scores the trajectory (ATE, RPE, failure events, timings;
//!   `slamdoom slam eval`).
//! - [`fusion`]: fuses every frame at the ground-truth pose with
//!   `slamdoom_fusion` and scores the projected walls against the level's
//!   (IoU, precision, recall, chamfer; `slamdoom fusion eval`).
//! - [`detect_dataset`]: plays episodes and writes the detector's dataset,
//!   labelled by the engine's labels buffer (`slamdoom detect dataset`).
//!
//! ```no_run
//! use slamdoom_eval::{fusion, slam};
//! // 500 steps of seed 1 (starts a game).
//! let rep = slam::run(&slam::EvalConfig { steps: 500, seed: 1, ..Default::default() })?;
//! println!("ATE {:.1}, tracked {:.3}", rep.trajectory.ate_rmse, rep.tracked_fraction);
//! let cfg = fusion::EvalConfig { steps: 300, ..Default::default() };
//! let rep = fusion::run(&cfg, None, &mut |_| {})?;
//! println!("wall IoU {:.3}", rep.scores.wall_iou);
//! # Ok::<(), slamdoom_eval::Error>(())
//! ```
//!
//! Design decision: the algorithm crates do not know the engine. `slam`,
//! `fusion` and `detect` take frames (`slamdoom_core::Observation` and their own
//! frame types) and keep their engine-free scoring
//! ([`slamdoom_slam::metrics`]: ATE/RPE and percentiles;
//! [`slamdoom_fusion::score`]: wall scores, also used by
//! `slamdoom_perception`); only this crate depends on `slamdoom_doom`, so
//! the algorithms build and test without a Python engine, and the
//! engine-driving tests and diagnostics (`tests/`, `examples/`) live here.
//!
//! The detector's dataset writer (`slamdoom_detect::dataset::Writer`) and
//! its training and evaluation stay in `detect`: they read frames and files.
//!
//! Second design decision: the harnesses are the CLI's, not copies. The
//! `slamdoom slam eval` and `slamdoom fusion eval` commands call
//! [`slam::run_with`] and [`fusion::run`] (the tracker's settings from a
//! TOML file, `--config`, a per-frame trace with `slam eval --trace`), and
//! the `fusion_eval` example runs the latter without the CLI.
#![deny(missing_docs)]

pub mod detect_dataset;
mod error;
pub mod explore;
pub mod fusion;
pub mod slam;

pub use error::{Error, Result};
