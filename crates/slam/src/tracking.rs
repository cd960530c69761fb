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

use crate::losses::{LossWeights, gradient_mask, has_depth_residual, photometric_depth_loss, residual_scales};
use crate::{SlamError, Solver, TrackingConfig, WarmStart};
use motiongs_core::{
    DepthImage, GaussianCloud, GaussianGrads, Intrinsics, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, RgbImage,
    Se3, View,
};
use rayon::prelude::*;

/// One level of a frame's pyramid.
pub struct FrameLevel {
    /// Colour.
    pub rgb: RgbImage,
    /// Depth, when the frame has it (and the mode uses it).
    pub depth: Option<DepthImage>,
    /// Intrinsics of this level.
    pub intrinsics: Intrinsics,
    /// High-gradient pixel mask.
    pub mask: Vec<bool>,
}

/// A frame prepared for tracking: level 0 is full resolution.
pub struct FramePyramid {
    /// Levels, finest first.
    pub levels: Vec<FrameLevel>,
}

impl FramePyramid {
    /// Builds `levels` levels by 2x2 area downsampling.
    pub fn new(rgb: &RgbImage, depth: Option<&DepthImage>, k: Intrinsics, levels: u32) -> Self {
        let mut out = Vec::new();
        let (mut r, mut d, mut kk) = (rgb.clone(), depth.cloned(), k);
        for l in 0..levels.max(1) {
            if l > 0 {
                if r.width() < 16 || r.height() < 16 {
                    break;
                }
                r = r.downsampled(2);
                d = d.map(|x| x.downsampled(2));
                kk = kk.downsampled(2);
            }
            let mask = gradient_mask(r.data(), r.width() as usize, r.height() as usize);
            out.push(FrameLevel { rgb: r.clone(), depth: d.clone(), intrinsics: kk, mask });
        }
        Self { levels: out }
    }
}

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

/// Adam over a small fixed vector (pose twists, exposure).
pub(crate) struct Adam<const N: usize> {
    m: [f64; N],
    v: [f64; N],
    t: i32,
}

impl<const N: usize> Adam<N> {
    pub(crate) fn new() -> Self {
        Self { m: [0.0; N], v: [0.0; N], t: 0 }
    }
    /// The update (to add) for gradient `g` and per-component rates `lr`.
    pub(crate) fn step(&mut self, g: &[f64; N], lr: &[f64; N]) -> [f64; N] {
        let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-8);
        self.t += 1;
        let (c1, c2) = (1.0 - b1.powi(self.t), 1.0 - b2.powi(self.t));
        std::array::from_fn(|k| {
            self.m[k] = b1 * self.m[k] + (1.0 - b1) * g[k];
            self.v[k] = b2 * self.v[k] + (1.0 - b2) * g[k] * g[k];
            -lr[k] * (self.m[k] / c1) / ((self.v[k] / c2).sqrt() + eps)
        })
    }
}

/// Scratch buffers reused across frames.
#[derive(Default)]
pub struct TrackScratch {
    out: RenderOutput,
    grads: GaussianGrads,
    exposed: Vec<f32>,
    d_color: Vec<f32>,
    d_depth: Vec<f32>,
    d_opacity: Vec<f32>,
    jac: PoseJacobians,
    /// Per-row-chunk sums of the normal equations (reduced in order: thread-independent).
    partial: Vec<NormalEquations>,
    /// The weights of the last accepted linearisation (`None` at a level's first evaluation).
    previous: Option<Linearisation>,
    spare: Linearisation,
    align: crate::align::AlignScratch,
    /// The view `out` holds the render of, when it was rendered in the current [`track`] call
    /// (a later evaluation at the same view reuses it).
    rendered: Option<View>,
    /// Per-task costs of [`candidate_cost`].
    task_costs: Vec<f32>,
}

impl TrackScratch {
    /// The weights of the evaluation just made become those the next step is judged by.
    fn accept_linearisation(&mut self) {
        let previous = self.previous.get_or_insert_with(Linearisation::default);
        std::mem::swap(previous, &mut self.spare);
    }
}

fn raster_err<E: std::error::Error + Send + Sync + 'static>(e: E) -> SlamError {
    SlamError::Raster(Box::new(e))
}

/// Loss and gradients at one pose; returns `(loss, dL/dtau, dL/d(a, b))`.
#[allow(clippy::too_many_arguments)]
fn evaluate<R: Rasterizer>(
    raster: &mut R,
    cloud: &GaussianCloud,
    level: &FrameLevel,
    view: &View,
    exposure: [f32; 2],
    cfg: &TrackingConfig,
    s: &mut TrackScratch,
    need_grad: bool,
) -> Result<(f64, [f64; 6], [f64; 2]), SlamError> {
    // The loss alone can come from a render made at this view earlier in the call (the
    // backward needs the rasterizer's own state of this view's forward, so it renders).
    if need_grad || s.rendered != Some(*view) {
        raster.forward(view, cloud, &mut s.out).map_err(raster_err)?;
        s.rendered = Some(*view);
    }
    let gain = exposure[0].exp();
    s.exposed.clear();
    s.exposed.extend(s.out.color.iter().map(|c| gain * c + exposure[1]));
    let w = LossWeights { color_weight: cfg.color_weight, opacity_weighted: true, depth_opacity_min: cfg.depth_opacity_min, depth: cfg.depth_residual };
    let loss = photometric_depth_loss(
        &s.exposed,
        &s.out.depth,
        &s.out.opacity,
        level.rgb.data(),
        level.depth.as_ref().map(|d| d.data()),
        cfg.gradient_mask.then_some(level.mask.as_slice()),
        &w,
        &mut s.d_color,
        &mut s.d_depth,
        &mut s.d_opacity,
    );
    if !need_grad {
        return Ok((loss, [0.0; 6], [0.0; 2]));
    }
    let (mut da, mut db) = (0.0f64, 0.0f64);
    for (dc, c) in s.d_color.iter_mut().zip(&s.out.color) {
        da += (*dc * gain * c) as f64;
        db += *dc as f64;
        *dc *= gain;
    }
    let d_out = OutputGrads { color: &s.d_color, depth: Some(&s.d_depth), opacity: Some(&s.d_opacity) };
    let twist = raster.backward_pose(view, cloud, &d_out, &mut s.grads).map_err(raster_err)?;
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

/// Unknowns of the Gauss-Newton system: the twist, then log-gain and bias of the exposure.
pub(crate) const UNKNOWNS: usize = 8;

/// `J^T W J`, `J^T W r` and the robust cost, summed over some pixels.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NormalEquations {
    h: [[f64; UNKNOWNS]; UNKNOWNS],
    g: [f64; UNKNOWNS],
    cost: f64,
    /// The robust cost of these residuals with the weights of the previous linearisation
    /// (its rendered opacity and depth-valid pixels): what a step is judged by, so that a step
    /// cannot lower the cost by turning the camera away from the map (where the opacity weight
    /// would vanish).
    cost_at_previous_weights: f64,
}

/// The opacity weights and depth-valid pixels of a linearisation, for judging the next step.
#[derive(Default)]
struct Linearisation {
    opacity: Vec<f32>,
    depth_valid: Vec<bool>,
    color_scale: f32,
    depth_scale: f32,
}

/// Huber cost of residual `r` and its IRLS weight `huber'(r) / r`.
#[inline]
pub(crate) fn huber(r: f32, delta: f32) -> (f32, f32) {
    let a = r.abs();
    if a <= delta { (0.5 * r * r / delta, 1.0 / delta) } else { (a - 0.5 * delta, 1.0 / a) }
}

impl NormalEquations {
    pub(crate) const ZERO: Self = Self { h: [[0.0; UNKNOWNS]; UNKNOWNS], g: [0.0; UNKNOWNS], cost: 0.0, cost_at_previous_weights: 0.0 };

    /// Adds `scale` times `o` (its costs included).
    pub(crate) fn add_scaled(&mut self, o: &Self, scale: f64) {
        self.cost += scale * o.cost;
        self.cost_at_previous_weights += scale * o.cost_at_previous_weights;
        for p in 0..UNKNOWNS {
            self.g[p] += scale * o.g[p];
            for q in p..UNKNOWNS {
                self.h[p][q] += scale * o.h[p][q];
            }
        }
    }

    /// The robust cost.
    #[cfg(test)]
    pub(crate) fn cost(&self) -> f64 {
        self.cost
    }

    /// `J^T W r`: with IRLS weights, the gradient of the robust cost.
    #[cfg(test)]
    pub(crate) fn gradient(&self) -> [f64; UNKNOWNS] {
        self.g
    }

    /// For a problem whose weights do not change between linearisations: the cost is what the
    /// next step is judged by.
    pub(crate) fn with_fixed_weights(mut self) -> Self {
        self.cost_at_previous_weights = self.cost;
        self
    }

    /// Adds the prior `0.5 sum_k stiffness_k (xi_k + delta_k)^2` over the twist, where `xi` is
    /// the twist from the prior's mean to the pose linearised at (`pose = Exp(xi) mean`, to
    /// first order in the step `delta`).
    fn add_prior(&mut self, xi: &[f64; 6], stiffness: &[f64; 6]) {
        let cost = prior_cost(xi, stiffness);
        self.cost += cost;
        self.cost_at_previous_weights += cost;
        for k in 0..6 {
            self.h[k][k] += stiffness[k];
            self.g[k] += stiffness[k] * xi[k];
        }
    }

    pub(crate) fn add_assign(&mut self, o: &Self) {
        self.add_scaled(o, 1.0); // exact: the products by 1 change no bit
    }

    /// Solves `(H + lambda diag H) x = -g` over the first `n` unknowns (Cholesky; the damped
    /// matrix is positive definite unless `H` is degenerate, then `None`). Hand-written: an
    /// 8x8 solve per iteration needs no allocation and no linear-algebra crate.
    fn solve(&self, n: usize, lambda: f64) -> Option<[f64; UNKNOWNS]> {
        let mut a = [[0.0f64; UNKNOWNS]; UNKNOWNS];
        for p in 0..n {
            for q in p..n {
                a[p][q] = self.h[p][q];
                a[q][p] = self.h[p][q];
            }
            a[p][p] += lambda * self.h[p][p] + 1e-12;
        }
        // In-place Cholesky: lower triangle L with A = L L^T.
        for j in 0..n {
            let mut d = a[j][j];
            for k in 0..j {
                d -= a[j][k] * a[j][k];
            }
            if !(d > 0.0 && d.is_finite()) {
                return None;
            }
            let d = d.sqrt();
            a[j][j] = d;
            for i in j + 1..n {
                let mut v = a[i][j];
                for k in 0..j {
                    v -= a[i][k] * a[j][k];
                }
                a[i][j] = v / d;
            }
        }
        let mut x = [0.0f64; UNKNOWNS];
        for i in 0..n {
            let mut v = -self.g[i];
            for k in 0..i {
                v -= a[i][k] * x[k];
            }
            x[i] = v / a[i][i];
        }
        for i in (0..n).rev() {
            let mut v = x[i];
            for k in i + 1..n {
                v -= a[k][i] * x[k];
            }
            x[i] = v / a[i][i];
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    }
}

/// Residuals a [`PixelSums`] buffers before it sums them into its `f64` sums.
const BLOCK: usize = 128;

/// Sums of the normal equations over some pixels. Residuals are buffered as Jacobian rows with
/// their IRLS weights; a full block is summed by a kernel compiled for the widest instruction set
/// the CPU has (pulp's runtime dispatch: AVX2 + FMA or AVX-512 on x86-64, NEON on aarch64, the
/// baseline otherwise; the binary itself targets baseline x86-64), in `f32` over the block
/// (one 8-wide row of `J^T W J` a vector FMA), then added to the `f64` sums: a block's
/// rounding is that of a hundred terms. Summed one by one in `f64` these sums were a third of
/// a Gauss-Newton evaluation's instructions.
pub(crate) struct PixelSums {
    total: NormalEquations,
    rows: [[f32; UNKNOWNS]; BLOCK],
    weights: [f32; BLOCK],
    residuals: [f32; BLOCK],
    pending: usize,
    arch: pulp::Arch,
}

impl PixelSums {
    pub(crate) fn new() -> Self {
        Self {
            total: NormalEquations::ZERO,
            rows: [[0.0; UNKNOWNS]; BLOCK],
            weights: [0.0; BLOCK],
            residuals: [0.0; BLOCK],
            pending: 0,
            arch: pulp::Arch::new(),
        }
    }

    /// Adds one residual `r` with Jacobian row `j`, loss weight `scale` and Huber threshold
    /// `delta`: cost `scale * huber(r)`, IRLS weight `scale * huber'(r) / r`.
    #[inline]
    pub(crate) fn add(&mut self, j: &[f32; UNKNOWNS], r: f32, scale: f32, delta: f32) {
        let (rho, w) = huber(r, delta);
        self.total.cost += (scale * rho) as f64;
        let k = self.pending;
        self.weights[k] = scale * w;
        self.rows[k] = *j;
        self.residuals[k] = r;
        self.pending += 1;
        if self.pending == BLOCK {
            self.fold();
        }
    }

    /// Adds a cost that no unknown moves (a residual that could not be formed).
    pub(crate) fn add_cost(&mut self, cost: f64) {
        self.total.cost += cost;
    }

    fn fold(&mut self) {
        struct Block<'a>(&'a [[f32; UNKNOWNS]], &'a [f32], &'a [f32]);
        impl pulp::WithSimd for Block<'_> {
            type Output = ([[f32; UNKNOWNS]; UNKNOWNS], [f32; UNKNOWNS]);
            #[inline(always)]
            fn with_simd<S: pulp::Simd>(self, _: S) -> Self::Output {
                let (mut h, mut g) = ([[0.0f32; UNKNOWNS]; UNKNOWNS], [0.0f32; UNKNOWNS]);
                for ((j, w), r) in self.0.iter().zip(self.1).zip(self.2) {
                    let wj = j.map(|x| w * x);
                    for p in 0..UNKNOWNS {
                        g[p] += wj[p] * r;
                        // The full row (the lower triangle is never read): one vector.
                        for q in 0..UNKNOWNS {
                            h[p][q] += wj[p] * j[q];
                        }
                    }
                }
                (h, g)
            }
        }
        let n = self.pending;
        let (h, g) = self.arch.dispatch(Block(&self.rows[..n], &self.weights[..n], &self.residuals[..n]));
        for p in 0..UNKNOWNS {
            self.total.g[p] += g[p] as f64;
            for q in p..UNKNOWNS {
                self.total.h[p][q] += h[p][q] as f64;
            }
        }
        self.pending = 0;
    }

    /// The sums.
    pub(crate) fn finish(mut self) -> NormalEquations {
        self.fold();
        self.total
    }
}

/// Rows of pixels each parallel task of the normal equations sums.
const ROWS_PER_TASK: usize = 8;

/// Renders with pose Jacobians at `view` and sums the normal equations; `None` when the
/// backend has no pose Jacobians.
fn normal_equations<R: Rasterizer>(
    raster: &mut R,
    cloud: &GaussianCloud,
    level: &FrameLevel,
    view: &View,
    exposure: [f32; 2],
    cfg: &TrackingConfig,
    s: &mut TrackScratch,
) -> Result<Option<NormalEquations>, SlamError> {
    s.rendered = None;
    match raster.forward_with_pose_jacobians(view, cloud, &mut s.out, &mut s.jac) {
        None => return Ok(None),
        Some(r) => r.map_err(raster_err)?,
    }
    s.rendered = Some(*view);
    let (w, h) = (level.rgb.width() as usize, level.rgb.height() as usize);
    let n = w * h;
    let out = &s.out;
    let jac = &s.jac;
    let target = level.rgb.data();
    let mask = cfg.gradient_mask.then_some(level.mask.as_slice());
    let target_depth = level.depth.as_ref().map(|d| d.data());
    // This evaluation's weights (kept to judge the next step if this point is accepted): the
    // rendered opacity and the pixels with a depth residual, with the L1 loss's normalisation.
    let lin = &mut s.spare;
    lin.opacity.clear();
    lin.opacity.extend_from_slice(&out.opacity);
    lin.depth_valid.clear();
    let depth_opacity_min = cfg.depth_residual.opacity_min(cfg.depth_opacity_min);
    lin.depth_valid.extend((0..n).map(|i| target_depth.is_some_and(|td| has_depth_residual(td[i], out.opacity[i], depth_opacity_min))));
    let n_color = mask.map_or(n, |m| m.iter().filter(|x| **x).count());
    let n_depth = lin.depth_valid.iter().filter(|v| **v).count();
    let (sc, sd) = residual_scales(cfg.color_weight, target_depth.is_some(), n_color, n_depth);
    (lin.color_scale, lin.depth_scale) = (sc, sd);
    let depth_valid = &lin.depth_valid;
    let gain = exposure[0].exp();
    let tasks = h.div_ceil(ROWS_PER_TASK);
    s.partial.clear();
    s.partial.resize(tasks, NormalEquations::ZERO);
    let previous = s.previous.as_ref();
    let (hc, hd) = (cfg.huber_color, cfg.huber_depth);
    let depth_weighting = cfg.depth_residual;
    let depth_noise = cfg.depth_noise;
    s.partial.par_iter_mut().enumerate().for_each(|(task, ne)| {
        let rows = task * ROWS_PER_TASK..((task + 1) * ROWS_PER_TASK).min(h);
        let mut sums = PixelSums::new();
        for i in rows.start * w..rows.end * w {
            if mask.is_none_or(|m| m[i]) {
                let o = out.opacity[i];
                for c in 0..3 {
                    let rendered = out.color[3 * i + c];
                    let r = gain * rendered + exposure[1] - target[3 * i + c];
                    let d = &jac.color[3 * i + c];
                    let row = [gain * d[0], gain * d[1], gain * d[2], gain * d[3], gain * d[4], gain * d[5], gain * rendered, 1.0];
                    sums.add(&row, r, sc * o, hc);
                }
            }
            if let Some(td) = target_depth
                && depth_valid[i]
            {
                let k = depth_noise.scale(td[i]);
                let r = k * (out.depth[i] - td[i]);
                let d = &jac.depth[i];
                let row = [k * d[0], k * d[1], k * d[2], k * d[3], k * d[4], k * d[5], 0.0, 0.0];
                sums.add(&row, r, sd * depth_weighting.weight(out.opacity[i]), hd);
            }
        }
        *ne = sums.finish();
        ne.cost_at_previous_weights = previous.map_or(0.0, |p| cost_at_weights(p, out, level, exposure, cfg, rows, w) as f64);
    });
    let mut total = NormalEquations::ZERO;
    for p in &s.partial {
        total.add_assign(p);
    }
    if s.previous.is_none() {
        total.cost_at_previous_weights = total.cost;
    }
    Ok(Some(total))
}

/// The robust cost of the render in `out` over pixel rows `rows` under the weights of the
/// linearisation `weights` (its opacity and depth-valid pixels): how a candidate step is
/// judged, with or without a linearisation at the candidate.
fn cost_at_weights(weights: &Linearisation, out: &RenderOutput, level: &FrameLevel, exposure: [f32; 2], cfg: &TrackingConfig, rows: std::ops::Range<usize>, w: usize) -> f32 {
    let target = level.rgb.data();
    let mask = cfg.gradient_mask.then_some(level.mask.as_slice());
    let target_depth = level.depth.as_ref().map(|d| d.data());
    let gain = exposure[0].exp();
    let (hc, hd) = (cfg.huber_color, cfg.huber_depth);
    let mut cost = 0.0f32;
    for i in rows.start * w..rows.end * w {
        if mask.is_none_or(|m| m[i]) {
            let o = weights.color_scale * weights.opacity[i];
            for c in 0..3 {
                let r = gain * out.color[3 * i + c] + exposure[1] - target[3 * i + c];
                cost += o * huber(r, hc).0;
            }
        }
        if let Some(td) = target_depth
            && weights.depth_valid[i]
        {
            // A pixel valid before but not rendered now counts at least the threshold.
            let r = cfg.depth_noise.scale(td[i]) * (out.depth[i] - td[i]);
            let r = if r.is_finite() { r } else { hd };
            cost += weights.depth_scale * cfg.depth_residual.weight(weights.opacity[i]) * huber(r, hd).0;
        }
    }
    cost
}

/// Renders (no Jacobians) at `view` and returns the robust cost under the weights of the last
/// accepted linearisation: the last candidate of a level, whose Jacobians no step would use.
fn candidate_cost<R: Rasterizer>(raster: &mut R, cloud: &GaussianCloud, level: &FrameLevel, view: &View, exposure: [f32; 2], cfg: &TrackingConfig, s: &mut TrackScratch) -> Result<f64, SlamError> {
    s.rendered = None;
    raster.forward(view, cloud, &mut s.out).map_err(raster_err)?;
    s.rendered = Some(*view);
    let weights = s.previous.as_ref().expect("a candidate follows an accepted linearisation");
    let (w, h) = (level.rgb.width() as usize, level.rgb.height() as usize);
    let (out, tasks) = (&s.out, h.div_ceil(ROWS_PER_TASK));
    // The same tasks and order as `normal_equations`: the same cost to the bit.
    s.task_costs.clear();
    s.task_costs.resize(tasks, 0.0);
    s.task_costs.par_iter_mut().enumerate().for_each(|(task, c)| {
        *c = cost_at_weights(weights, out, level, exposure, cfg, task * ROWS_PER_TASK..((task + 1) * ROWS_PER_TASK).min(h), w);
    });
    Ok(s.task_costs.iter().map(|c| *c as f64).sum())
}

/// A pose problem the Levenberg-Marquardt loop solves: its normal equations at a pose.
pub(crate) trait PoseProblem {
    /// The normal equations at `pose` (`T_cw`) and `exposure`; `None` when the problem cannot
    /// be linearised (a backend without pose Jacobians).
    fn linearise(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<Option<NormalEquations>, SlamError>;
    /// The linearisation just made becomes the one the next candidate is judged against.
    fn accept(&mut self);
    /// The cost of a candidate under the weights of the accepted linearisation, as
    /// [`NormalEquations::cost_at_previous_weights`] of `linearise` would give it: the last
    /// candidate of a level needs no Jacobians.
    fn candidate_cost(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<f64, SlamError> {
        Ok(self.linearise(pose, exposure)?.expect("the problem was linearised before").cost_at_previous_weights)
    }
}

/// A Gaussian prior on the pose around the motion model's prediction
/// (`tracking.motion_prior_*`): its stiffness is relative to the data's curvature, fixed at a
/// level's first linearisation so that every candidate of the level is judged by one cost.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PosePrior {
    /// The prediction (`T_cw`).
    mean: Se3,
    /// Relative stiffness of the translation and the rotation blocks.
    relative: [f64; 2],
}

impl PosePrior {
    /// The prior the configuration asks for around `prediction`, or `None`.
    pub(crate) fn new(prediction: Option<Se3>, cfg: &TrackingConfig) -> Option<Self> {
        let relative = [cfg.motion_prior_translation, cfg.motion_prior_rotation];
        match prediction {
            Some(mean) if relative.iter().any(|&r| r > 0.0) => Some(Self { mean, relative }),
            _ => None,
        }
    }
}

/// `0.5 sum_k stiffness_k xi_k^2`.
fn prior_cost(xi: &[f64; 6], stiffness: &[f64; 6]) -> f64 {
    (0..6).map(|k| 0.5 * stiffness[k] * xi[k] * xi[k]).sum()
}

/// A pose problem with a [`PosePrior`] added to its normal equations and costs.
struct WithPrior<P> {
    inner: P,
    prior: PosePrior,
    /// Fixed at the first linearisation (see [`PosePrior`]).
    stiffness: Option<[f64; 6]>,
}

impl<P> WithPrior<P> {
    fn new(inner: P, prior: PosePrior) -> Self {
        Self { inner, prior, stiffness: None }
    }

    /// The twist from the prior's mean to `pose`.
    fn xi(&self, pose: Se3) -> [f64; 6] {
        (pose * self.prior.mean.inverse()).log()
    }
}

impl<P: PoseProblem> PoseProblem for WithPrior<P> {
    fn linearise(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
        let Some(mut ne) = self.inner.linearise(pose, exposure)? else { return Ok(None) };
        let [rt, rr] = self.prior.relative;
        let stiffness = *self.stiffness.get_or_insert_with(|| {
            let (t, r) = ((ne.h[0][0] + ne.h[1][1] + ne.h[2][2]) / 3.0, (ne.h[3][3] + ne.h[4][4] + ne.h[5][5]) / 3.0);
            [rt * t, rt * t, rt * t, rr * r, rr * r, rr * r]
        });
        ne.add_prior(&self.xi(pose), &stiffness);
        Ok(Some(ne))
    }

    fn accept(&mut self) {
        self.inner.accept();
    }

    fn candidate_cost(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<f64, SlamError> {
        let stiffness = self.stiffness.expect("a candidate follows a linearisation");
        Ok(self.inner.candidate_cost(pose, exposure)? + prior_cost(&self.xi(pose), &stiffness))
    }
}

/// Levenberg-Marquardt on one level, with `prior` when there is one.
pub(crate) fn levenberg_marquardt_with<P: PoseProblem>(
    problem: P,
    prior: Option<PosePrior>,
    init: (Se3, [f32; 2]),
    cfg: &TrackingConfig,
    tolerance: f64,
    max_evaluations: usize,
) -> Result<Option<(Se3, [f32; 2], usize)>, SlamError> {
    match prior {
        Some(prior) => levenberg_marquardt(&mut WithPrior::new(problem, prior), init, cfg, tolerance, max_evaluations),
        None => levenberg_marquardt(&mut { problem }, init, cfg, tolerance, max_evaluations),
    }
}

/// Levenberg-Marquardt on one level (see the module docs): at most `max_evaluations`
/// linearisations, stopping when the twist step is below `tolerance`. Returns the pose, the
/// exposure and the evaluations made, or `None` when the problem cannot be linearised.
pub(crate) fn levenberg_marquardt<P: PoseProblem>(
    problem: &mut P,
    init: (Se3, [f32; 2]),
    cfg: &TrackingConfig,
    tolerance: f64,
    max_evaluations: usize,
) -> Result<Option<(Se3, [f32; 2], usize)>, SlamError> {
    let (mut pose, mut expo) = init;
    let unknowns = if cfg.exposure { UNKNOWNS } else { 6 };
    let Some(mut current) = problem.linearise(pose, expo)? else {
        return Ok(None);
    };
    problem.accept();
    let mut evaluations = 1;
    let mut lambda = cfg.damping;
    while evaluations < max_evaluations {
        let Some(mut step) = current.solve(unknowns, lambda) else { break };
        // Trust region: a step longer than the bounds is shortened (all unknowns alike).
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let shrink = (cfg.max_step_translation / norm(&step[0..3])).min(cfg.max_step_rotation / norm(&step[3..6])).min(1.0);
        if shrink < 1.0 {
            step.iter_mut().for_each(|x| *x *= shrink);
        }
        let tau: [f64; 6] = std::array::from_fn(|k| step[k]);
        let candidate = Se3::exp(tau) * pose;
        let candidate_expo = if cfg.exposure { [expo[0] + step[6] as f32, expo[1] + step[7] as f32] } else { expo };
        if !candidate.is_finite() {
            return Err(SlamError::TrackingDiverged("non-finite Gauss-Newton step".into()));
        }
        evaluations += 1;
        let step_norm = norm(&tau);
        if evaluations == max_evaluations {
            // The last candidate: only its cost decides, its Jacobians would go unused.
            let cost = problem.candidate_cost(candidate, candidate_expo)?;
            tracing::trace!(evaluation = evaluations, step_norm, lambda, cost = current.cost, candidate_cost = cost, "gauss-newton step (cost only)");
            if cost < current.cost {
                (pose, expo) = (candidate, candidate_expo);
            }
            break;
        }
        let next = problem.linearise(candidate, candidate_expo)?.expect("the problem was linearised a moment ago");
        tracing::trace!(evaluation = evaluations, step_norm, lambda, cost = current.cost, candidate_cost = next.cost_at_previous_weights, "gauss-newton step");
        if next.cost_at_previous_weights < current.cost {
            (pose, expo, current) = (candidate, candidate_expo, next);
            problem.accept();
            lambda = (lambda / 3.0).max(MIN_DAMPING);
            if step_norm < tolerance {
                break;
            }
        } else {
            lambda *= 10.0;
            if !(lambda < MAX_DAMPING) || step_norm < tolerance {
                break; // no descent left at this level
            }
        }
    }
    Ok(Some((pose, expo, evaluations)))
}

/// One pyramid level of the rasterizer's solve: renders with pose Jacobians.
struct RasterLevel<'a, R> {
    raster: &'a mut R,
    cloud: &'a GaussianCloud,
    level: &'a FrameLevel,
    base_view: &'a View,
    cfg: &'a TrackingConfig,
    s: &'a mut TrackScratch,
}

impl<R: Rasterizer> PoseProblem for RasterLevel<'_, R> {
    fn linearise(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
        let view = View { camera_from_world: pose, intrinsics: self.level.intrinsics, ..*self.base_view };
        normal_equations(self.raster, self.cloud, self.level, &view, exposure, self.cfg, self.s)
    }

    fn accept(&mut self) {
        self.s.accept_linearisation();
    }

    fn candidate_cost(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<f64, SlamError> {
        let view = View { camera_from_world: pose, intrinsics: self.level.intrinsics, ..*self.base_view };
        candidate_cost(self.raster, self.cloud, self.level, &view, exposure, self.cfg, self.s)
    }
}

/// Levenberg-Marquardt over the pyramid (see the module docs), after the warm start where the
/// configuration asks for one. `None` when the backend has no pose Jacobians (the caller falls
/// back to Adam).
#[allow(clippy::too_many_arguments)]
fn track_gauss_newton<R: Rasterizer>(
    raster: &mut R,
    cloud: &GaussianCloud,
    frame: &FramePyramid,
    init: Se3,
    exposure: [f32; 2],
    cfg: &TrackingConfig,
    base_view: &View,
    prior: Option<PosePrior>,
    s: &mut TrackScratch,
) -> Result<Option<GaussNewtonOutcome>, SlamError> {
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
        if let Some((p, e, n)) = crate::align::warm_start(raster, cloud, frame, (init, exposure), cfg, base_view, prior, &mut s.out, &mut s.align)? {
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
        let problem = RasterLevel { raster: &mut *raster, cloud, level: &frame.levels[l], base_view, cfg, s: &mut *s };
        let Some((p, e, n)) = levenberg_marquardt_with(problem, prior, (outcome.pose, outcome.exposure), cfg, tolerance, evaluations)? else {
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

/// Levenberg-Marquardt damping stays within these.
const MIN_DAMPING: f64 = 1e-9;
const MAX_DAMPING: f64 = 1e8;

/// Tracks one frame from `init` (`T_cw`) against `cloud`. `prediction` is the motion model's
/// pose for the frame, the mean of the Gauss-Newton solver's motion prior when the
/// configuration has one (`None`: no prior, as when relocalising from a keyframe's pose).
#[allow(clippy::too_many_arguments)]
pub fn track<R: Rasterizer>(
    raster: &mut R,
    cloud: &GaussianCloud,
    frame: &FramePyramid,
    init: Se3,
    prediction: Option<Se3>,
    exposure: [f32; 2],
    cfg: &TrackingConfig,
    base_view: &View,
    s: &mut TrackScratch,
) -> Result<TrackResult, SlamError> {
    // Renders of an earlier call were of another map or frame.
    s.rendered = None;
    let gauss_newton = match cfg.solver.resolve() {
        Solver::Adam => None,
        _ => track_gauss_newton(raster, cloud, frame, init, exposure, cfg, base_view, PosePrior::new(prediction, cfg), s)?,
    };
    let (pose, expo, iterations, alignment_iterations) = match gauss_newton {
        Some(r) => (r.pose, r.exposure, r.evaluations, r.alignment_iterations),
        None => {
            let (pose, expo, iterations) = track_adam(raster, cloud, frame, init, exposure, cfg, base_view, s)?;
            (pose, expo, iterations, 0)
        }
    };
    // The L1 loss at the result, for both solvers alike (the session compares it with its
    // running median to detect failures), and the visible set at the final pose; from the
    // solve's last render when that was made at the result.
    let fine = &frame.levels[0];
    let view = View { camera_from_world: pose, intrinsics: fine.intrinsics, ..*base_view };
    let (loss, _, _) = evaluate(raster, cloud, fine, &view, expo, cfg, s, false)?;
    if !(loss.is_finite() && pose.is_finite()) {
        return Err(SlamError::TrackingDiverged(format!("loss {loss}")));
    }
    let coverage = coverage(&s.out);
    Ok(TrackResult { camera_from_world: pose, loss, iterations, alignment_iterations, exposure: expo, visible: visible_lineages(&s.out, cloud), coverage })
}

/// Adam over the pyramid: `(pose, exposure, iterations)`.
#[allow(clippy::too_many_arguments)]
fn track_adam<R: Rasterizer>(
    raster: &mut R,
    cloud: &GaussianCloud,
    frame: &FramePyramid,
    init: Se3,
    exposure: [f32; 2],
    cfg: &TrackingConfig,
    base_view: &View,
    s: &mut TrackScratch,
) -> Result<(Se3, [f32; 2], usize), SlamError> {
    let mut pose = init;
    let mut expo = exposure;
    let mut iterations = 0;
    let lr = [cfg.lr_translation, cfg.lr_translation, cfg.lr_translation, cfg.lr_rotation, cfg.lr_rotation, cfg.lr_rotation];
    for level in frame.levels.iter().rev() {
        let mut adam = Adam::<6>::new();
        let mut adam_e = Adam::<2>::new();
        for _ in 0..cfg.iterations {
            let view = View { camera_from_world: pose, intrinsics: level.intrinsics, ..*base_view };
            let (_, g, ge) = evaluate(raster, cloud, level, &view, expo, cfg, s, true)?;
            iterations += 1;
            let tau = adam.step(&g, &lr);
            if !tau.iter().all(|x| x.is_finite()) {
                return Err(SlamError::TrackingDiverged("non-finite pose update".into()));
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

#[cfg(test)]
mod tests {
    use super::*;
    use motiongs_raster_cpu::CpuRasterizer;

    /// A candidate's cost under the accepted weights, as the plain-render path computes it, is
    /// the linearisation's own robust cost when the candidate is the linearised pose (the same
    /// weights; the robust cost is summed per residual by `PixelSums`, an independent sum), and
    /// the linearised path's `cost_at_previous_weights` at another pose, bit for bit. A depth
    /// term dropped, the opacity weight or the exposure left out, or another task split, fail it.
    #[test]
    fn a_candidates_cost_matches_the_linearised_costs() {
        let (cloud, pyramid, truth, view) = crate::align::tests::scene();
        let cfg = crate::SlamConfig::synthetic().tracking;
        let level = &pyramid.levels[0];
        let at = Se3::exp([0.002, -0.001, 0.002, 0.001, -0.002, 0.001]) * truth;
        let other = Se3::exp([-0.001, 0.002, 0.0, 0.002, 0.001, -0.001]) * at;
        let expo = [0.03f32, -0.02];
        let mut raster = CpuRasterizer::new();
        let mut s = TrackScratch::default();
        let v = |pose| View { camera_from_world: pose, intrinsics: level.intrinsics, ..view };
        let linearised = normal_equations(&mut raster, &cloud, level, &v(at), expo, &cfg, &mut s).unwrap().unwrap();
        s.accept_linearisation();
        let same = candidate_cost(&mut raster, &cloud, level, &v(at), expo, &cfg, &mut s).unwrap();
        let relative = (same - linearised.cost).abs() / linearised.cost;
        assert!(relative < 1e-5, "cost at the linearised pose {same} against the robust cost {} ({relative:.1e})", linearised.cost);
        let plain = candidate_cost(&mut raster, &cloud, level, &v(other), expo, &cfg, &mut s).unwrap();
        let with_jacobians = normal_equations(&mut raster, &cloud, level, &v(other), expo, &cfg, &mut s).unwrap().unwrap();
        assert_eq!(plain.to_bits(), with_jacobians.cost_at_previous_weights.to_bits(), "{plain} against {}", with_jacobians.cost_at_previous_weights);
        assert!(plain != same, "the test needs two different poses");
    }

    /// A quadratic problem `0.5 |xi(pose) - target|^2` (unit Hessian) with a prior of relative
    /// stiffness 1 around `mean`: the optimum is the midpoint of target and mean (to second
    /// order in the twists), and a candidate's cost includes the prior's. A prior with the wrong
    /// sign, dropped from the step or from the candidates' cost, or on the wrong side of the
    /// twist, fails it.
    #[test]
    fn the_motion_prior_pulls_the_optimum_halfway_to_the_prediction() {
        struct Quadratic {
            base: Se3,
            target: [f64; 6],
        }
        impl PoseProblem for Quadratic {
            fn linearise(&mut self, pose: Se3, _: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
                let xi = (pose * self.base.inverse()).log();
                let mut ne = NormalEquations::ZERO;
                for k in 0..6 {
                    let r = xi[k] - self.target[k];
                    ne.h[k][k] = 1.0;
                    ne.g[k] = r;
                    ne.cost += 0.5 * r * r;
                }
                Ok(Some(ne.with_fixed_weights()))
            }
            fn accept(&mut self) {}
        }
        let base = Se3::exp([0.3, -0.2, 0.1, 0.2, 0.1, -0.3]);
        let target = [2e-3, -1e-3, 3e-3, -2e-3, 1e-3, 1.5e-3];
        let mean_twist = [-1e-3, 2e-3, 1e-3, 1e-3, -2e-3, 0.5e-3];
        let cfg = TrackingConfig { exposure: false, motion_prior_translation: 1.0, motion_prior_rotation: 1.0, ..TrackingConfig::default() };
        let prior = PosePrior::new(Some(Se3::exp(mean_twist) * base), &cfg).expect("the configuration asks for a prior");
        let midpoint: [f64; 6] = std::array::from_fn(|k| 0.5 * (target[k] + mean_twist[k]));
        let at_target = Se3::exp(target) * base;
        let solve = |prior, init, evaluations| levenberg_marquardt_with(Quadratic { base, target }, prior, (init, [0.0; 2]), &cfg, 1e-12, evaluations).unwrap().unwrap().0;
        let mut failures = Vec::new();
        // The last case is a single step (judged by `candidate_cost`): from the data's optimum
        // one Gauss-Newton step of the problem with its prior lands on the midpoint.
        for (what, prior, init, evaluations, want) in [
            ("without the prior", None, base, 30, target),
            ("with the prior", Some(prior), base, 30, midpoint),
            ("with the prior, one step from the data's optimum", Some(prior), at_target, 2, midpoint),
        ] {
            let got = (solve(prior, init, evaluations) * base.inverse()).log();
            for k in 0..6 {
                if !((got[k] - want[k]).abs() < 2e-6) {
                    failures.push(format!("{what}: twist[{k}] = {:.3e}, want {:.3e}", got[k], want[k]));
                }
            }
        }
        // A candidate's cost is the one a linearisation there reports (the prior's included).
        let mut problem = WithPrior::new(Quadratic { base, target }, prior);
        problem.linearise(base, [0.0; 2]).unwrap();
        let candidate = problem.candidate_cost(at_target, [0.0; 2]).unwrap();
        let linearised = problem.linearise(at_target, [0.0; 2]).unwrap().unwrap().cost_at_previous_weights;
        if !((candidate - linearised).abs() <= 1e-15 && candidate > 0.0) {
            failures.push(format!("candidate cost {candidate:e} against the linearisation's {linearised:e}"));
        }
        assert!(failures.is_empty(), "{failures:#?}");
        assert!(PosePrior::new(Some(base), &TrackingConfig::default()).is_none(), "the default has no prior");
    }
}
