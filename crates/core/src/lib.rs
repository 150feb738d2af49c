//! Shared vocabulary of slamdoom: what one game step looks like
//! ([`Observation`]), where the player is ([`Pose`]), how the camera projects
//! ([`Intrinsics`]), which objects matter ([`ObjectClass`]), and the few image
//! operations every consumer needs ([`image`]), and the player's geometry
//! ([`doom`]).
//!
//! ```
//! use slamdoom_core::{ObjectClass, Pose};
//! assert_eq!(ObjectClass::classify("Medikit"), Some(ObjectClass::HealthPack));
//! let p = Pose::from_engine(0.0, 0.0, 0.0, 90.0);
//! assert!((p.heading().1 - 1.0).abs() < 1e-12);
//! ```
//!
//! Design decision: observations keep the engine's u8 buffers exactly as they
//! came; every consumer converts once, at its own end.
#![deny(missing_docs)]

pub mod camera;
pub mod depth;
pub mod doom;
pub mod image;
pub mod objects;
pub mod observation;
pub mod pose;
pub mod precision;
pub mod rng;
pub mod stack;

pub use camera::Intrinsics;
pub use depth::DepthModel;
pub use objects::ObjectClass;
pub use observation::{GameVars, Label, Line, Observation, Sector, Sectors, WorldObject};
pub use pose::Pose;
pub use precision::Precision;
