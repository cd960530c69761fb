//! Losses of tracking and mapping and their gradients with respect to the rendered outputs.

use rayon::prelude::*;
use motiongs_core::metrics::{gaussian_blur_zero_pad, upper_median};
use motiongs_core::OutputGrads;

/// Pixel masks and weights of the photometric + depth loss.
#[derive(Debug, Clone, Copy)]
pub struct LossWeights {
    /// Weight `a` of the colour term; depth gets `1 - a` (when depth exists).
    pub color_weight: f32,
    /// Weight the colour residual by the rendered opacity (tracking).
    pub opacity_weighted: bool,
    /// Depth residuals only where the rendered opacity exceeds this ([`DepthResidual::OpacityMask`]).
    pub depth_opacity_min: f32,
    /// How the depth residual is weighted.
    pub depth: DepthResidual,
}

/// The weighting of tracking's depth residual.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthResidual {
    /// MonoGS: unweighted, only where the rendered opacity exceeds `tracking.depth_opacity_min`.
    #[default]
    OpacityMask,
    /// The paper's Eq. 13, `E_d = opacity * |D_render - D_gt|_1`: weighted by the rendered
    /// opacity wherever the target depth is valid and the render not empty.
    OpacityWeighted,
    /// The rendered surface's depth, `D_render / opacity` (the expected depth normalised by
    /// the accumulated opacity), against the measured one where the opacity exceeds
    /// `tracking.depth_opacity_min`. The unnormalised depth of an opacity below 1 is short of
    /// the surface by `(1 - opacity) D`, which pulls a pose away from the scene (a map
    /// young keyframes have not made opaque yet; see [`normalised_depth`]).
    Normalised,
}

/// The normalised depth `D / o` of a pixel and the factors of its derivative:
/// `d(D / o) = (dD - (D / o) do) / o`, returned as `(D / o, 1 / o)`. `o` must be positive.
#[inline]
pub fn normalised_depth(depth: f32, opacity: f32) -> (f32, f32) {
    let inv = 1.0 / opacity;
    (depth * inv, inv)
}

impl DepthResidual {
    /// The opacity a pixel's render must exceed for a depth residual, given the configured one.
    pub fn opacity_min(self, configured: f32) -> f32 {
        match self {
            DepthResidual::OpacityMask | DepthResidual::Normalised => configured,
            DepthResidual::OpacityWeighted => 0.0,
        }
    }

    /// The rendered depth a residual compares with the measured one: the expected depth, or
    /// for [`DepthResidual::Normalised`] the expected depth over the opacity `o`.
    #[inline]
    pub fn rendered_depth(self, depth: f32, o: f32) -> f32 {
        match self {
            DepthResidual::Normalised => normalised_depth(depth, o).0,
            DepthResidual::OpacityMask | DepthResidual::OpacityWeighted => depth,
        }
    }

    /// The weight of a depth residual at rendered opacity `o`.
    pub fn weight(self, o: f32) -> f32 {
        match self {
            DepthResidual::OpacityMask | DepthResidual::Normalised => 1.0,
            DepthResidual::OpacityWeighted => o,
        }
    }
}

/// The noise model of measured depth that scales tracking's depth residuals.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthNoise {
    /// Every depth residual counts the same (in metres).
    #[default]
    Uniform,
    /// Kinect v1 / structured light: axial noise `sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2` m
    /// (Nguyen, Izadi and Lovell 2012, as DVO-style trackers weight by it); a residual counts in
    /// units of its noise, scaled so that a depth of 1 m weighs as [`DepthNoise::Uniform`].
    Kinect,
}

impl DepthNoise {
    /// Depth of [`DepthNoise::Kinect`]'s unit weight, metres.
    const REFERENCE_DEPTH_M: f32 = 1.0;

    fn kinect_sigma(z: f32) -> f32 {
        0.0012 + 0.0019 * (z - 0.4) * (z - 0.4)
    }

    /// The factor of a depth residual (and its Jacobian) at measured depth `z` metres.
    #[inline]
    pub fn scale(self, z: f32) -> f32 {
        match self {
            DepthNoise::Uniform => 1.0,
            DepthNoise::Kinect => Self::kinect_sigma(Self::REFERENCE_DEPTH_M) / Self::kinect_sigma(z),
        }
    }
}

/// Whether a pixel has a depth residual: valid target depth under a render opaque enough.
#[inline]
pub fn has_depth_residual(target_depth: f32, rendered_opacity: f32, opacity_min: f32) -> bool {
    target_depth > 0.0 && target_depth.is_finite() && rendered_opacity > opacity_min
}

/// The weight of one residual in the loss: `(a / (3 n_colour), (1 - a) / n_depth)` for the
/// colour channels and the depth, `a = color_weight` when there is depth, 1 without (the counts
/// are floored at 1).
pub fn residual_scales(color_weight: f32, has_depth: bool, n_color: usize, n_depth: usize) -> (f32, f32) {
    let a = if has_depth { color_weight } else { 1.0 };
    (a / (3 * n_color.max(1)) as f32, (1.0 - a) / n_depth.max(1) as f32)
}

/// A render as the losses read it: row-major, colour interleaved RGB, depth
/// opacity-weighted (as the rasterizer writes it).
#[derive(Debug, Clone, Copy)]
pub struct Rendered<'a> {
    /// Colour, interleaved RGB.
    pub color: &'a [f32],
    /// Opacity-weighted depth (metres times opacity).
    pub depth: &'a [f32],
    /// Accumulated opacity.
    pub opacity: &'a [f32],
}

/// What a render is compared with: the frame's colour, its depth (metres, `<= 0` invalid)
/// where it has one, and the colour pixels that count (all when `None`).
#[derive(Debug, Clone, Copy)]
pub struct LossTarget<'a> {
    /// The frame's colour, interleaved RGB.
    pub rgb: &'a [f32],
    /// The frame's depth in metres (`<= 0` invalid), where it has one.
    pub depth: Option<&'a [f32]>,
    /// The colour pixels that count (all when `None`).
    pub color_mask: Option<&'a [bool]>,
}

/// A loss's gradients with respect to the render's colour, depth and opacity (sized by the
/// loss; reused from call to call).
#[derive(Debug, Clone, Default)]
pub struct ImageGrads {
    /// With respect to the colour.
    pub color: Vec<f32>,
    /// With respect to the opacity-weighted depth.
    pub depth: Vec<f32>,
    /// With respect to the opacity.
    pub opacity: Vec<f32>,
}

impl ImageGrads {
    /// The gradients as the rasterizer's backward takes them.
    pub fn output_grads(&self) -> OutputGrads<'_> {
        OutputGrads { color: &self.color, depth: Some(&self.depth), opacity: Some(&self.opacity) }
    }
}

/// Gradient of `a * mean_m(O |I_r - I|) + (1 - a) * mean_d(|D_r - D|)`: `m` the colour pixel
/// mask (all pixels if `None`), `d` pixels with valid depth and rendered opacity above the
/// threshold. Writes `grads`; returns the loss.
pub fn photometric_depth_loss(render: Rendered, target: LossTarget, w: &LossWeights, grads: &mut ImageGrads) -> f64 {
    let Rendered { color, depth, opacity } = render;
    let LossTarget { rgb: target_rgb, depth: target_depth, color_mask } = target;
    let ImageGrads { color: d_color, depth: d_depth, opacity: d_opacity } = grads;
    let n = opacity.len();
    d_color.clear();
    d_color.resize(3 * n, 0.0);
    d_depth.clear();
    d_depth.resize(n, 0.0);
    d_opacity.clear();
    d_opacity.resize(n, 0.0);
    let n_color = color_mask.map_or(n, |m| m.par_iter().filter(|x| **x).count());
    let opacity_min = w.depth.opacity_min(w.depth_opacity_min);
    let valid = |i: usize, td: &[f32]| has_depth_residual(td[i], opacity[i], opacity_min);
    let n_depth = target_depth.map_or(0, |td| (0..n).into_par_iter().filter(|&i| valid(i, td)).count());
    let (sc, sd) = residual_scales(w.color_weight, target_depth.is_some(), n_color, n_depth);
    // Fixed pixel ranges (set by `n` alone), summed in order: the same loss for any thread
    // count. (This loop ran on the mapping thread alone: 4% of a run's CPU time at 640x480.)
    let chunk = n.div_ceil(LOSS_TASKS).max(1);
    let mut partial = [0.0f64; LOSS_TASKS];
    partial
        .par_iter_mut()
        .zip(d_color.par_chunks_mut(3 * chunk))
        .zip(d_depth.par_chunks_mut(chunk))
        .zip(d_opacity.par_chunks_mut(chunk))
        .enumerate()
        .for_each(|(task, (((loss, d_color), d_depth), d_opacity))| {
            let base = task * chunk;
            for (local, (dd, dop)) in d_depth.iter_mut().zip(d_opacity.iter_mut()).enumerate() {
                let i = base + local;
                if color_mask.is_none_or(|m| m[i]) {
                    let o = if w.opacity_weighted { opacity[i] } else { 1.0 };
                    let mut abs_sum = 0.0;
                    for c in 0..3 {
                        let r = color[3 * i + c] - target_rgb[3 * i + c];
                        abs_sum += r.abs();
                        d_color[3 * local + c] = sc * o * r.signum();
                    }
                    *loss += (sc * o * abs_sum) as f64;
                    if w.opacity_weighted {
                        *dop += sc * abs_sum;
                    }
                }
                if let Some(td) = target_depth
                    && valid(i, td)
                {
                    let o = w.depth.weight(opacity[i]);
                    match w.depth {
                        DepthResidual::Normalised => {
                            let (surface, inv) = normalised_depth(depth[i], opacity[i]);
                            let r = surface - td[i];
                            *loss += (sd * r.abs()) as f64;
                            *dd = sd * r.signum() * inv;
                            *dop -= sd * r.signum() * surface * inv;
                        }
                        DepthResidual::OpacityMask | DepthResidual::OpacityWeighted => {
                            let r = depth[i] - td[i];
                            *loss += (sd * o * r.abs()) as f64;
                            *dd = sd * o * r.signum();
                            if w.depth == DepthResidual::OpacityWeighted {
                                *dop += sd * r.abs();
                            }
                        }
                    }
                }
            }
        });
    partial.iter().sum()
}

/// Pixel ranges the L1 loss is summed over (in parallel).
const LOSS_TASKS: usize = 64;

/// The form of mapping's scale regulariser.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScaleRegulariser {
    /// MonoGS's isotropic form: each Gaussian's scales pulled to their own mean,
    /// `beta / n sum_j 1/3 sum_k |s_jk - mean_k s_jk|`.
    #[default]
    Isotropic,
    /// The paper's `L_map` term read literally: every scale pulled to the mean scale of all
    /// Gaussians, `beta / n sum_j 1/3 sum_k |s_jk - S_bar|`, `S_bar` the mean of all `3 n`
    /// scales.
    GlobalMean,
}

/// Adds the gradient of the scale regulariser with respect to the log-scales to `grads`
/// (`s = exp(log_scale)`; `beta` already divided by the Gaussian count as the caller wants);
/// returns the loss.
pub fn scale_regulariser(form: ScaleRegulariser, log_scales: &[[f32; 3]], beta: f32, grads: &mut [[f32; 3]]) -> f64 {
    assert_eq!(log_scales.len(), grads.len(), "one gradient per Gaussian");
    let global = match form {
        ScaleRegulariser::Isotropic => None,
        ScaleRegulariser::GlobalMean => {
            let count = (3 * log_scales.len()).max(1) as f64;
            let mean = (log_scales.iter().flatten().map(|l| l.exp() as f64).sum::<f64>() / count) as f32;
            // The signs exactly as the loop below takes them (f32, `+1` at `+0`).
            let mean_sign = log_scales.iter().flatten().map(|l| (l.exp() - mean).signum() as f64).sum::<f64>() / count;
            Some((mean, mean_sign as f32))
        }
    };
    let mut loss = 0.0f64;
    for (g, ls) in grads.iter_mut().zip(log_scales) {
        let s = ls.map(f32::exp);
        let (centre, mean_sign) = global.unwrap_or_else(|| {
            let m = (s[0] + s[1] + s[2]) / 3.0;
            let sg = s.map(|x| (x - m).signum());
            (m, (sg[0] + sg[1] + sg[2]) / 3.0)
        });
        for k in 0..3 {
            loss += (beta / 3.0 * (s[k] - centre).abs()) as f64;
            // `signum` is +1 at +0: a subgradient there.
            g[k] += beta / 3.0 * ((s[k] - centre).signum() - mean_sign) * s[k];
        }
    }
    loss
}

/// Pixels whose colour-image gradient magnitude is above the median (the tracking mask).
pub fn gradient_mask(rgb: &[f32], width: usize, height: usize) -> Vec<bool> {
    let gray: Vec<f32> = rgb.chunks_exact(3).map(|p| (p[0] + p[1] + p[2]) / 3.0).collect();
    let mut mag = vec![0.0f32; width * height];
    for y in 1..height.saturating_sub(1) {
        for x in 1..width.saturating_sub(1) {
            let gx = gray[y * width + x + 1] - gray[y * width + x - 1];
            let gy = gray[(y + 1) * width + x] - gray[(y - 1) * width + x];
            mag[y * width + x] = (gx * gx + gy * gy).sqrt();
        }
    }
    let mut order = mag.clone();
    let median = upper_median(&mut order, f32::total_cmp).expect("an image has pixels");
    mag.iter().map(|&m| m > median).collect()
}

/// The single-channel images [`ssim_loss_grad`] works in, kept between calls (the colour
/// refinement calls it every iteration).
#[derive(Debug, Default)]
pub struct SsimScratch {
    buffers: [Vec<f32>; 15],
}

/// `1 - SSIM(x, y)` (3DGS SSIM, channel mean) and its gradient with respect to `x`, added to
/// `d_x` scaled by `weight`. Returns `weight * (1 - SSIM)`.
pub fn ssim_loss_grad(x: &[f32], y: &[f32], width: usize, height: usize, weight: f32, d_x: &mut [f32], scratch: &mut SsimScratch) -> f64 {
    const C1: f32 = 0.01 * 0.01;
    const C2: f32 = 0.03 * 0.03;
    let n = width * height;
    // Sized only: every buffer is written in full before it is read, below.
    for b in &mut scratch.buffers {
        b.resize(n, 0.0);
    }
    let [xc, yc, prod, tmp, mx, my, exx, eyy, exy, g_m, g_e11, g_e12, b_m, b_e11, b_e12] = &mut scratch.buffers;
    let scale = -weight / (3 * n) as f32;
    let mut total = 0.0f64;
    for c in 0..3 {
        for i in 0..n {
            xc[i] = x[3 * i + c];
            yc[i] = y[3 * i + c];
        }
        gaussian_blur_zero_pad(xc, width, height, mx, tmp);
        gaussian_blur_zero_pad(yc, width, height, my, tmp);
        for i in 0..n {
            prod[i] = xc[i] * xc[i];
        }
        gaussian_blur_zero_pad(prod, width, height, exx, tmp);
        for i in 0..n {
            prod[i] = yc[i] * yc[i];
        }
        gaussian_blur_zero_pad(prod, width, height, eyy, tmp);
        for i in 0..n {
            prod[i] = xc[i] * yc[i];
        }
        gaussian_blur_zero_pad(prod, width, height, exy, tmp);
        for i in 0..n {
            let (m1, m2) = (mx[i], my[i]);
            let a1 = 2.0 * m1 * m2 + C1;
            let a2 = 2.0 * (exy[i] - m1 * m2) + C2;
            let b1 = m1 * m1 + m2 * m2 + C1;
            let b2 = (exx[i] - m1 * m1) + (eyy[i] - m2 * m2) + C2;
            let s = a1 * a2 / (b1 * b2);
            total += s as f64;
            let bb = b1 * b2;
            g_m[i] = scale * ((2.0 * m2 * a2 - 2.0 * m2 * a1) / bb + s * (-2.0 * m1 / b1 + 2.0 * m1 / b2));
            g_e11[i] = scale * (-s / b2);
            g_e12[i] = scale * (2.0 * a1 / bb);
        }
        // Adjoint of the symmetric zero-padded blur is the same blur.
        gaussian_blur_zero_pad(g_m, width, height, b_m, tmp);
        gaussian_blur_zero_pad(g_e11, width, height, b_e11, tmp);
        gaussian_blur_zero_pad(g_e12, width, height, b_e12, tmp);
        for i in 0..n {
            d_x[3 * i + c] += b_m[i] + 2.0 * xc[i] * b_e11[i] + yc[i] * b_e12[i];
        }
    }
    weight as f64 * (1.0 - total / (3 * n) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both forms against central differences of the loss they return, on log-scales spread
    /// so that no scale sits at a kink (relative 1e-3; the loss is piecewise linear in s).
    #[test]
    fn scale_regulariser_gradients_match_finite_differences() {
        let log_scales: Vec<[f32; 3]> = (0..7).map(|j| [0.13 * j as f32 - 2.0, -1.1 + 0.07 * j as f32, -3.0 + 0.29 * j as f32]).collect();
        let mut failures = Vec::new();
        for form in [ScaleRegulariser::Isotropic, ScaleRegulariser::GlobalMean] {
            let mut g = vec![[0.0f32; 3]; log_scales.len()];
            scale_regulariser(form, &log_scales, 0.7, &mut g);
            for j in 0..log_scales.len() {
                for k in 0..3 {
                    let h = 1e-3f32;
                    let at = |d: f32| {
                        let mut l = log_scales.clone();
                        l[j][k] += d;
                        scale_regulariser(form, &l, 0.7, &mut vec![[0.0; 3]; l.len()])
                    };
                    let fd = (at(h) - at(-h)) / (2.0 * h as f64);
                    let a = g[j][k] as f64;
                    if !((a - fd).abs() <= 1e-3 * a.abs().max(fd.abs()) + 1e-5) {
                        failures.push(format!("{form:?} g{j}[{k}]: analytic {a} vs fd {fd}"));
                    }
                }
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
        // The two forms differ: a Gaussian that is isotropic but far from the mean scale is
        // pulled only by the global form.
        let ls = [[-1.0f32; 3], [-3.0; 3]];
        let (mut gi, mut gg) = (vec![[0.0f32; 3]; 2], vec![[0.0f32; 3]; 2]);
        // (Isotropic: zero up to the rounding of the mean of three equal scales.)
        assert!(scale_regulariser(ScaleRegulariser::Isotropic, &ls, 1.0, &mut gi) < 1e-6);
        assert!(scale_regulariser(ScaleRegulariser::GlobalMean, &ls, 1.0, &mut gg) > 0.1);
        assert!(gi.iter().flatten().all(|g| g.abs() < 1e-6) && gg[0][0] > 0.1 && gg[1][0] < -0.01, "{gi:?} {gg:?}");
    }

    /// The scratch's buffers are only sized, never cleared, between calls: a scratch full of
    /// NaN (and longer than needed) gives the fresh scratch's loss and gradient bit for bit, so
    /// no buffer is read before the call writes it.
    #[test]
    fn ssim_scratch_contents_do_not_leak_into_the_result() {
        let (w, h) = (13, 9);
        let x: Vec<f32> = (0..3 * w * h).map(|i| ((i * 37) % 101) as f32 / 100.0).collect();
        let y: Vec<f32> = (0..3 * w * h).map(|i| ((i * 53) % 97) as f32 / 96.0).collect();
        let run = |scratch: &mut SsimScratch| {
            let mut g = vec![0.0f32; 3 * w * h];
            let loss = ssim_loss_grad(&x, &y, w, h, 0.7, &mut g, scratch);
            (loss.to_bits(), g.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        };
        let fresh = run(&mut SsimScratch::default());
        let mut dirty = SsimScratch::default();
        for b in &mut dirty.buffers {
            *b = vec![f32::NAN; 2 * w * h];
        }
        assert_eq!(run(&mut dirty), fresh);
    }

    #[test]
    fn ssim_gradient_matches_finite_differences() {
        let (w, h) = (14, 11);
        let mut s = 1u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let x: Vec<f32> = (0..3 * w * h).map(|_| rnd()).collect();
        let y: Vec<f32> = (0..3 * w * h).map(|_| rnd()).collect();
        let mut g = vec![0.0f32; 3 * w * h];
        let mut scratch = SsimScratch::default();
        ssim_loss_grad(&x, &y, w, h, 1.0, &mut g, &mut scratch);
        let mut failures = Vec::new();
        let mut dummy = vec![0.0f32; 3 * w * h];
        for &i in &[0usize, 17, 100, 200, 3 * w * h - 1] {
            let hh = 1e-3;
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[i] += hh;
            xm[i] -= hh;
            let lp = ssim_loss_grad(&xp, &y, w, h, 1.0, &mut dummy, &mut scratch);
            let lm = ssim_loss_grad(&xm, &y, w, h, 1.0, &mut dummy, &mut scratch);
            let fd = ((lp - lm) / (2.0 * hh as f64)) as f32;
            if (fd - g[i]).abs() > 2e-2 * fd.abs().max(g[i].abs()) + 1e-5 {
                failures.push(format!("{i}: {} vs fd {fd}", g[i]));
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
    }

    #[test]
    fn l1_gradient_signs() {
        let mut g = ImageGrads::default();
        let w = LossWeights { color_weight: 0.9, opacity_weighted: true, depth_opacity_min: 0.95, depth: DepthResidual::OpacityMask };
        let render = Rendered { color: &[0.5, 0.5, 0.5], depth: &[2.0], opacity: &[1.0] };
        let loss = photometric_depth_loss(render, LossTarget { rgb: &[0.2, 0.7, 0.5], depth: Some(&[1.5]), color_mask: None }, &w, &mut g);
        assert!(g.color[0] > 0.0 && g.color[1] < 0.0 && g.depth[0] > 0.0 && g.opacity[0] > 0.0);
        assert!((loss - (0.9 / 3.0 * 0.5 + 0.1 * 0.5)).abs() < 1e-6);
    }

    /// Both depth weightings: the gradients with respect to depth and opacity against central
    /// differences of the returned loss (pixels away from the L1 kink and the opacity
    /// threshold), and which pixels each counts.
    #[test]
    fn kinect_depth_noise_weighs_a_residual_by_its_noise_relative_to_one_metre() {
        assert_eq!(DepthNoise::Uniform.scale(3.0), 1.0);
        assert!((DepthNoise::Kinect.scale(1.0) - 1.0).abs() < 1e-6);
        // sigma(2 m) = 0.0012 + 0.0019 * 1.6^2 = 0.006064 m, sigma(1 m) = 0.001884 m.
        assert!((DepthNoise::Kinect.scale(2.0) - 0.001884 / 0.006064).abs() < 1e-5);
        assert!(DepthNoise::Kinect.scale(0.5) > 1.0 && DepthNoise::Kinect.scale(4.0) < DepthNoise::Kinect.scale(2.0));
    }

    #[test]
    fn depth_residual_weightings_match_finite_differences() {
        let n = 6;
        let color: Vec<f32> = (0..3 * n).map(|i| 0.1 + 0.13 * (i % 5) as f32).collect();
        let target: Vec<f32> = (0..3 * n).map(|i| 0.2 + 0.11 * (i % 4) as f32).collect();
        let depth: Vec<f32> = (0..n).map(|i| 1.0 + 0.3 * i as f32).collect();
        let target_depth: Vec<f32> = (0..n).map(|i| 1.4 + 0.05 * i as f32).collect();
        // Pixels 0-2 below the 0.95 threshold, 3-5 above.
        let opacity = [0.3f32, 0.6, 0.9, 0.96, 0.98, 0.99];
        let mut failures = Vec::new();
        for mode in [DepthResidual::OpacityMask, DepthResidual::OpacityWeighted, DepthResidual::Normalised] {
            let w = LossWeights { color_weight: 0.9, opacity_weighted: true, depth_opacity_min: 0.95, depth: mode };
            let frame = LossTarget { rgb: &target, depth: Some(&target_depth), color_mask: None };
            let loss = |d: &[f32], o: &[f32]| photometric_depth_loss(Rendered { color: &color, depth: d, opacity: o }, frame, &w, &mut ImageGrads::default());
            let mut g = ImageGrads::default();
            photometric_depth_loss(Rendered { color: &color, depth: &depth, opacity: &opacity }, frame, &w, &mut g);
            let (dd, dop) = (&g.depth, &g.opacity);
            let counted = dd.iter().filter(|g| **g != 0.0).count();
            let expected = if mode == DepthResidual::OpacityWeighted { 6 } else { 3 };
            if counted != expected {
                failures.push(format!("{mode:?}: {counted} depth residuals, expected {expected}"));
            }
            let h = 1e-3f32;
            for i in 0..n {
                let (mut dp, mut dm) = (depth.clone(), depth.clone());
                dp[i] += h;
                dm[i] -= h;
                let fd = ((loss(&dp, &opacity) - loss(&dm, &opacity)) / (2.0 * h as f64)) as f32;
                if (fd - dd[i]).abs() > 1e-3 * fd.abs().max(dd[i].abs()) + 1e-5 {
                    failures.push(format!("{mode:?} depth {i}: {} vs fd {fd}", dd[i]));
                }
                // Opacity: the threshold is a step, so only pixels away from it (0.95 +- h).
                let (mut op, mut om) = (opacity, opacity);
                op[i] += h;
                om[i] -= h;
                let fd = ((loss(&depth, &op) - loss(&depth, &om)) / (2.0 * h as f64)) as f32;
                if (fd - dop[i]).abs() > 1e-3 * fd.abs().max(dop[i].abs()) + 1e-5 {
                    failures.push(format!("{mode:?} opacity {i}: {} vs fd {fd}", dop[i]));
                }
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
    }
}
