//! The rasterizer's pose problem: normal equations of the photometric and depth residuals from
//! a render with pose Jacobians, and a candidate's cost from a plain render, on the same row
//! tasks so that both give the same cost to the bit.

use super::TrackScratch;
use super::pyramid::FrameLevel;
use crate::losses::{DepthResidual, has_depth_residual, normalised_depth, residual_scales};
use crate::solve::{NormalEquations, PixelSums, PoseProblem, huber};
use crate::{SlamError, TrackingConfig};
use motiongs_core::{GaussianCloud, Rasterizer, RenderOutput, Se3, View};
use rayon::prelude::*;

/// The opacity weights and depth-valid pixels of a linearisation, for judging the next step.
#[derive(Default)]
pub(super) struct Linearisation {
    opacity: Vec<f32>,
    depth_valid: Vec<bool>,
    color_scale: f32,
    depth_scale: f32,
}

/// Rows of pixels each parallel task of the normal equations sums.
const ROWS_PER_TASK: usize = 8;

/// Renders with pose Jacobians at `view` and sums the normal equations; `None` when the
/// backend has no pose Jacobians.
pub(super) fn normal_equations<R: Rasterizer>(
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
        Some(r) => r.map_err(SlamError::raster)?,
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
                let (value, d) = match depth_weighting {
                    DepthResidual::Normalised => {
                        let (surface, inv) = normalised_depth(out.depth[i], out.opacity[i]);
                        let (dd, dop) = (&jac.depth[i], &jac.opacity[i]);
                        (surface, std::array::from_fn::<f32, 6, _>(|j| (dd[j] - surface * dop[j]) * inv))
                    }
                    DepthResidual::OpacityMask | DepthResidual::OpacityWeighted => (out.depth[i], jac.depth[i]),
                };
                let r = k * (value - td[i]);
                let row = [k * d[0], k * d[1], k * d[2], k * d[3], k * d[4], k * d[5], 0.0, 0.0];
                sums.add(&row, r, sd * depth_weighting.weight(out.opacity[i]), hd);
            }
        }
        *ne = sums.finish();
        ne.set_cost_at_previous_weights(previous.map_or(0.0, |p| cost_at_weights(p, out, level, exposure, cfg, rows, w) as f64));
    });
    let mut total = NormalEquations::ZERO;
    for p in &s.partial {
        total.add_assign(p);
    }
    // A level's first linearisation is judged by its own weights.
    Ok(Some(if s.previous.is_none() { total.with_fixed_weights() } else { total }))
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
            let r = cfg.depth_noise.scale(td[i]) * (cfg.depth_residual.rendered_depth(out.depth[i], out.opacity[i]) - td[i]);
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
    raster.forward(view, cloud, &mut s.out).map_err(SlamError::raster)?;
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

/// One pyramid level of the rasterizer's solve: renders with pose Jacobians.
pub(super) struct RasterLevel<'a, R> {
    pub(super) raster: &'a mut R,
    pub(super) cloud: &'a GaussianCloud,
    pub(super) level: &'a FrameLevel,
    pub(super) base_view: &'a View,
    pub(super) cfg: &'a TrackingConfig,
    pub(super) s: &'a mut TrackScratch,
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
        let (cloud, pyramid, truth, view) = super::super::align::tests::scene();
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
        let relative = (same - linearised.cost()).abs() / linearised.cost();
        assert!(relative < 1e-5, "cost at the linearised pose {same} against the robust cost {} ({relative:.1e})", linearised.cost());
        let plain = candidate_cost(&mut raster, &cloud, level, &v(other), expo, &cfg, &mut s).unwrap();
        let with_jacobians = normal_equations(&mut raster, &cloud, level, &v(other), expo, &cfg, &mut s).unwrap().unwrap();
        assert_eq!(plain.to_bits(), with_jacobians.cost_at_previous_weights().to_bits(), "{plain} against {}", with_jacobians.cost_at_previous_weights());
        assert!(plain != same, "the test needs two different poses");
    }

    /// The depth rows of the normal equations are the derivative of the robust cost: `J^T W r`
    /// against central differences of the cost at fixed weights (the linearisation's opacity
    /// and depth-valid pixels), for the unnormalised and the normalised depth (whose Jacobian
    /// is `(dD - (D / o) do) / o`), on the smooth cutoff. Depth only (`color_weight = 0`),
    /// the twist perturbed in the tangent space. A normalised Jacobian without its opacity term or its
    /// `1 / o`, or with the unnormalised value, fails it.
    #[test]
    fn depth_rows_match_central_differences_of_the_cost() {
        let (cloud, pyramid, truth, view) = super::super::align::tests::scene();
        // The coarsest level (40x30) keeps the smooth cutoff's every-Gaussian-every-pixel renders short.
        let level = pyramid.levels.last().unwrap();
        let at = Se3::exp([0.004, -0.003, 0.002, 0.002, -0.003, 0.001]) * truth;
        let mut raster = CpuRasterizer::new();
        let options = motiongs_core::RenderOptions { cutoff: motiongs_core::Cutoff::Smooth, ..view.options };
        let v = |pose| View { camera_from_world: pose, intrinsics: level.intrinsics, options, ..view };
        let mut failures = Vec::new();
        for mode in [DepthResidual::OpacityMask, DepthResidual::Normalised] {
            let mut cfg = crate::SlamConfig::synthetic().tracking;
            (cfg.color_weight, cfg.depth_residual, cfg.huber_depth) = (0.0, mode, 0.05);
            let mut s = TrackScratch::default();
            let g = normal_equations(&mut raster, &cloud, level, &v(at), [0.0; 2], &cfg, &mut s).unwrap().unwrap().gradient();
            s.accept_linearisation();
            let h = 1e-4;
            for k in 0..6 {
                let mut e = [0.0; 6];
                e[k] = h;
                let plus = candidate_cost(&mut raster, &cloud, level, &v(Se3::exp(e) * at), [0.0; 2], &cfg, &mut s).unwrap();
                e[k] = -h;
                let minus = candidate_cost(&mut raster, &cloud, level, &v(Se3::exp(e) * at), [0.0; 2], &cfg, &mut s).unwrap();
                let fd = (plus - minus) / (2.0 * h);
                if (fd - g[k]).abs() > 0.01 * fd.abs().max(g[k].abs()) + 1e-4 {
                    failures.push(format!("{mode:?} twist {k}: {} against {fd}", g[k]));
                }
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
    }
}
