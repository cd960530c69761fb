//! Small dense solvers shared by tracking, the warm start and mapping: the pose problem's
//! normal equations and their robust pixel sums, Levenberg-Marquardt with a motion prior, and
//! Adam over a fixed-size `f64` vector. Nothing here renders: a [`PoseProblem`] supplies its
//! linearisations (the rasterizer's in `tracking`, the image warp's in the warm start).

mod adam;
mod lm;
mod normal_equations;

pub(crate) use adam::Adam;
pub(crate) use lm::{PosePrior, PoseProblem, levenberg_marquardt_with};
pub(crate) use normal_equations::{NormalEquations, PixelSums, UNKNOWNS, huber};

/// How a pose solve diverged ([`crate::SlamError::TrackingDiverged`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Divergence {
    /// A Gauss-Newton step gave a non-finite pose.
    GaussNewtonStep,
    /// An Adam update of the twist was non-finite.
    AdamUpdate,
    /// The loss or the pose at the result is not finite.
    Result {
        /// The loss at the result.
        loss: f64,
    },
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::GaussNewtonStep => write!(f, "non-finite Gauss-Newton step"),
            Self::AdamUpdate => write!(f, "non-finite pose update"),
            Self::Result { loss } => write!(f, "loss {loss}"),
        }
    }
}
