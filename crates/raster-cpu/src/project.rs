//! Per-Gaussian projection (EWA splatting) and its analytic backward, pose twist included.

use crate::math::{quat_to_mat, quat_to_mat_backward, sh_basis, sym2_inverse_backward};
use glam::{Mat3, Vec3};
use motiongs_core::{Cutoff, GaussianCloud, View, sigmoid};

pub use motiongs_core::raster::rules::LOW_PASS;
use motiongs_core::raster::rules;

/// The camera in f32 for the kernels.
#[derive(Debug, Clone, Copy)]
pub struct Camera32 {
    /// Rotation `W` of `T_cw`.
    pub rot: Mat3,
    /// Translation of `T_cw`.
    pub trans: Vec3,
    /// Camera centre in the world.
    pub centre: Vec3,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// Limits of `x / z` and `y / z` used in the Jacobian ([`rules::jacobian_limits`]).
    pub lim_x: (f32, f32),
    pub lim_y: (f32, f32),
}

impl Camera32 {
    pub fn new(view: &View) -> Self {
        let k = &view.intrinsics;
        let rot = view.camera_from_world.rotation.matrix().as_mat3();
        let trans = view.camera_from_world.translation.as_vec3();
        let centre = view.camera_from_world.inverse().translation.as_vec3();
        let [x_lo, x_hi, y_lo, y_hi] = rules::jacobian_limits(k);
        Self {
            rot,
            trans,
            centre,
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            lim_x: (x_lo as f32, x_hi as f32),
            lim_y: (y_lo as f32, y_hi as f32),
        }
    }
}

/// What the tile kernels need of a projected Gaussian: one cache line.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
pub struct Splat {
    /// Pixel coordinates of the mean.
    pub mean: [f32; 2],
    /// Conic `(A, B, C)`: the inverse screen covariance `[[A, B], [B, C]]`.
    pub conic: [f32; 3],
    /// Opacity after the mask.
    pub opacity: f32,
    /// RGB colour, clamped at 0.
    pub color: [f32; 3],
    /// Camera-frame depth of the mean.
    pub depth: f32,
    /// Screen radius (3 sigma), pixels; 0 when culled.
    pub radius: f32,
    /// Inclusive pixel box `[x_min, x_max, y_min, y_max]` outside which `alpha < 1/255`
    /// (the opacity-aware extent `|dx| <= sqrt(2 ln(255 o) cov_xx)`, likewise in y).
    pub bbox: [i32; 4],
    /// A lower bound of `power` wherever `alpha >= 1/255` can hold (`-ln(255 o)`, less a margin
    /// of 1e-3 for the rounding of `exp`): the hard-cutoff kernels skip the `exp` of vectors
    /// below it in every lane. It never changes a result.
    pub power_floor: f32,
}

/// Margin of [`Splat::power_floor`] below the exact `-ln(255 o)`: far above the rounding of
/// `exp_neg` (relative 2e-7) and of `power` itself.
const POWER_FLOOR_MARGIN: f32 = 1e-3;

/// Coordinates of a pixel box beyond this are not representable: the box is empty.
pub(crate) const PIXEL_BOX_LIMIT: f32 = 1.0e8;

/// Inclusive box of the pixels within `ex` of `u` and `ey` of `v` (empty when off the
/// representable range; callers clip to the image).
fn pixel_box(u: f32, v: f32, ex: f32, ey: f32) -> [i32; 4] {
    let lim = PIXEL_BOX_LIMIT;
    let ok = (u - ex).abs() < lim && (u + ex).abs() < lim && (v - ey).abs() < lim && (v + ey).abs() < lim;
    if !ok {
        return [1, 0, 1, 0];
    }
    [ceil_i(u - ex) as i32, floor_i(u + ex) as i32, ceil_i(v - ey) as i32, floor_i(v + ey) as i32]
}

/// `2^23`: every f32 of at least this magnitude is an integer.
pub(crate) const EXACT_INTEGERS: f32 = 8_388_608.0;

/// `x.ceil()` through an integer conversion where `|x| < 2^23` (exact there), which baseline
/// x86-64 has no instruction for (`ceil` is a libm call); `x.ceil()` elsewhere.
#[inline(always)]
fn ceil_i(x: f32) -> f32 {
    if x.abs() < EXACT_INTEGERS {
        let t = x as i32 as f32; // truncation toward zero
        if t < x { t + 1.0 } else { t }
    } else {
        x.ceil()
    }
}

/// `x.floor()`, as [`ceil_i`].
#[inline(always)]
fn floor_i(x: f32) -> f32 {
    -ceil_i(-x)
}

/// Everything of the projection of one Gaussian the backward pass needs.
pub struct Projection {
    /// The forward's splat as the scalar projection makes it: the forward itself uses
    /// `project_batch`, and the tests compare the two.
    #[cfg_attr(not(test), expect(dead_code, reason = "read by the tests of project_batch"))]
    pub splat: Splat,
    point_in_camera: Vec3,
    clamped_x: bool,
    clamped_y: bool,
    xr: f32,
    yr: f32,
    t_rows: [Vec3; 2],
    j: [f32; 4], // J00, J02, J11, J12
    sigma: Mat3,
    m: Mat3,
    r: Mat3,
    scale: Vec3, // masked scales
    q_unit: [f32; 4],
    q_norm: f32,
    conic_m: [f32; 3],
    opacity_raw: f32,
    mask_value: f32,
    mask_sigmoid: f32,
    color_raw: [f32; 3],
    dir_unnorm: Vec3,
}

/// Mask value and sigmoid for Gaussian `i` (value 1 and sigmoid 1 without masks).
pub(crate) fn mask_of(cloud: &GaussianCloud, i: usize, view: &View) -> (f32, f32) {
    match cloud.mask_logits() {
        None => (1.0, 1.0),
        Some(m) => {
            let s = sigmoid(m[i]);
            match view.options.cutoff {
                Cutoff::Hard => (if s > view.options.mask_threshold { 1.0 } else { 0.0 }, s),
                Cutoff::Smooth => (s, s),
            }
        }
    }
}

/// A projected Gaussian in screen space, from the scalar [`project`] or the vector
/// [`crate::project_batch`]: what [`finish_splat`] turns into a [`Splat`].
pub(crate) struct Screen {
    pub mean: [f32; 2],
    pub conic: [f32; 3],
    /// `ceil(3 sqrt(lambda_max))` of the screen covariance, pixels.
    pub radius: f32,
    /// Opacity after the mask.
    pub opacity: f32,
    /// `2 ln(255 opacity)`: `alpha = o exp(power)` reaches 1/255 where `power >= -level / 2`.
    pub level: f32,
    /// Inclusive pixel box of that region ([`alpha_box`]).
    pub bbox: [i32; 4],
    /// Colour before the clamp at 0.
    pub color_raw: [f32; 3],
    pub depth: f32,
}

/// The pixel box outside which `alpha < 1/255`: `|dx| <= sqrt(level cov_xx)`, likewise in y,
/// about the mean `(u, v)`; empty where `level <= 0` (the opacity never reaches 1/255).
#[inline(always)]
pub(crate) fn alpha_box(u: f32, v: f32, level: f32, cov_xx: f32, cov_yy: f32) -> [i32; 4] {
    if level > 0.0 {
        pixel_box(u, v, (level * cov_xx).sqrt(), (level * cov_yy).sqrt())
    } else {
        [1, 0, 1, 0]
    }
}

/// The splat of a Gaussian in screen space; `None` where the hard cutoff culls it (its alpha
/// never reaches 1/255 in a representable pixel box).
#[inline(always)]
pub(crate) fn finish_splat(sc: &Screen, cutoff: Cutoff) -> Option<Splat> {
    if cutoff == Cutoff::Hard && sc.bbox[0] > sc.bbox[1] {
        return None;
    }
    Some(Splat {
        mean: sc.mean,
        conic: sc.conic,
        opacity: sc.opacity,
        color: sc.color_raw.map(|c| c.max(0.0)),
        depth: sc.depth,
        radius: sc.radius,
        bbox: sc.bbox,
        power_floor: -0.5 * sc.level - POWER_FLOOR_MARGIN,
    })
}

/// Colour of Gaussian `i` before the clamp at 0: `0.5 + sum_k Y_k(d) sh_k`, with `d` the
/// unit direction of `dir_unnorm` (the mean less the camera centre).
#[inline(always)]
pub(crate) fn sh_color(cloud: &GaussianCloud, i: usize, dir_unnorm: Vec3) -> [f32; 3] {
    let coeffs = cloud.coeffs();
    let sh = cloud.sh_of(i);
    let mut color_raw = [0.5f32; 3];
    if coeffs == 1 {
        // Band 0 only: no view dependence, no basis to evaluate.
        for ch in 0..3 {
            color_raw[ch] += motiongs_core::SH_C0 * sh[0][ch];
        }
    } else {
        let dir = dir_unnorm.normalize_or_zero();
        let (mut y, mut dy) = ([0.0f32; 16], [Vec3::ZERO; 16]);
        sh_basis(dir, coeffs, &mut y, &mut dy);
        for k in 0..coeffs {
            for ch in 0..3 {
                color_raw[ch] += y[k] * sh[k][ch];
            }
        }
    }
    color_raw
}

/// Projects Gaussian `i`; `None` when it is culled (behind the near plane, masked out,
/// non-finite, zero quaternion, degenerate covariance).
///
/// Always inlined: the forward needs only [`Projection::splat`], and inlining lets the compiler
/// drop what only the backward reads.
#[inline(always)]
pub fn project(cloud: &GaussianCloud, i: usize, cam: &Camera32, view: &View) -> Option<Projection> {
    let mean = Vec3::from_array(cloud.means()[i]);
    let log_scale = Vec3::from_array(cloud.log_scales()[i]);
    let q_raw = cloud.rotations()[i];
    let opacity_logit = cloud.opacity_logits()[i];
    // Guards phrased so that NaN fails them.
    if !(mean.is_finite() && log_scale.is_finite() && opacity_logit.is_finite()) {
        return None;
    }
    // The near-plane cull first: in a SLAM map seen from one keyframe many Gaussians are
    // behind the camera, and this is the cheapest test.
    let p = cam.rot * mean + cam.trans;
    if !(p.z > view.options.near_plane) {
        return None;
    }
    let q_norm = (q_raw[0] * q_raw[0] + q_raw[1] * q_raw[1] + q_raw[2] * q_raw[2] + q_raw[3] * q_raw[3]).sqrt();
    if !(q_norm > 1e-12 && q_norm.is_finite()) {
        return None;
    }
    let (mask_value, mask_sigmoid) = mask_of(cloud, i, view);
    if !(mask_value > 0.0) {
        return None;
    }
    let q_unit = q_raw.map(|c| c / q_norm);
    let r = quat_to_mat(q_unit);
    let scale = Vec3::new(log_scale.x.exp(), log_scale.y.exp(), log_scale.z.exp()) * mask_value;
    let m = Mat3::from_cols(r.x_axis * scale.x, r.y_axis * scale.y, r.z_axis * scale.z);
    let sigma = m * m.transpose();

    let inv_z = 1.0 / p.z;
    let (xr_raw, yr_raw) = (p.x * inv_z, p.y * inv_z);
    let xr = xr_raw.clamp(cam.lim_x.0, cam.lim_x.1);
    let yr = yr_raw.clamp(cam.lim_y.0, cam.lim_y.1);
    let clamped_x = xr != xr_raw;
    let clamped_y = yr != yr_raw;
    let j = [cam.fx * inv_z, -cam.fx * xr * inv_z, cam.fy * inv_z, -cam.fy * yr * inv_z];
    // T = J W: rows of the 2x3 matrix.
    let w_rows = [cam.rot.row(0), cam.rot.row(1), cam.rot.row(2)];
    let t_rows = [w_rows[0] * j[0] + w_rows[2] * j[1], w_rows[1] * j[2] + w_rows[2] * j[3]];
    let st0 = sigma * t_rows[0];
    let st1 = sigma * t_rows[1];
    let a = t_rows[0].dot(st0) + LOW_PASS;
    let b = t_rows[0].dot(st1);
    let c = t_rows[1].dot(st1) + LOW_PASS;
    let det = a * c - b * b;
    if !(det > 0.0 && det.is_finite()) {
        return None;
    }
    let inv_det = 1.0 / det;
    let conic = [c * inv_det, -b * inv_det, a * inv_det];
    let mid = 0.5 * (a + c);
    let lambda = mid + (mid * mid - det).max(0.1).sqrt();

    let u = cam.fx * xr_raw + cam.cx;
    let v = cam.fy * yr_raw + cam.cy;

    // Colour from SH, view direction from the camera centre.
    let dir_unnorm = mean - cam.centre;
    let color_raw = sh_color(cloud, i, dir_unnorm);
    if !color_raw.iter().all(|c| c.is_finite()) {
        return None;
    }
    let opacity_raw = sigmoid(opacity_logit);
    let opacity = opacity_raw * mask_value;
    let level = 2.0 * (255.0 * opacity).ln();
    let splat = finish_splat(
        &Screen {
            mean: [u, v],
            conic,
            radius: ceil_i(rules::RADIUS_SIGMAS * lambda.sqrt()),
            opacity,
            level,
            bbox: alpha_box(u, v, level, a, c),
            color_raw,
            depth: p.z,
        },
        view.options.cutoff,
    )?;
    Some(Projection {
        splat,
        point_in_camera: p,
        clamped_x,
        clamped_y,
        xr,
        yr,
        t_rows,
        j,
        sigma,
        m,
        r,
        scale,
        q_unit,
        q_norm,
        conic_m: conic,
        opacity_raw,
        mask_value,
        mask_sigmoid,
        color_raw,
        dir_unnorm,
    })
}

/// Forward-mode derivatives of a splat's pose-dependent fields with respect to the left twist
/// `tau = (rho, theta)`: rows [`SplatTangent::MEAN_U`] .. [`SplatTangent::DEPTH`], one column per
/// twist component. Opacity does not depend on the pose.
#[derive(Debug, Clone, Copy, Default)]
pub struct SplatTangent {
    pub rows: [[f32; 6]; 9],
    /// Whether the colour rows are not all zero (view-dependent colour and unclamped).
    pub color_moves: bool,
}

impl SplatTangent {
    pub const MEAN_U: usize = 0;
    pub const MEAN_V: usize = 1;
    pub const CONIC_A: usize = 2;
    pub const CONIC_B: usize = 3;
    pub const CONIC_C: usize = 4;
    pub const COLOR: usize = 5;
    pub const DEPTH: usize = 8;
}

/// Forward mode of [`project`] for the six twist directions: through the camera point
/// (`dp = rho + theta x p`), through `W` in the screen covariance (`dW = [theta]x W`) and
/// through the SH view direction (the camera centre moves by `-W^T rho`).
pub fn pose_tangent(cloud: &GaussianCloud, i: usize, cam: &Camera32, pr: &Projection) -> SplatTangent {
    let p = pr.point_in_camera;
    let inv_z = 1.0 / p.z;
    let inv_z2 = inv_z * inv_z;
    let (fx, fy) = (cam.fx, cam.fy);
    let (xr_raw, yr_raw) = (p.x * inv_z, p.y * inv_z);
    let w = cam.rot;
    let w_rows = [w.row(0), w.row(1), w.row(2)];
    let [j00, j02, j11, j12] = pr.j;
    let [t0, t1] = pr.t_rows;
    let st0 = pr.sigma * t0;
    let st1 = pr.sigma * t1;
    let [qa, qb, qc] = pr.conic_m;
    let coeffs = cloud.coeffs();
    let dir_len = pr.dir_unnorm.length();
    let view_dependent = coeffs > 1 && dir_len > 0.0;
    let (mut y, mut dy) = ([0.0f32; 16], [Vec3::ZERO; 16]);
    let dir = if dir_len > 0.0 { pr.dir_unnorm / dir_len } else { Vec3::ZERO };
    if view_dependent {
        sh_basis(dir, coeffs, &mut y, &mut dy);
    }
    let sh = cloud.sh_of(i);
    let mut out = SplatTangent::default();
    for k in 0..6 {
        // tau = e_k: a translation (rho = e_k, W fixed) or a rotation about axis a = k - 3
        // (dp = e_a x p, dW = [e_a]x W, whose rows are rows of W up to sign, or zero).
        let (dp, dw_rows) = match k {
            0..3 => (Vec3::AXES[k], [Vec3::ZERO; 3]),
            3 => (Vec3::new(0.0, -p.z, p.y), [Vec3::ZERO, -w_rows[2], w_rows[1]]),
            4 => (Vec3::new(p.z, 0.0, -p.x), [w_rows[2], Vec3::ZERO, -w_rows[0]]),
            _ => (Vec3::new(-p.y, p.x, 0.0), [-w_rows[1], w_rows[0], Vec3::ZERO]),
        };
        let du = fx * (dp.x - xr_raw * dp.z) * inv_z;
        let dv = fy * (dp.y - yr_raw * dp.z) * inv_z;
        let dj00 = -fx * dp.z * inv_z2;
        let dj11 = -fy * dp.z * inv_z2;
        let dj02 = if pr.clamped_x { fx * pr.xr * dp.z * inv_z2 } else { -fx * (dp.x * inv_z2 - 2.0 * p.x * dp.z * inv_z2 * inv_z) };
        let dj12 = if pr.clamped_y { fy * pr.yr * dp.z * inv_z2 } else { -fy * (dp.y * inv_z2 - 2.0 * p.y * dp.z * inv_z2 * inv_z) };
        let dt0 = w_rows[0] * dj00 + dw_rows[0] * j00 + w_rows[2] * dj02 + dw_rows[2] * j02;
        let dt1 = w_rows[1] * dj11 + dw_rows[1] * j11 + w_rows[2] * dj12 + dw_rows[2] * j12;
        // cov = T Sigma T^T (+ low-pass): symmetric product rule.
        let da = 2.0 * dt0.dot(st0);
        let db = dt0.dot(st1) + dt1.dot(st0);
        let dc = 2.0 * dt1.dot(st1);
        // Conic Q = cov^-1: dQ = -Q dCov Q.
        let p00 = qa * da + qb * db;
        let p01 = qa * db + qb * dc;
        let p10 = qb * da + qc * db;
        let p11 = qb * db + qc * dc;
        let rows = &mut out.rows;
        rows[SplatTangent::MEAN_U][k] = du;
        rows[SplatTangent::MEAN_V][k] = dv;
        rows[SplatTangent::CONIC_A][k] = -(p00 * qa + p01 * qb);
        rows[SplatTangent::CONIC_B][k] = -(p00 * qb + p01 * qc);
        rows[SplatTangent::CONIC_C][k] = -(p10 * qb + p11 * qc);
        rows[SplatTangent::DEPTH][k] = dp.z;
        if view_dependent && k < 3 {
            // The view direction (mu - c) / |mu - c| with the centre moving by -W^T rho, rho = e_k.
            let d_unnorm = w.transpose() * Vec3::AXES[k];
            let d_dir = (d_unnorm - dir * dir.dot(d_unnorm)) / dir_len;
            for ch in 0..3 {
                if pr.color_raw[ch] < 0.0 {
                    continue; // clamped at 0: no derivative
                }
                let mut d = 0.0;
                for b in 0..coeffs {
                    d += dy[b].dot(d_dir) * sh[b][ch];
                }
                rows[SplatTangent::COLOR + ch][k] = d;
            }
        }
    }
    out.color_moves = out.rows[SplatTangent::COLOR..SplatTangent::COLOR + 3].iter().flatten().any(|&x| x != 0.0);
    out
}

/// Whether a Gaussian's screen-space gradient ([`SplatGrad::LEN`] floats) is exactly zero (no
/// pixel composited it, e.g. hidden behind others): its parameter and pose gradients are zero
/// too, which the caller's zeroed buffers already hold, so the per-Gaussian backward is
/// skipped. NaN is not zero.
pub(crate) fn untouched(screen_grad: &[f32]) -> bool {
    screen_grad.iter().all(|g| *g == 0.0)
}

/// Screen-space gradients of one Gaussian, summed over pixels by the tile backward.
#[derive(Debug, Clone, Copy, Default)]
pub struct SplatGrad {
    pub mean: [f32; 2],
    pub conic: [f32; 3],
    pub opacity: f32,
    pub color: [f32; 3],
    pub depth: f32,
}

impl SplatGrad {
    pub const LEN: usize = 10;
    pub fn from_slice(s: &[f32]) -> Self {
        Self {
            mean: [s[0], s[1]],
            conic: [s[2], s[3], s[4]],
            opacity: s[5],
            color: [s[6], s[7], s[8]],
            depth: s[9],
        }
    }
}

/// Parameter gradients of one Gaussian.
pub struct ParamGrad {
    pub mean: [f32; 3],
    pub log_scale: [f32; 3],
    pub rotation: [f32; 4],
    pub opacity_logit: f32,
    pub mask_logit: f32,
    /// Pose twist contribution `(rho, theta)`.
    pub twist: [f64; 6],
}

/// Backward of [`project`]: from screen-space gradients to parameter and pose gradients.
/// SH gradients are written to `d_sh` (`coeffs` RGB entries).
pub fn project_backward(
    cloud: &GaussianCloud,
    i: usize,
    cam: &Camera32,
    pr: &Projection,
    g: &SplatGrad,
    d_sh: &mut [[f32; 3]],
) -> ParamGrad {
    let p = pr.point_in_camera;
    let inv_z = 1.0 / p.z;

    // Colour -> SH and view direction (no gradient where the colour was clamped at 0).
    let coeffs = cloud.coeffs();
    let sh = cloud.sh_of(i);
    let dir_len = pr.dir_unnorm.length();
    let dir = if dir_len > 0.0 { pr.dir_unnorm / dir_len } else { Vec3::ZERO };
    let (mut y, mut dy) = ([0.0f32; 16], [Vec3::ZERO; 16]);
    sh_basis(dir, coeffs, &mut y, &mut dy);
    let dcol: [f32; 3] = std::array::from_fn(|ch| if pr.color_raw[ch] < 0.0 { 0.0 } else { g.color[ch] });
    let mut d_dir = Vec3::ZERO;
    for k in 0..coeffs {
        d_sh[k] = [y[k] * dcol[0], y[k] * dcol[1], y[k] * dcol[2]];
        let s = sh[k][0] * dcol[0] + sh[k][1] * dcol[1] + sh[k][2] * dcol[2];
        d_dir += dy[k] * s;
    }
    let mut d_mean_world = Vec3::ZERO;
    let mut d_centre = Vec3::ZERO;
    if coeffs > 1 && dir_len > 0.0 {
        let d_unnorm = (d_dir - dir * dir.dot(d_dir)) / dir_len;
        d_mean_world += d_unnorm;
        d_centre -= d_unnorm;
    }

    // Conic -> screen covariance.
    let [dcov00, dcov01, dcov11] = sym2_inverse_backward(pr.conic_m, g.conic, 0.5);
    // cov = T Sigma T^T: dT = 2 dCov T Sigma, dSigma = T^T dCov T.
    let [t0, t1] = pr.t_rows;
    let st0 = pr.sigma * t0;
    let st1 = pr.sigma * t1;
    let dt0 = (st0 * dcov00 + st1 * dcov01) * 2.0;
    let dt1 = (st0 * dcov01 + st1 * dcov11) * 2.0;
    let outer = |a: Vec3, b: Vec3| Mat3::from_cols(a * b.x, a * b.y, a * b.z);
    let d_sigma = outer(t0, t0) * dcov00 + (outer(t0, t1) + outer(t1, t0)) * dcov01 + outer(t1, t1) * dcov11;
    // T = J W: rows t0 = J00 W0 + J02 W2, t1 = J11 W1 + J12 W2.
    let w = cam.rot;
    let (w0, w1, w2) = (w.row(0), w.row(1), w.row(2));
    let dj00 = dt0.dot(w0);
    let dj02 = dt0.dot(w2);
    let dj11 = dt1.dot(w1);
    let dj12 = dt1.dot(w2);
    // dL/dW (rows): row0 += J00 dt0, row1 += J11 dt1, row2 += J02 dt0 + J12 dt1.
    let [j00, j02, j11, j12] = pr.j;
    let dw_rows = [dt0 * j00, dt1 * j11, dt0 * j02 + dt1 * j12];
    // Pose rotation through W: M = dW W^T; dtheta = (M21 - M12, M02 - M20, M10 - M01).
    let mrow = |r: usize, c: usize| dw_rows[r].dot(w.row(c));
    let mut d_theta = Vec3::new(mrow(2, 1) - mrow(1, 2), mrow(0, 2) - mrow(2, 0), mrow(1, 0) - mrow(0, 1));

    // J -> camera point.
    let (fx, fy) = (cam.fx, cam.fy);
    let mut dp = Vec3::ZERO;
    dp.z += dj00 * (-fx * inv_z * inv_z) + dj11 * (-fy * inv_z * inv_z);
    if pr.clamped_x {
        dp.z += dj02 * (fx * pr.xr * inv_z * inv_z);
    } else {
        dp.x += dj02 * (-fx * inv_z * inv_z);
        dp.z += dj02 * (2.0 * fx * p.x * inv_z * inv_z * inv_z);
    }
    if pr.clamped_y {
        dp.z += dj12 * (fy * pr.yr * inv_z * inv_z);
    } else {
        dp.y += dj12 * (-fy * inv_z * inv_z);
        dp.z += dj12 * (2.0 * fy * p.y * inv_z * inv_z * inv_z);
    }
    // Mean pixel -> camera point (uses the unclamped ratio).
    let (du, dv) = (g.mean[0], g.mean[1]);
    dp.x += du * fx * inv_z;
    dp.y += dv * fy * inv_z;
    dp.z += -(du * fx * p.x + dv * fy * p.y) * inv_z * inv_z;
    // Depth output.
    dp.z += g.depth;

    // Camera point -> world mean and twist: p = W mu + t; dp/dtau = [I | -[p]x].
    d_mean_world += w.transpose() * dp;
    let d_rho = dp - w * d_centre; // camera centre c(tau): dc/drho = -W^T
    d_theta += p.cross(dp);

    // Sigma = M M^T, M = R S: dM = 2 dSigma M.
    let dm = d_sigma * pr.m * 2.0;
    let s = pr.scale;
    let d_scale_masked = Vec3::new(dm.x_axis.dot(pr.r.x_axis), dm.y_axis.dot(pr.r.y_axis), dm.z_axis.dot(pr.r.z_axis));
    let dr = Mat3::from_cols(dm.x_axis * s.x, dm.y_axis * s.y, dm.z_axis * s.z);
    let rotation = quat_to_mat_backward(pr.q_unit, pr.q_norm, dr);
    // scale_masked = mask * exp(log_scale): d/dlog = d * scale_masked.
    let log_scale = (d_scale_masked * s).to_array();

    // Opacity and mask (straight-through: dB/db = sigmoid'(b)).
    let d_opacity_raw = g.opacity * pr.mask_value;
    let opacity_logit = d_opacity_raw * pr.opacity_raw * (1.0 - pr.opacity_raw);
    let mask_logit = if cloud.mask_logits().is_some() {
        let d_mask = g.opacity * pr.opacity_raw + d_scale_masked.dot(s) / pr.mask_value;
        d_mask * pr.mask_sigmoid * (1.0 - pr.mask_sigmoid)
    } else {
        0.0
    };
    ParamGrad {
        mean: d_mean_world.to_array(),
        log_scale,
        rotation,
        opacity_logit,
        mask_logit,
        twist: [
            d_rho.x as f64,
            d_rho.y as f64,
            d_rho.z as f64,
            d_theta.x as f64,
            d_theta.y as f64,
            d_theta.z as f64,
        ],
    }
}
