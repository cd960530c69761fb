//! # motiongs-features
//!
//! The tracking front end of MotionGS: a [`FeatureNet`] turns each frame into a dense feature
//! map at 1/8 resolution, a correlation pyramid against the last motion keyframe gives the
//! inter-frame motion, and the [`MotionFilter`] turns that into motion-keyframe decisions.
//!
//! Two networks: [`GradientFeatures`], weight-free (the default; motion from the pyramid's
//! coarse-to-fine search), and [`DroidNet`], DROID-SLAM's encoders and update operator loaded
//! from safetensors (motion from one update step, as DROID-SLAM's own motion filter; its
//! conventions are in [`droid`]).
//!
//! Also [`Lpips`], the LPIPS-AlexNet metric, on the same convolution engine. How the networks
//! relate to the paper's (its `D = 256` feature channels against DROID-SLAM's 128) is in
//! `docs/paper.md` of the repository.
//!
//! ## Conventions
//! - **Cells**: feature cell `(i, j)` covers pixels `[8 i, 8 i + 8) x [8 j, 8 j + 8)`; its centre
//!   is pixel `(8 i + 3.5, 8 j + 3.5)`. Images whose size is not a multiple of 8 are **cropped**
//!   at the right and bottom (the last `w % 8` columns and `h % 8` rows are ignored), never padded.
//! - **Feature maps** are row-major over cells with the `D` channels of a cell contiguous.
//! - **Correlation** (weight-free path) is `<f1, f2> / sqrt(D)` (`1/16` for `D = 256`); level
//!   `l` of the pyramid average-pools the *target* dimensions `2^l x 2^l`; level-0 cell coordinate
//!   `x` is `(x - (2^l - 1) / 2) / 2^l` at level `l` (pooled cells are centred on their children).
//! - **Motion** is measured in 1/8-resolution pixels (cells), as DROID-SLAM's motion filter.
//!
//! ## Example
//! ```
//! use motiongs_core::SyntheticConfig;
//! use motiongs_features::{GradientFeatures, MotionFilter, MotionFilterConfig};
//!
//! let seq = SyntheticConfig { width: 64, height: 48, frames: 3, ..Default::default() }.generate()?;
//! let mut filter = MotionFilter::new(GradientFeatures::default(), MotionFilterConfig::default());
//! let first = filter.process(&seq.frames[0].rgb)?;
//! assert!(first.is_keyframe); // the first frame always is
//! let next = filter.process(&seq.frames[1].rgb)?;
//! assert!(next.motion.unwrap() < 1.0); // 1/30 s later the view has barely moved
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod corr;
pub mod droid;
mod lpips;
mod motion;
pub mod place;
mod weightfree;

pub use corr::{CORR_LEVELS, CORR_RADIUS, CellFlow, CorrLookup, CorrPyramid, LevelCoords, LocalCorr, estimate_flow, mean_motion};
pub use droid::{DroidNet, DroidWeights};
pub use lpips::{LPIPS_MIN_SIDE, LPIPS_SCALE, LPIPS_SHIFT, Lpips};
pub use motion::{KeyframeReason, MotionDecision, MotionFilter, MotionFilterConfig};
pub use weightfree::GradientFeatures;

/// Errors of the feature crate.
#[derive(Debug, thiserror::Error)]
pub enum FeatureError {
    /// An image smaller than one 8x8 cell in some direction.
    #[error("image of {width}x{height} is smaller than one 8x8 feature cell")]
    ImageTooSmall {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// Two feature maps of different shapes.
    #[error("feature maps differ: {a:?} vs {b:?} (cells x cells x channels)")]
    ShapeMismatch {
        /// First shape.
        a: (usize, usize, usize),
        /// Second shape.
        b: (usize, usize, usize),
    },
    /// LPIPS on two images of different sizes, or on images too small for AlexNet.
    #[error("LPIPS needs two images of the same size, each side at least {min} pixels: got {}x{} and {}x{}", a.0, a.1, b.0, b.1)]
    LpipsImageSize {
        /// Width and height of the first image.
        a: (u32, u32),
        /// Width and height of the second.
        b: (u32, u32),
        /// The smallest side accepted.
        min: u32,
    },
    /// A weights file that cannot be used: unreadable, empty, not safetensors, or a tensor
    /// missing, mis-shaped, of an unsupported dtype or not finite.
    #[error("weights {source_name}: {message}")]
    Weights {
        /// The file (or `seeded(..)`).
        source_name: String,
        /// What is wrong.
        message: String,
    },
}

/// A dense feature map at 1/8 resolution, owned by the caller so keyframes can keep theirs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FeatureMap {
    /// Cells across.
    pub width: usize,
    /// Cells down.
    pub height: usize,
    /// Channels per cell.
    pub dim: usize,
    /// `width * height * dim` values, cell-major.
    pub data: Vec<f32>,
}

impl FeatureMap {
    /// Resizes (reusing the allocation) and zeroes.
    pub fn reset(&mut self, width: usize, height: usize, dim: usize) {
        self.width = width;
        self.height = height;
        self.dim = dim;
        self.data.clear();
        self.data.resize(width * height * dim, 0.0);
    }
    /// Channels of cell `(x, y)`.
    pub fn cell(&self, x: usize, y: usize) -> &[f32] {
        let i = (y * self.width + x) * self.dim;
        &self.data[i..i + self.dim]
    }
    /// `(width, height, dim)`.
    pub fn shape(&self) -> (usize, usize, usize) {
        (self.width, self.height, self.dim)
    }
}

/// Cells of an image: `floor(w / 8) x floor(h / 8)` (see the crate docs on cropping).
pub fn cells_of(width: u32, height: u32) -> Result<(usize, usize), FeatureError> {
    let (w, h) = ((width / 8) as usize, (height / 8) as usize);
    if w == 0 || h == 0 {
        return Err(FeatureError::ImageTooSmall { width, height });
    }
    Ok((w, h))
}

/// Context features of a keyframe, for networks with a context encoder (empty otherwise).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContextMap {
    /// Initial hidden state of the update operator (DROID: `tanh` of the first 128 channels).
    pub hidden: FeatureMap,
    /// Context input of the update operator (DROID: `relu` of the last 128 channels).
    pub input: FeatureMap,
}

/// A network that turns an image into a feature map at 1/8 resolution.
///
/// The two provided methods are for networks with a context encoder and an update operator
/// (DROID-style): by default there is no context, and the motion comes from the correlation
/// pyramid's coarse-to-fine search ([`estimate_flow`], [`mean_motion`]).
pub trait FeatureNet: Send {
    /// A short name for reports.
    fn name(&self) -> &str;
    /// Channels `D` of the matching features.
    fn dim(&self) -> usize;
    /// Computes the matching features of `image` into `out` (resized as needed).
    fn extract(&mut self, image: &motiongs_core::RgbImage, out: &mut FeatureMap) -> Result<(), FeatureError>;
    /// Computes the context features of a new keyframe `image` into `out`.
    fn context(&mut self, image: &motiongs_core::RgbImage, out: &mut ContextMap) -> Result<(), FeatureError> {
        let _ = image;
        *out = ContextMap::default();
        Ok(())
    }
    /// The mean motion (cells) of `current` against `keyframe` with its `context`, when the
    /// network estimates it itself; `None` leaves it to the correlation pyramid.
    fn motion(&mut self, keyframe: &FeatureMap, context: &ContextMap, current: &FeatureMap) -> Result<Option<f32>, FeatureError> {
        let _ = (keyframe, context, current);
        Ok(None)
    }
}

impl FeatureNet for Box<dyn FeatureNet> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn extract(&mut self, image: &motiongs_core::RgbImage, out: &mut FeatureMap) -> Result<(), FeatureError> {
        (**self).extract(image, out)
    }
    fn context(&mut self, image: &motiongs_core::RgbImage, out: &mut ContextMap) -> Result<(), FeatureError> {
        (**self).context(image, out)
    }
    fn motion(&mut self, keyframe: &FeatureMap, context: &ContextMap, current: &FeatureMap) -> Result<Option<f32>, FeatureError> {
        (**self).motion(keyframe, context, current)
    }
}
