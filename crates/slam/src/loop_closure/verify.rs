//! Geometric verification of a place candidate (RGB-D): the new keyframe is aligned to the
//! candidate keyframe's own colour and depth by the tracker's direct RGB-D alignment
//! ([`crate::tracking::align_to_reference`], DVO's frame-to-frame form: the sensor's image as
//! the reference, opacity 1 where it has depth), starting from the new keyframe's tracked pose;
//! then the candidate's depth pixels are carried to the new keyframe at the aligned pose and
//! counted: those that land on its depth (the overlap) and of those the ones whose depth and
//! exposure-corrected colour agree (the inliers). The sensor images, not the map, are the
//! reference: after a drift the map holds the revisited place twice, and the newest copy
//! agrees with the drifted pose.

use crate::mapping::Keyframe;
use crate::tracking::{AlignScratch, FramePyramid, align_to_reference};
use crate::{LoopConfig, SlamError, TrackingConfig};
use glam::DVec3;
use motiongs_core::{DepthImage, Intrinsics, RenderOutput, RgbImage, Se3};

/// Reference pixels the agreement count visits: every `AGREEMENT_STRIDE`-th column and row.
const AGREEMENT_STRIDE: usize = 2;
/// Points nearer the camera than this (m) are not projected.
const MIN_POINT_DEPTH: f64 = 1e-3;

/// What the verification measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Alignment {
    /// The new keyframe's aligned pose (`camera_from_world`, in the candidate's frame of the
    /// world).
    pub(crate) camera_from_world: Se3,
    /// Fraction of the candidate's depth pixels landing on the new keyframe's depth.
    pub(crate) overlap: f32,
    /// Fraction of those whose depth and colour agree.
    pub(crate) inliers: f32,
}

/// The verification's buffers, reused from candidate to candidate.
#[derive(Default)]
pub(crate) struct Verifier {
    scratch: AlignScratch,
    reference: RenderOutput,
}

impl Verifier {
    /// Aligns `live` (its tracking pyramid `live_pyramid`, built once for all its candidates)
    /// to `candidate` (both RGB-D keyframes of camera `k`) from `live`'s pose, with the
    /// verification's alignment settings `settings`. `None` when either has no depth or the
    /// candidate's depth covers too little of its image.
    pub(crate) fn align(&mut self, live: &Keyframe, live_pyramid: &FramePyramid, candidate: &Keyframe, k: Intrinsics, settings: &TrackingConfig, cfg: &LoopConfig) -> Result<Option<Alignment>, SlamError> {
        let (Some(live_depth), Some(reference_depth)) = (&live.depth, &candidate.depth) else {
            return Ok(None);
        };
        sensor_reference(candidate, reference_depth, &mut self.reference);
        let init = (live.camera_from_world, [0.0f32; 2]);
        let Some((pose, exposure, _)) = align_to_reference(live_pyramid, settings, &self.reference, candidate.camera_from_world, init, None, None, &mut self.scratch)? else {
            return Ok(None);
        };
        let (reference, live) = (Rgbd { rgb: &candidate.rgb, depth: reference_depth }, Rgbd { rgb: &live.rgb, depth: live_depth });
        let (overlap, inliers) = agreement(reference, live, k, pose * candidate.camera_from_world.inverse(), exposure, cfg);
        Ok(Some(Alignment { camera_from_world: pose, overlap, inliers }))
    }
}

/// The tracking settings the verification aligns with: `tracking`'s, with
/// `loop.verify_iterations` a level on every level of a `width`-pixel frame (a loop's pose is
/// worth the finest ones, which tracking's warm start leaves to the rasterizer's solve).
pub(crate) fn verification_settings(tracking: &TrackingConfig, cfg: &LoopConfig, width: u32) -> TrackingConfig {
    TrackingConfig { warm_start_iterations: cfg.verify_iterations, warm_start_max_width: width, ..tracking.clone() }
}

/// The live keyframe's pyramid as tracking builds it.
pub(crate) fn live_pyramid(live: &Keyframe, k: Intrinsics, tracking: &TrackingConfig) -> FramePyramid {
    FramePyramid::new(&live.rgb, live.depth.as_ref(), k, tracking.levels_for(k.width))
}

/// A keyframe's colour and depth as a render of opacity 1 where it has depth (0 and opacity
/// 0 elsewhere).
fn sensor_reference(kf: &Keyframe, depth: &DepthImage, out: &mut RenderOutput) {
    out.width = kf.rgb.width();
    out.height = kf.rgb.height();
    out.color.clear();
    out.color.extend_from_slice(kf.rgb.data());
    out.depth.clear();
    out.opacity.clear();
    for &z in depth.data() {
        let valid = DepthImage::is_valid(z);
        out.depth.push(if valid { z } else { 0.0 });
        out.opacity.push(if valid { 1.0 } else { 0.0 });
    }
}

/// A keyframe's colour and depth.
#[derive(Clone, Copy)]
struct Rgbd<'a> {
    rgb: &'a RgbImage,
    depth: &'a DepthImage,
}

/// The overlap and inlier fractions of the candidate's depth pixels carried into the live
/// keyframe by `live_from_reference` (nearest live pixel).
fn agreement(reference: Rgbd<'_>, live: Rgbd<'_>, k: Intrinsics, live_from_reference: Se3, exposure: [f32; 2], cfg: &LoopConfig) -> (f32, f32) {
    let (w, h) = (k.width as usize, k.height as usize);
    let gain = exposure[0].exp();
    let (mut with_depth, mut overlap, mut inliers) = (0usize, 0usize, 0usize);
    for v in (0..h).step_by(AGREEMENT_STRIDE) {
        for u in (0..w).step_by(AGREEMENT_STRIDE) {
            let z = reference.depth.get(u as u32, v as u32);
            if !DepthImage::is_valid(z) {
                continue;
            }
            with_depth += 1;
            let z = z as f64;
            let point_in_reference = DVec3::new((u as f64 - k.cx) / k.fx * z, (v as f64 - k.cy) / k.fy * z, z);
            let p = live_from_reference.act(point_in_reference);
            if !(p.z > MIN_POINT_DEPTH) {
                continue;
            }
            let (x, y) = ((k.fx * p.x / p.z + k.cx).round(), (k.fy * p.y / p.z + k.cy).round());
            if !(x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64) {
                continue;
            }
            let (x, y) = (x as u32, y as u32);
            let measured = live.depth.get(x, y);
            if !DepthImage::is_valid(measured) {
                continue;
            }
            overlap += 1;
            let depth_agrees = ((measured as f64 - p.z).abs() as f32) < cfg.inlier_depth_fraction * p.z as f32;
            let (c0, c1) = (reference.rgb.get(u as u32, v as u32), live.rgb.get(x, y));
            let color_error = c0.iter().zip(&c1).map(|(a, b)| (gain * a + exposure[1] - b).abs()).sum::<f32>() / 3.0;
            if depth_agrees && color_error < cfg.inlier_color {
                inliers += 1;
            }
        }
    }
    let overlap_fraction = overlap as f32 / with_depth.max(1) as f32;
    let inlier_fraction = inliers as f32 / overlap.max(1) as f32;
    (overlap_fraction, inlier_fraction)
}
