//! Direct pose optimisation against the rendered map (MonoGS-style): opacity-weighted L1 colour
//! residual on high-gradient pixels, L1 depth residual where depth is valid and the map opaque,
//! optional affine exposure, Adam on the left-perturbation twist with the rasterizer's analytic
//! pose gradient, coarse-to-fine over an image pyramid.

use crate::losses::{LossWeights, gradient_mask, photometric_depth_loss};
use crate::{SlamError, TrackingConfig};
use motiongs_core::{DepthImage, GaussianCloud, GaussianGrads, Intrinsics, OutputGrads, Rasterizer, RenderOutput, RgbImage, Se3, View};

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
    /// Iterations run (all levels).
    pub iterations: usize,
    /// Affine exposure `(a, b)`: `exp(a) I + b`.
    pub exposure: [f32; 2],
    /// Sorted ids of the Gaussians visible at the final pose.
    pub visible: Vec<u32>,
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
    raster.forward(view, cloud, &mut s.out).map_err(raster_err)?;
    let gain = exposure[0].exp();
    s.exposed.clear();
    s.exposed.extend(s.out.color.iter().map(|c| gain * c + exposure[1]));
    let w = LossWeights { color_weight: cfg.color_weight, opacity_weighted: true, depth_opacity_min: cfg.depth_opacity_min };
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
    let twist = raster.backward(view, cloud, &d_out, &mut s.grads).map_err(raster_err)?;
    Ok((loss, twist, [da, db]))
}

/// Tracks one frame from `init` (`T_cw`) against `cloud`.
pub fn track<R: Rasterizer>(
    raster: &mut R,
    cloud: &GaussianCloud,
    frame: &FramePyramid,
    init: Se3,
    exposure: [f32; 2],
    cfg: &TrackingConfig,
    base_view: &View,
    s: &mut TrackScratch,
) -> Result<TrackResult, SlamError> {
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
    let fine = &frame.levels[0];
    let view = View { camera_from_world: pose, intrinsics: fine.intrinsics, ..*base_view };
    let (loss, _, _) = evaluate(raster, cloud, fine, &view, expo, cfg, s, false)?;
    if !(loss.is_finite() && pose.is_finite()) {
        return Err(SlamError::TrackingDiverged(format!("loss {loss}")));
    }
    Ok(TrackResult { camera_from_world: pose, loss, iterations, exposure: expo, visible: s.out.visible_set() })
}
