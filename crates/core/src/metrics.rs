//! Evaluation metrics as the reference systems report them.
//!
//! - [`ate`]: absolute trajectory error, RMSE of positions after Umeyama alignment (SE(3) for
//!   RGB-D, Sim(3) for monocular), poses matched by nearest timestamp like `evo` does.
//! - [`rpe`]: relative pose error between poses a fixed number of matches apart, translation
//!   and rotation (`evo_rpe`), in the ATE alignment's scale.
//! - [`psnr`]: `10 log10(1 / MSE)` for images in `[0, 1]`, optionally over a pixel mask.
//! - [`psnr_over_positive_reference`]: the same over the values where the reference is `> 0`
//!   (MonoGS's evaluation).
//! - [`ssim`]: the 3DGS computation (11x11 Gaussian window, sigma 1.5, zero padding,
//!   `C1 = 0.01^2`, `C2 = 0.03^2`, mean over all pixels and channels), with its per-pixel map.
//! - [`upper_median`]: the element at `len / 2` in a total order, by selection (linear time)
//!   rather than a full sort; the same value a sort would put there.

use crate::{CoreError, RgbImage, Se3, Sim3, So3, Trajectory};
use faer::Mat;
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// The upper median of `values` in the total order `order` (the element a sort would put at
/// `len / 2`), found by selection in linear time; `values` is reordered. `None` when empty.
/// With `f32::total_cmp` / `f64::total_cmp` NaNs order last, as in a sort by them.
pub fn upper_median<T: Copy>(values: &mut [T], order: impl FnMut(&T, &T) -> std::cmp::Ordering) -> Option<T> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    Some(*values.select_nth_unstable_by(mid, order).1)
}

/// Which transform aligns the estimate to the reference before the ATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// No alignment.
    None,
    /// Rotation and translation (RGB-D).
    Se3,
    /// Rotation, translation and scale (monocular).
    Sim3,
}

/// Result of an ATE evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AteResult {
    /// RMSE of the position error, metres.
    pub rmse: f64,
    /// Mean position error, metres.
    pub mean: f64,
    /// Largest position error, metres.
    pub max: f64,
    /// Number of matched poses.
    pub matched: usize,
    /// The alignment `reference_from_estimate` applied.
    pub alignment: Sim3,
}

/// Umeyama's least-squares similarity `y ~ s R x + t` (the `evo` formulation). Needs at least
/// three points for a rotation.
pub fn umeyama(x: &[DVec3], y: &[DVec3], with_scale: bool) -> Result<Sim3, CoreError> {
    let n = x.len();
    if n != y.len() || n < 3 {
        return Err(CoreError::Metric(format!("alignment needs at least 3 point pairs, got {n}")));
    }
    let inv_n = 1.0 / n as f64;
    let mx = x.iter().copied().sum::<DVec3>() * inv_n;
    let my = y.iter().copied().sum::<DVec3>() * inv_n;
    let sigma_x: f64 = x.iter().map(|p| (*p - mx).length_squared()).sum::<f64>() * inv_n;
    let mut cov = Mat::<f64>::zeros(3, 3);
    for (px, py) in x.iter().zip(y) {
        let dx = *px - mx;
        let dy = *py - my;
        for r in 0..3 {
            for c in 0..3 {
                cov[(r, c)] += dy[r] * dx[c] * inv_n;
            }
        }
    }
    umeyama_from_moments(mx, my, sigma_x, &cov, with_scale)
}

/// The Umeyama solve from the point sets' moments: their means `mx`, `my`, the spread
/// `sigma_x` of `x` (mean squared distance from its mean) and the cross-covariance
/// `cov = mean((y - my) (x - mx)^T)`.
fn umeyama_from_moments(mx: DVec3, my: DVec3, sigma_x: f64, cov: &Mat<f64>, with_scale: bool) -> Result<Sim3, CoreError> {
    let svd = cov.svd().map_err(|e| CoreError::Metric(format!("SVD failed: {e:?}")))?;
    let u = svd.U();
    let v = svd.V();
    let d = svd.S().column_vector();
    let to_glam = |m: faer::MatRef<'_, f64>| {
        DMat3::from_cols(
            DVec3::new(m[(0, 0)], m[(1, 0)], m[(2, 0)]),
            DVec3::new(m[(0, 1)], m[(1, 1)], m[(2, 1)]),
            DVec3::new(m[(0, 2)], m[(1, 2)], m[(2, 2)]),
        )
    };
    let (um, vm) = (to_glam(u), to_glam(v));
    let mut s = DMat3::IDENTITY;
    if um.determinant() * vm.determinant() < 0.0 {
        s.z_axis.z = -1.0;
    }
    let r = um * s * vm.transpose();
    let scale = if with_scale {
        if sigma_x.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(CoreError::Metric("degenerate point set: zero spread".into()));
        }
        (d[0] * s.x_axis.x + d[1] * s.y_axis.y + d[2] * s.z_axis.z) / sigma_x
    } else {
        1.0
    };
    let t = my - r * mx * scale;
    Ok(Sim3::new(So3::from_matrix(r), t, scale))
}

/// The index of the stamp of the sorted `stamps` nearest to `t`, if within `max_diff` (the
/// earlier of two at the same distance).
fn nearest_stamp(stamps: &[f64], t: f64, max_diff: f64) -> Option<usize> {
    let j = stamps.partition_point(|&s| s < t);
    let mut best: Option<(usize, f64)> = None;
    for k in [j.wrapping_sub(1), j] {
        if let Some(&s) = stamps.get(k) {
            let d = (s - t).abs();
            if best.is_none_or(|(_, bd)| d < bd) {
                best = Some((k, d));
            }
        }
    }
    best.filter(|&(_, d)| d <= max_diff).map(|(k, _)| k)
}

/// Pairs of indices `(reference, estimate)` matched by nearest timestamp within `max_diff`
/// seconds (iterating over the shorter trajectory, as `evo` does).
pub fn associate(reference: &Trajectory, estimate: &Trajectory, max_diff: f64) -> Vec<(usize, usize)> {
    let nearest = |stamps: &[f64], t: f64| nearest_stamp(stamps, t, max_diff);
    if estimate.len() <= reference.len() {
        estimate
            .stamps
            .iter()
            .enumerate()
            .filter_map(|(ie, &t)| nearest(&reference.stamps, t).map(|ir| (ir, ie)))
            .collect()
    } else {
        reference
            .stamps
            .iter()
            .enumerate()
            .filter_map(|(ir, &t)| nearest(&estimate.stamps, t).map(|ie| (ir, ie)))
            .collect()
    }
}

/// Smallest rms spread of matched positions (m) that a Sim(3) alignment accepts.
pub const MIN_SIM3_SPREAD_M: f64 = 1e-6;

/// Root-mean-square distance of points from their centroid.
fn rms_spread(points: &[DVec3]) -> f64 {
    let n = points.len().max(1) as f64;
    let mean = points.iter().copied().sum::<DVec3>() / n;
    (points.iter().map(|p| (*p - mean).length_squared()).sum::<f64>() / n).sqrt()
}

/// The ATE RMSE of an estimate that grows and whose poses move (a SLAM run's tracked poses,
/// which mapping refines), against a fixed reference, kept up to date in constant time per
/// pose added or moved: the matched pairs' sums (positions, squared norms, cross products) give
/// the Umeyama alignment and the aligned error in closed form, so no pass over the trajectory
/// is needed. Each estimate pose is matched to the nearest reference stamp within `max_diff`
/// when it is added ([`associate`]'s pairing when the estimate is not the longer of the two).
/// Agrees with [`ate`] to rounding (a unit test compares them).
#[derive(Debug, Clone)]
pub struct RunningAte {
    reference: Trajectory,
    alignment: Alignment,
    max_diff: f64,
    /// Per estimate pose: its matched reference position and its own, as summed.
    pairs: Vec<Option<(DVec3, DVec3)>>,
    n: usize,
    sum_est: DVec3,
    sum_ref: DVec3,
    squares_est: f64,
    squares_ref: f64,
    /// `sum(reference * estimate^T)`.
    cross: DMat3,
}

impl RunningAte {
    /// No estimate pose yet.
    pub fn new(reference: Trajectory, alignment: Alignment, max_diff: f64) -> Self {
        Self { reference, alignment, max_diff, pairs: Vec::new(), n: 0, sum_est: DVec3::ZERO, sum_ref: DVec3::ZERO, squares_est: 0.0, squares_ref: 0.0, cross: DMat3::ZERO }
    }

    /// Estimate poses added so far.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// Whether no estimate pose was added.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    fn add(&mut self, reference: DVec3, estimate: DVec3, sign: f64) {
        self.sum_est += sign * estimate;
        self.sum_ref += sign * reference;
        self.squares_est += sign * estimate.length_squared();
        self.squares_ref += sign * reference.length_squared();
        self.cross += DMat3::from_cols(reference * estimate.x, reference * estimate.y, reference * estimate.z) * sign;
    }

    /// Adds the next estimate pose: its timestamp and camera position in the world.
    pub fn push(&mut self, stamp: f64, position: DVec3) {
        let nearest = nearest_stamp(&self.reference.stamps, stamp, self.max_diff);
        let pair = nearest.map(|k| (self.reference.poses[k].translation, position));
        if let Some((r, e)) = pair {
            self.add(r, e, 1.0);
            self.n += 1;
        }
        self.pairs.push(pair);
    }

    /// Moves estimate pose `index` to `position`.
    pub fn update(&mut self, index: usize, position: DVec3) {
        if let Some((r, e)) = self.pairs[index] {
            self.add(r, e, -1.0);
            self.add(r, position, 1.0);
            self.pairs[index] = Some((r, position));
        }
    }

    /// Forgets every estimate pose.
    pub fn clear(&mut self) {
        *self = Self::new(std::mem::take(&mut self.reference), self.alignment, self.max_diff);
    }

    /// The RMSE after the alignment, `None` where [`ate`] has none (fewer than 3 matched
    /// poses to align, none without alignment, a Sim(3) alignment of a trajectory that does not
    /// move).
    pub fn rmse(&self) -> Option<f64> {
        let min = if self.alignment == Alignment::None { 1 } else { 3 };
        if self.n < min {
            return None;
        }
        let inv_n = 1.0 / self.n as f64;
        let (mx, my) = (self.sum_est * inv_n, self.sum_ref * inv_n);
        let sigma_x = (self.squares_est * inv_n - mx.length_squared()).max(0.0);
        let sigma_y = (self.squares_ref * inv_n - my.length_squared()).max(0.0);
        let centred = self.cross * inv_n - DMat3::from_cols(my * mx.x, my * mx.y, my * mx.z);
        let align = match self.alignment {
            Alignment::None => Sim3::IDENTITY,
            Alignment::Se3 | Alignment::Sim3 => {
                if self.alignment == Alignment::Sim3 && !(sigma_x.sqrt() > MIN_SIM3_SPREAD_M && sigma_y.sqrt() > MIN_SIM3_SPREAD_M) {
                    return None;
                }
                let cov = Mat::<f64>::from_fn(3, 3, |r, c| centred.col(c)[r]);
                umeyama_from_moments(mx, my, sigma_x, &cov, self.alignment == Alignment::Sim3).ok()?
            }
        };
        // mean |s R x + t - y|^2 over the pairs, from the moments.
        let (s, r, t) = (align.scale, align.rotation.matrix(), align.translation);
        let mean_sq = s * s * self.squares_est * inv_n + self.squares_ref * inv_n + t.length_squared()
            + 2.0 * s * t.dot(r * mx)
            - 2.0 * t.dot(my)
            - 2.0 * s * trace_of_product(&r, &(self.cross * inv_n));
        Some(mean_sq.max(0.0).sqrt())
    }
}

/// `tr(A^T B)`: the sum of the element-wise products.
fn trace_of_product(a: &DMat3, b: &DMat3) -> f64 {
    a.x_axis.dot(b.x_axis) + a.y_axis.dot(b.y_axis) + a.z_axis.dot(b.z_axis)
}

/// Default timestamp tolerance of the association, seconds (as `evo`).
pub const DEFAULT_MAX_TIME_DIFF: f64 = 0.01;

/// Poses matched by timestamp and the alignment `reference_from_estimate` fitted to their
/// positions: what [`ate`] and [`rpe`] share.
fn matched_and_aligned(reference: &Trajectory, estimate: &Trajectory, alignment: Alignment, max_diff: f64) -> Result<(Vec<(usize, usize)>, Sim3), CoreError> {
    let pairs = associate(reference, estimate, max_diff);
    let min = if alignment == Alignment::None { 1 } else { 3 };
    if pairs.len() < min {
        return Err(CoreError::Metric(format!(
            "only {} poses matched by timestamp within {max_diff} s (need {min})",
            pairs.len()
        )));
    }
    let refs: Vec<DVec3> = pairs.iter().map(|&(r, _)| reference.poses[r].translation).collect();
    let ests: Vec<DVec3> = pairs.iter().map(|&(_, e)| estimate.poses[e].translation).collect();
    if alignment == Alignment::Sim3 {
        // A scale is found from the spread of both point sets: a trajectory that never moves
        // would give scale 0 (or infinity) and a meaningless "perfect" score.
        for (what, pts) in [("reference", &refs), ("estimate", &ests)] {
            let spread = rms_spread(pts);
            if !(spread > MIN_SIM3_SPREAD_M) {
                return Err(CoreError::Metric(format!(
                    "Sim(3) alignment needs the {what} trajectory to move: its matched positions spread {spread:.3e} m (rms), \
                     at most {MIN_SIM3_SPREAD_M:e} m, so no scale can be found"
                )));
            }
        }
    }
    let align = match alignment {
        Alignment::None => Sim3::IDENTITY,
        Alignment::Se3 => umeyama(&ests, &refs, false)?,
        Alignment::Sim3 => umeyama(&ests, &refs, true)?,
    };
    Ok((pairs, align))
}

/// ATE RMSE of `estimate` against `reference` (both `world_from_camera`).
pub fn ate(reference: &Trajectory, estimate: &Trajectory, alignment: Alignment, max_diff: f64) -> Result<AteResult, CoreError> {
    let (pairs, align) = matched_and_aligned(reference, estimate, alignment, max_diff)?;
    let errs: Vec<f64> = pairs.iter().map(|&(r, e)| (align.act(estimate.poses[e].translation) - reference.poses[r].translation).length()).collect();
    let n = errs.len() as f64;
    Ok(AteResult {
        rmse: (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        mean: errs.iter().sum::<f64>() / n,
        max: errs.iter().copied().fold(0.0, f64::max),
        matched: errs.len(),
        alignment: align,
    })
}

/// Result of an RPE evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RpeResult {
    /// RMSE of the relative translation error, metres (after the alignment's scale).
    pub translation_rmse: f64,
    /// RMSE of the relative rotation error, degrees.
    pub rotation_rmse_deg: f64,
    /// Number of pose pairs compared.
    pub pairs: usize,
    /// The scale applied to the estimate's translations (1 unless [`Alignment::Sim3`]).
    pub scale: f64,
}

/// Relative pose error of `estimate` against `reference` (both `world_from_camera`), as
/// `evo_rpe` computes it with `--delta DELTA --delta_unit f` on the poses matched by
/// timestamp (its default pairing: matched poses `0, delta, 2 delta, ...`, each with the
/// next): for each pair `(i, j = i + delta)`,
/// `E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)` with `Q` the reference and `P` the estimate; the
/// translation error is `|t(E)|`, the rotation error the angle of `R(E)`. A rigid alignment
/// does not change relative poses; [`Alignment::Sim3`] scales the estimate's translations by
/// the Umeyama scale first (`evo_rpe -as`), as a monocular trajectory needs.
pub fn rpe(reference: &Trajectory, estimate: &Trajectory, alignment: Alignment, delta: usize, max_diff: f64) -> Result<RpeResult, CoreError> {
    if delta == 0 {
        return Err(CoreError::Metric("RPE needs a pose delta of at least 1".into()));
    }
    let (pairs, align) = matched_and_aligned(reference, estimate, alignment, max_diff)?;
    if pairs.len() <= delta {
        return Err(CoreError::Metric(format!("RPE with delta {delta} needs more than {delta} matched poses, got {}", pairs.len())));
    }
    let scaled = |p: Se3| Se3::new(p.rotation, p.translation * align.scale);
    let (mut t2, mut r2, mut n) = (0.0, 0.0, 0usize);
    for k in (0..pairs.len() - delta).step_by(delta) {
        n += 1;
        let ((ri, ei), (rj, ej)) = (pairs[k], pairs[k + delta]);
        let truth = reference.poses[ri].inverse() * reference.poses[rj];
        let est = scaled(estimate.poses[ei]).inverse() * scaled(estimate.poses[ej]);
        let e = truth.inverse() * est;
        t2 += e.translation.length_squared();
        r2 += e.rotation.log().length().to_degrees().powi(2);
    }
    Ok(RpeResult { translation_rmse: (t2 / n as f64).sqrt(), rotation_rmse_deg: (r2 / n as f64).sqrt(), pairs: n, scale: align.scale })
}

/// Aligns a whole trajectory with a similarity (for plots).
pub fn apply_alignment(traj: &Trajectory, align: &Sim3) -> Trajectory {
    let poses = traj
        .poses
        .iter()
        .map(|p| Se3::new(align.rotation * p.rotation, align.act(p.translation)))
        .collect();
    Trajectory { stamps: traj.stamps.clone(), poses }
}

fn check_same_size(a: &RgbImage, b: &RgbImage) -> Result<(), CoreError> {
    if a.width() != b.width() || a.height() != b.height() {
        return Err(CoreError::Metric(format!(
            "image sizes differ: {}x{} vs {}x{}",
            a.width(),
            a.height(),
            b.width(),
            b.height()
        )));
    }
    Ok(())
}

/// PSNR in dB for images in `[0, 1]`; with `mask`, only over pixels where it is true (all
/// three channels of each). Infinite for identical images.
pub fn psnr(a: &RgbImage, b: &RgbImage, mask: Option<&[bool]>) -> Result<f64, CoreError> {
    psnr_where(a, b, |pixel, _| mask.is_none_or(|m| m[pixel]), "PSNR over an empty mask")
}

/// PSNR over the values (pixel and channel) where `reference` is positive, as MonoGS's
/// evaluation (`mask = gt_image > 0`): black reference values are left out.
pub fn psnr_over_positive_reference(a: &RgbImage, reference: &RgbImage) -> Result<f64, CoreError> {
    psnr_where(a, reference, |_, r| r > 0.0, "PSNR over a reference without a positive value")
}

/// PSNR over the values that `keep(pixel index, reference value)` accepts; `empty` is the
/// error when it accepts none.
fn psnr_where(a: &RgbImage, reference: &RgbImage, keep: impl Fn(usize, f32) -> bool, empty: &str) -> Result<f64, CoreError> {
    check_same_size(a, reference)?;
    let (mut se, mut n) = (0.0f64, 0usize);
    for (i, (&x, &r)) in a.data().iter().zip(reference.data()).enumerate() {
        if keep(i / 3, r) {
            let d = x as f64 - r as f64;
            se += d * d;
            n += 1;
        }
    }
    if n == 0 {
        return Err(CoreError::Metric(empty.into()));
    }
    Ok(10.0 * (1.0 / (se / n as f64)).log10())
}

/// SSIM window radius (11x11 window).
pub const SSIM_RADIUS: usize = 5;
/// SSIM Gaussian window sigma.
pub const SSIM_SIGMA: f64 = 1.5;
const SSIM_C1: f32 = 0.01 * 0.01;
const SSIM_C2: f32 = 0.03 * 0.03;

/// The normalised 11-tap Gaussian window.
pub fn ssim_window() -> [f32; 2 * SSIM_RADIUS + 1] {
    let mut w = [0.0f64; 2 * SSIM_RADIUS + 1];
    for (i, x) in w.iter_mut().enumerate() {
        let d = i as f64 - SSIM_RADIUS as f64;
        *x = (-(d * d) / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let s: f64 = w.iter().sum();
    w.map(|x| (x / s) as f32)
}

/// Separable Gaussian blur with zero padding of a single-channel image (`tmp` is scratch).
///
/// Each output is `sum_k w_k x_k` over the taps inside the image, added in tap order (the
/// same float operations as a per-pixel loop); written tap by tap over whole rows so that the
/// compiler vectorises it, and in parallel over rows (the rows are independent).
pub fn gaussian_blur_zero_pad(src: &[f32], w: usize, h: usize, dst: &mut [f32], tmp: &mut [f32]) {
    use rayon::prelude::*;
    let win = ssim_window();
    let r = SSIM_RADIUS;
    assert!(src.len() >= w * h && dst.len() >= w * h && tmp.len() >= w * h, "blur buffers of {w}x{h}");
    if w == 0 || h == 0 {
        return;
    }
    tmp[..w * h].par_chunks_mut(w).zip(src[..w * h].par_chunks(w)).for_each(|(out, row)| {
        out.fill(0.0);
        for (k, &wk) in win.iter().enumerate() {
            // Output x reads input x + k - r: the outputs whose tap lies inside the row.
            let (lo, hi) = (r.saturating_sub(k), (w + r).saturating_sub(k).min(w));
            if lo >= hi {
                continue;
            }
            let shift = lo + k - r;
            for (o, x) in out[lo..hi].iter_mut().zip(&row[shift..shift + (hi - lo)]) {
                *o += wk * x;
            }
        }
    });
    let tmp = &tmp[..w * h];
    dst[..w * h].par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        out.fill(0.0);
        for (k, &wk) in win.iter().enumerate() {
            let Some(yy) = (y + k).checked_sub(r).filter(|yy| *yy < h) else { continue };
            for (o, x) in out.iter_mut().zip(&tmp[yy * w..(yy + 1) * w]) {
                *o += wk * x;
            }
        }
    });
}

/// SSIM with its per-pixel map (averaged over the channels).
#[derive(Debug, Clone, PartialEq)]
pub struct SsimResult {
    /// Mean over all pixels and channels.
    pub mean: f64,
    /// Per-pixel SSIM, channel mean, row-major.
    pub map: Vec<f32>,
}

impl SsimResult {
    /// Mean of the map over pixels at least `border` pixels from every edge.
    pub fn interior_mean(&self, width: usize, height: usize, border: usize) -> f64 {
        let mut s = 0.0;
        let mut n = 0usize;
        for y in border..height.saturating_sub(border) {
            for x in border..width.saturating_sub(border) {
                s += self.map[y * width + x] as f64;
                n += 1;
            }
        }
        s / n.max(1) as f64
    }
}

/// SSIM as the 3DGS code computes it (see the module docs).
pub fn ssim(a: &RgbImage, b: &RgbImage) -> Result<SsimResult, CoreError> {
    check_same_size(a, b)?;
    let (w, h) = (a.width() as usize, a.height() as usize);
    let n = w * h;
    let mut map = vec![0.0f32; n];
    let mut total = 0.0f64;
    let mut chan_a = vec![0.0f32; n];
    let mut chan_b = vec![0.0f32; n];
    let mut prod = vec![0.0f32; n];
    let mut tmp = vec![0.0f32; n];
    let mut stats: [Vec<f32>; 5] = std::array::from_fn(|_| vec![0.0f32; n]);
    for c in 0..3 {
        for i in 0..n {
            chan_a[i] = a.data()[3 * i + c];
            chan_b[i] = b.data()[3 * i + c];
        }
        let [mu_a, mu_b, saa, sbb, sab] = &mut stats;
        gaussian_blur_zero_pad(&chan_a, w, h, mu_a, &mut tmp);
        gaussian_blur_zero_pad(&chan_b, w, h, mu_b, &mut tmp);
        for i in 0..n {
            prod[i] = chan_a[i] * chan_a[i];
        }
        gaussian_blur_zero_pad(&prod, w, h, saa, &mut tmp);
        for i in 0..n {
            prod[i] = chan_b[i] * chan_b[i];
        }
        gaussian_blur_zero_pad(&prod, w, h, sbb, &mut tmp);
        for i in 0..n {
            prod[i] = chan_a[i] * chan_b[i];
        }
        gaussian_blur_zero_pad(&prod, w, h, sab, &mut tmp);
        for i in 0..n {
            let (ma, mb) = (mu_a[i], mu_b[i]);
            let va = saa[i] - ma * ma;
            let vb = sbb[i] - mb * mb;
            let cov = sab[i] - ma * mb;
            let s = ((2.0 * ma * mb + SSIM_C1) * (2.0 * cov + SSIM_C2))
                / ((ma * ma + mb * mb + SSIM_C1) * (va + vb + SSIM_C2));
            map[i] += s / 3.0;
            total += s as f64;
        }
    }
    Ok(SsimResult { mean: total / (3 * n) as f64, map })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direction of one pass of the separable blur.
    #[derive(PartialEq, Clone, Copy)]
    enum Axis {
        Rows,
        Columns,
    }

    /// The row-wise parallel blur against the per-pixel definition (every in-image tap, in
    /// tap order), bit for bit, on sizes below, at and above the window: an off-by-one tap
    /// range, a dropped border tap or a transposed pass fails it.
    #[test]
    fn blur_equals_the_per_pixel_definition() {
        let win = ssim_window();
        let r = SSIM_RADIUS as isize;
        for (w, h) in [(1, 1), (3, 2), (11, 11), (12, 5), (37, 23), (64, 3)] {
            let src: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 101) as f32 / 100.0 - 0.3).collect();
            // One zero-padded pass of the window along rows or columns, taps in order.
            let pass = |src: &[f32], along: Axis| {
                let mut out = vec![0.0f32; w * h];
                for y in 0..h {
                    for x in 0..w {
                        let (pos, len) = if along == Axis::Rows { (x, w) } else { (y, h) };
                        let mut acc = 0.0;
                        for (k, &wk) in win.iter().enumerate() {
                            let q = pos as isize + k as isize - r;
                            if q >= 0 && (q as usize) < len {
                                let (xx, yy) = if along == Axis::Rows { (q as usize, y) } else { (x, q as usize) };
                                acc += wk * src[yy * w + xx];
                            }
                        }
                        out[y * w + x] = acc;
                    }
                }
                out
            };
            let expected = pass(&pass(&src, Axis::Rows), Axis::Columns);
            let (mut got, mut tmp) = (vec![f32::NAN; w * h], vec![f32::NAN; w * h]);
            gaussian_blur_zero_pad(&src, w, h, &mut got, &mut tmp);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&expected), "{w}x{h}");
        }
    }

    /// The running ATE against [`ate`] over the same poses after every push and every move of
    /// an earlier pose, for each alignment: a dropped or sign-flipped term of the closed form,
    /// a stale pair after a move or a wrong match fails it.
    #[test]
    fn the_running_ate_equals_the_batch_ate_as_poses_arrive_and_move() {
        // Reference at 100 Hz on a curve; the estimate at 30 Hz, scaled, rotated, shifted and
        // noisy, so that no alignment is exact.
        let mut reference = Trajectory::default();
        for i in 0..400 {
            let t = i as f64 * 0.01;
            reference.push(t, Se3::new(So3::IDENTITY, DVec3::new(t.sin(), 0.3 * t, (2.0 * t).cos())));
        }
        let warp = Sim3::new(So3::exp(DVec3::new(0.1, -0.2, 0.3)), DVec3::new(0.5, -1.0, 2.0), 0.7);
        let noise = |i: usize, k: u32| ((i as u32 * 2654435761u32).wrapping_add(k * 40503) % 1000) as f64 * 2e-5;
        let estimate_at = |i: usize, t: f64, moved: f64| {
            let p = DVec3::new(t.sin(), 0.3 * t, (2.0 * t).cos()) + DVec3::new(noise(i, 1), noise(i, 2) + moved, noise(i, 3));
            warp.act(p)
        };
        let mut failures = Vec::new();
        for alignment in [Alignment::None, Alignment::Se3, Alignment::Sim3] {
            let mut running = RunningAte::new(reference.clone(), alignment, DEFAULT_MAX_TIME_DIFF);
            let mut estimate = Trajectory::default();
            for i in 0..110 {
                // 30 Hz stamps, a few off the reference's by more than the tolerance.
                let t = i as f64 / 30.0 + if i % 17 == 5 { 0.006 } else { 0.0 };
                let p = estimate_at(i, t, 0.0);
                running.push(t, p);
                estimate.push(t, Se3::new(So3::IDENTITY, p));
                if i % 7 == 3 {
                    // Mapping moves an older pose, some of them again and again.
                    let j = if i % 2 == 0 { i / 2 } else { (i / 2) % 6 };
                    let q = estimate_at(j, estimate.stamps[j], 0.004 + 1e-4 * i as f64);
                    running.update(j, q);
                    estimate.poses[j].translation = q;
                }
                let batch = ate(&reference, &estimate, alignment, DEFAULT_MAX_TIME_DIFF).ok().map(|r| r.rmse);
                let got = running.rmse();
                let agree = match (got, batch) {
                    (Some(a), Some(b)) => (a - b).abs() <= 1e-9 + 1e-7 * b,
                    (None, None) => true,
                    _ => false,
                };
                if !agree {
                    failures.push(format!("{alignment:?} after {} poses: running {got:?}, batch {batch:?}", i + 1));
                }
            }
            if running.rmse().is_none_or(|r| !(r > 1e-4)) {
                failures.push(format!("{alignment:?}: the noisy estimate has no error: {:?}", running.rmse()));
            }
            running.clear();
            if running.rmse().is_some() || !running.is_empty() {
                failures.push(format!("{alignment:?}: cleared but {:?}", running.rmse()));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    fn traj(points: &[DVec3]) -> Trajectory {
        let mut t = Trajectory::default();
        for (i, p) in points.iter().enumerate() {
            t.push(i as f64 * 0.1, Se3::new(So3::exp(DVec3::new(0.0, 0.01 * i as f64, 0.0)), *p));
        }
        t
    }

    #[test]
    fn sim3_against_a_trajectory_that_never_moves_is_an_error_not_a_perfect_score() {
        let stamps = |n: usize| (0..n).map(|i| i as f64).collect::<Vec<_>>();
        let still = Trajectory { stamps: stamps(10), poses: vec![Se3::IDENTITY; 10] };
        let moving = Trajectory {
            stamps: stamps(10),
            poses: (0..10).map(|i| Se3::new(So3::IDENTITY, DVec3::new(i as f64 * 0.1, (i * i) as f64 * 0.01, 0.0))).collect(),
        };
        let e = ate(&still, &moving, Alignment::Sim3, 0.01).unwrap_err().to_string();
        assert!(e.contains("reference trajectory to move"), "{e}");
        let e = ate(&moving, &still, Alignment::Sim3, 0.01).unwrap_err().to_string();
        assert!(e.contains("estimate trajectory to move"), "{e}");
        // SE(3) has no scale to collapse: the still estimate's error is the reference's spread.
        let r = ate(&moving, &still, Alignment::Se3, 0.01).unwrap();
        assert!(r.rmse > 0.1, "{}", r.rmse);
    }

    #[test]
    fn umeyama_recovers_a_similarity() {
        let pts: Vec<DVec3> = (0..20).map(|i| DVec3::new((i as f64).sin(), (i as f64 * 0.7).cos(), i as f64 * 0.1)).collect();
        let truth = Sim3::new(So3::exp(DVec3::new(0.3, -0.2, 1.0)), DVec3::new(1.0, 2.0, -3.0), 2.5);
        let moved: Vec<DVec3> = pts.iter().map(|p| truth.act(*p)).collect();
        let est = umeyama(&pts, &moved, true).unwrap();
        assert!((est.scale - 2.5).abs() < 1e-9);
        assert!((est.translation - truth.translation).length() < 1e-9);
        let r = ate(&traj(&moved), &traj(&pts), Alignment::Sim3, 0.01).unwrap();
        assert!(r.rmse < 1e-9 && r.matched == 20);
        // Without scale the error is not zero.
        let r = ate(&traj(&moved), &traj(&pts), Alignment::Se3, 0.01).unwrap();
        assert!(r.rmse > 0.1);
    }

    /// A rigid (or, with Sim(3), similar) copy has no relative error; a rotation added to
    /// every step shows as that angle per pair; a delta the matches cannot span is an error.
    #[test]
    fn rpe_ignores_alignment_and_measures_step_errors() {
        let truth: Vec<Se3> = (0..12).map(|i| Se3::exp([0.1 * i as f64, 0.02 * i as f64, 0.01, 0.0, 0.0, 0.05 * i as f64])).collect();
        let reference = Trajectory { stamps: (0..12).map(|i| i as f64).collect(), poses: truth.clone() };
        let offset = Sim3::new(So3::exp(DVec3::new(0.4, -0.1, 0.7)), DVec3::new(1.0, -2.0, 0.5), 0.3);
        let moved = Trajectory { stamps: reference.stamps.clone(), poses: truth.iter().map(|p| Se3::new(offset.rotation * p.rotation, offset.act(p.translation))).collect() };
        let r = rpe(&reference, &moved, Alignment::Sim3, 1, 0.01).unwrap();
        assert!(r.translation_rmse < 1e-9 && r.rotation_rmse_deg < 1e-6 && r.pairs == 11 && (r.scale - 1.0 / 0.3).abs() < 1e-9, "{r:?}");
        // Without the scale, the relative translations are 0.3 times too short.
        assert!(rpe(&reference, &moved, Alignment::Se3, 1, 0.01).unwrap().translation_rmse > 0.05);
        // 0.5 degrees more rotation about z at every pose, growing (the truth turns about z
        // too, so the two commute): each step is 0.5 deg off.
        let drifted = Trajectory {
            stamps: reference.stamps.clone(),
            poses: truth.iter().enumerate().map(|(i, p)| Se3::new(p.rotation * So3::exp(DVec3::new(0.0, 0.0, (0.5 * i as f64).to_radians())), p.translation)).collect(),
        };
        let r = rpe(&reference, &drifted, Alignment::Se3, 1, 0.01).unwrap();
        assert!((r.rotation_rmse_deg - 0.5).abs() < 1e-6, "{r:?}");
        let r = rpe(&reference, &drifted, Alignment::Se3, 3, 0.01).unwrap();
        assert!((r.rotation_rmse_deg - 1.5).abs() < 1e-6 && r.pairs == 3, "{r:?}");
        assert!(rpe(&reference, &drifted, Alignment::Se3, 12, 0.01).unwrap_err().to_string().contains("delta 12"));
        assert!(rpe(&reference, &drifted, Alignment::Se3, 0, 0.01).is_err());
    }

    #[test]
    fn ate_needs_matches() {
        let a = traj(&[DVec3::ZERO; 5]);
        let mut b = a.clone();
        for s in &mut b.stamps {
            *s += 100.0;
        }
        assert!(ate(&a, &b, Alignment::Se3, 0.01).is_err());
    }

    #[test]
    fn psnr_and_ssim_basics() {
        let mut a = RgbImage::new(16, 16);
        for (i, x) in a.data_mut().iter_mut().enumerate() {
            *x = ((i * 37) % 101) as f32 / 100.0;
        }
        let mut b = a.clone();
        assert!(psnr(&a, &b, None).unwrap().is_infinite());
        assert!((ssim(&a, &b).unwrap().mean - 1.0).abs() < 1e-6);
        b.data_mut().iter_mut().for_each(|x| *x = (*x + 0.1).min(1.0));
        let p = psnr(&a, &b, None).unwrap();
        assert!(p > 15.0 && p < 25.0, "{p}");
        assert!(ssim(&a, &b).unwrap().mean < 0.999);
    }

    #[test]
    fn psnr_over_positive_reference_leaves_black_values_out() {
        // Reference: one black pixel (all channels) and one grey; the estimate is off by 0.1
        // on the grey pixel and by 0.5 on the black one, which must not count.
        let reference = RgbImage::from_vec(2, 1, vec![0.0, 0.0, 0.0, 0.5, 0.5, 0.5]).unwrap();
        let a = RgbImage::from_vec(2, 1, vec![0.5, 0.5, 0.5, 0.6, 0.6, 0.6]).unwrap();
        let p = psnr_over_positive_reference(&a, &reference).unwrap();
        assert!((p - 20.0).abs() < 1e-5, "{p}");
        assert!(psnr(&a, &reference, None).unwrap() < p);
        assert!(psnr_over_positive_reference(&a, &RgbImage::new(2, 1)).is_err());
    }

    /// The selection gives what a sort puts at `len / 2`, for odd and even lengths, with
    /// repeated values and NaNs (which order last).
    #[test]
    fn the_upper_median_is_the_sorted_middle() {
        let mut rng = crate::SplitMix64::new(5);
        let mut failures = Vec::new();
        for n in [1usize, 2, 3, 4, 7, 10, 101] {
            let mut v: Vec<f32> = (0..n).map(|_| (rng.below(5) as f32) * 0.5 - 1.0).collect();
            if n > 3 {
                v[1] = f32::NAN;
            }
            let mut sorted = v.clone();
            sorted.sort_by(f32::total_cmp);
            let got = upper_median(&mut v, f32::total_cmp).expect("not empty");
            if got.to_bits() != sorted[n / 2].to_bits() {
                failures.push(format!("n {n}: {got} against {}", sorted[n / 2]));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
        assert_eq!(upper_median(&mut [0.0f64; 0], f64::total_cmp), None);
        assert_eq!(upper_median(&mut [3.0, 1.0, 2.0, 5.0], f64::total_cmp), Some(3.0));
    }
}
