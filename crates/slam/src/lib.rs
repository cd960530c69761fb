//! # motiongs-slam
//!
//! The MotionGS system over the backend traits of `motiongs-core`: tracking (motion filter,
//! motion-model initialisation, direct photometric pose optimisation with analytic SE(3)
//! gradients), the keyframe policies (the paper's dual strategy: motion filter + information
//! filter; and `every-k`), mapping (growth from depth, joint optimisation of window poses and
//! Gaussians, isotropic regulariser, compact mask, densify/prune, colour refinement) and the
//! final refinement. Tracking and mapping run on two threads, or interleaved on one for
//! deterministic runs. This crate never names a rasterizer: the caller hands one in.
//!
//! Where the defaults differ from the paper (tracking pixels and solver, the depth terms, the
//! form of the scale regulariser), and the config field that gives the
//! paper's choice, is listed choice by choice in `docs/paper.md` of the repository; the
//! evaluation protocol is in [`EvalProtocol`].
//!
//! ## Entry points
//! - [`Session`]: frames pushed one at a time (live cameras, embedding); see its module docs.
//! - [`run`] / [`try_run`]: a whole [`motiongs_core::Dataset`], evaluated against its ground
//!   truth; [`run_source`]: any [`motiongs_core::FrameSource`]. All three are a loop over
//!   [`Session::push`], watched by a [`RunObserver`].
//!
//! ## Conventions
//! Those of `motiongs-core`: OpenCV camera frame, `T_cw` optimised with left perturbations
//! `T_cw <- Exp(tau) T_cw`, `tau = (rho, theta)`; trajectories out are `world_from_camera` in
//! TUM format; the first frame defines the map frame (its pose is the identity).
//!
//! ## Example
//! ```
//! use motiongs_core::{Dataset, SyntheticConfig};
//! use motiongs_raster_cpu::CpuRasterizer;
//! use motiongs_slam::{PolicyRegistry, SlamConfig, Threads, run};
//!
//! let seq = SyntheticConfig { width: 64, height: 48, frames: 6, ..Default::default() }.generate()?;
//! let mut cfg = SlamConfig::synthetic();
//! cfg.threads = Threads::Single;
//! cfg.mapping.iterations = 5;
//! cfg.mapping.final_iterations = 5;
//! cfg.tracking.iterations = 10;
//! let policy = PolicyRegistry::default().build(&cfg.keyframes)?;
//! let out = run(&seq, CpuRasterizer::new, policy, &cfg, &mut |_| {})?;
//! assert_eq!(out.trajectory.len(), 6);
//! assert!(out.metrics.gaussians > 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod align;
mod config;
mod eval;
pub mod losses;
pub mod mapping;
pub mod policy;
mod mono;
mod session;
pub mod stereo;
mod system;
pub mod tracking;

pub use eval::{EVAL_INTERVAL, EvalConfig, EvalDescription, EvalProtocol};
pub use config::{KeyframeConfig, MappingConfig, Mode, MotionModel, Preset, SlamConfig, Solver, Threads, TrackingConfig, WarmStart};
pub use policy::{DualKeyframes, EveryK, KeyframeInfo, KeyframePolicy, MotionVerdict, PolicyRegistry, WindowDecision};
pub use session::{
    FrameIssue, FrameReport, FrameSeconds, Finished, KeyframeDecision, MIN_VALID_DEPTH_FRACTION, PerFrameFigures, Session, SlamMetrics, SlamOutput, StageTimes,
};
pub use system::{Progress, RunObserver, run, run_source, try_run};

/// Errors of the SLAM crate.
#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    /// A configuration that cannot be used (unknown policy, bad TOML).
    #[error("configuration: {0}")]
    Config(String),
    /// Input the system cannot run on (no frame, RGB-D mode without depth).
    #[error("input: {0}")]
    Input(String),
    /// Tracking produced a non-finite state (recovered from inside the system).
    #[error("tracking diverged: {0}")]
    TrackingDiverged(String),
    /// The mapping thread failed or stopped.
    #[error("mapping: {0}")]
    Mapping(String),
    /// The rasterizer backend failed.
    #[error("rasterizer: {0}")]
    Raster(Box<dyn std::error::Error + Send + Sync>),
    /// A dataset, image or metric error.
    #[error(transparent)]
    Core(#[from] motiongs_core::CoreError),
    /// A feature-network error.
    #[error(transparent)]
    Features(#[from] motiongs_features::FeatureError),
}
