//! Analytic gradients against central finite differences (smooth-cutoff forward), for every
//! parameter group and the six pose-twist components.
//!
//! Tolerance: an entry passes when `|analytic - fd| <= 2e-2 * max(|analytic|, |fd|) + atol`,
//! with `atol = 3e-3 * (largest |fd| of the group in that scene) + 1e-3`. Steps:
//! [`GAUSSIAN_STEP`] for Gaussian parameters (metres, logs, logits, SH units), [`TWIST_STEP`]
//! for the twist; quaternions are perturbed in their tangent space (`q * exp(h e_k / 2)`) and
//! along their own direction.
//!
//! The steps balance the two errors of a central difference: truncation (`h^2`, small with the
//! smooth cutoff) and the f32 rounding of the rendered images, which divides by `h`. A twist
//! step of 1e-4 let rounding reach 0.02 on a loss of magnitude 13 (CI seed
//! 11597314513363910465, n 4, degree 3: fd 0.1153 against analytic 0.0959, while the 1e-3
//! difference gives 0.0922), and a Gaussian step of 1e-3 missed by 0.0012 on a one-Gaussian
//! scene (seed 1499974653414933131, n 1, degree 1). With the steps below, 600 random scenes on
//! all three SIMD paths passed (2026-12-16, dev-2c).

mod common;

use common::*;
use motiongs_core::{Cutoff, GaussianCloud, MaskMode, Se3};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};
use proptest::prelude::*;

/// Central-difference step for the Gaussian parameters.
const GAUSSIAN_STEP: f32 = 3e-3;
/// Central-difference step for each twist component (radians, metres). The twist's difference
/// is Richardson-extrapolated from the steps `TWIST_STEP` and `3 * TWIST_STEP`, which cancels
/// the `h^2` truncation term: a rotation moves every Gaussian at once, and the loss's third
/// derivative along it can be large (CI seed 2964095516632099477, n 14, degree 2: tau[4]
/// analytic 0.4486, the plain central difference 0.329 at 1e-3 and -0.607 at 3e-3, the
/// extrapolation 0.446; smaller steps converge to the analytic value until rounding takes
/// over: 0.437 at 3e-4).
const TWIST_STEP: f64 = 1e-3;

struct Check {
    failures: Vec<String>,
}

impl Check {
    fn group(&mut self, name: &str, pairs: &[(String, f64, f64)]) {
        let max_fd = pairs.iter().map(|p| p.2.abs()).fold(0.0, f64::max);
        let atol = 3e-3 * max_fd + 1e-3;
        for (what, a, fd) in pairs {
            let err = (a - fd).abs();
            if !(err <= 2e-2 * a.abs().max(fd.abs()) + atol) {
                self.failures.push(format!("{name} {what}: analytic {a:.6} vs fd {fd:.6}"));
            }
        }
    }
}

fn fd<F: FnMut(f32) -> GaussianCloud>(r: &mut CpuRasterizer, scene: &Scene, f: &Functional, h: f32, make: F) -> f64 {
    fd_sides(r, scene, f, h, make, 0.0).0
}

/// The central difference and whether the two one-sided differences about the loss `l0` at
/// zero disagree by more than [`KINK_RATIO`] of the larger: a kink inside `(-h, h)`, where a
/// difference says nothing about the derivative at zero.
fn fd_sides<F: FnMut(f32) -> GaussianCloud>(r: &mut CpuRasterizer, scene: &Scene, f: &Functional, h: f32, mut make: F, l0: f64) -> (f64, bool) {
    let lp = loss(r, &scene.view, &make(h), f);
    let lm = loss(r, &scene.view, &make(-h), f);
    let (fwd, bwd) = ((lp - l0) / h as f64, (l0 - lm) / h as f64);
    ((lp - lm) / (2.0 * h as f64), (fwd - bwd).abs() > KINK_RATIO * fwd.abs().max(bwd.abs()))
}

/// One-sided differences this far apart (relative) mark a kink. The smooth cutoff keeps one:
/// a colour channel clamped at 0 (3DGS's `max(colour, 0)`), which an SH step can straddle
/// (CI seed 234875378991840079, n 1, degree 3: analytic -0.348 against fd -0.288). Elsewhere
/// the loss is smooth and the sides differ by O(h).
const KINK_RATIO: f64 = 0.2;

/// Checks every gradient of one random scene on every SIMD path; returns the failures.
fn check_scene(seed: u64, n: usize, degree: u32) -> Vec<String> {
    SimdPath::available().into_iter().flat_map(|path| check_scene_on(path, seed, n, degree)).collect()
}

fn check_scene_on(path: SimdPath, seed: u64, n: usize, degree: u32) -> Vec<String> {
    let mut rng = common::Rng::new(seed);
    let scene = random_scene(&mut rng, n, degree, MaskMode::Masked, Cutoff::Smooth);
    let pixels = (scene.view.intrinsics.width * scene.view.intrinsics.height) as usize;
    let f = Functional::random(&mut rng, pixels);
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    let (g, twist) = analytic(&mut r, &scene, &f);
    let mut check = Check { failures: Vec::new() };
    let h = GAUSSIAN_STEP;
    let coeffs = scene.cloud.coeffs();

    let mut means = Vec::new();
    let mut scales = Vec::new();
    let mut quats = Vec::new();
    let mut opac = Vec::new();
    let mut shs = Vec::new();
    let mut masks = Vec::new();
    let l0 = loss(&mut r, &scene.view, &scene.cloud, &f);
    let mut sh_kinks = 0;
    for i in 0..n {
        for a in 0..3 {
            let d = fd(&mut r, &scene, &f, h, |e| {
                let mut c = scene.cloud.clone();
                c.params_mut().means[i][a] += e;
                c
            });
            means.push((format!("g{i}[{a}]"), g.means[i][a] as f64, d));
            let d = fd(&mut r, &scene, &f, h, |e| {
                let mut c = scene.cloud.clone();
                c.params_mut().log_scales[i][a] += e;
                c
            });
            scales.push((format!("g{i}[{a}]"), g.log_scales[i][a] as f64, d));
        }
        // Quaternion: tangent directions q * (0, e_k)/2 and the radial direction q.
        let q = scene.cloud.rotations()[i];
        let mul = |a: [f32; 4], b: [f32; 4]| {
            [
                a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
            ]
        };
        for k in 0..4 {
            let tangent = if k < 3 {
                let mut e = [0.0f32; 4];
                e[k + 1] = 0.5;
                mul(q, e)
            } else {
                q
            };
            let d = fd(&mut r, &scene, &f, h, |e| {
                let mut c = scene.cloud.clone();
                let p = c.params_mut();
                if k < 3 {
                    let (s, co) = (0.5 * e).sin_cos();
                    let mut ex = [co, 0.0, 0.0, 0.0];
                    ex[k + 1] = s;
                    p.rotations[i] = mul(q, ex);
                } else {
                    p.rotations[i] = q.map(|x| x * (1.0 + e));
                }
                c
            });
            let a: f64 = (0..4).map(|j| g.rotations[i][j] as f64 * tangent[j] as f64).sum();
            quats.push((format!("g{i} dir{k}"), a, d));
        }
        let d = fd(&mut r, &scene, &f, h, |e| {
            let mut c = scene.cloud.clone();
            c.params_mut().opacity_logits[i] += e;
            c
        });
        opac.push((format!("g{i}"), g.opacity_logits[i] as f64, d));
        for kk in 0..coeffs {
            for ch in 0..3 {
                let (d, kink) = fd_sides(
                    &mut r,
                    &scene,
                    &f,
                    h,
                    |e| {
                        let mut c = scene.cloud.clone();
                        c.params_mut().sh[i * coeffs + kk][ch] += e;
                        c
                    },
                    l0,
                );
                if kink {
                    sh_kinks += 1;
                } else {
                    shs.push((format!("g{i} k{kk} c{ch}"), g.sh[i * coeffs + kk][ch] as f64, d));
                }
            }
        }
        let d = fd(&mut r, &scene, &f, h, |e| {
            let mut c = scene.cloud.clone();
            c.params_mut().mask_logits.as_mut().unwrap()[i] += e;
            c
        });
        masks.push((format!("g{i}"), g.mask_logits[i] as f64, d));
    }
    check.group("mean", &means);
    check.group("log_scale", &scales);
    check.group("quaternion", &quats);
    check.group("opacity_logit", &opac);
    check.group("sh", &shs);
    // The clamp is a rare corner: most entries must be checked, or the test says little.
    if sh_kinks > n * coeffs {
        check.failures.push(format!("sh: {sh_kinks} of {} entries straddle the colour clamp", n * coeffs * 3));
    }
    check.group("mask_logit", &masks);

    let mut tw = Vec::new();
    for k in 0..6 {
        let mut central = |ht: f64| {
            let mut tau = [0.0; 6];
            tau[k] = ht;
            let mut vp = scene.view;
            vp.camera_from_world = Se3::exp(tau) * scene.view.camera_from_world;
            tau[k] = -ht;
            let mut vm = scene.view;
            vm.camera_from_world = Se3::exp(tau) * scene.view.camera_from_world;
            (loss(&mut r, &vp, &scene.cloud, &f) - loss(&mut r, &vm, &scene.cloud, &f)) / (2.0 * ht)
        };
        // Richardson: the h^2 terms of the steps 3h and h cancel.
        let d = (9.0 * central(TWIST_STEP) - central(3.0 * TWIST_STEP)) / 8.0;
        tw.push((format!("tau[{k}]"), twist[k], d));
    }
    check.group("twist", &tw);
    check.failures.into_iter().map(|s| format!("[{path}] seed {seed} n {n} deg {degree}: {s}")).collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn gradients_match_finite_differences(seed in any::<u64>(), n in 1usize..=16, degree in 0u32..=3) {
        let failures = check_scene(seed, n, degree);
        prop_assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
    }
}

/// Two fixed scenes of 12 Gaussians, for quick reruns: degree 3 (the scalar per-Gaussian
/// backward) and degree 0 (the vector one, `backward_splats`).
#[test]
fn fixed_scene_gradients() {
    let failures: Vec<String> = [(42, 12, 3), (43, 12, 0)].into_iter().flat_map(|(s, n, d)| check_scene(s, n, d)).collect();
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
}

/// Scenes whose finite differences were once dominated by rounding or, for the twist, by
/// truncation (see the steps above).
#[test]
fn scenes_sensitive_to_the_step() {
    let failures: Vec<String> =
        [(11597314513363910465u64, 4, 3), (1499974653414933131, 1, 1), (2964095516632099477, 14, 2)].into_iter().flat_map(|(s, n, d)| check_scene(s, n, d)).collect();
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn a_straddled_colour_clamp_is_not_a_gradient_error() {
    // The scene of the CI failure (see `KINK_RATIO`): blue of its one Gaussian within an SH step
    // of the clamp.
    let failures = check_scene(234875378991840079, 1, 3);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
