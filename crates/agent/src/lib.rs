//! Deep-Q agents on tch: the paper's Q-network ([`qnet`]), DeepMind's
//! RMSProp with checkpointable state ([`optim`]), replay that stores each u8
//! frame once ([`replay`], with n-step returns and prioritisation over a
//! [`sumtree`]), the learner ([`learner`]) and schedules ([`schedule`]).
//!
//! ```no_run
//! use slamdoom_agent::learner::{Learner, LearnerConfig};
//! let l = Learner::new(LearnerConfig::default(), 8, 13, tch::Device::Cpu)?;
//! let (actions, q) = l.greedy(&vec![0u8; 8 * 84 * 84], 1);
//! # Ok::<(), slamdoom_agent::Error>(())
//! ```
//!
//! Design decision: the maths is here as small pure parts; the training loop,
//! which owns environments, logging and checkpoints, lives in the CLI and
//! reads top to bottom (CleanRL style).
#![deny(missing_docs)]

mod error;
pub mod learner;
pub mod optim;
pub mod qnet;
pub mod replay;
pub mod schedule;
pub mod sumtree;

pub use error::{Error, Result};
