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
