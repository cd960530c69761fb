//! The per-Gaussian stages in SIMD lanes, one Gaussian per lane: the forward's projection
//! ([`project_splats`]) and, for SH band 0, the backward's chain rule from screen-space
//! gradients to the parameters and the pose twist ([`backward_splats`]).
//!
//! The same EWA projection as the scalar [`crate::project::project`], which the pose tangents
//! and the backward of higher SH bands keep (they need its intermediates per Gaussian). The
//! inputs of `LANES` Gaussians are gathered into vectors, the geometry, the opacity and the
//! band-0 colour are computed in vectors (`exp`, `ln` and the sigmoid by the polynomials of
//! [`crate::math`], not libm), the pixel box and the radius too, and each lane's [`Splat`] is
//! finished by the scalar [`finish_splat`], as the scalar projection finishes its own. Higher
//! SH bands are evaluated per lane by the scalar [`sh_color`]. The vector backward recomputes
//! the same projection (`compute`), so its gradient is that of what the forward drew; its
//! formulas are the scalar `project_backward`'s, the quaternion and conic steps shared with it
//! ([`crate::math::quat_backward`], [`crate::math::sym2_inverse_backward`]).
//!
//! Both agree with the scalar code to the rounding of those functions (about 2e-7 relative,
//! more for thin Gaussians, whose conic inversion amplifies rounding). They use no fused
//! multiply-add, so they give the same bits on every SIMD path: FMA's rounding differences
//! would be amplified by the conic's inversion and the compositing's `exp` beyond the 1e-6 by
//! which the paths' images must agree.

use crate::math::{exp_v, ln_v, quat_backward, sigmoid_v, sym2_inverse_backward};
use crate::project::{Camera32, EXACT_INTEGERS, LOW_PASS, PIXEL_BOX_LIMIT, Screen, Splat, SplatGrad, finish_splat, sh_color, untouched};
use crate::simd::{Isa, MAX_LANES, Portable, Simd};
use glam::Vec3;
use motiongs_core::{Cutoff, GaussianCloud, SH_C0, View};

/// `[e(0), e(1), e(2)]` written out: `std::array::from_fn`'s closures are not inlined into
/// the `#[target_feature]` entry points, and the vector operations in them then become calls.
macro_rules! each3 {
    (|$i:ident| $e:expr) => {
        [
            {
                let $i = 0usize;
                $e
            },
            {
                let $i = 1usize;
                $e
            },
            {
                let $i = 2usize;
                $e
            },
        ]
    };
}

/// Projects Gaussians `first .. first + out.len()` of `cloud` into `out` on `isa`; culled
/// Gaussians get [`Splat::default`] (opacity 0).
#[allow(unsafe_code)] // calls the `#[target_feature]` entry points (see `simd`)
pub fn project_splats(isa: Isa, cloud: &GaussianCloud, first: usize, cam: &Camera32, view: &View, out: &mut [Splat]) {
    match isa {
        Isa::Portable => project_block_run::<Portable>(Portable, cloud, first, cam, view, out),
        // SAFETY: an `Isa` holds a token only where the CPU has its instruction set.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2(s) => unsafe { x86_entry::project_avx2(s, cloud, first, cam, view, out) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512(s) => unsafe { x86_entry::project_avx512(s, cloud, first, cam, view, out) },
    }
}

#[cfg(target_arch = "x86_64")]
mod x86_entry {
    use super::*;
    use crate::simd::{Avx2, Avx512};

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn project_avx2(s: Avx2, cloud: &GaussianCloud, first: usize, cam: &Camera32, view: &View, out: &mut [Splat]) {
        project_block_run::<Avx2>(s, cloud, first, cam, view, out);
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn project_avx512(s: Avx512, cloud: &GaussianCloud, first: usize, cam: &Camera32, view: &View, out: &mut [Splat]) {
        project_block_run::<Avx512>(s, cloud, first, cam, view, out);
    }
}

/// Fields gathered per Gaussian, one array of lanes each.
const MEAN: usize = 0; // 3
const LOG_SCALE: usize = 3; // 3
const QUAT: usize = 6; // 4
const OPACITY_LOGIT: usize = 10;
const MASK_LOGIT: usize = 11;
const SH0: usize = 12; // 3
const FIELDS: usize = 15;

/// Per-lane outputs of the vector part, read by the scalar finish.
const OUT_U: usize = 0;
const OUT_V: usize = 1;
const OUT_CONIC: usize = 2; // 3
const OUT_RADIUS: usize = 5;
const OUT_OPACITY: usize = 6;
const OUT_LEVEL: usize = 7;
const OUT_BOX: usize = 8; // 4
const OUT_COLOR: usize = 12; // 3
const OUT_DEPTH: usize = 15;
const OUT_VALID: usize = 16;
const OUTS: usize = 17;

/// Lanes of the gathered inputs and of the outputs, reused from block to block (lanes past a
/// short last block keep the previous block's values, which `valid` masks out).
struct Scratch {
    inputs: [[f32; MAX_LANES]; FIELDS],
    outputs: [[f32; MAX_LANES]; OUTS],
}

#[inline(always)]
fn project_block_run<S: Simd>(s: S, cloud: &GaussianCloud, first: usize, cam: &Camera32, view: &View, out: &mut [Splat]) {
    let lanes = S::LANES;
    let mut scratch = Scratch { inputs: [[0.0; MAX_LANES]; FIELDS], outputs: [[0.0; MAX_LANES]; OUTS] };
    let mut base = 0;
    while base < out.len() {
        let k = lanes.min(out.len() - base);
        project_block(s, cloud, first + base, cam, view, &mut scratch, &mut out[base..base + k]);
        base += k;
    }
}

/// `a * b + c` unfused (two roundings): the same bits on every path.
#[inline(always)]
fn mul_add<S: Simd>(a: S::V, b: S::V, c: S::V) -> S::V {
    a * b + c
}

/// `a . b` of 3-vectors of lanes, unfused, in glam's order (`(a0 b0 + a1 b1) + a2 b2`).
#[inline(always)]
fn dot3<S: Simd>(a: &[S::V; 3], b: &[S::V; 3]) -> S::V {
    mul_add::<S>(a[2], b[2], mul_add::<S>(a[1], b[1], a[0] * b[0]))
}

/// `x` is finite (neither infinite nor NaN): `x - x` is 0 exactly then, NaN otherwise.
#[inline(always)]
#[allow(clippy::eq_op)] // `x - x` is the test, not a mistake
fn finite<S: Simd>(s: S, x: S::V) -> S::M {
    s.le(x - x, s.splat(0.0))
}

/// Gathers the inputs of Gaussians `first .. first + k` into lanes (lanes past `k` keep
/// stale values, which `valid` masks out).
#[inline(always)]
fn gather(cloud: &GaussianCloud, first: usize, k: usize, g: &mut [[f32; MAX_LANES]; FIELDS]) {
    let coeffs = cloud.coeffs();
    let (means, log_scales, rotations, logits, masks, sh) =
        (cloud.means(), cloud.log_scales(), cloud.rotations(), cloud.opacity_logits(), cloud.mask_logits(), cloud.sh());
    for l in 0..k {
        let i = first + l;
        for a in 0..3 {
            g[MEAN + a][l] = means[i][a];
            g[LOG_SCALE + a][l] = log_scales[i][a];
        }
        for a in 0..4 {
            g[QUAT + a][l] = rotations[i][a];
        }
        g[OPACITY_LOGIT][l] = logits[i];
        if let Some(m) = masks {
            g[MASK_LOGIT][l] = m[i];
        }
        if coeffs == 1 {
            for ch in 0..3 {
                g[SH0 + ch][l] = sh[i][ch];
            }
        }
    }
}

/// The projection of a block of Gaussians in lanes: what the forward's splats and the
/// backward need.
struct Lanes<S: Simd> {
    /// Lanes that are real Gaussians and not culled.
    valid: S::M,
    /// Camera-frame mean.
    p: [S::V; 3],
    /// Unit quaternion and the raw one's norm.
    q_unit: [S::V; 4],
    q_norm: S::V,
    /// Mask value (1 or 0 with the hard cutoff, the sigmoid with the smooth one) and sigmoid.
    mask_value: S::V,
    mask_sigmoid: S::V,
    /// Rotation (row-major), masked scales, `M = R diag(scale)` (row-major).
    r: [[S::V; 3]; 3],
    scale: [S::V; 3],
    m: [[S::V; 3]; 3],
    inv_z: S::V,
    /// Clamped `x / z`, `y / z`, and where the clamp acted.
    xr: S::V,
    yr: S::V,
    clamped_x: S::M,
    clamped_y: S::M,
    xr_raw: S::V,
    yr_raw: S::V,
    /// `J00, J02, J11, J12`, the rows of `T = J W`, and `Sigma T^T` (`Sigma = M M^T`).
    j: [S::V; 4],
    t0: [S::V; 3],
    t1: [S::V; 3],
    st0: [S::V; 3],
    st1: [S::V; 3],
    /// Screen covariance `[[ca, cb], [cb, cc]]`, its determinant's inverse, largest eigenvalue.
    ca: S::V,
    cb: S::V,
    cc: S::V,
    inv_det: S::V,
    lambda: S::V,
    /// Band-0 colour before the clamp, opacity before and after the mask, `2 ln(255 o)`.
    color: [S::V; 3],
    opacity_raw: S::V,
    opacity: S::V,
    level: S::V,
}

/// Projects the gathered lanes `g` (the first `k` real).
#[inline(always)]
fn compute<S: Simd>(s: S, g: &[[f32; MAX_LANES]; FIELDS], k: usize, cloud: &GaussianCloud, cam: &Camera32, view: &View) -> Lanes<S> {
    let coeffs = cloud.coeffs();
    let masks = cloud.mask_logits();
    let ld = |f: usize| s.load(&g[f]);
    // Unfused: the projection gives the same bits on every path.
    let (mul_add, dot3) = (mul_add::<S>, dot3::<S>);
    let c = |x: f32| s.splat(x);
    let (zero, one) = (c(0.0), c(1.0));

    let mut valid = s.lt(s.iota(), c(k as f32));
    let mean = [ld(MEAN), ld(MEAN + 1), ld(MEAN + 2)];
    let log_scale = [ld(LOG_SCALE), ld(LOG_SCALE + 1), ld(LOG_SCALE + 2)];
    let opacity_logit = ld(OPACITY_LOGIT);
    for v in mean.iter().chain(&log_scale) {
        valid &= finite(s, *v);
    }
    valid &= finite(s, opacity_logit);

    // Camera frame, near plane.
    let rot = cam.rot;
    let row = |r: usize| [c(rot.col(0)[r]), c(rot.col(1)[r]), c(rot.col(2)[r])];
    let w_rows = [row(0), row(1), row(2)];
    let trans = [c(cam.trans.x), c(cam.trans.y), c(cam.trans.z)];
    // The scalar projection's order of operations (glam's `W * mean + t`): a point near the
    // camera is a difference of large terms, and another order would round it differently.
    let p: [S::V; 3] = each3!(|r| mul_add(w_rows[r][2], mean[2], mul_add(w_rows[r][1], mean[1], w_rows[r][0] * mean[0])) + trans[r]);
    valid &= s.gt(p[2], c(view.options.near_plane));

    // Rotation from the normalised quaternion.
    let q = [ld(QUAT), ld(QUAT + 1), ld(QUAT + 2), ld(QUAT + 3)];
    let q_norm = s.sqrt(mul_add(q[3], q[3], mul_add(q[2], q[2], mul_add(q[1], q[1], q[0] * q[0]))));
    valid &= s.gt(q_norm, c(1e-12)) & finite(s, q_norm);
    let q_unit = [q[0] / q_norm, q[1] / q_norm, q[2] / q_norm, q[3] / q_norm];
    let [w, x, y, z] = q_unit;

    // Mask (value 1 without masks).
    let (mask_value, mask_sigmoid) = match masks {
        None => (one, one),
        Some(_) => {
            let sig = sigmoid_v(s, ld(MASK_LOGIT));
            match view.options.cutoff {
                Cutoff::Hard => (s.select(s.gt(sig, c(view.options.mask_threshold)), one, zero), sig),
                Cutoff::Smooth => (sig, sig),
            }
        }
    };
    valid &= s.gt(mask_value, zero);

    let two = c(2.0);
    // R (row-major r[i][j]) as in `quat_to_mat`.
    let r = [
        [one - two * (y * y + z * z), two * (x * y - w * z), two * (x * z + w * y)],
        [two * (x * y + w * z), one - two * (x * x + z * z), two * (y * z - w * x)],
        [two * (x * z - w * y), two * (y * z + w * x), one - two * (x * x + y * y)],
    ];
    let scale = [exp_v(s, log_scale[0]) * mask_value, exp_v(s, log_scale[1]) * mask_value, exp_v(s, log_scale[2]) * mask_value];
    // M = R diag(scale); Sigma = M M^T (symmetric: six entries).
    let m: [[S::V; 3]; 3] = each3!(|i| each3!(|j| r[i][j] * scale[j]));
    let s00 = dot3(&m[0], &m[0]);
    let s01 = dot3(&m[0], &m[1]);
    let s02 = dot3(&m[0], &m[2]);
    let s11 = dot3(&m[1], &m[1]);
    let s12 = dot3(&m[1], &m[2]);
    let s22 = dot3(&m[2], &m[2]);
    let sigma = [[s00, s01, s02], [s01, s11, s12], [s02, s12, s22]];

    // The projection's Jacobian J (x / z and y / z clamped), T = J W.
    let inv_z = one / p[2];
    let (xr_raw, yr_raw) = (p[0] * inv_z, p[1] * inv_z);
    let xr = s.min(s.max(xr_raw, c(cam.lim_x.0)), c(cam.lim_x.1));
    let yr = s.min(s.max(yr_raw, c(cam.lim_y.0)), c(cam.lim_y.1));
    let (fx, fy) = (c(cam.fx), c(cam.fy));
    let j = [fx * inv_z, -(fx * xr * inv_z), fy * inv_z, -(fy * yr * inv_z)];
    let t0: [S::V; 3] = each3!(|a| mul_add(w_rows[2][a], j[1], w_rows[0][a] * j[0]));
    let t1: [S::V; 3] = each3!(|a| mul_add(w_rows[2][a], j[3], w_rows[1][a] * j[2]));
    let st0: [S::V; 3] = each3!(|a| dot3(&sigma[a], &t0));
    let st1: [S::V; 3] = each3!(|a| dot3(&sigma[a], &t1));
    let ca = dot3(&t0, &st0) + c(LOW_PASS);
    let cb = dot3(&t0, &st1);
    let cc = dot3(&t1, &st1) + c(LOW_PASS);
    let det = ca * cc - cb * cb;
    valid &= s.gt(det, zero) & finite(s, det);
    let inv_det = one / det;
    let mid = c(0.5) * (ca + cc);
    let lambda = mid + s.sqrt(s.max(mid * mid - det, c(0.1)));

    // Band-0 colour (higher bands per lane below), opacity and its alpha >= 1/255 level.
    let color: [S::V; 3] = each3!(|ch| mul_add(c(SH_C0), ld(SH0 + ch), c(0.5)));
    if coeffs == 1 {
        for v in &color {
            valid &= finite(s, *v);
        }
    }
    let opacity_raw = sigmoid_v(s, opacity_logit);
    let opacity = opacity_raw * mask_value;
    // ln of at least the smallest normal float: below it the level is far under 0 anyway.
    let level = two * ln_v(s, s.max(c(255.0) * opacity, c(f32::MIN_POSITIVE)));
    let not_eq = |a: S::V, b: S::V| !(s.le(a, b) & s.ge(a, b));
    Lanes {
        valid,
        p,
        q_unit,
        q_norm,
        mask_value,
        mask_sigmoid,
        r,
        scale,
        m,
        inv_z,
        xr,
        yr,
        clamped_x: not_eq(xr, xr_raw),
        clamped_y: not_eq(yr, yr_raw),
        xr_raw,
        yr_raw,
        j,
        t0,
        t1,
        st0,
        st1,
        ca,
        cb,
        cc,
        inv_det,
        lambda,
        color,
        opacity_raw,
        opacity,
        level,
    }
}

/// Projects `out.len() <= LANES` Gaussians from `first`.
#[inline(always)]
fn project_block<S: Simd>(s: S, cloud: &GaussianCloud, first: usize, cam: &Camera32, view: &View, scratch: &mut Scratch, out: &mut [Splat]) {
    let k = out.len();
    let coeffs = cloud.coeffs();
    let means = cloud.means();
    gather(cloud, first, k, &mut scratch.inputs);
    let Lanes { valid, p, ca, cb, cc, inv_det, lambda, color, opacity, level, xr_raw, yr_raw, .. } = compute(s, &scratch.inputs, k, cloud, cam, view);
    let c = |x: f32| s.splat(x);
    let (zero, one) = (c(0.0), c(1.0));
    let mul_add = mul_add::<S>;
    let (fx, fy) = (c(cam.fx), c(cam.fy));

    // The alpha >= 1/255 box (`project::alpha_box`) and the radius, rounded as `ceil_i` /
    // `floor_i` round (exact through i32 below 2^31; the box is empty beyond its limit).
    let ceil = |x: S::V| {
        let t = s.trunc(x);
        t + s.select(s.lt(t, x), one, zero)
    };
    let u = mul_add(fx, xr_raw, c(cam.cx));
    let v = mul_add(fy, yr_raw, c(cam.cy));
    let (ex, ey) = (s.sqrt(level * ca), s.sqrt(level * cc));
    let ends = [u - ex, u + ex, v - ey, v + ey];
    let lim = c(PIXEL_BOX_LIMIT);
    let mut in_range = s.gt(level, zero);
    for e in &ends {
        in_range &= s.lt(s.max(*e, -*e), lim);
    }
    let bbox = [
        s.select(in_range, ceil(ends[0]), one),
        s.select(in_range, -ceil(-ends[1]), zero),
        s.select(in_range, ceil(ends[2]), one),
        s.select(in_range, -ceil(-ends[3]), zero),
    ];
    let three_sigma = c(motiongs_core::raster::rules::RADIUS_SIGMAS) * s.sqrt(lambda);
    let radius = s.select(s.lt(s.max(three_sigma, -three_sigma), c(EXACT_INTEGERS)), ceil(three_sigma), three_sigma);

    let o = &mut scratch.outputs;
    let mut st = |f: usize, v: S::V| s.store(v, &mut o[f]);
    st(OUT_U, u);
    st(OUT_V, v);
    st(OUT_CONIC, cc * inv_det);
    st(OUT_CONIC + 1, -(cb * inv_det));
    st(OUT_CONIC + 2, ca * inv_det);
    st(OUT_RADIUS, radius);
    st(OUT_OPACITY, opacity);
    st(OUT_LEVEL, level);
    for (e, v) in bbox.iter().enumerate() {
        st(OUT_BOX + e, *v);
    }
    for (ch, v) in color.iter().enumerate() {
        st(OUT_COLOR + ch, *v);
    }
    st(OUT_DEPTH, p[2]);
    st(OUT_VALID, s.select(valid, one, zero));

    for (l, splat) in out.iter_mut().enumerate() {
        *splat = Splat::default();
        if !(o[OUT_VALID][l] > 0.0) {
            continue;
        }
        let color_raw = if coeffs == 1 {
            [o[OUT_COLOR][l], o[OUT_COLOR + 1][l], o[OUT_COLOR + 2][l]]
        } else {
            let i = first + l;
            let color = sh_color(cloud, i, Vec3::from_array(means[i]) - cam.centre);
            if !color.iter().all(|c| c.is_finite()) {
                continue;
            }
            color
        };
        let screen = Screen {
            mean: [o[OUT_U][l], o[OUT_V][l]],
            conic: [o[OUT_CONIC][l], o[OUT_CONIC + 1][l], o[OUT_CONIC + 2][l]],
            radius: o[OUT_RADIUS][l],
            opacity: o[OUT_OPACITY][l],
            level: o[OUT_LEVEL][l],
            bbox: std::array::from_fn(|e| o[OUT_BOX + e][l] as i32),
            color_raw,
            depth: o[OUT_DEPTH][l],
        };
        if let Some(sp) = finish_splat(&screen, view.options.cutoff) {
            *splat = sp;
        }
    }
}

/// Where the per-Gaussian backward of one chunk writes (index 0 is Gaussian `first`); the
/// SH slice has one coefficient per Gaussian (band 0 only).
pub struct GradChunk<'a> {
    pub means: &'a mut [[f32; 3]],
    pub log_scales: &'a mut [[f32; 3]],
    pub rotations: &'a mut [[f32; 4]],
    pub opacity_logits: &'a mut [f32],
    pub mask_logits: &'a mut [f32],
    pub sh: &'a mut [[f32; 3]],
}

/// The per-Gaussian backward (the chain rule from the screen-space gradients `screen_grads`,
/// [`SplatGrad::LEN`] per Gaussian, to the parameters and the pose twist) of Gaussians
/// `first .. first + splats.len()` on `isa`, one Gaussian per lane, for clouds of SH band 0
/// (`cloud.coeffs() == 1`; callers use the scalar `project_backward` otherwise). Gaussians
/// that were not drawn (`splats[i].opacity == 0`), whose screen gradient is exactly zero, or
/// that the projection culls are left as the caller zeroed them. With `grads` `None` only the
/// twists are written. The projection is the forward's (`compute`), so the gradient is that
/// of the function the forward evaluated.
#[allow(unsafe_code)] // calls the `#[target_feature]` entry points (see `simd`)
pub fn backward_splats(isa: Isa, job: &BackwardJob<'_>, twists: &mut [[f64; 6]], grads: Option<GradChunk<'_>>) {
    assert_eq!(job.cloud.coeffs(), 1, "the vector backward covers SH band 0 only");
    assert!(job.screen_grads.len() == job.splats.len() * SplatGrad::LEN && twists.len() == job.splats.len());
    match isa {
        Isa::Portable => backward_run::<Portable>(Portable, job, twists, grads),
        // SAFETY: an `Isa` holds a token only where the CPU has its instruction set.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2(s) => unsafe { x86_backward::backward_avx2(s, job, twists, grads) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512(s) => unsafe { x86_backward::backward_avx512(s, job, twists, grads) },
    }
}

/// The read-only inputs of [`backward_splats`]: Gaussians `first .. first + splats.len()` of
/// `cloud`, their forward's splats, and their screen-space gradients.
pub struct BackwardJob<'a> {
    /// The cloud.
    pub cloud: &'a GaussianCloud,
    /// The index of the first Gaussian of the batch.
    pub first: usize,
    /// The view's camera in f32.
    pub cam: &'a Camera32,
    /// The view.
    pub view: &'a View,
    /// The forward's splats of the batch.
    pub splats: &'a [Splat],
    /// [`SplatGrad::LEN`] screen-space gradients per splat.
    pub screen_grads: &'a [f32],
}

/// One block of lanes of the vector backward: Gaussians `base .. base + k` of the job, their
/// gathered parameters, screen gradients, and which lanes have anything to propagate.
#[derive(Clone, Copy)]
struct BackwardLanes<'a> {
    base: usize,
    k: usize,
    inputs: &'a [[f32; MAX_LANES]; FIELDS],
    screen: &'a [[f32; MAX_LANES]; SplatGrad::LEN],
    active: &'a [bool; MAX_LANES],
}

#[cfg(target_arch = "x86_64")]
mod x86_backward {
    use super::*;
    use crate::simd::{Avx2, Avx512};

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn backward_avx2(s: Avx2, job: &BackwardJob<'_>, twists: &mut [[f64; 6]], grads: Option<GradChunk<'_>>) {
        backward_run::<Avx2>(s, job, twists, grads);
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn backward_avx512(s: Avx512, job: &BackwardJob<'_>, twists: &mut [[f64; 6]], grads: Option<GradChunk<'_>>) {
        backward_run::<Avx512>(s, job, twists, grads);
    }
}

#[inline(always)]
fn backward_run<S: Simd>(s: S, job: &BackwardJob<'_>, twists: &mut [[f64; 6]], mut grads: Option<GradChunk<'_>>) {
    let mut inputs = [[0.0f32; MAX_LANES]; FIELDS];
    let mut screen = [[0.0f32; MAX_LANES]; SplatGrad::LEN];
    let mut active = [false; MAX_LANES];
    let n = job.splats.len();
    let mut base = 0;
    while base < n {
        let k = S::LANES.min(n - base);
        let mut any = false;
        for l in 0..k {
            let i = base + l;
            let g = &job.screen_grads[i * SplatGrad::LEN..(i + 1) * SplatGrad::LEN];
            active[l] = job.splats[i].opacity > 0.0 && !untouched(g);
            any |= active[l];
            for (f, x) in g.iter().enumerate() {
                screen[f][l] = *x;
            }
        }
        if any {
            gather(job.cloud, job.first + base, k, &mut inputs);
            backward_block(s, job, BackwardLanes { base, k, inputs: &inputs, screen: &screen, active: &active }, twists, grads.as_mut());
        }
        base += k;
    }
}

/// Screen-gradient lanes: `SplatGrad`'s layout.
const G_MEAN: usize = 0; // 2
const G_CONIC: usize = 2; // 3
const G_OPACITY: usize = 5;
const G_COLOR: usize = 6; // 3
const G_DEPTH: usize = 9;

#[inline(always)]
fn backward_block<S: Simd>(s: S, job: &BackwardJob<'_>, lanes: BackwardLanes<'_>, twists: &mut [[f64; 6]], grads: Option<&mut GradChunk<'_>>) {
    let BackwardLanes { base, k, inputs, screen, active } = lanes;
    let cam = job.cam;
    let pr = compute(s, inputs, k, job.cloud, cam, job.view);
    let (mul_add, dot3) = (mul_add::<S>, dot3::<S>);
    let c = |x: f32| s.splat(x);
    let (zero, one, two) = (c(0.0), c(1.0), c(2.0));
    let ld = |f: usize| s.load(&screen[f]);

    // Colour -> SH band 0 (no gradient where the colour was clamped at 0).
    let dcol: [S::V; 3] = each3!(|ch| s.select(s.lt(pr.color[ch], zero), zero, ld(G_COLOR + ch)));
    let d_sh0: [S::V; 3] = each3!(|ch| c(SH_C0) * dcol[ch]);

    // Conic -> screen covariance.
    let conic = [pr.cc * pr.inv_det, -(pr.cb * pr.inv_det), pr.ca * pr.inv_det];
    let [dcov00, dcov01, dcov11] = sym2_inverse_backward(conic, [ld(G_CONIC), ld(G_CONIC + 1), ld(G_CONIC + 2)], c(0.5));
    // cov = T Sigma T^T: dT = 2 dCov T Sigma, dSigma = T^T dCov T.
    let (t0, t1) = (pr.t0, pr.t1);
    let dt0: [S::V; 3] = each3!(|a| (pr.st0[a] * dcov00 + pr.st1[a] * dcov01) * two);
    let dt1: [S::V; 3] = each3!(|a| (pr.st0[a] * dcov01 + pr.st1[a] * dcov11) * two);
    let d_sigma: [[S::V; 3]; 3] =
        each3!(|i| each3!(|kk| t0[i] * t0[kk] * dcov00 + (t0[i] * t1[kk] + t1[i] * t0[kk]) * dcov01 + t1[i] * t1[kk] * dcov11));
    // T = J W: rows t0 = J00 W0 + J02 W2, t1 = J11 W1 + J12 W2.
    let rot = cam.rot;
    let w_rows: [[S::V; 3]; 3] = each3!(|r| [c(rot.col(0)[r]), c(rot.col(1)[r]), c(rot.col(2)[r])]);
    let dj00 = dot3(&dt0, &w_rows[0]);
    let dj02 = dot3(&dt0, &w_rows[2]);
    let dj11 = dot3(&dt1, &w_rows[1]);
    let dj12 = dot3(&dt1, &w_rows[2]);
    let [j00, j02, j11, j12] = pr.j;
    let dw_rows: [[S::V; 3]; 3] = [
        each3!(|a| dt0[a] * j00),
        each3!(|a| dt1[a] * j11),
        each3!(|a| dt0[a] * j02 + dt1[a] * j12),
    ];
    // Pose rotation through W: M = dW W^T; dtheta = (M21 - M12, M02 - M20, M10 - M01).
    let mrow = |r: usize, cc: usize| dot3(&dw_rows[r], &w_rows[cc]);
    let mut d_theta = [mrow(2, 1) - mrow(1, 2), mrow(0, 2) - mrow(2, 0), mrow(1, 0) - mrow(0, 1)];

    // J -> camera point, with the clamps of x / z and y / z.
    let (fx, fy) = (c(cam.fx), c(cam.fy));
    let (p, inv_z) = (pr.p, pr.inv_z);
    let inv_z2 = inv_z * inv_z;
    let mut dp = [zero, zero, dj00 * (-fx * inv_z2) + dj11 * (-fy * inv_z2)];
    dp[2] += s.select(pr.clamped_x, dj02 * (fx * pr.xr * inv_z2), dj02 * (two * fx * p[0] * inv_z2 * inv_z));
    dp[0] += s.select(pr.clamped_x, zero, dj02 * (-fx * inv_z2));
    dp[2] += s.select(pr.clamped_y, dj12 * (fy * pr.yr * inv_z2), dj12 * (two * fy * p[1] * inv_z2 * inv_z));
    dp[1] += s.select(pr.clamped_y, zero, dj12 * (-fy * inv_z2));
    // Mean pixel -> camera point (the unclamped ratio), and the depth output.
    let (du, dv) = (ld(G_MEAN), ld(G_MEAN + 1));
    dp[0] += du * fx * inv_z;
    dp[1] += dv * fy * inv_z;
    dp[2] += -(du * fx * p[0] + dv * fy * p[1]) * inv_z2;
    dp[2] += ld(G_DEPTH);

    // Camera point -> world mean and twist: p = W mu + t; dp/dtau = [I | -[p]x] (band 0: no
    // view direction, so the camera centre has no gradient).
    let d_mean_world: [S::V; 3] = each3!(|a| mul_add(w_rows[2][a], dp[2], mul_add(w_rows[1][a], dp[1], w_rows[0][a] * dp[0])));
    d_theta[0] += p[1] * dp[2] - p[2] * dp[1];
    d_theta[1] += p[2] * dp[0] - p[0] * dp[2];
    d_theta[2] += p[0] * dp[1] - p[1] * dp[0];

    // Sigma = M M^T, M = R S: dM = 2 dSigma M; scales and rotation.
    let dm: [[S::V; 3]; 3] = each3!(|i| {
        each3!(|jj| two * mul_add(d_sigma[i][2], pr.m[2][jj], mul_add(d_sigma[i][1], pr.m[1][jj], d_sigma[i][0] * pr.m[0][jj])))
    });
    let d_scale_masked: [S::V; 3] = each3!(|jj| mul_add(dm[2][jj], pr.r[2][jj], mul_add(dm[1][jj], pr.r[1][jj], dm[0][jj] * pr.r[0][jj])));
    let d_rotation_matrix: [[S::V; 3]; 3] = each3!(|i| each3!(|jj| dm[i][jj] * pr.scale[jj]));
    let rotation = quat_backward(pr.q_unit, pr.q_norm, d_rotation_matrix);
    let log_scale: [S::V; 3] = each3!(|a| d_scale_masked[a] * pr.scale[a]);

    // Opacity and mask (straight-through: dB/db = sigmoid'(b)).
    let g_opacity = ld(G_OPACITY);
    let opacity_logit = g_opacity * pr.mask_value * pr.opacity_raw * (one - pr.opacity_raw);
    let d_mask = g_opacity * pr.opacity_raw + dot3(&d_scale_masked, &pr.scale) / pr.mask_value;
    let mask_logit = d_mask * pr.mask_sigmoid * (one - pr.mask_sigmoid);

    // Scatter the lanes that count.
    let mut valid = [0.0f32; MAX_LANES];
    s.store(s.select(pr.valid, one, zero), &mut valid);
    let mut lanes = [[0.0f32; MAX_LANES]; 21];
    let rows: [S::V; 21] = [
        d_mean_world[0],
        d_mean_world[1],
        d_mean_world[2],
        log_scale[0],
        log_scale[1],
        log_scale[2],
        rotation[0],
        rotation[1],
        rotation[2],
        rotation[3],
        opacity_logit,
        mask_logit,
        d_sh0[0],
        d_sh0[1],
        d_sh0[2],
        dp[0],
        dp[1],
        dp[2],
        d_theta[0],
        d_theta[1],
        d_theta[2],
    ];
    for (dst, v) in lanes.iter_mut().zip(rows) {
        s.store(v, dst);
    }
    let has_masks = job.cloud.mask_logits().is_some();
    let mut grads = grads;
    for l in 0..k {
        if !(active[l] && valid[l] > 0.0) {
            continue;
        }
        let i = base + l;
        twists[i] = std::array::from_fn(|a| lanes[15 + a][l] as f64);
        if let Some(g) = grads.as_deref_mut() {
            g.means[i] = [lanes[0][l], lanes[1][l], lanes[2][l]];
            g.log_scales[i] = [lanes[3][l], lanes[4][l], lanes[5][l]];
            g.rotations[i] = [lanes[6][l], lanes[7][l], lanes[8][l], lanes[9][l]];
            g.opacity_logits[i] = lanes[10][l];
            g.mask_logits[i] = if has_masks { lanes[11][l] } else { 0.0 };
            g.sh[i] = [lanes[12][l], lanes[13][l], lanes[14][l]];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::project::project;
    use crate::simd::SimdPath;
    use glam::DVec3;
    use motiongs_core::{Gaussian, Intrinsics, MaskMode, Se3, So3};

    struct Lcg(u64);
    impl Lcg {
        fn f(&mut self, lo: f32, hi: f32) -> f32 {
            self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            lo + (hi - lo) * ((self.0 >> 40) as f32 / (1u64 << 24) as f32)
        }
    }

    /// A cloud with Gaussians in front, behind and beside the camera, some degenerate
    /// (zero quaternion, non-finite fields, tiny opacity, masked out), in a 64x48 view.
    fn scene(seed: u64, sh_degree: u32, mask: MaskMode, cutoff: Cutoff) -> (GaussianCloud, View) {
        let mut rng = Lcg(seed);
        let coeffs = motiongs_core::sh_coeffs_for_degree(sh_degree);
        let mut gaussians = Vec::new();
        for i in 0..203 {
            let mut g = Gaussian::isotropic([rng.f(-3.0, 3.0), rng.f(-2.0, 2.0), rng.f(-1.0, 6.0)], 0.1, 0.5, [0.5; 3]);
            g.log_scale = [rng.f(-5.0, 0.5), rng.f(-5.0, 0.5), rng.f(-5.0, 0.5)];
            g.rotation = [rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0)];
            g.opacity_logit = rng.f(-8.0, 6.0);
            g.mask_logit = rng.f(-3.0, 3.0);
            g.sh = (0..coeffs).map(|_| [rng.f(-1.0, 1.5), rng.f(-1.0, 1.5), rng.f(-1.0, 1.5)]).collect();
            match i % 29 {
                3 => g.rotation = [0.0; 4],
                7 => g.mean[1] = f32::NAN,
                11 => g.log_scale[2] = f32::INFINITY,
                13 => g.opacity_logit = -100.0,
                17 => g.opacity_logit = f32::NAN,
                _ => {}
            }
            gaussians.push(g);
        }
        let cloud = GaussianCloud::from_gaussians(&gaussians, mask).unwrap();
        let k = Intrinsics { width: 64, height: 48, fx: 50.0, fy: 52.0, cx: 31.5, cy: 24.2 };
        let pose = Se3::new(So3::exp(DVec3::new(0.1, -0.2, 0.05)), DVec3::new(0.2, -0.1, 0.3));
        let mut view = View::new(pose, k);
        view.options.cutoff = cutoff;
        (cloud, view)
    }

    fn run(path: SimdPath, cloud: &GaussianCloud, view: &View) -> Vec<Splat> {
        let isa = Isa::new(path).expect("available");
        let cam = Camera32::new(view);
        let mut out = vec![Splat::default(); cloud.len()];
        // Uneven chunks, so that blocks with fewer than LANES Gaussians are covered.
        let mut first = 0;
        for len in [5, 37, 1, 100, 60] {
            project_splats(isa, cloud, first, &cam, view, &mut out[first..first + len]);
            first += len;
        }
        assert_eq!(first, cloud.len());
        out
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 2e-5 * a.abs().max(b.abs()).max(1.0)
    }

    /// The batch projection against the scalar one (the same culling, fields within the
    /// rounding of the vector `exp` / `ln`), and bit-identical across the SIMD paths.
    #[test]
    fn the_batch_projection_matches_the_scalar_one_on_every_path() {
        let mut failures = Vec::new();
        let mut shown = 0;
        for (seed, degree, mask, cutoff) in [
            (1, 0, MaskMode::Unmasked, Cutoff::Hard),
            (2, 0, MaskMode::Masked, Cutoff::Hard),
            (3, 0, MaskMode::Masked, Cutoff::Smooth),
            (4, 2, MaskMode::Masked, Cutoff::Hard),
            (5, 3, MaskMode::Unmasked, Cutoff::Smooth),
        ] {
            let (cloud, view) = scene(seed, degree, mask, cutoff);
            let cam = Camera32::new(&view);
            let reference = run(SimdPath::Portable, &cloud, &view);
            for (i, got) in reference.iter().enumerate() {
                let want = project(&cloud, i, &cam, &view).map_or(Splat::default(), |p| p.splat);
                let tag = format!("seed {seed} Gaussian {i}");
                if (got.opacity > 0.0) != (want.opacity > 0.0) {
                    failures.push(format!("{tag}: culled differently ({} vs scalar {})", got.opacity, want.opacity));
                    continue;
                }
                if !(want.opacity > 0.0) {
                    continue;
                }
                shown += 1;
                let fields = [
                    ("u", got.mean[0], want.mean[0]),
                    ("v", got.mean[1], want.mean[1]),
                    ("A", got.conic[0], want.conic[0]),
                    ("B", got.conic[1], want.conic[1]),
                    ("C", got.conic[2], want.conic[2]),
                    ("opacity", got.opacity, want.opacity),
                    ("r", got.color[0], want.color[0]),
                    ("g", got.color[1], want.color[1]),
                    ("b", got.color[2], want.color[2]),
                    ("depth", got.depth, want.depth),
                    ("radius", got.radius, want.radius),
                ];
                // The conic is the inverse of the screen covariance: rounding differences grow
                // with its condition number (thin Gaussians), by the usual bound.
                let [ca, cb, cc] = want.conic;
                let (tr, det) = (ca + cc, ca * cc - cb * cb);
                let root = (tr * tr - 4.0 * det).max(0.0).sqrt();
                let kappa = (tr + root) / (tr - root).max(1e-30);
                let conic_tol = 2e-6 * kappa * ca.abs().max(cc.abs());
                for (name, a, b) in fields {
                    let conic = matches!(name, "A" | "B" | "C");
                    if conic && !((a - b).abs() <= conic_tol) || !conic && !close(a, b) {
                        failures.push(format!("{tag}: {name} {a} vs scalar {b} (condition {kappa:.1})"));
                    }
                }
                if (cutoff == Cutoff::Hard || want.power_floor.is_finite()) && !close(got.power_floor, want.power_floor) {
                    failures.push(format!("{tag}: power floor {} vs scalar {}", got.power_floor, want.power_floor));
                }
                // Box ends are floor / ceil of values within rounding: equal or one apart.
                if got.bbox.iter().zip(&want.bbox).any(|(a, b)| (a - b).abs() > 1) {
                    failures.push(format!("{tag}: box {:?} vs scalar {:?}", got.bbox, want.bbox));
                }
            }
            for path in SimdPath::available().into_iter().filter(|p| *p != SimdPath::Portable) {
                let got = run(path, &cloud, &view);
                for (i, (a, b)) in got.iter().zip(&reference).enumerate() {
                    let bits = |s: &Splat| {
                        let mut v: Vec<u32> = [s.mean.as_slice(), &s.conic, &[s.opacity], &s.color, &[s.depth, s.radius, s.power_floor]]
                            .concat()
                            .iter()
                            .map(|x| x.to_bits())
                            .collect();
                        v.extend(s.bbox.map(|x| x as u32));
                        v
                    };
                    if bits(a) != bits(b) {
                        failures.push(format!("{path} seed {seed} Gaussian {i}: not the portable bits"));
                    }
                }
            }
        }
        assert!(shown > 300, "the scenes project enough Gaussians ({shown})");
        assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures[..failures.len().min(30)].join("\n"));
    }

    /// The vector per-Gaussian backward against the scalar `project_backward` (which the
    /// finite-difference tests check for every SH degree), on random screen gradients: the
    /// same Gaussians skipped, every gradient within 1e-4 of the scalar one (relative to the
    /// larger of the two and 1e-3 of the largest of its group), and the same bits on every path.
    #[test]
    fn the_vector_backward_matches_the_scalar_one_on_every_path() {
        use crate::project::project_backward;
        let mut failures = Vec::new();
        let mut compared = 0;
        for (seed, mask, cutoff) in
            [(11, MaskMode::Unmasked, Cutoff::Hard), (12, MaskMode::Masked, Cutoff::Hard), (13, MaskMode::Masked, Cutoff::Smooth), (14, MaskMode::Unmasked, Cutoff::Smooth)]
        {
            let (cloud, view) = scene(seed, 0, mask, cutoff);
            let cam = Camera32::new(&view);
            let n = cloud.len();
            let splats = run(SimdPath::Portable, &cloud, &view);
            let mut rng = Lcg(seed + 7);
            let mut screen: Vec<f32> = (0..n * SplatGrad::LEN).map(|_| rng.f(-1.0, 1.0)).collect();
            // Some drawn Gaussians with an exactly zero screen gradient: skipped.
            for i in (0..n).step_by(17) {
                screen[i * SplatGrad::LEN..(i + 1) * SplatGrad::LEN].fill(0.0);
            }
            let vector = |path: SimdPath| {
                let isa = Isa::new(path).expect("available");
                let mut twists = vec![[0.0f64; 6]; n];
                let (mut means, mut log_scales, mut rotations) = (vec![[0.0; 3]; n], vec![[0.0; 3]; n], vec![[0.0; 4]; n]);
                let (mut opacity_logits, mut mask_logits, mut sh) = (vec![0.0; n], vec![0.0; n], vec![[0.0; 3]; n]);
                let mut first = 0;
                for len in [9, 100, 3, 91] {
                    let r = first..first + len;
                    let out = GradChunk {
                        means: &mut means[r.clone()],
                        log_scales: &mut log_scales[r.clone()],
                        rotations: &mut rotations[r.clone()],
                        opacity_logits: &mut opacity_logits[r.clone()],
                        mask_logits: &mut mask_logits[r.clone()],
                        sh: &mut sh[r.clone()],
                    };
                    let sg = &screen[first * SplatGrad::LEN..(first + len) * SplatGrad::LEN];
                    let job = BackwardJob { cloud: &cloud, first, cam: &cam, view: &view, splats: &splats[r.clone()], screen_grads: sg };
                    backward_splats(isa, &job, &mut twists[r], Some(out));
                    first += len;
                }
                assert_eq!(first, n);
                let rows: Vec<Vec<f32>> = (0..n)
                    .map(|i| {
                        let mut v = [means[i].as_slice(), &log_scales[i], &rotations[i], &[opacity_logits[i], mask_logits[i]], &sh[i]].concat();
                        v.extend(twists[i].map(|t| t as f32));
                        v
                    })
                    .collect();
                rows
            };
            let got = vector(SimdPath::Portable);
            let want: Vec<Vec<f32>> = (0..n)
                .map(|i| {
                    let g = &screen[i * SplatGrad::LEN..(i + 1) * SplatGrad::LEN];
                    let skip = !(splats[i].opacity > 0.0) || untouched(g);
                    match project(&cloud, i, &cam, &view) {
                        Some(pr) if !skip => {
                            let mut d_sh = [[0.0f32; 3]; 1];
                            let pg = project_backward(&cloud, i, &cam, &pr, &SplatGrad::from_slice(g), &mut d_sh);
                            let mut v = [pg.mean.as_slice(), &pg.log_scale, &pg.rotation, &[pg.opacity_logit, pg.mask_logit], &d_sh[0]].concat();
                            v.extend(pg.twist.map(|t| t as f32));
                            v
                        }
                        _ => vec![0.0; 21],
                    }
                })
                .collect();
            let names = ["mean", "log_scale", "rotation", "opacity/mask logit", "sh", "twist"];
            let groups = [0..3, 3..6, 6..10, 10..12, 12..15, 15..21];
            for (name, range) in names.iter().zip(&groups) {
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    // Both are f32 evaluations of the gradient; through the conic's inversion
                    // their rounding differences grow with the screen covariance's condition
                    // number (thin Gaussians), relative to the largest entry of the group.
                    let [ca, cb, cc] = splats[i].conic;
                    let (tr, det) = (ca + cc, ca * cc - cb * cb);
                    let root = (tr * tr - 4.0 * det).max(0.0).sqrt();
                    let kappa_screen = (tr + root) / (tr - root).max(1e-30);
                    // ... and with the 3D covariance's (a needle seen end-on is round on screen).
                    let ls = cloud.log_scales()[i];
                    let kappa_3d = (2.0 * (ls[0].max(ls[1]).max(ls[2]) - ls[0].min(ls[1]).min(ls[2]))).exp();
                    let kappa = kappa_screen.max(kappa_3d);
                    let group = b[range.clone()].iter().fold(0.0f32, |m, x| m.max(x.abs()));
                    for e in range.clone() {
                        let (x, y) = (a[e], b[e]);
                        if x != y && !((x - y).abs() <= 1e-4 * x.abs().max(y.abs()) + 1e-6 * kappa * group) {
                            failures.push(format!("seed {seed} Gaussian {i} {name}[{}]: {x} vs scalar {y} (condition {kappa:.0})", e - range.start));
                        }
                    }
                }
            }
            compared += want.iter().filter(|v| v.iter().any(|x| *x != 0.0)).count();
            for path in SimdPath::available().into_iter().filter(|p| *p != SimdPath::Portable) {
                let other = vector(path);
                for (i, (a, b)) in other.iter().zip(&got).enumerate() {
                    if a.iter().zip(b).any(|(x, y)| x.to_bits() != y.to_bits()) {
                        failures.push(format!("{path} seed {seed} Gaussian {i}: not the portable bits"));
                    }
                }
            }
        }
        assert!(compared > 200, "the scenes give enough gradients ({compared})");
        assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures[..failures.len().min(30)].join("\n"));
    }
}
