//! Small numeric kernels: a vectorisable `exp`, spherical harmonics with their direction
//! derivatives, and the quaternion-to-rotation map with its backward.

use glam::{Mat3, Vec3};
use std::ops::{Add, Div, Mul, Neg, Sub};
use crate::simd::Simd;

/// `exp(x)` for `x <= 0`, written with adds, multiplies and bit operations only so that LLVM
/// vectorises loops that call it on the baseline x86-64 / aarch64 targets (libm's `expf` is a
/// call and blocks vectorisation). Cody-Waite range reduction and a degree-7 Taylor polynomial:
/// relative error below 2e-7 on `[-87, 0]`; inputs below -87 return `exp(-87)` (~1.6e-38).
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    const SHIFT: f32 = 8_388_608.0; // 2^23: integer m in [0, 2^23) sits in the mantissa bits of m + 2^23
    // Selects (not f32::clamp or saturating casts) so that the compiler emits vector code.
    let x = if x < -87.0 { -87.0 } else { x };
    let x = if x > 0.0 { 0.0 } else { x };
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // 2^n from the biased exponent n + 127 in [1, 127].
    let biased = ((n + 127.0) + SHIFT).to_bits() & 0x007F_FFFF;
    p * f32::from_bits(biased << 23)
}

/// [`exp_neg`] on a vector, with the same operations lane by lane: bit-identical to it on
/// [`crate::simd::Portable`]; the FMA paths fuse the range reduction and the polynomial's
/// steps (within 2e-7 relative of `exp` as well).
#[inline(always)]
pub fn exp_neg_v<S: Simd>(s: S, x: S::V) -> S::V {
    exp_reduced::<S, true>(s, s.min(s.max(x, s.splat(-87.0)), s.splat(0.0)))
}

/// `exp(x)` on a vector for any `x`: inputs are clamped to `[-87, 88]` (so the result is
/// within `[exp(-87), exp(88)]`, finite and normal); relative error below 2e-7 there.
/// Unfused multiply-adds: the same bits on every path (the projection relies on it).
#[inline(always)]
pub fn exp_v<S: Simd>(s: S, x: S::V) -> S::V {
    exp_reduced::<S, false>(s, s.min(s.max(x, s.splat(-87.0)), s.splat(88.0)))
}

/// `a * b + c`, fused (one rounding, where the path has FMA) or not (two roundings: the same
/// bits on every path).
#[inline(always)]
fn madd<S: Simd, const FUSED: bool>(s: S, a: S::V, b: S::V, c: S::V) -> S::V {
    if FUSED { s.mul_add(a, b, c) } else { a * b + c }
}

/// `exp(x)` for `x` in `[-87, 88]`: Cody-Waite reduction to `r` in `[-ln 2 / 2, ln 2 / 2]`,
/// a degree-7 Taylor polynomial, and `2^n` from the exponent bits.
#[inline(always)]
fn exp_reduced<S: Simd, const FUSED: bool>(s: S, x: S::V) -> S::V {
    let mul_add = |a, b, c| madd::<S, FUSED>(s, a, b, c);
    let round = s.splat(12_582_912.0);
    let n = mul_add(x, s.splat(std::f32::consts::LOG2_E), round) - round;
    let r = mul_add(-n, s.splat(0.693_145_75), x);
    let r = mul_add(-n, s.splat(1.428_606_8e-6), r);
    let c = |v: f32| s.splat(v);
    let p = mul_add(r, c(1.0 / 5040.0), c(1.0 / 720.0));
    let p = mul_add(r, p, c(1.0 / 120.0));
    let p = mul_add(r, p, c(1.0 / 24.0));
    let p = mul_add(r, p, c(1.0 / 6.0));
    let p = mul_add(r, p, c(0.5));
    let p = mul_add(r, p, c(1.0));
    let p = mul_add(r, p, c(1.0));
    p * s.pow2i(n)
}

/// `ln(x)` on a vector for positive normal `x` (callers clamp: zero, denormals, infinities and
/// NaN give meaningless lanes). `x = m 2^e` with `m` in `[sqrt(1/2), sqrt(2))`, then
/// `ln m = 2 atanh(s)`, `s = (m - 1) / (m + 1)`, by its series to `s^9` (`|s| <= 0.172`:
/// truncation below 3e-9 relative); relative error about 2e-7. Unfused: the same bits on
/// every path.
#[inline(always)]
pub fn ln_v<S: Simd>(s: S, x: S::V) -> S::V {
    let mul_add = |a, b, c| madd::<S, false>(s, a, b, c);
    let (m, e) = s.frexp(x);
    let big = s.gt(m, s.splat(std::f32::consts::SQRT_2));
    let m = s.select(big, m * s.splat(0.5), m);
    let e = s.select(big, e + s.splat(1.0), e);
    let f = m - s.splat(1.0);
    let t = f / (f + s.splat(2.0));
    let z = t * t;
    let c = |v: f32| s.splat(v);
    let p = mul_add(z, c(2.0 / 9.0), c(2.0 / 7.0));
    let p = mul_add(z, p, c(2.0 / 5.0));
    let p = mul_add(z, p, c(2.0 / 3.0));
    let ln_m = mul_add(t * z, p, t + t);
    mul_add(e, s.splat(0.693_145_75), mul_add(e, s.splat(1.428_606_8e-6), ln_m))
}

/// The logistic sigmoid on a vector through [`exp_v`]: `1 / (1 + exp(-x))`. Exactly 0 below
/// `-ln(f32::MAX)`, where the scalar form's `exp` overflows and it gives 0 too (so a Gaussian
/// of such an opacity logit is culled by both); between that and -88 a denormal, as there.
#[inline(always)]
pub fn sigmoid_v<S: Simd>(s: S, x: S::V) -> S::V {
    let one = s.splat(1.0);
    s.select(s.lt(x, s.splat(-88.722_84)), s.splat(0.0), one / (one + exp_v(s, -x)))
}

/// SH basis constants of 3DGS, band 1 to 3.
const SH_C1: f32 = 0.488_602_5;
const SH_C2: [f32; 5] = [1.092_548_4, -1.092_548_4, 0.315_391_57, -1.092_548_4, 0.546_274_2];
const SH_C3: [f32; 7] = [-0.590_043_6, 2.890_611_4, -0.457_045_8, 0.373_176_33, -0.457_045_8, 1.445_305_7, -0.590_043_6];

/// The real SH basis `Y_k(d)` for `k < coeffs` (at most 16) at unit direction `d`, and
/// `dY_k / dd` (treating `d` as a free 3-vector; the caller projects onto the sphere).
pub fn sh_basis(d: Vec3, coeffs: usize, y: &mut [f32; 16], dy: &mut [Vec3; 16]) {
    let (x, yy_, z) = (d.x, d.y, d.z);
    y[0] = motiongs_core::SH_C0;
    dy[0] = Vec3::ZERO;
    if coeffs <= 1 {
        return;
    }
    let yv = yy_;
    y[1] = -SH_C1 * yv;
    dy[1] = Vec3::new(0.0, -SH_C1, 0.0);
    y[2] = SH_C1 * z;
    dy[2] = Vec3::new(0.0, 0.0, SH_C1);
    y[3] = -SH_C1 * x;
    dy[3] = Vec3::new(-SH_C1, 0.0, 0.0);
    if coeffs <= 4 {
        return;
    }
    let (xx, yy, zz) = (x * x, yv * yv, z * z);
    y[4] = SH_C2[0] * x * yv;
    dy[4] = Vec3::new(SH_C2[0] * yv, SH_C2[0] * x, 0.0);
    y[5] = SH_C2[1] * yv * z;
    dy[5] = Vec3::new(0.0, SH_C2[1] * z, SH_C2[1] * yv);
    y[6] = SH_C2[2] * (2.0 * zz - xx - yy);
    dy[6] = Vec3::new(-2.0 * SH_C2[2] * x, -2.0 * SH_C2[2] * yv, 4.0 * SH_C2[2] * z);
    y[7] = SH_C2[3] * x * z;
    dy[7] = Vec3::new(SH_C2[3] * z, 0.0, SH_C2[3] * x);
    y[8] = SH_C2[4] * (xx - yy);
    dy[8] = Vec3::new(2.0 * SH_C2[4] * x, -2.0 * SH_C2[4] * yv, 0.0);
    if coeffs <= 9 {
        return;
    }
    y[9] = SH_C3[0] * yv * (3.0 * xx - yy);
    dy[9] = Vec3::new(SH_C3[0] * 6.0 * x * yv, SH_C3[0] * (3.0 * xx - 3.0 * yy), 0.0);
    y[10] = SH_C3[1] * x * yv * z;
    dy[10] = Vec3::new(SH_C3[1] * yv * z, SH_C3[1] * x * z, SH_C3[1] * x * yv);
    y[11] = SH_C3[2] * yv * (4.0 * zz - xx - yy);
    dy[11] = Vec3::new(
        SH_C3[2] * -2.0 * x * yv,
        SH_C3[2] * (4.0 * zz - xx - 3.0 * yy),
        SH_C3[2] * 8.0 * yv * z,
    );
    y[12] = SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
    dy[12] = Vec3::new(
        SH_C3[3] * -6.0 * x * z,
        SH_C3[3] * -6.0 * yv * z,
        SH_C3[3] * (6.0 * zz - 3.0 * xx - 3.0 * yy),
    );
    y[13] = SH_C3[4] * x * (4.0 * zz - xx - yy);
    dy[13] = Vec3::new(
        SH_C3[4] * (4.0 * zz - 3.0 * xx - yy),
        SH_C3[4] * -2.0 * x * yv,
        SH_C3[4] * 8.0 * x * z,
    );
    y[14] = SH_C3[5] * z * (xx - yy);
    dy[14] = Vec3::new(SH_C3[5] * 2.0 * x * z, SH_C3[5] * -2.0 * yv * z, SH_C3[5] * (xx - yy));
    y[15] = SH_C3[6] * x * (xx - 3.0 * yy);
    dy[15] = Vec3::new(SH_C3[6] * (3.0 * xx - 3.0 * yy), SH_C3[6] * -6.0 * x * yv, 0.0);
}

/// Rotation matrix of a **unit** quaternion `(w, x, y, z)`.
pub fn quat_to_mat(q: [f32; 4]) -> Mat3 {
    let [w, x, y, z] = q;
    Mat3::from_cols(
        Vec3::new(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        Vec3::new(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        Vec3::new(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    )
}

/// The arithmetic the backward formulas below need: `f32` for the scalar backward, a SIMD
/// vector for the vector one (the same formula either way).
pub trait Arith: Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self> {}
impl<T: Copy + Add<Output = T> + Sub<Output = T> + Mul<Output = T> + Div<Output = T> + Neg<Output = T>> Arith for T {}

/// Backward of [`quat_to_mat`] composed with normalisation: from `dL/dR` (`e[i][j] =
/// dL/dR_ij`) to `dL/dq_raw` for the unit quaternion `q` of a raw one of norm `norm`.
#[inline(always)]
pub fn quat_backward<T: Arith>(q: [T; 4], norm: T, e: [[T; 3]; 3]) -> [T; 4] {
    let [w, x, y, z] = q;
    let two = |v: T| v + v;
    let dw = two(-z * e[0][1] + y * e[0][2] + z * e[1][0] - x * e[1][2] - y * e[2][0] + x * e[2][1]);
    let dx = two(y * e[0][1] + z * e[0][2] + y * e[1][0] - two(x) * e[1][1] - w * e[1][2] + z * e[2][0] + w * e[2][1] - two(x) * e[2][2]);
    let dy = two(-two(y) * e[0][0] + x * e[0][1] + w * e[0][2] + x * e[1][0] + z * e[1][2] - w * e[2][0] + z * e[2][1] - two(y) * e[2][2]);
    let dz = two(-two(z) * e[0][0] - w * e[0][1] + x * e[0][2] + w * e[1][0] - two(z) * e[1][1] + y * e[1][2] + x * e[2][0] + y * e[2][1]);
    // Through q = q_raw / |q_raw|: (I - q q^T) / |q_raw|.
    let dot = w * dw + x * dx + y * dy + z * dz;
    [(dw - w * dot) / norm, (dx - x * dot) / norm, (dy - y * dot) / norm, (dz - z * dot) / norm]
}

/// [`quat_backward`] with `dL/dR` as a matrix (`g.col(j)[i] = dL/dR_ij`).
pub fn quat_to_mat_backward(q: [f32; 4], norm: f32, g: Mat3) -> [f32; 4] {
    let e = |i: usize| [g.x_axis[i], g.y_axis[i], g.z_axis[i]];
    quat_backward(q, norm, [e(0), e(1), e(2)])
}

/// Backward of the inverse of a symmetric 2x2 matrix: from the gradient `(gA, gB, gC)` of its
/// inverse `Q = [[qa, qb], [qb, qc]]` (the conic; `gB` of the off-diagonal entry stored once)
/// to the gradient `(d00, d01, d11)` of the matrix: `dCov = -Q dQ Q`, `dQ = [[gA, gB/2],
/// [gB/2, gC]]`. `half` is 0.5 in `T`.
#[inline(always)]
pub fn sym2_inverse_backward<T: Arith>(q: [T; 3], g: [T; 3], half: T) -> [T; 3] {
    let [qa, qb, qc] = q;
    let (ga, gb, gc) = (g[0], half * g[1], g[2]);
    // P = Q G (2x2), then -P Q.
    let p00 = qa * ga + qb * gb;
    let p01 = qa * gb + qb * gc;
    let p10 = qb * ga + qc * gb;
    let p11 = qb * gb + qc * gc;
    [-(p00 * qa + p01 * qb), -(p00 * qb + p01 * qc), -(p10 * qb + p11 * qc)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_is_accurate() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x <= 0.0 {
            let rel = ((exp_neg(x) as f64 - (x as f64).exp()) / (x as f64).exp()).abs();
            worst = worst.max(rel);
            x += 0.0137;
        }
        assert!(worst < 2e-7, "worst relative error {worst}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert!(exp_neg(-1e9) > 0.0 && exp_neg(-1e9) < 1e-37);
    }

    /// How closely a path's vector exp must match the scalar one.
    #[derive(Clone, Copy)]
    enum Expect {
        /// The portable path: the same operations, the same bits.
        Bits,
        /// The FMA paths: within 3e-7 relative.
        Close,
    }

    /// Every lane of the vector exp (a different input in each) against the scalar one.
    #[inline(always)]
    fn vector_exp_on<S: Simd>(s: S, expect: Expect) -> Vec<String> {
        let mut failures = Vec::new();
        let (mut xs, mut got) = ([0.0f32; crate::simd::MAX_LANES], [0.0f32; crate::simd::MAX_LANES]);
        for i in 0..1000 {
            for (l, x) in xs[..S::LANES].iter_mut().enumerate() {
                *x = -((i * S::LANES + l) as f32) * 0.00573;
            }
            s.store(exp_neg_v(s, s.load(&xs)), &mut got);
            for l in 0..S::LANES {
                let (x, v, e) = (xs[l], got[l], exp_neg(xs[l]));
                let ok = match expect {
                    Expect::Bits => v.to_bits() == e.to_bits(),
                    Expect::Close => ((v as f64 - e as f64) / e as f64).abs() <= 3e-7,
                };
                if !ok {
                    failures.push(format!("{}: lane {l}, x = {x}: {v} vs {e}", std::any::type_name::<S>()));
                }
            }
        }
        failures
    }

    #[test]
    #[allow(unsafe_code)] // enters the `#[target_feature]` functions below
    fn vector_exp_matches_scalar_exp_on_every_path() {
        let mut failures = vector_exp_on(crate::simd::Portable, Expect::Bits);
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(s) = crate::simd::Avx2::new() {
                // SAFETY: the token says the CPU has AVX2 + FMA.
                failures.extend(unsafe { avx2_exp(s) });
            }
            if let Some(s) = crate::simd::Avx512::new() {
                // SAFETY: the token says the CPU has AVX-512F.
                failures.extend(unsafe { avx512_exp(s) });
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// The projection's vector `exp`, `ln` and sigmoid, every lane a different input, against
    /// f64 references: relative error at most `tol` (`ln` absolute near `x = 1`, where its
    /// value vanishes).
    #[inline(always)]
    fn vector_functions_on<S: Simd>(s: S) -> Vec<String> {
        let mut failures = Vec::new();
        let (mut xs, mut got) = ([0.0f32; crate::simd::MAX_LANES], [0.0f32; crate::simd::MAX_LANES]);
        let mut check = |name: &str, xs: &[f32], got: &[f32], reference: &dyn Fn(f64) -> f64, tol: f64| {
            for l in 0..S::LANES {
                let (x, v) = (xs[l] as f64, got[l] as f64);
                let e = reference(x);
                let err = (v - e).abs() / e.abs().max(if name == "ln" { 1.0 } else { f64::MIN_POSITIVE });
                if !(err <= tol) {
                    failures.push(format!("{}: {name} lane {l}, x = {x}: {v} vs {e} (error {err:e})", std::any::type_name::<S>()));
                }
            }
        };
        let steps = 2000;
        for i in 0..steps {
            // exp on [-87, 88], sigmoid on [-40, 40].
            for (l, x) in xs[..S::LANES].iter_mut().enumerate() {
                *x = -87.0 + 175.0 * (i * S::LANES + l) as f32 / (steps * S::LANES) as f32;
            }
            s.store(exp_v(s, s.load(&xs)), &mut got);
            check("exp", &xs, &got, &f64::exp, 3e-7);
            for x in &mut xs[..S::LANES] {
                *x *= 40.0 / 88.0;
            }
            s.store(sigmoid_v(s, s.load(&xs)), &mut got);
            check("sigmoid", &xs, &got, &|x| 1.0 / (1.0 + (-x).exp()), 5e-7);
            // ln over 2^-120 .. 2^120, dense near 1 as well.
            for (l, x) in xs[..S::LANES].iter_mut().enumerate() {
                let k = (i * S::LANES + l) as f32 / (steps * S::LANES) as f32;
                *x = if l % 2 == 0 { (2.0f32).powf(-120.0 + 240.0 * k) } else { 0.5 + 1.5 * k };
            }
            s.store(ln_v(s, s.load(&xs)), &mut got);
            check("ln", &xs, &got, &f64::ln, 3e-7);
        }
        // Outside the clamp range the exp saturates instead of overflowing.
        xs[..S::LANES].fill(1e4);
        s.store(exp_v(s, s.load(&xs)), &mut got);
        if !got[..S::LANES].iter().all(|v| v.is_finite() && *v > 1e38) {
            failures.push(format!("{}: exp(1e4) = {:?}", std::any::type_name::<S>(), &got[..S::LANES]));
        }
        failures
    }

    #[test]
    #[allow(unsafe_code)] // enters the `#[target_feature]` functions below
    fn vector_exp_ln_and_sigmoid_are_accurate_on_every_path() {
        let mut failures = vector_functions_on(crate::simd::Portable);
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(s) = crate::simd::Avx2::new() {
                // SAFETY: the token says the CPU has AVX2 + FMA.
                failures.extend(unsafe { avx2_functions(s) });
            }
            if let Some(s) = crate::simd::Avx512::new() {
                // SAFETY: the token says the CPU has AVX-512F.
                failures.extend(unsafe { avx512_functions(s) });
            }
        }
        assert!(failures.is_empty(), "{} failures: {:#?}", failures.len(), &failures[..failures.len().min(20)]);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn avx2_exp(s: crate::simd::Avx2) -> Vec<String> {
        vector_exp_on(s, Expect::Close)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn avx512_exp(s: crate::simd::Avx512) -> Vec<String> {
        vector_exp_on(s, Expect::Close)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn avx2_functions(s: crate::simd::Avx2) -> Vec<String> {
        vector_functions_on(s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn avx512_functions(s: crate::simd::Avx512) -> Vec<String> {
        vector_functions_on(s)
    }

    #[test]
    fn sh_derivatives_match_finite_differences() {
        let d = Vec3::new(0.3, -0.5, 0.8);
        let (mut y, mut dy) = ([0.0; 16], [Vec3::ZERO; 16]);
        sh_basis(d, 16, &mut y, &mut dy);
        let h = 1e-3;
        for a in 0..3 {
            let mut e = Vec3::ZERO;
            e[a] = h;
            let (mut yp, mut ym, mut dd) = ([0.0; 16], [0.0; 16], [Vec3::ZERO; 16]);
            sh_basis(d + e, 16, &mut yp, &mut dd);
            sh_basis(d - e, 16, &mut ym, &mut dd);
            for k in 0..16 {
                let fd = (yp[k] - ym[k]) / (2.0 * h);
                assert!((fd - dy[k][a]).abs() < 2e-3, "k {k} axis {a}: {fd} vs {}", dy[k][a]);
            }
        }
    }

    #[test]
    fn quaternion_matrix_is_a_rotation() {
        let n = (0.5f32 * 0.5 + 0.1 * 0.1 + 0.7 * 0.7 + 0.2 * 0.2).sqrt();
        let q = [0.5 / n, 0.1 / n, -0.7 / n, 0.2 / n];
        let r = quat_to_mat(q);
        assert!((r * r.transpose() - Mat3::IDENTITY).abs().to_cols_array().iter().all(|&e| e < 1e-6));
        assert!((r.determinant() - 1.0).abs() < 1e-6);
        let glam_r = Mat3::from_quat(glam::Quat::from_xyzw(q[1], q[2], q[3], q[0]));
        assert!((r - glam_r).abs().to_cols_array().iter().all(|&e| e < 1e-6));
    }
}
