//! Direct pose optimisation against the rendered map (MonoGS-style): opacity-weighted colour
//! residual on high-gradient pixels, depth residual where depth is valid and the map opaque,
//! optional affine exposure `exp(a) I + b`, coarse-to-fine over an image pyramid, on the
//! left-perturbation twist `T_cw <- Exp(tau) T_cw`, `tau = (rho, theta)`.
//!
//! Two solvers ([`Solver`]):
//! - **Gauss-Newton** (Levenberg-Marquardt): the rasterizer's per-pixel pose Jacobians give
//!   `H = J^T W J` and `g = J^T W r` over the twist and the two exposure parameters (8 unknowns,
//!   6 without exposure); `W` holds the loss's weights (`a / (3 n_colour)` times the rendered
//!   opacity for colour, `(1 - a) / n_depth` for depth) times the Huber IRLS weight
//!   (`1 / delta` inside the threshold, `1 / |r|` outside), so that the robust cost has the L1
//!   loss's slope for large residuals. A step `(H + lambda diag H) delta = -g` is accepted when
//!   it lowers the robust cost (then `lambda /= 3`), otherwise `lambda *= 10`; a level stops
//!   when the twist step is below `convergence` (times `2^l` at pyramid level `l`, whose
//!   pixels are `2^l` full-resolution pixels) or after `gauss_newton_iterations`
//!   evaluations. (A stop on a small relative decrease of the cost was tried on coarse levels
//!   and dropped: on fine texture the coarse levels' cost has a large floor, so a 1% decrease
//!   came while the pose was still off; keyframe ATE 0.74 -> 1.66 cm on the detailed room at
//!   640x480.) The opacity weight is held fixed within a linearisation (IRLS), and a step is
//!   judged by its cost under the weights it was computed with (a step cannot win by turning
//!   the camera away from the map); a level's last allowed candidate is judged from a plain
//!   render (its Jacobians would go unused), and the final loss reuses that render when the
//!   candidate is kept. Steps longer than `max_step_translation` /
//!   `max_step_rotation` are shortened (a trust region: on a poorly converged map the cost's
//!   minimum can lie far from the camera, and one frame's correction of the motion model is
//!   small).
//! - **Adam** on the analytic twist gradient of the L1 loss (the paper's choice), up to
//!   `iterations` a level.
//!
//! Gauss-Newton's **warm start** (`warm_start = "render-align"`, the default; see the `align`
//! module): one render at the initial pose, the frame aligned to it by image warping over the
//! pyramid levels at most `warm_start_max_width` wide (a pass over the pixels an iteration, no render),
//! then the rasterizer's solve above on the `rasterizer_levels` finest levels only, with at
//! most `rasterizer_evaluations` evaluations a level (by default 2: one Gauss-Newton step from
//! the aligned pose, judged by a plain render). Without it the rasterizer's solve spends
//! most of its evaluations on the coarse levels, where each still projects every Gaussian.

mod align;
mod photometric;
mod pyramid;
mod surface;

pub use crate::solve::Divergence;
pub use pyramid::{FrameLevel, FramePyramid};
pub use surface::{GATE_IN_HUBER_THRESHOLDS, KeyframeSurface, MAX_NORMAL_RELATIVE_STEP, SurfaceScratch, SurfaceTarget};
pub(crate) use align::{AlignScratch, align_to_reference};

use crate::losses::{ImageGrads, LossTarget, LossWeights, Rendered, photometric_depth_loss};
use crate::solve::{Adam, NormalEquations, PosePrior, levenberg_marquardt_with};
use crate::{SlamError, Solver, TrackingConfig, WarmStart};
use motiongs_core::{GaussianCloud, GaussianGrads, PoseJacobians, Rasterizer, RenderOutput, Se3, View};
use photometric::{Linearisation, RasterLevel};
use surface::{SurfaceTerm, WithSurface};

/// The outcome of tracking one frame.
#[derive(Debug, Clone)]
pub struct TrackResult {
    /// Optimised `T_cw`.
    pub camera_from_world: Se3,
    /// Final loss at full resolution.
    pub loss: f64,
    /// Renders made (all levels): Adam iterations, or Gauss-Newton evaluations (with pose
    /// Jacobians, except a level's last candidate, judged by its cost alone) plus the warm
    /// start's render.
    pub iterations: usize,
    /// Iterations of the warm start's image alignment (each a pass over the pixels, no
    /// render); 0 without a warm start.
    pub alignment_iterations: usize,
    /// Affine exposure `(a, b)`: `exp(a) I + b`.
    pub exposure: [f32; 2],
    /// Sorted lineage ids ([`GaussianCloud::ids`]) of the Gaussians visible at the final pose:
    /// comparable across map revisions, unlike indices.
    pub visible: Vec<u32>,
    /// Share of the frame's pixels the map covers at the final pose ([`coverage`]).
    pub coverage: f32,
}

/// Scratch buffers reused across frames.
#[derive(Default)]
pub struct TrackScratch {
    out: RenderOutput,
    grads: GaussianGrads,
    exposed: Vec<f32>,
    /// The loss's gradients with respect to the render.
    d_image: ImageGrads,
    jac: PoseJacobians,
    /// Per-row-chunk sums of the normal equations (reduced in order: thread-independent).
    partial: Vec<NormalEquations>,
    /// The weights of the last accepted linearisation (`None` at a level's first evaluation).
    previous: Option<Linearisation>,
    spare: Linearisation,
    align: align::AlignScratch,
    /// The view `out` holds the render of, when it was rendered in the current [`track`] call
    /// (a later evaluation at the same view reuses it).
    rendered: Option<View>,
    /// Per-task costs of [`candidate_cost`].
    task_costs: Vec<f32>,
    /// The keyframe surface term's live points and sums (taken out while a solve runs).
    surface: SurfaceScratch,
}

impl TrackScratch {
    /// The weights of the evaluation just made become those the next step is judged by.
    fn accept_linearisation(&mut self) {
        let previous = self.previous.get_or_insert_with(Linearisation::default);
        std::mem::swap(previous, &mut self.spare);
    }
}

/// Loss and gradients at one pose; returns `(loss, dL/dtau, dL/d(a, b))`.
fn evaluate<R: Rasterizer>(
    raster: &mut R,
    target: &PoseTarget,
    level: &FrameLevel,
    view: &View,
    exposure: [f32; 2],
    s: &mut TrackScratch,
    need_grad: bool,
) -> Result<(f64, [f64; 6], [f64; 2]), SlamError> {
    let PoseTarget { cloud, cfg, .. } = *target;
    // The loss alone can come from a render made at this view earlier in the call (the
    // backward needs the rasterizer's own state of this view's forward, so it renders).
    if need_grad || s.rendered != Some(*view) {
        raster.forward(view, cloud, &mut s.out).map_err(SlamError::raster)?;
        s.rendered = Some(*view);
    }
    let gain = exposure[0].exp();
    s.exposed.clear();
    s.exposed.extend(s.out.color.iter().map(|c| gain * c + exposure[1]));
    let w = LossWeights { color_weight: cfg.color_weight, opacity_weighted: true, depth_opacity_min: cfg.depth_opacity_min, depth: cfg.depth_residual };
    let render = Rendered { color: &s.exposed, depth: &s.out.depth, opacity: &s.out.opacity };
    let target = LossTarget { rgb: level.rgb.data(), depth: level.depth.as_ref().map(|d| d.data()), color_mask: cfg.gradient_mask.then_some(level.mask.as_slice()) };
    let loss = photometric_depth_loss(render, target, &w, &mut s.d_image);
    if !need_grad {
        return Ok((loss, [0.0; 6], [0.0; 2]));
    }
    let (mut da, mut db) = (0.0f64, 0.0f64);
    for (dc, c) in s.d_image.color.iter_mut().zip(&s.out.color) {
        da += (*dc * gain * c) as f64;
        db += *dc as f64;
        *dc *= gain;
    }
    let twist = raster.backward_pose(view, cloud, &s.d_image.output_grads(), &mut s.grads).map_err(SlamError::raster)?;
    Ok((loss, twist, [da, db]))
}

/// A pixel counts as covered by the map where its rendered opacity exceeds this (the
/// transmittance the visible sets use, 0.5).
pub const COVERED_OPACITY: f32 = 0.5;

/// Share of `out`'s pixels whose rendered opacity exceeds [`COVERED_OPACITY`]: how much of the
/// frame the map explains. The visible sets of the information filter cannot say this (a view
/// turning away from the map sees a subset of what the last keyframe saw, so its relative
/// complement stays near 0 while less and less of the frame is mapped).
pub fn coverage(out: &RenderOutput) -> f32 {
    let covered = out.opacity.iter().filter(|&&o| o > COVERED_OPACITY).count();
    covered as f32 / out.opacity.len().max(1) as f32
}

/// The lineage ids of the Gaussians `out` saw as visible, sorted and without repeats.
pub fn visible_lineages(out: &RenderOutput, cloud: &GaussianCloud) -> Vec<u32> {
    let ids = cloud.ids();
    let mut v: Vec<u32> = out.visible.iter().zip(ids).filter(|(vis, _)| **vis).map(|(_, id)| *id).collect();
    v.sort_unstable();
    v.dedup();
    v
}

/// Levenberg-Marquardt over the pyramid (see the module docs), after the warm start where the
/// configuration asks for one. `None` when the backend has no pose Jacobians (the caller falls
/// back to Adam).
fn track_gauss_newton<R: Rasterizer>(
    raster: &mut R,
    target: &PoseTarget,
    init: Se3,
    exposure: [f32; 2],
    prior: Option<PosePrior>,
    s: &mut TrackScratch,
    surf: &mut SurfaceScratch,
) -> Result<Option<GaussNewtonOutcome>, SlamError> {
    let PoseTarget { cloud, frame, cfg, base_view, surface } = *target;
    let mut outcome = GaussNewtonOutcome { pose: init, exposure, evaluations: 0, alignment_iterations: 0 };
    if cfg.gauss_newton_iterations == 0 {
        return Ok(Some(outcome));
    }
    let (mut levels, mut evaluations) = (frame.levels.len(), cfg.gauss_newton_iterations);
    // Without pose Jacobians the rasterizer's solve falls back to Adam: no warm start for it.
    if cfg.warm_start == WarmStart::RenderAlign && raster.capabilities().pose_jacobians {
        // The render the alignment warps is one evaluation.
        outcome.evaluations += 1;
        s.rendered = None; // the warm start renders into `out`
        let surface = surface.as_ref().map(|t| (t, &mut *surf));
        if let Some((p, e, n)) = align::warm_start(raster, target, (init, exposure), prior, surface, &mut s.out, &mut s.align)? {
            (outcome.pose, outcome.exposure, outcome.alignment_iterations) = (p, e, n);
            levels = levels.min(cfg.rasterizer_levels.max(1) as usize);
            evaluations = cfg.rasterizer_evaluations.min(cfg.gauss_newton_iterations);
        }
    }
    for l in (0..levels).rev() {
        // A pixel of level `l` is `2^l` full-resolution pixels: a coarse level only has to
        // bring the pose into the next level's basin, so its step tolerance doubles per level.
        let tolerance = cfg.convergence * (1u64 << l) as f64;
        s.previous = None;
        let level = &frame.levels[l];
        let problem = RasterLevel { raster: &mut *raster, cloud, level, base_view, cfg, s: &mut *s };
        let start = (outcome.pose, outcome.exposure);
        let term = surface.as_ref().and_then(|t| SurfaceTerm::new(t, surf, l, (level.rgb.width(), level.rgb.height()), cfg.keyframe_depth_weight, cfg.huber_depth));
        let solved = match term {
            Some(term) => levenberg_marquardt_with(WithSurface { inner: problem, term }, prior, start, cfg, tolerance, evaluations)?,
            None => levenberg_marquardt_with(problem, prior, start, cfg, tolerance, evaluations)?,
        };
        let Some((p, e, n)) = solved else {
            return Ok(None);
        };
        tracing::trace!(level = l, evaluations = n, moved = (p * outcome.pose.inverse()).log().iter().map(|x| x * x).sum::<f64>().sqrt(), "rasterizer solve");
        (outcome.pose, outcome.exposure) = (p, e);
        outcome.evaluations += n;
    }
    Ok(Some(outcome))
}

/// What the Gauss-Newton path gives back.
struct GaussNewtonOutcome {
    pose: Se3,
    exposure: [f32; 2],
    /// Renders: the warm start's, and those with pose Jacobians.
    evaluations: usize,
    /// Iterations of the warm start's image alignment (no render each).
    alignment_iterations: usize,
}


/// What a frame's pose is solved against: the map, the frame's pyramid, the tracking settings
/// and the view every render starts from (background, render options; the pose and the
/// level's camera are the solver's).
#[derive(Clone, Copy)]
pub struct PoseTarget<'a> {
    /// The map.
    pub cloud: &'a GaussianCloud,
    /// The frame, coarse to fine.
    pub frame: &'a FramePyramid,
    /// The settings.
    pub cfg: &'a TrackingConfig,
    /// The view the renders start from.
    pub base_view: &'a View,
    /// A keyframe's measured depth the solve is also pulled towards
    /// (`tracking.keyframe_depth_weight`; see the `surface` module), or `None`.
    pub surface: Option<SurfaceTarget<'a>>,
}

/// Tracks one frame from `init` (`T_cw`) against `target`'s map. `prediction` is the motion model's
/// pose for the frame, the mean of the Gauss-Newton solver's motion prior when the
/// configuration has one (`None`: no prior, as when relocalising from a keyframe's pose).
pub fn track<R: Rasterizer>(
    raster: &mut R,
    target: &PoseTarget,
    init: Se3,
    prediction: Option<Se3>,
    exposure: [f32; 2],
    s: &mut TrackScratch,
) -> Result<TrackResult, SlamError> {
    let PoseTarget { cloud, frame, cfg, base_view, .. } = *target;
    // Renders of an earlier call were of another map or frame.
    s.rendered = None;
    let gauss_newton = match cfg.solver.resolve() {
        Solver::Adam => None,
        _ => {
            let mut surf = std::mem::take(&mut s.surface);
            if target.surface.is_some() {
                surf.prepare(frame);
            }
            let solved = track_gauss_newton(raster, target, init, exposure, PosePrior::new(prediction, cfg), s, &mut surf);
            s.surface = surf;
            solved?
        }
    };
    let (pose, expo, iterations, alignment_iterations) = match gauss_newton {
        Some(r) => (r.pose, r.exposure, r.evaluations, r.alignment_iterations),
        None => {
            let (pose, expo, iterations) = track_adam(raster, target, init, exposure, s)?;
            (pose, expo, iterations, 0)
        }
    };
    // The L1 loss at the result, for both solvers alike (the session compares it with its
    // running median to detect failures), and the visible set at the final pose; from the
    // solve's last render when that was made at the result.
    let fine = &frame.levels[0];
    let view = View { camera_from_world: pose, intrinsics: fine.intrinsics, ..*base_view };
    let (loss, _, _) = evaluate(raster, target, fine, &view, expo, s, false)?;
    if !(loss.is_finite() && pose.is_finite()) {
        return Err(SlamError::TrackingDiverged(Divergence::Result { loss }));
    }
    let coverage = coverage(&s.out);
    Ok(TrackResult { camera_from_world: pose, loss, iterations, alignment_iterations, exposure: expo, visible: visible_lineages(&s.out, cloud), coverage })
}

/// Adam over the pyramid: `(pose, exposure, iterations)`.
fn track_adam<R: Rasterizer>(
    raster: &mut R,
    target: &PoseTarget,
    init: Se3,
    exposure: [f32; 2],
    s: &mut TrackScratch,
) -> Result<(Se3, [f32; 2], usize), SlamError> {
    let PoseTarget { frame, cfg, base_view, .. } = *target;
    let mut pose = init;
    let mut expo = exposure;
    let mut iterations = 0;
    let lr = [cfg.lr_translation, cfg.lr_translation, cfg.lr_translation, cfg.lr_rotation, cfg.lr_rotation, cfg.lr_rotation];
    for level in frame.levels.iter().rev() {
        let mut adam = Adam::<6>::new();
        let mut adam_e = Adam::<2>::new();
        for _ in 0..cfg.iterations {
            let view = View { camera_from_world: pose, intrinsics: level.intrinsics, ..*base_view };
            let (_, g, ge) = evaluate(raster, target, level, &view, expo, s, true)?;
            iterations += 1;
            let tau = adam.step(&g, &lr);
            if !tau.iter().all(|x| x.is_finite()) {
                return Err(SlamError::TrackingDiverged(Divergence::AdamUpdate));
            }
            pose = Se3::exp(tau) * pose;
            if cfg.exposure {
                let de = adam_e.step(&ge, &[0.01, 0.01]);
                expo = [expo[0] + de[0] as f32, expo[1] + de[1] as f32];
            }
            let norm = tau.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < cfg.convergence {
                break;
            }
        }
    }
    Ok((pose, expo, iterations))
}
