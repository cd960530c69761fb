//! The rasterizer contract every backend implements.
//!
//! A backend renders a [`GaussianCloud`] seen through a [`View`] (the pose `camera_from_world`,
//! intrinsics, background and [`RenderOptions`]) into a [`RenderOutput`], and then, for the
//! same view and cloud revision, turns the gradients of a loss with respect to the outputs into
//! gradients for every Gaussian parameter and for the pose twist.
//!
//! - **Pose gradient**: for the left perturbation `T_cw <- Exp(tau) * T_cw`,
//!   `tau = (rho, theta)` translation first, `backward` returns `dL/dtau` at `tau = 0`.
//! - **Residency**: backends may keep the cloud on a device; they compare
//!   [`GaussianCloud::revision`] with what they hold and upload only when it changed.
//! - **State**: `backward` uses what the last `forward` saved; calling it for another view or
//!   revision is an error the backend reports.
//! - **Pose Jacobians** (optional, see [`Capabilities`]): a forward variant that also writes, for
//!   every pixel, the derivatives of colour, expected depth and accumulated opacity with respect
//!   to the same left twist `tau` ([`PoseJacobians`]), for second-order pose solvers. A backend
//!   without it returns `None` from [`Rasterizer::forward_with_pose_jacobians`] and callers use
//!   the first-order path ([`Rasterizer::backward`]).
//! - **Smooth cutoff**: [`Cutoff::Smooth`] removes every discontinuity of the forward pass
//!   (alpha clamp, the 1/255 skip, early termination, tile culling, the straight-through mask
//!   becomes the plain sigmoid) so that finite differences can check gradients. Production
//!   uses [`Cutoff::Hard`].

use crate::{GaussianCloud, GaussianGrads, Intrinsics, Se3};

/// The numbers of the 3DGS rasterization rules, defined once for every backend (the CPU
/// kernels use them directly, the wgpu backend writes them into its generated WGSL prelude).
pub mod rules {
    use crate::Intrinsics;

    /// Side of a square screen tile, pixels.
    pub const TILE: u32 = 16;
    /// Alpha clamp of the hard cutoff.
    pub const ALPHA_MAX: f32 = 0.99;
    /// Alpha below which a Gaussian is skipped (hard cutoff); also the level of the
    /// opacity-aware pixel box (`alpha >= ALPHA_MIN` inside it).
    pub const ALPHA_MIN: f32 = 1.0 / 255.0;
    /// Transmittance below which a pixel stops compositing (hard cutoff).
    pub const T_MIN: f32 = 1e-4;
    /// Alpha clamp of the smooth cutoff: no clamp. `f32::MAX` rather than infinity so that
    /// every backend can state it (WGSL has no infinite literal); `min(alpha, f32::MAX)` is
    /// `alpha` for every finite alpha.
    pub const SMOOTH_ALPHA_MAX: f32 = f32::MAX;
    /// Variance added to the screen covariance (the 3DGS low-pass filter), pixels^2.
    pub const LOW_PASS: f32 = 0.3;
    /// The projection's Jacobian clamps `x/z` and `y/z` to the field of view widened by this
    /// fraction of the image on each side (3DGS's guard band against the perspective blow-up
    /// of the linearisation far outside the image).
    pub const GUARD_BAND: f64 = 0.15;
    /// Radius of a splat in standard deviations of its major axis (the `radii` output).
    pub const RADIUS_SIGMAS: f32 = 3.0;

    /// The clamp limits `[x_lo, x_hi, y_lo, y_hi]` of `x/z` and `y/z` in the projection's
    /// Jacobian for intrinsics `k` (the image widened by [`GUARD_BAND`]).
    pub fn jacobian_limits(k: &Intrinsics) -> [f64; 4] {
        let (w, h) = (f64::from(k.width), f64::from(k.height));
        [
            -(k.cx + GUARD_BAND * w) / k.fx,
            (w - 1.0 - k.cx + GUARD_BAND * w) / k.fx,
            -(k.cy + GUARD_BAND * h) / k.fy,
            (h - 1.0 - k.cy + GUARD_BAND * h) / k.fy,
        ]
    }
}

/// The compositing rules of the forward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Cutoff {
    /// 3DGS rules: alpha clamped to 0.99, alpha below 1/255 skipped, a pixel stops once its
    /// transmittance falls below 1e-4, each Gaussian only touches tiles within its 3-sigma radius;
    /// the compact mask is binarised with a straight-through gradient.
    #[default]
    Hard,
    /// Differentiable everywhere (for gradient tests): no clamp, skip, early stop or culling by
    /// radius, and the mask is `sigmoid(b)` itself.
    Smooth,
}

/// Options of a render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Compositing rules.
    pub cutoff: Cutoff,
    /// Gaussians whose camera-frame depth is below this are culled (metres).
    pub near_plane: f32,
    /// A Gaussian is *visible* (in the set `G_i` of the information filter) when it contributed
    /// to some pixel while that pixel's transmittance was above this.
    pub visibility_transmittance: f32,
    /// Threshold `eps` of the compact mask: a Gaussian is on when `sigmoid(b) > eps`.
    pub mask_threshold: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { cutoff: Cutoff::Hard, near_plane: 0.01, visibility_transmittance: 0.5, mask_threshold: 0.01 }
    }
}

/// What a render sees: pose, camera, background.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// World-to-camera transform `T_cw`.
    pub camera_from_world: Se3,
    /// Intrinsics; the output has `width x height` pixels.
    pub intrinsics: Intrinsics,
    /// Colour composited behind the Gaussians.
    pub background: [f32; 3],
    /// Render options.
    pub options: RenderOptions,
}

impl View {
    /// A view with a black background and default options.
    pub fn new(camera_from_world: Se3, intrinsics: Intrinsics) -> Self {
        Self { camera_from_world, intrinsics, background: [0.0; 3], options: RenderOptions::default() }
    }

    /// Why the view cannot be rendered (bad intrinsics, non-finite pose, near plane or
    /// background), if it cannot; backends report it as their invalid-view error.
    pub fn check(&self) -> Result<(), String> {
        self.intrinsics.validate().map_err(|e| e.to_string())?;
        if !self.camera_from_world.is_finite() {
            return Err(format!("non-finite pose {:?}", self.camera_from_world));
        }
        let o = &self.options;
        if !(o.near_plane > 0.0 && o.near_plane.is_finite() && self.background.iter().all(|b| b.is_finite())) {
            return Err(format!("bad options {o:?} / background {:?}", self.background));
        }
        Ok(())
    }
}

/// Everything a forward pass produces; buffers are reused across calls.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderOutput {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Interleaved RGB, `3 * width * height`, background composited.
    pub color: Vec<f32>,
    /// Expected depth `sum d_i alpha_i T_i` (not normalised by opacity), `width * height`.
    pub depth: Vec<f32>,
    /// Accumulated opacity `1 - T_final`, `width * height`.
    pub opacity: Vec<f32>,
    /// Per Gaussian: contributed while the transmittance was above
    /// [`RenderOptions::visibility_transmittance`].
    pub visible: Vec<bool>,
    /// Per Gaussian: screen-space radius in pixels (0 when culled).
    pub radii: Vec<f32>,
}

impl RenderOutput {
    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
    /// Indices of the visible Gaussians (the set `G_i`).
    pub fn visible_set(&self) -> Vec<u32> {
        self.visible.iter().enumerate().filter(|(_, v)| **v).map(|(i, _)| i as u32).collect()
    }
}

/// Gradients of a loss with respect to the outputs of a forward pass.
#[derive(Debug, Clone, Copy)]
pub struct OutputGrads<'a> {
    /// dL/d colour, interleaved like [`RenderOutput::color`].
    pub color: &'a [f32],
    /// dL/d expected depth, when the loss uses depth.
    pub depth: Option<&'a [f32]>,
    /// dL/d accumulated opacity, when the loss uses it.
    pub opacity: Option<&'a [f32]>,
}

impl OutputGrads<'_> {
    /// The first output whose gradient has the wrong length for `pixels` pixels, as
    /// `(name, got, expected)`; backends report it as their gradient-shape error.
    pub fn check(&self, pixels: usize) -> Result<(), (&'static str, usize, usize)> {
        let sizes = [
            ("color", Some(self.color.len()), 3 * pixels),
            ("depth", self.depth.map(<[f32]>::len), pixels),
            ("opacity", self.opacity.map(<[f32]>::len), pixels),
        ];
        for (name, got, expected) in sizes {
            if let Some(got) = got.filter(|&g| g != expected) {
                return Err((name, got, expected));
            }
        }
        Ok(())
    }
}

/// Optional abilities of a backend (what the trait's optional methods do on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Capabilities {
    /// [`Rasterizer::forward_with_pose_jacobians`] is implemented (returns `Some`).
    pub pose_jacobians: bool,
}

/// Per-pixel derivatives of the outputs of a forward pass with respect to the left twist
/// `tau = (rho, theta)` of `T_cw <- Exp(tau) T_cw` at `tau = 0` (forward mode), row-major like
/// [`RenderOutput`]. Buffers are reused across calls (allocation-free once sized).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseJacobians {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `d colour / d tau`: `3 * width * height` rows (pixel-major, then channel), background
    /// composited like [`RenderOutput::color`].
    pub color: Vec<[f32; 6]>,
    /// `d expected depth / d tau`, `width * height` rows.
    pub depth: Vec<[f32; 6]>,
    /// `d accumulated opacity / d tau`, `width * height` rows.
    pub opacity: Vec<[f32; 6]>,
}

impl PoseJacobians {
    /// Sizes the buffers for a `width x height` image (keeps their capacity).
    pub fn resize(&mut self, width: u32, height: u32) {
        let n = width as usize * height as usize;
        self.width = width;
        self.height = height;
        self.color.resize(3 * n, [0.0; 6]);
        self.depth.resize(n, [0.0; 6]);
        self.opacity.resize(n, [0.0; 6]);
    }
}

/// A differentiable Gaussian rasterizer. See the module docs for the contract.
pub trait Rasterizer {
    /// The backend's error type.
    type Error: std::error::Error + Send + Sync + 'static;

    /// A short name for logs and reports (for example `cpu` or `wgpu:llvmpipe`).
    fn name(&self) -> String;

    /// Renders `cloud` through `view` into `out` (resized as needed).
    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), Self::Error>;

    /// Back-propagates `d_out` through the last forward of the same `view` and `cloud`
    /// revision. Gradients are **written** to `grads` (reset to the cloud's shape first);
    /// returns `dL/dtau` for the left-perturbed pose, translation first.
    fn backward(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        d_out: &OutputGrads<'_>,
        grads: &mut GaussianGrads,
    ) -> Result<[f64; 6], Self::Error>;

    /// Only the pose gradient of [`Rasterizer::backward`] (the same value), for pose-only
    /// optimisation: a backend may skip the Gaussian-parameter gradients, and may leave
    /// `scratch` in any state (the default runs the full backward into it).
    fn backward_pose(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        d_out: &OutputGrads<'_>,
        scratch: &mut GaussianGrads,
    ) -> Result<[f64; 6], Self::Error> {
        self.backward(view, cloud, d_out, scratch)
    }

    /// What the optional methods do on this backend (none by default).
    fn capabilities(&self) -> Capabilities {
        Capabilities::default()
    }

    /// A forward pass (the same outputs as [`Rasterizer::forward`]) that also writes the
    /// per-pixel pose Jacobians into `jacobians` (resized as needed). `None` when the backend
    /// does not provide them ([`Capabilities::pose_jacobians`] is `false`), the default.
    /// A following [`Rasterizer::backward`] for the same view and revision is valid.
    fn forward_with_pose_jacobians(
        &mut self,
        _view: &View,
        _cloud: &GaussianCloud,
        _out: &mut RenderOutput,
        _jacobians: &mut PoseJacobians,
    ) -> Option<Result<(), Self::Error>> {
        None
    }
}
