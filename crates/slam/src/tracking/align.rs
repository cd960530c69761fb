//! Warm start of the Gauss-Newton tracker: the live frame aligned to the map's render at the
//! initial pose by warping, before the rasterizer's solve.
//!
//! One forward render at the initial pose `T0` gives a reference RGB-D image: the rendered
//! colour, and the expected depth normalised by the rendered opacity where that exceeds
//! `depth_opacity_min` (elsewhere the render is not a surface). A reference pixel `p` with depth
//! `z` is the point `X0 = z K^-1 p` of the render's camera; at the estimate `T = Exp(tau) T'`
//! it lands at `X = T T0^-1 X0` in the live camera, at pixel `u = pi(X)` (pixel centres at
//! integer coordinates, as [`motiongs_core::Intrinsics`]). The residuals are the rasterizer
//! solve's read through the warp: colour `exp(a) C0(p) + b - I(u)` (on the live frame's
//! gradient mask when the configuration uses it) and depth `O0(p) z(X) - D(u)` (the rendered
//! opacity carried along: the rasterizer's solve compares the expected depth, which mapping
//! fits to the measured one, not the opacity-normalised depth), Huber-weighted with the same
//! thresholds and the same colour/depth balance (`a / (3 n_colour)`, `(1 - a) / n_depth`, the
//! counts fixed at a level's first evaluation). Their Jacobians go through the slopes of the
//! live image's bilinear interpolant (the cost steps are judged by), the pinhole projection
//! and the left twist (`dX/dtau = [I | -[X]x]`, `tau = (rho, theta)`). A residual that leaves
//! the image or the live depth counts at its Huber threshold, so that no step wins by moving
//! pixels out of view.
//!
//! An iteration is a pass over the pixels and touches no Gaussian (direct RGB-D alignment in the
//! manner of DVO, Kerl et al. 2013): coarse-to-fine over the pyramid costs less than one
//! rasterizer evaluation, where the rasterizer's solve spends most of its evaluations on the
//! coarse levels. What the warp cannot see (what a render at the moved pose changes besides the
//! motion: disocclusions, view-dependent colour, the footprints' anti-aliasing) is left to the
//! rasterizer's solve on the finest levels (`tracking.rasterizer_levels`), which starts from
//! the aligned pose.

use crate::losses::residual_scales;
use super::pyramid::FramePyramid;
use super::surface::{SurfaceScratch, SurfaceTarget, SurfaceTerm, WithSurface};
use crate::solve::{NormalEquations, PixelSums, PosePrior, PoseProblem, UNKNOWNS, levenberg_marquardt_with};
use crate::{SlamError, TrackingConfig};
use motiongs_core::{Rasterizer, RenderOutput, Se3, View};
use rayon::prelude::*;

/// A reference pixel: its point in the render's camera (m) and its rendered colour.
#[derive(Debug, Clone, Copy)]
struct ReferencePixel {
    point_in_reference: [f32; 3],
    color: [f32; 3],
    /// The rendered opacity: the depth residual compares the expected depth `O z` with the
    /// measured one, as the rasterizer's solve does (mapping fits that, not `z`).
    opacity: f32,
    /// Whether its colour residuals count (the live frame's gradient mask at the pixel, when
    /// the configuration uses it: a fixed set, so that costs compare across steps).
    use_color: bool,
}

/// Floats a live pixel is read through: colour (3) and depth (NaN where invalid).
const SAMPLE: usize = 4;

/// One level (its size and intrinsics are the frame level's): the reference pixels and the
/// live frame's samples.
#[derive(Default)]
struct AlignLevel {
    reference: Vec<ReferencePixel>,
    live: Vec<[f32; SAMPLE]>,
}

/// One parallel task's sums: colour and depth normal equations at unit scale, and how many
/// colour and depth residuals it formed.
#[derive(Clone, Copy)]
struct TaskSums {
    color: NormalEquations,
    depth: NormalEquations,
    n_color: usize,
    n_depth: usize,
}

/// Buffers of the warm start, reused from frame to frame (allocation-free once sized).
#[derive(Default)]
pub struct AlignScratch {
    levels: Vec<AlignLevel>,
    /// The reference of the level being built, and the next coarser one's buffers.
    reference: ReferenceImage,
    next: ReferenceImage,
    partial: Vec<TaskSums>,
}

/// A reference level's colour (interleaved RGB), depth (0: no surface) and opacity, row-major.
#[derive(Default)]
struct ReferenceImage {
    color: Vec<f32>,
    depth: Vec<f32>,
    opacity: Vec<f32>,
}

/// The reference must cover at least this fraction of the finest level's pixels, otherwise the
/// warm start is skipped (too little of the map in view to align to; the rasterizer's solve
/// runs on the whole pyramid instead).
pub const MIN_REFERENCE_FRACTION: f64 = 0.1;

/// Points closer to the camera than this (m) are not projected.
const MIN_POINT_DEPTH: f32 = 1e-3;

/// Reference pixels each parallel task sums (in order: thread-independent results).
const PIXELS_PER_TASK: usize = 4096;

/// Renders the map at `init` and aligns `frame` to the render on its levels at most
/// `tracking.warm_start_max_width` wide ([`aligned_levels`]), coarse to fine. Returns
/// the aligned pose and exposure and the alignment iterations, or `None` when the render
/// covers too little of the image (see [`MIN_REFERENCE_FRACTION`]). `out` receives the render.
pub(crate) fn warm_start<R: Rasterizer>(
    raster: &mut R,
    target: &super::PoseTarget,
    init: (Se3, [f32; 2]),
    prior: Option<PosePrior>,
    surface: Option<(&SurfaceTarget, &mut SurfaceScratch)>,
    out: &mut RenderOutput,
    s: &mut AlignScratch,
) -> Result<Option<(Se3, [f32; 2], usize)>, SlamError> {
    let super::PoseTarget { cloud, frame, cfg, base_view, .. } = *target;
    let fine = &frame.levels[0];
    let view = View { camera_from_world: init.0, intrinsics: fine.intrinsics, ..*base_view };
    raster.forward(&view, cloud, out).map_err(SlamError::raster)?;
    align_to_reference(frame, cfg, out, init.0, init, prior, surface, s)
}

/// Aligns `frame` to a reference RGB-D image seen from `reference_from_world` (colour, the
/// expected depth and the opacity, as a render gives them: a sensor's image is one with
/// opacity 1 where it has depth), starting from `init`, on the levels of [`warm_start`].
/// `None` when the reference covers too little of the image ([`MIN_REFERENCE_FRACTION`]).
/// With `surface` (its live points prepared), each level's problem also has the keyframe
/// surface term of [`super::surface`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn align_to_reference(
    frame: &FramePyramid,
    cfg: &TrackingConfig,
    reference: &RenderOutput,
    reference_from_world: Se3,
    init: (Se3, [f32; 2]),
    prior: Option<PosePrior>,
    mut keyframe_surface: Option<(&SurfaceTarget, &mut SurfaceScratch)>,
    s: &mut AlignScratch,
) -> Result<Option<(Se3, [f32; 2], usize)>, SlamError> {
    let out = reference;
    let pixels = out.opacity.len();
    let levels = aligned_levels(frame, cfg.warm_start_max_width);
    let Some(surface) = prepare(s, frame, out, cfg.depth_opacity_min, cfg.gradient_mask, levels.start) else {
        return Ok(None);
    };
    let covered = surface as f64 / pixels.max(1) as f64;
    if !(covered >= MIN_REFERENCE_FRACTION) {
        return Ok(None);
    }
    let (mut pose, mut expo) = init;
    let mut iterations = 0;
    for l in levels.rev() {
        let tolerance = cfg.convergence * (1u64 << l) as f64;
        let problem = Alignment { frame, level: l, s: &mut *s, cfg, reference_from_world, scales: None };
        let size = (frame.levels[l].rgb.width(), frame.levels[l].rgb.height());
        let term = keyframe_surface.as_mut().and_then(|(t, sc)| SurfaceTerm::new(t, sc, l, size, cfg.keyframe_depth_weight, cfg.huber_depth));
        let solved = match term {
            Some(term) => levenberg_marquardt_with(WithSurface { inner: problem, term }, prior, (pose, expo), cfg, tolerance, cfg.warm_start_iterations)?,
            None => levenberg_marquardt_with(problem, prior, (pose, expo), cfg, tolerance, cfg.warm_start_iterations)?,
        };
        let (p, e, n) = solved.expect("an alignment is always linearised");
        tracing::trace!(level = l, iterations = n, moved = (p * pose.inverse()).log().iter().map(|x| x * x).sum::<f64>().sqrt(), "warm-start alignment");
        (pose, expo) = (p, e);
        iterations += n;
    }
    Ok(Some((pose, expo, iterations)))
}

/// The pyramid levels the alignment runs on: those at most `max_width` wide (the coarsest
/// always), as a range of level indices (0 = full resolution).
fn aligned_levels(frame: &FramePyramid, max_width: u32) -> std::ops::Range<usize> {
    let coarsest = frame.levels.len() - 1;
    let finest = frame.levels.iter().position(|l| l.rgb.width() <= max_width).unwrap_or(coarsest);
    finest..frame.levels.len()
}

/// Builds the reference pyramid from the render, and the reference pixels and live samples of
/// the levels from `finest` on (finer levels are only downsampled through). Returns the
/// full-resolution render's surface pixels (those with a depth), or `None` when a level is
/// smaller than the bilinear stencil.
fn prepare(s: &mut AlignScratch, frame: &FramePyramid, out: &RenderOutput, opacity_min: f32, gradient_mask: bool, finest: usize) -> Option<usize> {
    let n_levels = frame.levels.len();
    s.levels.resize_with(n_levels, AlignLevel::default);
    let r = &mut s.reference;
    r.color.clear();
    r.color.extend_from_slice(&out.color);
    r.depth.clear();
    r.depth.extend(out.depth.iter().zip(&out.opacity).map(|(d, o)| if *o > opacity_min && *o > 0.0 { d / o } else { 0.0 }));
    r.opacity.clear();
    r.opacity.extend_from_slice(&out.opacity);
    let surface = r.depth.iter().filter(|z| **z > 0.0 && z.is_finite()).count();
    for (l, level) in frame.levels.iter().enumerate() {
        let (w, h) = (level.rgb.width() as usize, level.rgb.height() as usize);
        if w < 2 || h < 2 {
            return None;
        }
        if l > 0 {
            let parent = &frame.levels[l - 1].rgb;
            let (pw, ph) = (parent.width() as usize, parent.height() as usize);
            downsample(&s.reference, (pw, ph), (w, h), &mut s.next);
            std::mem::swap(&mut s.reference, &mut s.next);
        }
        let r = &s.reference;
        assert_eq!(r.depth.len(), w * h, "the reference pyramid follows the frame's");
        let a = &mut s.levels[l];
        a.reference.clear();
        if l < finest {
            a.live.clear();
            continue;
        }
        let k = level.intrinsics;
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let z = r.depth[i];
                if z > 0.0 && z.is_finite() {
                    let point_in_reference = [(u as f32 - cx) / fx * z, (v as f32 - cy) / fy * z, z];
                    let color = [r.color[3 * i], r.color[3 * i + 1], r.color[3 * i + 2]];
                    a.reference.push(ReferencePixel { point_in_reference, color, opacity: r.opacity[i], use_color: !gradient_mask || level.mask[i] });
                }
            }
        }
        live_samples(level.rgb.data(), level.depth.as_ref().map(|d| d.data()), w, h, &mut a.live);
    }
    Some(surface)
}

/// 2x2 area downsampling of the reference (`w x h` from `pw x ph`) into `out`: colour and
/// opacity averaged, depth averaged where all four pixels have it (no point floats between two
/// surfaces).
fn downsample(parent: &ReferenceImage, (pw, ph): (usize, usize), (w, h): (usize, usize), out: &mut ReferenceImage) {
    let ReferenceImage { color, depth, opacity } = parent;
    let ReferenceImage { color: out_color, depth: out_depth, opacity: out_opacity } = out;
    assert!(2 * w <= pw && 2 * h <= ph, "a level is at most half its parent");
    out_color.clear();
    out_color.resize(3 * w * h, 0.0);
    out_depth.clear();
    out_depth.resize(w * h, 0.0);
    out_opacity.clear();
    out_opacity.resize(w * h, 0.0);
    for v in 0..h {
        for u in 0..w {
            let ids = [(2 * v) * pw + 2 * u, (2 * v) * pw + 2 * u + 1, (2 * v + 1) * pw + 2 * u, (2 * v + 1) * pw + 2 * u + 1];
            let o = v * w + u;
            for c in 0..3 {
                out_color[3 * o + c] = 0.25 * ids.iter().map(|&i| color[3 * i + c]).sum::<f32>();
            }
            out_opacity[o] = 0.25 * ids.iter().map(|&i| opacity[i]).sum::<f32>();
            if ids.iter().all(|&i| depth[i] > 0.0) {
                out_depth[o] = 0.25 * ids.iter().map(|&i| depth[i]).sum::<f32>();
            }
        }
    }
}

/// The live level's samples: colour and depth (NaN where invalid, so that a bilinear sample
/// that touches a pixel without depth is NaN).
fn live_samples(rgb: &[f32], depth: Option<&[f32]>, w: usize, h: usize, out: &mut Vec<[f32; SAMPLE]>) {
    out.clear();
    out.extend((0..w * h).map(|i| {
        let d = depth.map_or(f32::NAN, |d| if d[i] > 0.0 && d[i].is_finite() { d[i] } else { f32::NAN });
        [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2], d]
    }));
}

/// Bilinear sample of the live level at `(u, v)` (inside `[0, w - 1) x [0, h - 1)`) and its
/// exact derivatives along `u` and `v`: the cost the alignment judges steps by is this
/// interpolant, so its Jacobian is the interpolant's slope (central differences of the image
/// would describe a smoothed image instead, and on fine texture point where the cost does not
/// go down).
#[inline]
fn sample(live: &[[f32; SAMPLE]], w: usize, u: f32, v: f32) -> [[f32; SAMPLE]; 3] {
    let (iu, iv) = (u as usize, v as usize);
    let (fu, fv) = (u - iu as f32, v - iv as f32);
    let i = iv * w + iu;
    let (p00, p01, p10, p11) = (&live[i], &live[i + 1], &live[i + w], &live[i + w + 1]);
    let mut out = [[0.0; SAMPLE]; 3];
    for k in 0..SAMPLE {
        let top = p00[k] + fu * (p01[k] - p00[k]);
        let bottom = p10[k] + fu * (p11[k] - p10[k]);
        out[0][k] = top + fv * (bottom - top);
        out[1][k] = (1.0 - fv) * (p01[k] - p00[k]) + fv * (p11[k] - p10[k]);
        out[2][k] = bottom - top;
    }
    out
}

/// The alignment of one level as a pose problem.
struct Alignment<'a> {
    frame: &'a FramePyramid,
    level: usize,
    s: &'a mut AlignScratch,
    cfg: &'a TrackingConfig,
    reference_from_world: Se3,
    /// Colour and depth residual scales, fixed at the level's first linearisation.
    scales: Option<(f32, f32)>,
}

impl PoseProblem for Alignment<'_> {
    fn linearise(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
        let sums = self.equations(pose, exposure);
        let has_depth = self.frame.levels[self.level].depth.is_some();
        let (sc, sd) = *self.scales.get_or_insert_with(|| residual_scales(self.cfg.color_weight, has_depth, sums.n_color, sums.n_depth));
        let mut total = NormalEquations::ZERO;
        total.add_scaled(&sums.color, sc as f64);
        total.add_scaled(&sums.depth, sd as f64);
        Ok(Some(total.with_fixed_weights()))
    }

    fn accept(&mut self) {}
}

impl Alignment<'_> {
    /// The unit-scale colour and depth normal equations at `pose`, and the counts of colour
    /// and depth residuals formed.
    fn equations(&mut self, pose: Se3, exposure: [f32; 2]) -> TaskSums {
        let a = &self.s.levels[self.level];
        let fl = &self.frame.levels[self.level];
        let k = fl.intrinsics;
        let (w, h) = (fl.rgb.width() as usize, fl.rgb.height() as usize);
        let rel = pose * self.reference_from_world.inverse();
        let (hc, hd) = (self.cfg.huber_color, self.cfg.huber_depth);
        let ctx = PixelContext {
            rot: rel.rotation.matrix().as_mat3(),
            t: rel.translation.as_vec3(),
            focal: [k.fx as f32, k.fy as f32],
            centre: [k.cx as f32, k.cy as f32],
            u_max: (w - 1) as f32,
            v_max: (h - 1) as f32,
            live: &a.live,
            w,
            has_depth: fl.depth.is_some(),
            gain: exposure[0].exp(),
            offset: exposure[1],
            hc,
            hd,
            // A residual that cannot be formed costs its threshold's Huber value.
            miss_c: 0.5 * hc as f64,
            miss_d: 0.5 * hd as f64,
        };
        let tasks = a.reference.len().div_ceil(PIXELS_PER_TASK);
        self.s.partial.clear();
        let zero = TaskSums { color: NormalEquations::ZERO, depth: NormalEquations::ZERO, n_color: 0, n_depth: 0 };
        self.s.partial.resize(tasks, zero);
        self.s.partial.par_iter_mut().zip(a.reference.par_chunks(PIXELS_PER_TASK)).for_each(|(partial, chunk)| *partial = ctx.sums(chunk));
        let mut total = zero;
        for p in &self.s.partial {
            total.color.add_assign(&p.color);
            total.depth.add_assign(&p.depth);
            total.n_color += p.n_color;
            total.n_depth += p.n_depth;
        }
        total
    }
}

/// What every reference pixel's residuals at one pose read: the reference-to-live motion, the
/// level's camera and live samples, the exposure and the Huber thresholds.
struct PixelContext<'a> {
    rot: glam::Mat3,
    t: glam::Vec3,
    focal: [f32; 2],
    centre: [f32; 2],
    u_max: f32,
    v_max: f32,
    live: &'a [[f32; SAMPLE]],
    w: usize,
    has_depth: bool,
    gain: f32,
    offset: f32,
    hc: f32,
    hd: f32,
    miss_c: f64,
    miss_d: f64,
}

impl PixelContext<'_> {
    /// The normal equations of one task's reference pixels.
    #[inline]
    fn sums(&self, chunk: &[ReferencePixel]) -> TaskSums {
        let PixelContext { rot, t, focal: [fx, fy], centre: [cx, cy], u_max, v_max, live, w, has_depth, gain, offset, hc, hd, miss_c, miss_d } = *self;
        let (mut ne_c, mut ne_d) = (PixelSums::new(), PixelSums::new());
        let (mut n_c, mut n_d) = (0usize, 0usize);
        for rp in chunk {
            let x = rot * glam::Vec3::from_array(rp.point_in_reference) + t;
            let (u, v, inv_z) = if x.z > MIN_POINT_DEPTH {
                let inv_z = 1.0 / x.z;
                (fx * x.x * inv_z + cx, fy * x.y * inv_z + cy, inv_z)
            } else {
                (f32::NAN, f32::NAN, 0.0)
            };
            if !(u >= 0.0 && u < u_max && v >= 0.0 && v < v_max) {
                if rp.use_color {
                    ne_c.add_cost(3.0 * miss_c);
                }
                if has_depth {
                    ne_d.add_cost(miss_d);
                }
                continue;
            }
            let [sm, sx, sy] = sample(live, w, u, v);
            // d(u, v) / d tau through the projection and the left twist.
            let (xz, yz) = (x.x * inv_z, x.y * inv_z);
            let du = [fx * inv_z, 0.0, -fx * xz * inv_z, -fx * xz * yz, fx * (1.0 + xz * xz), -fx * yz];
            let dv = [0.0, fy * inv_z, -fy * yz * inv_z, -fy * (1.0 + yz * yz), fy * xz * yz, fy * xz];
            if rp.use_color {
                n_c += 1;
                for c in 0..3 {
                    let r = gain * rp.color[c] + offset - sm[c];
                    let (gx, gy) = (sx[c], sy[c]);
                    let row: [f32; UNKNOWNS] = [
                        -(gx * du[0] + gy * dv[0]),
                        -(gx * du[1] + gy * dv[1]),
                        -(gx * du[2] + gy * dv[2]),
                        -(gx * du[3] + gy * dv[3]),
                        -(gx * du[4] + gy * dv[4]),
                        -(gx * du[5] + gy * dv[5]),
                        gain * rp.color[c],
                        1.0,
                    ];
                    ne_c.add(&row, r, 1.0, hc);
                }
            }
            if has_depth {
                let (d, gx, gy) = (sm[3], sx[3], sy[3]);
                if d.is_finite() && gx.is_finite() && gy.is_finite() {
                    n_d += 1;
                    let o = rp.opacity;
                    let r = o * x.z - d;
                    // d z / d tau = (0, 0, 1, y, -x, 0).
                    let dz = [0.0, 0.0, o, o * x.y, -o * x.x, 0.0];
                    let row: [f32; UNKNOWNS] = std::array::from_fn(|j| if j < 6 { dz[j] - (gx * du[j] + gy * dv[j]) } else { 0.0 });
                    ne_d.add(&row, r, 1.0, hd);
                } else {
                    ne_d.add_cost(miss_d);
                }
            }
        }
        TaskSums { color: ne_c.finish(), depth: ne_d.finish(), n_color: n_c, n_depth: n_d }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mapping::{Keyframe, Mapper};
    use crate::{Mode, SlamConfig};
    use motiongs_core::{Dataset, SyntheticConfig};
    use motiongs_raster_cpu::CpuRasterizer;

    /// The map mapping makes of frame 0 of the synthetic room (160x120), the frame, its pose.
    pub(crate) fn scene() -> (motiongs_core::GaussianCloud, FramePyramid, Se3, View) {
        let seq = SyntheticConfig { width: 160, height: 120, frames: 1, ..Default::default() }.generate().unwrap();
        let k = seq.camera();
        let mut cfg = SlamConfig::synthetic();
        cfg.mapping.iterations = 150;
        let view = View::new(Se3::IDENTITY, k);
        let mut mapper = Mapper::new(CpuRasterizer::new(), cfg.mapping.clone(), Mode::Rgbd, k, view, (0.001, 0.003), 0);
        let frame = seq.frame(0).unwrap();
        let truth = frame.gt_world_from_camera.unwrap().inverse();
        let kf = Keyframe { frame: 0, timestamp: frame.timestamp, camera_from_world: truth, rgb: frame.rgb.clone(), depth: frame.depth.clone(), exposure: [0.0; 2], stereo_partner: None, estimated_depth: None };
        mapper.add_keyframe(kf, &[0]).unwrap();
        let pyramid = FramePyramid::new(&frame.rgb, frame.depth.as_ref(), k, 2);
        (mapper.cloud.clone(), pyramid, truth, view)
    }

    fn error(pose: Se3, truth: Se3) -> f64 {
        (pose * truth.inverse()).log().iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    /// The warm start moves the pose at least half way to where the rasterizer's own solve
    /// (every level, no warm start, run to convergence) ends on this map (a one-keyframe map
    /// is not exact, so that optimum is a few millimetres from the ground truth): a tracker
    /// that does not move, or moves the wrong way, fails. Both on the whole pyramid (the
    /// default at this size) and on the coarse level only (80x60). The two solves minimise
    /// different costs, and how far apart their optima lie depends on the map: maps that differ
    /// by the rounding of the rasterizer's backward (5714 and 5799 Gaussians after the
    /// densification) left the warm start 0.12x and 0.36x of the starting distance away on the
    /// whole pyramid, 0.26x and 0.22x on the coarse level (2026-12-17). Hence the bounds.
    #[test]
    fn warm_start_moves_to_the_rasterizer_optimum() {
        let (cloud, pyramid, truth, view) = scene();
        let mut cfg = SlamConfig::synthetic().tracking;
        let init = Se3::exp([0.008, -0.006, 0.008, 0.006, -0.005, 0.004]) * truth;
        let mut raster = CpuRasterizer::new();
        let mut out = RenderOutput::default();
        let mut solve_cfg = cfg.clone();
        solve_cfg.warm_start = crate::WarmStart::None;
        solve_cfg.gauss_newton_iterations = 40;
        let optimum = crate::tracking::track(&mut raster, &crate::tracking::PoseTarget { cloud: &cloud, frame: &pyramid, cfg: &solve_cfg, base_view: &view, surface: None }, init, None, [0.0; 2], &mut crate::tracking::TrackScratch::default()).unwrap().camera_from_world;
        let before = error(init, optimum);
        let mut failures = Vec::new();
        // The pyramid is 160x120 and 80x60.
        for (max_width, finest, bound) in [(160, 0, 0.5), (80, 1, 0.5)] {
            cfg.warm_start_max_width = max_width;
            let mut s = AlignScratch::default();
            let target = crate::tracking::PoseTarget { cloud: &cloud, frame: &pyramid, cfg: &cfg, base_view: &view, surface: None };
            let (aligned, _, n) = warm_start(&mut raster, &target, (init, [0.0; 2]), None, None, &mut out, &mut s).unwrap().expect("the map covers the frame");
            let after = error(aligned, optimum);
            eprintln!("warm start down to level {finest}: twist distance to the rasterizer's optimum {before:.2e} -> {after:.2e} in {n} iterations (the optimum is {:.2e} from the truth)", error(optimum, truth));
            if !(after < bound * before) {
                failures.push(format!("down to level {finest}: {before:.2e} -> {after:.2e}, bound {bound} x"));
            }
        }
        assert!(failures.is_empty(), "twist distance to the rasterizer's optimum: {failures:?}");
    }

    /// The alignment's levels follow `warm_start_max_width`: a 640-wide pyramid aligns from
    /// 320 down, a 320-wide one at full resolution, a limit below the coarsest level keeps the
    /// coarsest; `prepare` builds no reference pixels or live samples for the skipped levels
    /// and counts the full-resolution surface all the same.
    #[test]
    fn the_alignment_runs_on_the_levels_at_most_the_width_limit() {
        let pyramid_of = |w: u32, h: u32| {
            let seq = motiongs_core::SyntheticConfig { width: w, height: h, frames: 1, ..Default::default() }.generate().unwrap();
            let frame = seq.frame(0).unwrap();
            let levels = SlamConfig::synthetic().tracking.levels_for(w);
            (FramePyramid::new(&frame.rgb, frame.depth.as_ref(), seq.camera(), levels), frame)
        };
        let (p640, _) = pyramid_of(640, 480);
        let (p320, f320) = pyramid_of(320, 240);
        assert_eq!(p640.levels.len(), 4);
        assert_eq!(aligned_levels(&p640, 320), 1..4);
        assert_eq!(aligned_levels(&p640, 640), 0..4);
        assert_eq!(aligned_levels(&p320, 320), 0..p320.levels.len());
        assert_eq!(aligned_levels(&p320, 10), p320.levels.len() - 1..p320.levels.len());
        // A render that is the frame itself: every pixel with depth is surface.
        let out = RenderOutput { color: f320.rgb.data().to_vec(), depth: f320.depth.as_ref().unwrap().data().to_vec(), opacity: vec![1.0; 320 * 240], ..Default::default() };
        let cfg = SlamConfig::synthetic().tracking;
        let (mut all, mut coarse) = (AlignScratch::default(), AlignScratch::default());
        let every = prepare(&mut all, &p320, &out, cfg.depth_opacity_min, cfg.gradient_mask, 0).unwrap();
        let from_one = prepare(&mut coarse, &p320, &out, cfg.depth_opacity_min, cfg.gradient_mask, 1).unwrap();
        assert_eq!(every, all.levels[0].reference.len(), "the surface count is the full level's reference");
        assert_eq!(from_one, every);
        assert!(coarse.levels[0].reference.is_empty() && coarse.levels[0].live.is_empty(), "level 0 is not aligned: nothing built for it");
        for l in 1..p320.levels.len() {
            assert_eq!(coarse.levels[l].reference.len(), all.levels[l].reference.len(), "level {l}");
            assert!(!coarse.levels[l].reference.is_empty() && coarse.levels[l].live.len() == all.levels[l].live.len());
        }
    }

    /// A render that covers too little of the frame (the camera turned away from the map) is
    /// no reference: the warm start declines, and the rasterizer's solve runs on every level.
    #[test]
    fn warm_start_declines_without_the_map_in_view() {
        let (cloud, pyramid, truth, view) = scene();
        let cfg = SlamConfig::synthetic().tracking;
        let away = Se3::exp([0.0, 0.0, 0.0, 0.0, std::f64::consts::PI, 0.0]) * truth;
        let mut out = RenderOutput::default();
        let mut s = AlignScratch::default();
        let target = crate::tracking::PoseTarget { cloud: &cloud, frame: &pyramid, cfg: &cfg, base_view: &view, surface: None };
        let got = warm_start(&mut CpuRasterizer::new(), &target, (away, [0.0; 2]), None, None, &mut out, &mut s).unwrap();
        let covered = out.opacity.iter().filter(|o| **o > cfg.depth_opacity_min).count() as f64 / out.opacity.len() as f64;
        assert!(covered < MIN_REFERENCE_FRACTION, "the test needs an empty view: {covered}");
        assert!(got.is_none());
    }

    /// The alignment's gradient `J^T W r` (the IRLS weights make it the robust cost's
    /// gradient) against central differences of its cost, in the twist's tangent space and
    /// the two exposure parameters; colour only, depth only and both, on both levels.
    /// Tolerance 1% of the gradient's norm (the interpolant's kinks put up to 0.3% there).
    /// Recorded mutations that fail it: the depth Jacobian without the opacity factor (8% of
    /// the norm), `dv/dtheta_z` dropped (3%), the `x^2 / z^2` term of `du/dtheta_y` dropped
    /// (8%), the colour Jacobian's sign flipped.
    #[test]
    fn gradient_matches_central_differences() {
        let (cloud, pyramid, truth, view) = scene();
        let reference = Se3::exp([0.004, -0.003, 0.004, 0.003, -0.002, 0.002]) * truth;
        let at = Se3::exp([-0.002, 0.001, 0.003, 0.001, 0.002, -0.001]) * reference;
        let expo = [0.02f32, -0.01];
        let mut out = RenderOutput::default();
        let mut raster = CpuRasterizer::new();
        raster.forward(&View { camera_from_world: reference, ..view }, &cloud, &mut out).unwrap();
        let mut failures = Vec::new();
        for color_weight in [1.0f32, 0.0, 0.9] {
            let mut cfg = SlamConfig::synthetic().tracking;
            cfg.color_weight = color_weight;
            let mut s = AlignScratch::default();
            assert!(prepare(&mut s, &pyramid, &out, cfg.depth_opacity_min, cfg.gradient_mask, 0).is_some());
            // Only reference pixels whose warp stays well inside the image and the live depth
            // at `at` (a residual that appears or vanishes within a step is a jump of the cost,
            // not something a derivative describes); this map renders nearly opaque, so
            // opacities from 0.6 to 1 exercise the depth residual's opacity factor.
            let rel = at * reference.inverse();
            for (level, a) in s.levels.iter_mut().enumerate() {
                let fl = &pyramid.levels[level];
                let (w, h) = (fl.rgb.width() as usize, fl.rgb.height() as usize);
                let k = fl.intrinsics;
                let depth = fl.depth.as_ref().unwrap();
                a.reference.retain(|rp| {
                    let p = rel.act(glam::DVec3::from_array(rp.point_in_reference.map(f64::from)));
                    let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
                    let inside = u >= 3.0 && u < (w - 4) as f64 && v >= 3.0 && v < (h - 4) as f64;
                    inside && (0..5).all(|dv| (0..5).all(|du| depth.get(u as u32 + du - 2, v as u32 + dv - 2) > 0.0))
                });
                for (i, rp) in a.reference.iter_mut().enumerate() {
                    rp.opacity *= 0.6 + 0.4 * ((i * 7919) % 101) as f32 / 100.0;
                }
            }
            for level in 0..pyramid.levels.len() {
                let mut problem = Alignment { frame: &pyramid, level, s: &mut s, cfg: &cfg, reference_from_world: reference, scales: None };
                let g = problem.linearise(at, expo).unwrap().unwrap().gradient();
                let norm = g.iter().map(|x| x * x).sum::<f64>().sqrt();
                let mut cost = |pose: Se3, e: [f32; 2]| problem.linearise(pose, e).unwrap().unwrap().cost();
                // Steps of 0.01-0.05 pixels: the interpolant's kinks at pixel borders stay a
                // small share of the pixels each difference straddles.
                let (eps_twist, eps_expo) = (1e-4, 1e-3);
                for k in 0..UNKNOWNS {
                    let fd = if k < 6 {
                        let mut tau = [0.0; 6];
                        tau[k] = eps_twist;
                        let plus = cost(Se3::exp(tau) * at, expo);
                        tau[k] = -eps_twist;
                        (plus - cost(Se3::exp(tau) * at, expo)) / (2.0 * eps_twist)
                    } else {
                        let (mut up, mut down) = (expo, expo);
                        up[k - 6] += eps_expo as f32;
                        down[k - 6] -= eps_expo as f32;
                        (cost(at, up) - cost(at, down)) / (2.0 * eps_expo)
                    };
                    // Relative to the gradient's norm: components near zero are compared at
                    // the scale of the others.
                    if !((g[k] - fd).abs() <= 0.01 * norm) {
                        failures.push(format!("colour weight {color_weight}, level {level}, unknown {k}: analytic {:.4e}, central differences {fd:.4e} (norm {norm:.3e})", g[k]));
                    }
                }
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }
}
