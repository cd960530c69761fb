//! Densification (clone and split by accumulated view-space gradient), pruning by opacity,
//! size and mask, and the compaction's prune by contribution.

use super::Mapper;
use crate::SlamError;
use glam::DVec3;
use motiongs_core::{GaussianCloud, MaskMode, Optimizer, OutputGrads, Rasterizer, SH_C0, retain_flagged, sigmoid};

impl<R: Rasterizer> Mapper<R> {
    pub(super) fn densify_and_prune(&mut self) -> Result<(), SlamError> {
        let n = self.cloud.len();
        let extent = self.extent;
        let mut extra = GaussianCloud::new(self.cloud.sh_degree(), if self.cloud.mask_logits().is_some() { MaskMode::Masked } else { MaskMode::Unmasked });
        let mut split_src = vec![false; n];
        // Clones and split children inherit their source's lineage id.
        let mut parents = Vec::new();
        let candidates = self.densify_candidates();
        for i in candidates {
            {
                let g = self.cloud.gaussian(i);
                let max_scale = g.log_scale.iter().copied().fold(f32::NEG_INFINITY, f32::max).exp();
                if max_scale <= 0.01 * extent {
                    extra.push(&g)?;
                    parents.push(i);
                } else {
                    split_src[i] = true;
                    let r = motiongs_core::So3::from_quat(glam::DQuat::from_xyzw(g.rotation[1] as f64, g.rotation[2] as f64, g.rotation[3] as f64, g.rotation[0] as f64));
                    for _ in 0..2 {
                        let local = DVec3::new(
                            (self.rng.normal() * g.log_scale[0].exp()) as f64,
                            (self.rng.normal() * g.log_scale[1].exp()) as f64,
                            (self.rng.normal() * g.log_scale[2].exp()) as f64,
                        );
                        let off = r.map_or(local, |r| r.act(local));
                        let mut c = g.clone();
                        c.mean = [g.mean[0] + off.x as f32, g.mean[1] + off.y as f32, g.mean[2] + off.z as f32];
                        c.log_scale = g.log_scale.map(|l| l - 1.6f32.ln());
                        extra.push(&c)?;
                        parents.push(i);
                    }
                }
            }
        }
        let (mut keep, by_mask) = self.prune_flags(&split_src);
        let added = extra.len();
        self.cloud.append_derived(&extra, &parents)?;
        self.adam.append(added);
        keep.resize(self.cloud.len(), true);
        // The statistics start over with each densification interval.
        for v in [&mut self.grad_accum, &mut self.max_radius] {
            v.clear();
            v.resize(self.cloud.len(), 0.0);
        }
        self.grad_count.clear();
        self.grad_count.resize(self.cloud.len(), 0);
        let removed = self.retain_gaussians(&keep);
        self.stats.densified += added;
        self.stats.pruned += removed;
        self.stats.pruned_by_mask += by_mask;
        Ok(())
    }

    /// The Gaussians to densify: those whose mean view-space gradient is above
    /// `mapping.densify_grad`. Each adds one Gaussian net (a clone one, a split two children in
    /// place of its source); under the `mapping.max_gaussians` budget the strongest gradients
    /// go first and the rest wait.
    fn densify_candidates(&mut self) -> Vec<usize> {
        let n = self.cloud.len();
        let avg = |i: usize| if self.grad_count[i] > 0 { self.grad_accum[i] / self.grad_count[i] as f32 } else { 0.0 };
        let mut candidates: Vec<usize> = (0..n).filter(|&i| avg(i) > self.cfg.densify_grad).collect();
        if self.cfg.max_gaussians > 0 {
            let room = self.cfg.max_gaussians.saturating_sub(n);
            if candidates.len() > room {
                candidates.sort_by(|&a, &b| avg(b).total_cmp(&avg(a)).then(a.cmp(&b)));
                candidates.truncate(room);
                candidates.sort_unstable();
                self.stats.densify_deferred += 1;
            }
        }
        candidates
    }

    /// Which Gaussians stay (low opacity, too large on screen or in the world, masked out and
    /// split sources go), and how many the mask removes.
    fn prune_flags(&self, split_src: &[bool]) -> (Vec<bool>, usize) {
        let n = self.cloud.len();
        let extent = self.extent;
        let eps = self.cfg.mask_threshold;
        let mut keep = vec![true; n];
        let mut by_mask = 0;
        for i in 0..n {
            let opacity = sigmoid(self.cloud.opacity_logits()[i]);
            let max_scale = self.cloud.log_scales()[i].iter().copied().fold(f32::NEG_INFINITY, f32::max).exp();
            let masked_out = self.cloud.mask_logits().is_some_and(|m| !(sigmoid(m[i]) > eps));
            by_mask += masked_out as usize;
            if split_src[i]
                || !(opacity >= self.cfg.prune_opacity)
                || self.max_radius[i] > self.cfg.prune_screen_radius
                || max_scale > self.cfg.prune_world_size * extent
                || masked_out
            {
                keep[i] = false;
            }
        }
        (keep, by_mask)
    }

    /// Keeps Gaussian `i` where `keep[i]`, in the cloud and in everything kept per Gaussian
    /// (Adam's moments, the densification statistics); returns how many went.
    pub(super) fn retain_gaussians(&mut self, keep: &[bool]) -> usize {
        let removed = self.cloud.retain(keep);
        self.adam.retain(keep);
        retain_flagged(&mut self.grad_accum, keep, 1);
        retain_flagged(&mut self.grad_count, keep, 1);
        retain_flagged(&mut self.max_radius, keep, 1);
        removed
    }

    /// Drops the Gaussians whose largest contribution to a keyframe is below
    /// `mapping.prune_contribution` of its pixels (nothing at 0).
    pub(super) fn prune_by_contribution(&mut self) -> Result<(), SlamError> {
        let pixels = self.intrinsics.width as f64 * self.intrinsics.height as f64;
        let threshold = (self.cfg.prune_contribution as f64 * pixels) as f32;
        if !(threshold > 0.0) || self.cloud.is_empty() {
            return Ok(());
        }
        let contribution = self.max_contributions()?;
        let keep: Vec<bool> = contribution.iter().map(|c| *c >= threshold).collect();
        let removed = self.retain_gaussians(&keep);
        tracing::debug!(removed, kept = self.cloud.len(), threshold_px = threshold, "final refinement: pruned by contribution");
        self.stats.pruned += removed;
        self.stats.pruned_by_contribution += removed;
        Ok(())
    }

    /// Each Gaussian's largest contribution to one keyframe's image: the sum over that
    /// keyframe's pixels of its blending weight `alpha * T` (LightGaussian's global
    /// significance without its volume factor), in pixels. It renders a copy of the map whose
    /// colours are all 0.5, so that the clamp at 0 never cuts and the gradient of the red
    /// channel's sum with respect to `sh_0` is `C0 * sum alpha T`: any backend's backward
    /// gives it.
    pub(super) fn max_contributions(&mut self) -> Result<Vec<f32>, SlamError> {
        let mut probe = self.cloud.clone();
        probe.params_mut().sh.fill([0.0; 3]);
        let coeffs = probe.coeffs();
        let mut best = vec![0.0f32; probe.len()];
        for idx in 0..self.keyframes.len() {
            let view = self.view_of(&self.keyframes[idx]);
            self.raster.forward(&view, &probe, &mut self.out).map_err(SlamError::raster)?;
            let d_color = &mut self.d_image.color;
            d_color.clear();
            d_color.resize(self.out.color.len(), 0.0);
            d_color.iter_mut().step_by(3).for_each(|g| *g = 1.0);
            let d_out = OutputGrads { color: d_color, depth: None, opacity: None };
            self.raster.backward(&view, &probe, &d_out, &mut self.grads).map_err(SlamError::raster)?;
            for (b, g) in best.iter_mut().zip(self.grads.sh.chunks_exact(coeffs)) {
                *b = b.max(g[0][0] / SH_C0);
            }
        }
        Ok(best)
    }

    /// Drops the masked-out Gaussians and then the masks: the map from here on is the one
    /// written out.
    pub(super) fn drop_masks(&mut self) {
        if let Some(m) = self.cloud.mask_logits() {
            let eps = self.cfg.mask_threshold;
            let keep: Vec<bool> = m.iter().map(|b| sigmoid(*b) > eps).collect();
            let removed = self.retain_gaussians(&keep);
            self.stats.pruned += removed;
            self.stats.pruned_by_mask += removed;
            self.cloud.discard_masks();
        }
    }
}
