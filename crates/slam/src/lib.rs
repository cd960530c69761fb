//! # motiongs-slam
//!
//! The MotionGS system over the backend traits of `motiongs-core`: tracking (motion filter,
//! motion-model initialisation, direct photometric pose optimisation with analytic SE(3)
//! gradients), the keyframe policies (the paper's dual strategy: motion filter + information
//! filter; and `every-k`), mapping (growth from depth, joint optimisation of window poses and
//! Gaussians, isotropic regulariser, compact mask, densify/prune, colour refinement) and the
//! final refinement. Tracking and mapping run on two threads or interleaved on one, with the
//! same output either way (tracking takes each map at a point the frames fix). This crate
//! never names a rasterizer: the caller hands one in.
//!
//! ## The parts and the data flow
//! ```text
//!  frames (any FrameSource: a Dataset, a followed folder, a ROS bag, the caller's camera)
//!    |
//!    v
//!  session/        Session::push: order and size checks, the keyframe policy's motion stage
//!    |               (policy: motion filter, every-k; a user's policy by name in PolicyRegistry)
//!    |-- monocular -> frontend/   (held frames until bootstrap/ finds a two-view pose;
//!    |                             frame_tracks/ checks young maps; lk/ corner tracking)
//!    v
//!  tracking/       pose solve against the rendered map: the warm start (align: image warp),
//!    |               then the rasterizer's photometric problem (photometric, pyramid),
//!    |               on solve/ (normal equations, Levenberg-Marquardt with a motion prior, Adam);
//!    |               session/verdict judges it, session/track retries or relocalises
//!    v
//!  policy          window stage: information keyframe or not (the window has one owner,
//!    |               the session)
//!    v
//!  mapping/        behind session/mapping_handle (inline or on its thread, same bytes):
//!    |               growth (sensor depth, or frontend/stereo's epipolar search after
//!    |               frontend/photo_ba's window BA), joint optimisation, densify/prune,
//!    |               compaction, the final refinement; loop_closure/ after each
//!    |               keyframe when `[loop]` is on (place index, verification, pose graph,
//!    |               the map moved with its keyframes)
//!    v
//!  map + trajectories + metrics   session/finish, session/report; eval: the protocol
//! ```
//! `config/` (types, presets, range checks; `keyframes`: the policy enum) is parsed and
//! checked once into a [`ValidConfig`], which [`Session::new`] and [`run`] take and every part
//! reads; `losses` holds the
//! photometric and depth terms tracking and mapping share; `frame_issue` the typed reports of
//! degraded frames; `system` the whole-dataset loop over [`Session::push`].
//!
//! Where the defaults differ from the paper (tracking pixels and solver, the depth terms, the
//! form of the scale regulariser), and the config field that gives the
//! paper's choice, is listed choice by choice in `docs/paper.md` of the repository; the
//! evaluation protocol is in [`EvalProtocol`].
//!
//! ## Monocular input
//! What each system does without a depth sensor:
//! - **MonoGS** starts every new Gaussian at the median rendered depth (or a constant) with
//!   noise and relies on many mapping iterations over the keyframe window to move them; its
//!   first keyframe has no geometry at all.
//! - **The MotionGS paper** says nothing of monocular geometry beyond MonoGS's scheme (it
//!   reports TUM monocular ATE, 3.3 cm, without a depth source of its own).
//! - **Here** the geometry comes from multi-view correspondences, so tracking never renders a
//!   flat map: [`Session`] holds the first frames while a bootstrap (`frontend/bootstrap.rs`: Shi-Tomasi
//!   corners, pyramidal Lucas-Kanade against the first frame, essential matrix by RANSAC,
//!   Levenberg-Marquardt refinement) finds the two-view pose; its scale is fixed once by the
//!   median triangulated depth (`mapping.mono_init_parallax_deg`, `mono_initial_depth`,
//!   `mono_init_max_frames`, after which it falls back to MonoGS's constant depth with a
//!   frame issue). Every information keyframe then gets depths from [`stereo`]'s epipolar
//!   search against the bootstrap's second view or up to `mapping.mono_stereo_sources`
//!   earlier keyframes: accepted depths place new Gaussians and size them by their
//!   inverse-depth uncertainty, rejected pixels (no texture, occlusion, repeated texture)
//!   take the rendered or the median found depth, and the accepted depths on a regular grid
//!   are the keyframe's depth term in mapping (the RGB-D term, on estimated depth). Because
//!   the search uses tracked poses, new geometry inherits the map's scale. The held frames are
//!   tracked from the two-view motion spread over their timestamps. Monocular keyframes never
//!   carry a sensor's depth, even where the data has one.
//! - **A window bundle adjustment** ([`photo_ba`], DSO's windowed photometric optimisation
//!   without its brightness terms and marginalisation; neither MonoGS nor the paper has one):
//!   before a new information keyframe's depth search, the window's poses (all but the oldest
//!   member and the first keyframe) and the inverse depths of points where earlier keyframes'
//!   search found a depth are adjusted together on the keyframes' own images, by
//!   Levenberg-Marquardt on the Schur complement (`mapping.mono_ba_iterations`,
//!   `mono_ba_points`). Tracking against the fitted Gaussians and the depth search fed with
//!   tracked poses share a near-null mode (an inverse-depth offset of the map, a rotation of
//!   every pose by the offset times its translation) that neither leaves; re-fitting the
//!   depths with the poses on raw images does (the room's camera over-rotated by 10% before,
//!   0.3% after; BENCHMARKS.md, "Monocular: a window bundle adjustment"). The frames tracked
//!   between information keyframes follow their keyframe's corrected pose
//!   (`mapping.frame_poses`).
//! - **Initial phase and re-initialisation** (as ORB-SLAM resets a map lost with few
//!   keyframes): while the map holds at most `mapping.mono_init_keyframes` information
//!   keyframes, every tracked pose is checked against the image motion (corners of the
//!   previous tracked frame, with the map's rendered depth, followed by Lucas-Kanade into the
//!   new frame and compared with where the tracked pose puts them). A failed solve or a
//!   contradicted pose discards the map and the poses tracked in it, and the bootstrap starts
//!   again at that frame; a bootstrap whose corner tracks are lost (a cut, fast motion)
//!   starts again at the newest frame. Both are reported in `degraded_frames`; frames without
//!   a pose in the final map hold the nearest tracked pose in the trajectory, as frames before
//!   an RGB-D map's first depth do. (MonoGS's front end also waits for its back end until
//!   the window is full; tracking that waited for mapping through the first 8 keyframes
//!   measured worse on the synthetic room, 3.39 against 2.98 cm, so tracking here runs ahead
//!   as after the phase.)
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
//! let cfg = cfg.validated()?; // every field checked once, here
//! let policy = PolicyRegistry::default().build(&cfg.keyframes)?;
//! let out = run(&seq, CpuRasterizer::new, policy, &cfg, &mut |_| {})?;
//! assert_eq!(out.trajectory.len(), 6);
//! assert!(out.metrics.gaussians > 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod config;
mod eval;
mod frame_issue;
mod frontend;
pub mod loop_closure;
pub mod losses;
pub mod mapping;
pub mod policy;
mod session;
mod solve;
mod system;
pub mod tracking;

pub use frontend::{photo_ba, stereo};
pub use eval::{EVAL_INTERVAL, EvalConfig, EvalDescription, EvalProtocol};
pub use frame_issue::{DepthlessHandling, FrameIssue, FrameProblem, MIN_VALID_DEPTH_FRACTION};
pub use config::{DUAL_POLICY, DualConfig, EVERY_K_POLICY, EveryKConfig, FramePoses, InputConfig, KeyframeConfig, KeyframePolicyConfig, LoopConfig, LoopStage, MappingConfig, Mode, MotionModel, Preset, SlamConfig, Solver, StillStart, Threads, TrackingConfig, ValidConfig, WarmStart};
pub use policy::{DualKeyframes, EveryK, KeyframeInfo, KeyframePolicy, MotionVerdict, PolicyRegistry, WindowDecision};
pub use session::{
    Completion, EvalFrame, FrameReport, FrameSeconds, Finished, KeyframeDecision, LostSpan, PerFrameFigures, Session, SlamMetrics, SlamOutput, StageTimes,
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
    /// Tracking produced a non-finite state (recovered from inside the system: the session
    /// judges such a solve untrusted).
    #[error("tracking diverged: {0}")]
    TrackingDiverged(tracking::Divergence),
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

impl SlamError {
    /// A rasterizer backend's error.
    pub(crate) fn raster<E: std::error::Error + Send + Sync + 'static>(e: E) -> Self {
        Self::Raster(Box::new(e))
    }
}
