//! ViZDoom driven from Rust.
//!
//! Each game runs in its own Python child process (`worker/worker.py`,
//! embedded in this crate) that owns one `vizdoom.DoomGame` and speaks a
//! compact binary protocol over its stdin/stdout ([`protocol`]). Rust asks
//! for exactly the buffers it needs ([`Buffers`]), gets u8 frames and
//! ground truth back, and computes the paper's reward itself.
//!
//! ```no_run
//! use slamdoom_doom::{Env, EnvConfig};
//! let mut env = Env::new(EnvConfig::default())?; // deathmatch, 320x240, skip 4
//! let obs = env.reset(1)?;
//! let step = env.step(0)?; // "forward"
//! println!("{} {}", obs.vars.health, step.reward);
//! # Ok::<(), slamdoom_doom::Error>(())
//! ```
//!
//! Design decision: a process per game rather than an embedded interpreter.
//! Embedding (pyo3) crashed off the main thread, and a process isolates
//! engine crashes: a dead worker is a typed [`Error::Crashed`], and
//! [`EnvPool`] restarts it. Workers run in their own process group, which is
//! killed as a whole, so no engine outlives its owner.
#![deny(missing_docs)]

pub mod actions;
pub mod env;
mod error;
pub mod policy;
pub mod pool;
mod protocol;
pub mod python;
pub mod scenario;
mod worker;

pub use actions::{Action, ActionSet, ActionSetKind};
pub use env::{Buffers, Env, EnvConfig, EpisodeStats, GameInfo, RewardKind, Step};
pub use error::{Error, Result};
pub use pool::{EnvPool, PoolStep};
pub use python::PythonEnv;

#[doc(hidden)]
/// The embedded worker source, for the Python reference benchmark.
pub const WORKER_SOURCE: &str = include_str!("../worker/worker.py");
