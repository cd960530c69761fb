//! Mapping: map growth from information keyframes, joint optimisation of the window poses and
//! the Gaussians with Adam, the compact mask, densification and pruning, colour refinement and
//! the final refinement.
//!
//! A joint-optimisation iteration sums the gradients of a batch of views and takes one Adam
//! step: the newest keyframe and, by default, two more drawn from the rest of the window and
//! `random_older` older keyframes (`mapping.views_per_iteration`; 0 renders the whole batch,
//! as MonoGS). Rendering ten views for one step spent most of the system's time re-fitting
//! keyframes the map already fits; more, cheaper steps reach the same quality sooner.
//!
//! Monocular keyframes first run the window's photometric bundle adjustment
//! ([`crate::photo_ba`]), which moves the window's poses, then the depth search with those
//! poses; the search's depths grow the map and are the keyframe's depth term.
//!
//! Compaction. The compact mask (Compact-3DGS) runs through the keyframes' optimisation and the
//! final refinement's first `mapping.final_mask_fraction`; at that point the masked-out
//! Gaussians are dropped, the masks discarded, and so are the Gaussians whose largest
//! contribution to a keyframe, the sum of their blending weight `alpha * T` over its pixels
//! (LightGaussian's significance), is below `mapping.prune_contribution` of its pixels; the rest of
//! the refinement lets the remaining Gaussians make up for them. The mask's straight-through
//! gradient is about zero wherever opacity and scales are converged (it multiplies both), so
//! in our ~10^3 iterations its loss decides alone and prunes few Gaussians at its weight, and
//! many, important ones too, at larger weights; the contribution measures what a Gaussian
//! adds to the images. MaskGaussian's existence mask, whose gradient does see redundancy (a
//! masked-out Gaussian's logit gets the gradient of putting it back), compacted less per dB
//! than a higher contribution threshold within a run's ~10^3 iterations; it is not on main
//! (BENCHMARKS.md, "What compacts the map"; branch `exp/existence-mask`).

use crate::losses::{DepthResidual, ImageGrads, LossTarget, LossWeights, Rendered, SsimScratch, photometric_depth_loss, scale_regulariser, ssim_loss_grad};
use crate::solve::Adam;
use crate::loop_closure::{LoopCloser, LoopEvent, LoopStats};
use crate::{LoopConfig, MappingConfig, Mode, SlamError, TrackingConfig};
use motiongs_core::{
    DepthImage, GaussianAdam, GaussianCloud, GaussianGrads, Intrinsics, LearningRates, MaskMode, Optimizer,
    Rasterizer, RenderOutput, RgbImage, Se3, SplitMix64, View, sigmoid,
};
use glam::Vec3;
use rayon::prelude::*;
use std::ops::Range;
use std::collections::HashMap;

mod densify;
mod grow;
mod window_ba;

pub use grow::knn_mean_distance;

/// Gaussians per parallel task of the densification statistics.
const STATS_CHUNK: usize = 4096;

/// A keyframe as mapping keeps it.
#[derive(Debug, Clone)]
pub struct Keyframe {
    /// Frame index in the sequence.
    pub frame: usize,
    /// Timestamp.
    pub timestamp: f64,
    /// `T_cw`, refined by mapping.
    pub camera_from_world: Se3,
    /// Colour.
    pub rgb: RgbImage,
    /// Depth (RGB-D mode).
    pub depth: Option<DepthImage>,
    /// Affine exposure `(a, b)` found by tracking.
    pub exposure: [f32; 2],
    /// Monocular: an image that is not a keyframe, with its pose, that the depth search of this
    /// keyframe matches against beside earlier keyframes (the bootstrap's second view).
    pub stereo_partner: Option<Box<StereoPartner>>,
    /// Monocular: the depth search's estimates (0 where it gave none), which mapping fills
    /// when the keyframe joins and uses as a depth term; callers leave it `None`.
    pub estimated_depth: Option<DepthImage>,
}

/// A second view for the monocular depth search of one keyframe.
#[derive(Debug, Clone)]
pub struct StereoPartner {
    /// Colour.
    pub rgb: RgbImage,
    /// `T_cw`, in the map's frame and scale.
    pub camera_from_world: Se3,
}

/// Counters mapping reports.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct MappingStats {
    /// Gaussians added by growth.
    pub grown: usize,
    /// Gaussians added by cloning and splitting.
    pub densified: usize,
    /// Gaussians pruned (all reasons).
    pub pruned: usize,
    /// Of those, pruned because their mask switched off.
    pub pruned_by_mask: usize,
    /// Of those, pruned at the end of the final refinement's masked phase because no keyframe
    /// saw enough of them (`mapping.prune_contribution`).
    pub pruned_by_contribution: usize,
    /// Densifications that had more candidates than `mapping.max_gaussians` left room for
    /// (the strongest gradients were taken).
    pub densify_deferred: usize,
    /// Joint-optimisation iterations run.
    pub iterations: usize,
    /// Keyframes whose joint optimisation stopped at `mapping.seconds_per_keyframe`.
    pub budget_stops: usize,
    /// Monocular: pixels the depth search looked at (growth candidates and the depth term's
    /// grid).
    pub depth_searched: usize,
    /// Monocular: of those, pixels it gave a depth.
    pub depth_found: usize,
    /// Monocular: window bundle adjustments run.
    pub bundle_adjustments: usize,
    /// Monocular: seconds they took (point selection included).
    pub bundle_adjustment_seconds: f64,
}

/// The mapper, generic over the rasterizer backend.
pub struct Mapper<R: Rasterizer> {
    raster: R,
    cfg: MappingConfig,
    mode: Mode,
    intrinsics: Intrinsics,
    base_view: View,
    /// The map.
    pub cloud: GaussianCloud,
    adam: GaussianAdam,
    /// Every information keyframe so far.
    pub keyframes: Vec<Keyframe>,
    /// Indices into `keyframes` of the current window, oldest first: derived from the window
    /// the session owns and sends with each keyframe.
    window: Vec<usize>,
    pose_adam: HashMap<usize, Adam<6>>,
    pose_lr: [f64; 6],
    rng: SplitMix64,
    /// Keyframes still to visit in the current pass of the colour refinement.
    refine_order: Vec<usize>,
    extent: f32,
    grad_accum: Vec<f32>,
    grad_count: Vec<u32>,
    max_radius: Vec<f32>,
    out: RenderOutput,
    grads: GaussianGrads,
    total: GaussianGrads,
    /// The loss's gradients with respect to the render.
    d_image: ImageGrads,
    exposed: Vec<f32>,
    ssim: SsimScratch,
    since_refine: usize,
    /// Counters.
    pub stats: MappingStats,
    /// The loop-closure stage, when it runs.
    loops: Option<LoopCloser>,
    /// Loop corrections since the session last took them: one list per closure, each with
    /// every keyframe in order.
    corrections: Vec<Vec<KeyframeCorrection>>,
}

/// A keyframe moved by a loop closure: its `camera_from_world` before and after. The session
/// moves the frames tracked after it (up to the next keyframe) with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframeCorrection {
    /// The keyframe's frame.
    pub frame: usize,
    /// Its pose before the correction.
    pub old: Se3,
    /// Its pose after.
    pub new: Se3,
}

/// How a loss treats a keyframe.
#[derive(Clone, Copy, PartialEq)]
enum Objective {
    /// L1 colour (+ depth).
    Joint,
    /// `(1 - l1) L1 + l1 (1 - SSIM)` colour refinement.
    ColorRefine,
}

impl<R: Rasterizer> Mapper<R> {
    /// An empty map. `tracking_lr` are the tracking pose rates `(translation, rotation)`.
    pub fn new(raster: R, cfg: MappingConfig, mode: Mode, intrinsics: Intrinsics, base_view: View, tracking_lr: (f64, f64), seed: u64) -> Self {
        let (cloud, adam) = Self::empty_map(&cfg);
        let f = cfg.pose_lr_fraction;
        let (t, r) = (tracking_lr.0 * f, tracking_lr.1 * f);
        Self {
            raster,
            cfg,
            mode,
            intrinsics,
            base_view,
            cloud,
            adam,
            keyframes: Vec::new(),
            window: Vec::new(),
            pose_adam: HashMap::new(),
            pose_lr: [t, t, t, r, r, r],
            rng: SplitMix64::new(seed),
            refine_order: Vec::new(),
            extent: 1.0,
            grad_accum: Vec::new(),
            grad_count: Vec::new(),
            max_radius: Vec::new(),
            out: RenderOutput::default(),
            grads: GaussianGrads::default(),
            total: GaussianGrads::default(),
            d_image: ImageGrads::default(),
            exposed: Vec::new(),
            ssim: SsimScratch::default(),
            since_refine: 0,
            stats: MappingStats::default(),
            loops: None,
            corrections: Vec::new(),
        }
    }

    /// Runs the loop-closure stage after each keyframe, with its settings and the tracker's
    /// (its verification aligns as tracking does). Before the first keyframe only: the stage records which keyframe grows which Gaussians.
    pub fn enable_loop_closure(&mut self, cfg: LoopConfig, tracking: TrackingConfig) {
        assert!(self.keyframes.is_empty(), "loop closure starts with the map");
        self.loops = Some(LoopCloser::new(cfg, tracking));
    }

    /// The loop-closure stage's counters and events (`enabled: false` when it does not run).
    pub fn loop_stats(&self) -> LoopStats {
        self.loops.as_ref().map(|l| l.stats().clone()).unwrap_or_default()
    }

    /// The keyframes loop closures moved since the last call: one list per closure, oldest
    /// first, each with every keyframe in order.
    pub fn take_corrections(&mut self) -> Vec<Vec<KeyframeCorrection>> {
        std::mem::take(&mut self.corrections)
    }

    /// The loop-closure stage's events since the last call, in order (each also stays in
    /// [`Mapper::loop_stats`]); none when the stage does not run.
    pub fn take_loop_events(&mut self) -> Vec<LoopEvent> {
        self.loops.as_mut().map(LoopCloser::take_new_events).unwrap_or_default()
    }

    /// Discards the map and every keyframe (a monocular re-initialisation): the next keyframe
    /// starts a new map as the first one did. The counters and the random stream go on.
    pub fn reset(&mut self) {
        (self.cloud, self.adam) = Self::empty_map(&self.cfg);
        self.keyframes.clear();
        self.window.clear();
        self.pose_adam.clear();
        self.refine_order.clear();
        self.extent = 1.0;
        self.grad_accum.clear();
        self.grad_count.clear();
        self.max_radius.clear();
        self.since_refine = 0;
        if let Some(l) = &mut self.loops {
            l.reset();
        }
        self.corrections.clear();
    }

    /// The map before the first keyframe, and its optimiser (rates for a unit scene extent
    /// until the first keyframe gives one).
    fn empty_map(cfg: &MappingConfig) -> (GaussianCloud, GaussianAdam) {
        let mask = if cfg.mask { MaskMode::Masked } else { MaskMode::Unmasked };
        let cloud = GaussianCloud::new(0, mask);
        let adam = GaussianAdam::new(&cloud, Self::rates(cfg, 1.0));
        (cloud, adam)
    }

    fn rates(cfg: &MappingConfig, extent: f32) -> LearningRates {
        LearningRates {
            means: cfg.lr_means * extent,
            log_scales: cfg.lr_scales,
            rotations: cfg.lr_rotation,
            opacity_logits: cfg.lr_opacity,
            sh_dc: cfg.lr_color,
            sh_rest: cfg.lr_color / 20.0,
            mask_logits: cfg.lr_mask,
        }
    }

    fn view_of(&self, kf: &Keyframe) -> View {
        View { camera_from_world: kf.camera_from_world, intrinsics: self.intrinsics, ..self.base_view }
    }

    /// Adds an information keyframe, grows the map and optimises over `window`: the frame
    /// indices of the window's members after adding `kf`, oldest first (the session owns the
    /// window; members that are not keyframes here are ignored).
    pub fn add_keyframe(&mut self, kf: Keyframe, window: &[usize]) -> Result<(), SlamError> {
        let first = self.keyframes.is_empty();
        self.keyframes.push(kf);
        let idx = self.keyframes.len() - 1;
        self.window = window.iter().filter_map(|f| self.keyframes.iter().position(|k| k.frame == *f)).collect();
        if self.window.last() != Some(&idx) {
            self.window.retain(|&i| i != idx);
            self.window.push(idx);
        }
        if self.mode == Mode::Mono && self.cfg.mono_ba_iterations > 0 {
            self.adjust_window();
        }
        if let Some(l) = &mut self.loops {
            l.keyframe_joins(self.cloud.next_lineage_id());
        }
        self.grow(idx)?;
        if first {
            // Scene extent from the first map: 3DGS scales position rates by it.
            let depth_extent = self.median_depth(idx).unwrap_or(self.cfg.mono_initial_depth);
            self.extent = depth_extent.max(0.5);
            self.adam.lr = Self::rates(&self.cfg, self.extent);
        }
        let iters = if first { self.cfg.iterations * 2 } else { self.cfg.iterations };
        self.optimise(0..iters, Objective::Joint, true, iters)?;
        self.since_refine += 1;
        if self.cfg.color_refine_every > 0 && self.since_refine >= self.cfg.color_refine_every {
            self.since_refine = 0;
            self.optimise(0..self.cfg.color_refine_iterations, Objective::ColorRefine, false, self.cfg.color_refine_iterations)?;
        }
        self.close_loops()
    }

    /// The loop-closure stage after a keyframe: on a verified loop the keyframes take the pose
    /// graph's poses, every Gaussian moves with the keyframe that grew it, and a short joint
    /// optimisation follows.
    fn close_loops(&mut self) -> Result<(), SlamError> {
        let Some(stage) = &mut self.loops else {
            return Ok(());
        };
        let Some(solved) = stage.after_keyframe(&self.keyframes, self.intrinsics)? else {
            return Ok(());
        };
        let start = std::time::Instant::now();
        let old: Vec<Se3> = self.keyframes.iter().map(|kf| kf.camera_from_world.inverse()).collect();
        let anchors: Vec<usize> = self.cloud.ids().iter().map(|&id| stage.anchor(id)).collect();
        crate::loop_closure::follow_corrections(&mut self.cloud, &anchors, &old, &solved);
        let mut moved = Vec::with_capacity(self.keyframes.len());
        for (kf, world_from_camera) in self.keyframes.iter_mut().zip(&solved) {
            let new = world_from_camera.inverse();
            moved.push(KeyframeCorrection { frame: kf.frame, old: kf.camera_from_world, new });
            kf.camera_from_world = new;
        }
        self.corrections.push(moved);
        let iterations = stage.refine_iterations();
        stage.add_seconds(start.elapsed().as_secs_f64());
        self.optimise(0..iterations, Objective::Joint, true, 0)
    }

    /// One loss evaluation and backward on keyframe `idx`; gradients added to `self.total`,
    /// the pose gradient returned.
    fn step_keyframe(&mut self, idx: usize, objective: Objective) -> Result<[f64; 6], SlamError> {
        let kf = &self.keyframes[idx];
        let view = View { camera_from_world: kf.camera_from_world, intrinsics: self.intrinsics, ..self.base_view };
        self.raster.forward(&view, &self.cloud, &mut self.out).map_err(SlamError::raster)?;
        let gain = kf.exposure[0].exp();
        self.exposed.clear();
        self.exposed.extend(self.out.color.iter().map(|c| gain * c + kf.exposure[1]));
        let exposed = &self.exposed;
        let rendered = Rendered { color: exposed, depth: &self.out.depth, opacity: &self.out.opacity };
        let depth = match self.mode {
            Mode::Rgbd => kf.depth.as_ref(),
            Mode::Mono => kf.estimated_depth.as_ref(),
        }
        .map(|d| d.data());
        let (w, h) = (self.intrinsics.width as usize, self.intrinsics.height as usize);
        match objective {
            Objective::Joint => {
                let lw = LossWeights { color_weight: self.cfg.color_weight, opacity_weighted: false, depth_opacity_min: -1.0, depth: DepthResidual::OpacityMask };
                photometric_depth_loss(rendered, LossTarget { rgb: kf.rgb.data(), depth, color_mask: None }, &lw, &mut self.d_image);
            }
            Objective::ColorRefine => {
                let l1 = self.cfg.ssim_weight;
                let lw = LossWeights { color_weight: 1.0, opacity_weighted: false, depth_opacity_min: -1.0, depth: DepthResidual::OpacityMask };
                photometric_depth_loss(rendered, LossTarget { rgb: kf.rgb.data(), depth: None, color_mask: None }, &lw, &mut self.d_image);
                self.d_image.color.iter_mut().for_each(|g| *g *= 1.0 - l1);
                ssim_loss_grad(exposed, kf.rgb.data(), w, h, l1, &mut self.d_image.color, &mut self.ssim);
            }
        }
        self.d_image.color.iter_mut().for_each(|g| *g *= gain);
        let twist = self.raster.backward(&view, &self.cloud, &self.d_image.output_grads(), &mut self.grads).map_err(SlamError::raster)?;
        self.total.add_assign(&self.grads);
        // Densification statistics: screen-space gradient of the means.
        let rot = kf.camera_from_world.rotation.matrix().as_mat3();
        let t = kf.camera_from_world.translation.as_vec3();
        // dL/du = dL/dx_c * z / fx (pixels), then NDC units (times W/2, H/2) as 3DGS thresholds.
        let (fx, fy) = (self.intrinsics.fx as f32, self.intrinsics.fy as f32);
        let (half_w, half_h) = (0.5 * self.intrinsics.width as f32, 0.5 * self.intrinsics.height as f32);
        // Per Gaussian, so in parallel chunks with the serial result.
        assert!(self.grad_accum.len() == self.cloud.len() && self.grad_count.len() == self.cloud.len() && self.max_radius.len() == self.cloud.len(), "densification statistics follow the cloud");
        let (means, grad_means, radii) = (self.cloud.means(), &self.grads.means, &self.out.radii);
        let stats = self.grad_accum.par_chunks_mut(STATS_CHUNK).zip(self.grad_count.par_chunks_mut(STATS_CHUNK)).zip(self.max_radius.par_chunks_mut(STATS_CHUNK));
        stats.enumerate().for_each(|(c, ((accum, count), max_radius))| {
            for (k, ((accum, count), max_radius)) in accum.iter_mut().zip(count).zip(max_radius).enumerate() {
                let i = c * STATS_CHUNK + k;
                let r = radii[i];
                if r > 0.0 {
                    let p = rot * Vec3::from_array(means[i]) + t;
                    let g = rot * Vec3::from_array(grad_means[i]);
                    let (gu, gv) = (g.x * p.z / fx * half_w, g.y * p.z / fy * half_h);
                    *accum += (gu * gu + gv * gv).sqrt();
                    *count += 1;
                    *max_radius = max_radius.max(r);
                }
            }
        });
        Ok(twist)
    }

    /// The steps `iterations` of a schedule of `objective`; densification and pruning every
    /// `densify_every` iterations of the schedule among its first `densify_until`.
    fn optimise(&mut self, iterations: Range<usize>, objective: Objective, poses: bool, densify_until: usize) -> Result<(), SlamError> {
        if self.cloud.is_empty() {
            return Ok(());
        }
        let start = std::time::Instant::now();
        let budget = (poses && self.cfg.seconds_per_keyframe > 0.0).then_some(self.cfg.seconds_per_keyframe);
        for it in iterations {
            if budget.is_some_and(|b| start.elapsed().as_secs_f64() >= b) {
                self.stats.budget_stops += 1;
                break;
            }
            let mut ids = self.window.clone();
            let older: Vec<usize> = (0..self.keyframes.len()).filter(|i| !ids.contains(i)).collect();
            match objective {
                Objective::Joint => {
                    for _ in 0..self.cfg.random_older.min(older.len()) {
                        ids.push(older[self.rng.below(older.len())]);
                    }
                    if self.cfg.views_per_iteration > 0 {
                        draw_views(&mut ids, self.window.len() - 1, self.cfg.views_per_iteration, &mut self.rng);
                    }
                }
                Objective::ColorRefine => ids = vec![self.next_refine_view()],
            }
            self.total.reset_for(&self.cloud);
            let newest: Vec<usize> = self.window.iter().rev().take(self.cfg.optimised_poses).copied().collect();
            for &idx in &ids {
                let twist = self.step_keyframe(idx, objective)?;
                // The first keyframe fixes the gauge.
                if poses && idx != 0 && newest.contains(&idx) {
                    self.update_pose(idx, &twist);
                }
            }
            self.add_regularisers(ids.len() as f32);
            self.adam.step(&mut self.cloud, &self.total);
            self.stats.iterations += 1;
            if self.cfg.densify_every > 0 && it < densify_until && (it + 1) % self.cfg.densify_every == 0 {
                self.densify_and_prune()?;
            }
        }
        Ok(())
    }

    fn update_pose(&mut self, idx: usize, g: &[f64; 6]) {
        let tau = self.pose_adam.entry(idx).or_insert_with(Adam::new).step(g, &self.pose_lr);
        if tau.iter().all(|x| x.is_finite()) {
            let kf = &mut self.keyframes[idx];
            kf.camera_from_world = Se3::exp(tau) * kf.camera_from_world;
        }
    }

    /// Scale regulariser (`mapping.scale_regulariser`) and compact-mask loss (scaled like one keyframe's loss per
    /// keyframe in the batch).
    fn add_regularisers(&mut self, batch: f32) {
        let n = self.cloud.len() as f32;
        let beta = self.cfg.isotropic_weight * batch / n;
        scale_regulariser(self.cfg.scale_regulariser, self.cloud.log_scales(), beta, &mut self.total.log_scales);
        if let Some(masks) = self.cloud.mask_logits() {
            let lambda = self.cfg.mask_weight * batch / n;
            for (g, b) in self.total.mask_logits.iter_mut().zip(masks) {
                let s = sigmoid(*b);
                *g += lambda * s * (1.0 - s);
            }
        }
    }

    /// The keyframe of the next colour-refinement iteration (see [`next_in_passes`]).
    fn next_refine_view(&mut self) -> usize {
        next_in_passes(&mut self.refine_order, self.keyframes.len(), &mut self.rng)
    }

    /// The final refinement: colour refinement over all keyframes, then redundant (masked-out)
    /// Gaussians are dropped and the masks discarded.
    pub fn final_refine(&mut self) -> Result<(), SlamError> {
        self.window = (0..self.keyframes.len()).collect();
        let densify_until = (self.cfg.final_iterations as f64 * self.cfg.final_densify_fraction as f64).round() as usize;
        let n = self.cfg.final_iterations;
        let masked = ((n as f64 * self.cfg.final_mask_fraction as f64).round() as usize).min(n);
        self.optimise(0..masked, Objective::ColorRefine, false, densify_until)?;
        self.drop_masks();
        self.prune_by_contribution()?;
        self.optimise(masked..n, Objective::ColorRefine, false, densify_until)?;
        Ok(())
    }

    /// Refined poses of every information keyframe: `(frame, T_cw)`.
    pub fn poses(&self) -> Vec<(usize, Se3)> {
        self.keyframes.iter().map(|k| (k.frame, k.camera_from_world)).collect()
    }

    /// Renders the map from a pose (for evaluation).
    pub fn render(&mut self, camera_from_world: Se3, out: &mut RenderOutput) -> Result<(), SlamError> {
        let view = View { camera_from_world, intrinsics: self.intrinsics, ..self.base_view };
        self.raster.forward(&view, &self.cloud, out).map_err(SlamError::raster)
    }
}

/// Keeps `views` of `ids`: the one at `keep` (the newest keyframe, whose region mapping has
/// just grown) and a uniform draw without replacement of the others (a partial Fisher-Yates
/// shuffle), in the drawn order with the kept one last. Fewer than `views` are all kept.
fn draw_views(ids: &mut Vec<usize>, keep: usize, views: usize, rng: &mut SplitMix64) {
    assert!(views > 0 && keep < ids.len(), "a draw keeps at least the newest keyframe");
    if ids.len() <= views {
        return;
    }
    let last = ids.len() - 1;
    ids.swap(keep, last);
    for k in 0..views - 1 {
        let j = k + rng.below(last - k);
        ids.swap(k, j);
    }
    ids.swap(views - 1, last);
    ids.truncate(views);
}

/// The next of `0..n` in passes that visit each once in a random order, then again in a new
/// order (3DGS's view schedule); `pending` holds what the current pass has left. Drawing with
/// replacement instead left some keyframes seen twice as often as others in a short
/// refinement (textured room, three seeds: 0.19 dB lower PSNR).
fn next_in_passes(pending: &mut Vec<usize>, n: usize, rng: &mut SplitMix64) -> usize {
    assert!(n > 0, "a pass over no keyframes");
    if pending.is_empty() {
        pending.extend(0..n);
        // Fisher-Yates.
        for i in (1..n).rev() {
            pending.swap(i, rng.below(i + 1));
        }
    }
    pending.pop().expect("refilled above")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::photo_ba;
    use motiongs_core::Gaussian;

    /// A mapper over `gaussians` with a keyframe at each of `camera_from_world`, 96x96, focal
    /// length 100 px.
    fn mapper_with_views(gaussians: &[Gaussian], camera_from_world: &[Se3]) -> Mapper<motiongs_raster_cpu::CpuRasterizer> {
        let k = Intrinsics { width: 96, height: 96, fx: 100.0, fy: 100.0, cx: 47.5, cy: 47.5 };
        let cfg = MappingConfig { mask: false, ..crate::SlamConfig::synthetic().mapping };
        let mut m = Mapper::new(motiongs_raster_cpu::CpuRasterizer::new(), cfg, Mode::Rgbd, k, View::new(Se3::IDENTITY, k), (0.001, 0.003), 0);
        m.cloud = GaussianCloud::from_gaussians(gaussians, MaskMode::Unmasked).unwrap();
        m.adam = GaussianAdam::new(&m.cloud, Mapper::<motiongs_raster_cpu::CpuRasterizer>::rates(&m.cfg, 1.0));
        let n = m.cloud.len();
        (m.grad_accum, m.grad_count, m.max_radius) = (vec![0.0; n], vec![0; n], vec![0.0; n]);
        for (frame, &camera_from_world) in camera_from_world.iter().enumerate() {
            let kf = Keyframe { frame, timestamp: frame as f64, camera_from_world, rgb: RgbImage::new(96, 96), depth: None, exposure: [0.0; 2], stereo_partner: None, estimated_depth: None };
            m.keyframes.push(kf);
        }
        m
    }

    /// A window longer than one adjustment can take gives it its newest members: no panic,
    /// and the members before them keep their poses.
    #[test]
    fn a_window_longer_than_the_adjustment_takes_adjusts_its_newest_members() {
        let n = photo_ba::MAX_FRAMES + 6;
        let poses: Vec<Se3> = (0..n).map(|f| Se3::exp([0.002 * f as f64, 0.0, 0.0, 0.0, 0.0005 * f as f64, 0.0])).collect();
        let mut m = mapper_with_views(&[], &poses);
        (m.cfg.mono_ba_iterations, m.cfg.mono_ba_points) = (2, 4);
        for kf in &mut m.keyframes {
            for (i, px) in kf.rgb.data_mut().chunks_exact_mut(3).enumerate() {
                let (x, y) = ((i % 96) as f32, (i / 96) as f32);
                px.fill(0.5 + 0.2 * (0.7 * x).sin() * (0.45 * y).cos() + 0.1 * (0.23 * x + 0.31 * y).sin());
            }
            kf.estimated_depth = Some(DepthImage::from_vec(96, 96, vec![2.0; 96 * 96]).unwrap());
        }
        m.window = (0..n).collect();
        m.adjust_window();
        assert_eq!(m.stats.bundle_adjustments, 1);
        // The oldest member the adjustment takes is held too.
        for (i, kf) in m.keyframes.iter().enumerate().take(n - photo_ba::MAX_FRAMES + 1) {
            assert!(kf.camera_from_world.log() == poses[i].log(), "keyframe {i} moved");
        }
        assert!(m.keyframes[n - photo_ba::MAX_FRAMES + 1..].iter().zip(&poses[n - photo_ba::MAX_FRAMES + 1..]).any(|(kf, p)| kf.camera_from_world.log() != p.log()), "the adjustment moved nothing");
    }

    /// A lone Gaussian contributes its screen-space integral `opacity * 2 pi sigma^2` pixels,
    /// whatever its colour (black is clamped at 0 in the render, not in the probe), and the
    /// score is the largest over the keyframes (not their sum, not the last one); one hidden
    /// behind an opaque Gaussian contributes almost nothing and is the one pruned.
    #[test]
    fn contributions_are_blending_weight_sums_and_prune_the_hidden() {
        // sigma 0.2 m at 2 m: 10 px on screen.
        let lone = Gaussian::isotropic([0.0, 0.0, 2.0], 0.2, 0.5, [0.0, 0.0, 0.0]);
        let expected = 0.5 * std::f32::consts::TAU * 100.0;
        // Seen twice, then from a camera it is behind (4 m along +z: the Gaussian at -2 m).
        let behind = Se3::exp([0.0, 0.0, -4.0, 0.0, 0.0, 0.0]);
        let mut m = mapper_with_views(std::slice::from_ref(&lone), &[Se3::IDENTITY, Se3::IDENTITY, behind]);
        let c = m.max_contributions().unwrap();
        assert!((c[0] / expected - 1.0).abs() < 0.02, "contribution {} px, closed form {expected} px", c[0]);

        let front = Gaussian::isotropic([0.0, 0.0, 2.0], 0.3, 0.99, [0.8, 0.2, 0.2]);
        let hidden = Gaussian::isotropic([0.0, 0.0, 3.0], 0.02, 0.9, [0.2, 0.8, 0.2]);
        let aside = Gaussian::isotropic([0.6, 0.0, 2.0], 0.02, 0.9, [0.2, 0.2, 0.8]);
        let mut m = mapper_with_views(&[front.clone(), hidden, aside.clone()], &[Se3::IDENTITY]);
        let c = m.max_contributions().unwrap();
        assert!(c[1] < 0.1 && c[2] > 1.0 && c[0] > 100.0, "front, hidden, aside: {c:?}");
        // One pixel of the 96x96 image.
        m.cfg.prune_contribution = 1.0 / (96.0 * 96.0);
        m.prune_by_contribution().unwrap();
        assert_eq!(m.cloud.len(), 2);
        assert_eq!((m.cloud.means()[0], m.cloud.means()[1]), (front.mean, aside.mean));
        assert_eq!(m.stats.pruned_by_contribution, 1);
    }

    /// Under `max_gaussians`, densification takes the strongest gradients up to the budget and
    /// counts the deferral; without a budget every candidate is taken.
    #[test]
    fn densification_stops_at_the_gaussian_budget() {
        // Six small Gaussians (clones, not splits), all above the threshold, gradients 1..6.
        let g: Vec<Gaussian> = (0..6).map(|i| Gaussian::isotropic([0.1 * i as f32, 0.0, 2.0], 0.001, 0.9, [0.5; 3])).collect();
        let run = |budget: usize| {
            let mut m = mapper_with_views(&g, &[Se3::IDENTITY]);
            m.cfg.max_gaussians = budget;
            m.extent = 1.0;
            for i in 0..6 {
                (m.grad_accum[i], m.grad_count[i]) = (1.0 * (i + 1) as f32, 1);
            }
            m.densify_and_prune().unwrap();
            let mut xs: Vec<i32> = m.cloud.means().iter().map(|p| (10.0 * p[0]).round() as i32).collect();
            xs.sort_unstable();
            (xs, m.stats.densify_deferred)
        };
        // Room for two more: the clones of the two strongest (x = 0.4 and 0.5).
        assert_eq!(run(8), (vec![0, 1, 2, 3, 4, 4, 5, 5], 1));
        assert_eq!(run(0), (vec![0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5], 0));
        assert_eq!(run(6), (vec![0, 1, 2, 3, 4, 5], 1));
    }

    /// A draw keeps the newest keyframe and `views - 1` distinct others, every other keyframe
    /// as often as the rest (within sampling noise), and leaves short batches alone.
    #[test]
    fn a_view_draw_keeps_the_newest_and_samples_the_rest_uniformly() {
        let mut rng = SplitMix64::new(3);
        let mut seen = [0usize; 10];
        let draws = 6000;
        for _ in 0..draws {
            // A window of 8 (newest: 17, at position 7) and two older keyframes.
            let mut ids = vec![10, 11, 12, 13, 14, 15, 16, 17, 2, 5];
            draw_views(&mut ids, 7, 3, &mut rng);
            assert_eq!(ids.len(), 3, "{ids:?}");
            assert_eq!(ids[2], 17, "the newest keyframe is always rendered: {ids:?}");
            assert!(ids[0] != ids[1] && ids[..2].iter().all(|&i| i != 17), "without replacement: {ids:?}");
            for &i in &ids[..2] {
                seen[[10, 11, 12, 13, 14, 15, 16, 17, 2, 5].iter().position(|&k| k == i).expect("drawn from the batch")] += 1;
            }
        }
        // 9 others, 2 a draw: each expected 6000 * 2 / 9 = 1333 times (sd about 33).
        let expected = draws as f64 * 2.0 / 9.0;
        let off: Vec<(usize, usize)> = seen.iter().enumerate().filter(|&(k, &n)| k != 7 && (n as f64 - expected).abs() > 0.1 * expected).map(|(k, &n)| (k, n)).collect();
        assert!(off.is_empty(), "uniform over the others ({expected:.0} each): {seen:?}");
        let mut short = vec![4, 9];
        draw_views(&mut short, 1, 3, &mut rng);
        assert_eq!(short, vec![4, 9], "a batch no longer than the draw is kept whole");
    }

    /// Each pass visits every keyframe exactly once, the passes differ in order, and a pass
    /// started before keyframes were added ends before the new ones join.
    #[test]
    fn refinement_passes_visit_every_keyframe_once_in_new_orders() {
        let (mut pending, mut rng) = (Vec::new(), SplitMix64::new(7));
        let mut passes = Vec::new();
        for _ in 0..4 {
            let mut pass: Vec<usize> = (0..9).map(|_| next_in_passes(&mut pending, 9, &mut rng)).collect();
            let order = pass.clone();
            pass.sort_unstable();
            assert_eq!(pass, (0..9).collect::<Vec<_>>(), "one pass visits each keyframe once: {order:?}");
            passes.push(order);
        }
        assert!(passes.windows(2).any(|w| w[0] != w[1]), "passes are shuffled anew: {passes:?}");
        assert_ne!(passes[0], (0..9).rev().collect::<Vec<_>>(), "the order is shuffled");
        let first = next_in_passes(&mut pending, 3, &mut rng);
        let rest: Vec<usize> = (0..2).map(|_| next_in_passes(&mut pending, 5, &mut rng)).collect();
        assert!(first < 3 && rest.iter().all(|&k| k < 3), "the pass over 3 keyframes finishes first: {first} {rest:?}");
        assert!(rest.iter().all(|&k| k != first), "no keyframe twice in a pass");
    }
}
