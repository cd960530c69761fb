//! # motiongs-core
//!
//! The backend-free foundation of MotionGS-rs: Lie groups, cameras, images, the Gaussian cloud,
//! the backend traits ([`Rasterizer`], [`Optimizer`]), datasets, I/O and metrics.
//!
//! ## Conventions (hold in every crate)
//! - **Units**: metres and seconds; depth images in metres (`0` = invalid).
//! - **Camera frame**: OpenCV, `x` right, `y` down, `z` forward. Pixel `(u, v)` is the point
//!   `(u, v)` of the intrinsics (integer pixel centres): `u = fx x / z + cx`.
//! - **Poses**: names say what they map: `camera_from_world` (`T_cw`, the optimised variable),
//!   `world_from_camera` (what TUM and Replica files store).
//! - **Twist order**: `tau = (rho, theta)`, translation first; updates are left perturbations
//!   `T_cw <- Exp(tau) * T_cw`, so `d p_c / d tau = [ I | -[p_c]x ]`.
//! - **Gaussians** store pre-activation parameters (`log_scales`, `opacity_logits`,
//!   quaternions `w x y z`, SH with `colour = C0 * sh_0 + 0.5`); see [`gaussians`].
//! - **Precision**: f64 for poses and small linear systems, f32 for images and Gaussians.
//! - **Images**: one type, [`Image<T, C>`] (row-major, `C` interleaved channels): the aliases
//!   [`RgbImage`] and [`GrayImage`], and [`DepthImage`], its depth newtype; see [`image`].
//!
//! ## Example
//! ```
//! use motiongs_core::{Se3, SyntheticConfig, Dataset, metrics};
//!
//! // A tiny synthetic sequence with exact ground truth, served in memory.
//! let seq = SyntheticConfig { width: 32, height: 24, frames: 4, ..Default::default() }.generate()?;
//! let gt = seq.ground_truth()?;
//! // Perturb every pose by a small left twist and evaluate the ATE after SE(3) alignment.
//! let mut est = gt.clone();
//! for p in &mut est.poses {
//!     *p = Se3::exp([0.001, 0.0, 0.0, 0.0, 0.0, 0.0]) * *p;
//! }
//! let ate = metrics::ate(&gt, &est, metrics::Alignment::Se3, metrics::DEFAULT_MAX_TIME_DIFF)?;
//! assert!(ate.rmse < 1e-9); // a pure translation offset is removed by the alignment
//! # Ok::<(), motiongs_core::CoreError>(())
//! ```

pub mod camera;
pub mod dataset;
pub mod error;
pub mod folder;
pub mod gaussians;
pub mod image;
pub mod io;
pub mod lie;
pub mod metrics;
pub mod optim;
pub mod ply;
pub mod raster;
pub mod rng;
pub mod synthetic;
pub mod trajectory;

pub use camera::{Camera, Distortion, Intrinsics};
pub use dataset::{Calibration, Dataset, DatasetOptions, Downscaled, Frame, InMemoryDataset, ReplicaDataset, SkippedInput, TumDataset, nearest_stamp};
pub use error::CoreError;
pub use folder::{DatasetFrames, FolderDataset, FolderFollower, FolderOptions, FollowOptions, FrameSource, Listing};
pub use gaussians::{
    DEFAULT_MASK_LOGIT, Gaussian, GaussianCloud, GaussianGrads, GaussianParamsMut, MaskMode, SH_C0, logit,
    retain_flagged, sh_coeffs_for_degree, sigmoid,
};
pub use image::{DepthImage, GrayImage, Image, RgbImage};
pub use lie::{Se3, Sim3, So3, hat};
pub use optim::{GaussianAdam, LearningRates, Optimizer};
pub use rng::SplitMix64;
pub use raster::{Capabilities, Cutoff, OutputGrads, PoseJacobians, Rasterizer, RenderOptions, RenderOutput, View};
pub use synthetic::{CameraPath, DEFAULT_PHOTO_TEXEL_M, LOOP_LAP_SECONDS, MAX_SUPERSAMPLE, SurfacePhotos, SyntheticConfig, Texture, benchmark_scene, write_tum_layout};
pub use trajectory::{Trajectory, interpolate_pose};

/// Result alias of this crate.
pub type Result<T, E = CoreError> = std::result::Result<T, E>;
