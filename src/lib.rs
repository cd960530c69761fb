//! # motiongs
//!
//! Facade of the MotionGS-rs workspace for embedders: one dependency that re-exports every
//! crate under a short name. Conventions (frames, units, twist order) are in [`core`]'s docs.
//!
//! ```
//! use motiongs::core::{SyntheticConfig, Dataset};
//! let seq = SyntheticConfig { width: 16, height: 16, frames: 2, ..Default::default() }.generate().unwrap();
//! assert_eq!(seq.len(), 2);
//! ```

pub use motiongs_core as core;
pub use motiongs_features as features;
pub use motiongs_raster_cpu as raster_cpu;
pub use motiongs_raster_gpu as raster_gpu;
pub use motiongs_slam as slam;

/// The README's Rust examples, compiled as doctests so that they cannot go stale.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
