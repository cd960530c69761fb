//! # motiongs-features
//!
//! The tracking front end of MotionGS: a [`FeatureNet`] turns each frame into a dense feature
//! map at 1/8 resolution, a correlation pyramid against the last motion keyframe gives the
//! inter-frame motion, and the [`MotionFilter`] turns that into motion-keyframe decisions.
//!
//! ## Conventions
//! - **Cells**: feature cell `(i, j)` covers pixels `[8 i, 8 i + 8) x [8 j, 8 j + 8)`; its centre
//!   is pixel `(8 i + 3.5, 8 j + 3.5)`. Images whose size is not a multiple of 8 are **cropped**
//!   at the right and bottom (the last `w % 8` columns and `h % 8` rows are ignored), never padded.
//! - **Feature maps** are row-major over cells with the `D` channels of a cell contiguous.
//! - **Correlation** is `<f1, f2> / sqrt(D)` (DROID-SLAM's scaling: `1/16` for `D = 256`); level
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
mod motion;
mod weightfree;

pub use corr::{CORR_LEVELS, CORR_RADIUS, CellFlow, CorrLookup, CorrPyramid, LocalCorr, estimate_flow, mean_motion};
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

/// A network that turns an image into a feature map at 1/8 resolution.
pub trait FeatureNet: Send {
    /// A short name for reports.
    fn name(&self) -> &str;
    /// Channels `D` of the matching features.
    fn dim(&self) -> usize;
    /// Computes the matching features of `image` into `out` (resized as needed).
    fn extract(&mut self, image: &motiongs_core::RgbImage, out: &mut FeatureMap) -> Result<(), FeatureError>;
}
