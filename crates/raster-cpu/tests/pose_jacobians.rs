//! Per-pixel pose Jacobians (forward mode) against central finite differences, and against the
//! reverse mode: for random output gradients `g`, `sum_p J_p^T g_p` must equal the backward's
//! twist gradient.
//!
//! Finite differences: smooth-cutoff forward, the twist perturbed on the left
//! (`Exp(+-h e_k) T_cw`, `h = 5e-4`), every pixel of colour, expected depth and opacity. An
//! entry passes when `|J - fd| <= 2e-2 * max(|J|, |fd|) + atol`, `atol = 5e-3 * (largest |fd|
//! of that output and twist component) + 2e-4` (f32 renders: the difference quotient carries
//! about 1e-4 of rounding). The forward/reverse identity must hold to 1e-4 relative (norm of
//! the difference of the two 6-vectors over the norm of the backward's), with both cutoffs.
//!
//! Mutations these tests were seen to catch (each made by hand in the kernel, then reverted):
//! dropping the `alpha dT` term of `d w`, dropping the conic (EWA covariance) rows, flipping
//! the sign of the `theta x p` term, leaving out the background's share of `d colour`, dropping
//! the SH view-direction rows, and differentiating alpha where it is clamped at 0.99.

mod common;

use common::*;
use motiongs_core::{Cutoff, MaskMode, PoseJacobians, Rasterizer, RenderOutput, Se3, View};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};
use proptest::prelude::*;

fn render(r: &mut CpuRasterizer, view: &View, cloud: &motiongs_core::GaussianCloud) -> RenderOutput {
    let mut out = RenderOutput::default();
    r.forward(view, cloud, &mut out).unwrap();
    out
}

fn jacobians(r: &mut CpuRasterizer, scene: &Scene) -> (RenderOutput, PoseJacobians) {
    let mut out = RenderOutput::default();
    let mut jac = PoseJacobians::default();
    r.forward_with_pose_jacobians(&scene.view, &scene.cloud, &mut out, &mut jac).expect("the CPU backend has pose Jacobians").unwrap();
    (out, jac)
}

/// `(name, output at +h, output at -h, analytic Jacobian rows)`.
type OutputAndJacobian<'a> = (&'a str, &'a [f32], &'a [f32], &'a [[f32; 6]]);

/// Every per-pixel Jacobian entry of one random smooth-cutoff scene against central
/// differences, on every SIMD path.
fn check_against_finite_differences(seed: u64, n: usize, degree: u32) -> Vec<String> {
    SimdPath::available().into_iter().flat_map(|path| finite_differences_on(path, seed, n, degree)).collect()
}

fn finite_differences_on(path: SimdPath, seed: u64, n: usize, degree: u32) -> Vec<String> {
    let mut rng = common::Rng::new(seed);
    let scene = random_scene(&mut rng, n, degree, MaskMode::Masked, Cutoff::Smooth);
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    let (_, jac) = jacobians(&mut r, &scene);
    let h = 5e-4;
    let mut failures = Vec::new();
    for k in 0..6 {
        let mut tau = [0.0; 6];
        tau[k] = h;
        let mut vp = scene.view;
        vp.camera_from_world = Se3::exp(tau) * scene.view.camera_from_world;
        tau[k] = -h;
        let mut vm = scene.view;
        vm.camera_from_world = Se3::exp(tau) * scene.view.camera_from_world;
        let (op, om) = (render(&mut r, &vp, &scene.cloud), render(&mut r, &vm, &scene.cloud));
        let outputs: [OutputAndJacobian<'_>; 3] = [
            ("colour", &op.color, &om.color, &jac.color),
            ("depth", &op.depth, &om.depth, &jac.depth),
            ("opacity", &op.opacity, &om.opacity, &jac.opacity),
        ];
        for (name, plus, minus, analytic) in outputs {
            let fd: Vec<f64> = plus.iter().zip(minus).map(|(a, b)| (*a as f64 - *b as f64) / (2.0 * h)).collect();
            let max_fd = fd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let atol = 5e-3 * max_fd + 2e-4;
            for (p, (d, a)) in fd.iter().zip(analytic).enumerate() {
                let a = a[k] as f64;
                if !((a - d).abs() <= 2e-2 * a.abs().max(d.abs()) + atol) {
                    failures.push(format!("[{path}] seed {seed} n {n} deg {degree}: {name}[{p}] tau[{k}]: analytic {a:.6} vs fd {d:.6}"));
                }
            }
        }
    }
    failures
}

/// `sum_p J_p^T g_p` against the backward's twist gradient for random `g`, with `cutoff`.
fn check_forward_reverse_identity(seed: u64, n: usize, degree: u32, cutoff: Cutoff) -> Result<(), String> {
    let mut rng = common::Rng::new(seed);
    let scene = random_scene(&mut rng, n, degree, MaskMode::Masked, cutoff);
    identity_on(scene, &mut rng, seed, n, degree, cutoff)
}

/// [`identity_on_path`] on every SIMD path.
fn identity_on(scene: Scene, rng: &mut common::Rng, seed: u64, n: usize, degree: u32, cutoff: Cutoff) -> Result<(), String> {
    let pixels = (scene.view.intrinsics.width * scene.view.intrinsics.height) as usize;
    let f = Functional::random(rng, pixels);
    for path in SimdPath::available() {
        identity_on_path(path, &scene, &f, seed, n, degree, cutoff).map_err(|e| format!("[{path}] {e}"))?;
    }
    Ok(())
}

fn identity_on_path(path: SimdPath, scene: &Scene, f: &Functional, seed: u64, n: usize, degree: u32, cutoff: Cutoff) -> Result<(), String> {
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    let (out, jac) = jacobians(&mut r, scene);
    let plain = render(&mut r, &scene.view, &scene.cloud);
    if out != plain {
        return Err(format!("seed {seed}: the Jacobian forward's outputs differ from the plain forward's"));
    }
    let mut forward_mode = [0.0f64; 6];
    let terms = [(&f.wc, &jac.color), (&f.wd, &jac.depth), (&f.wo, &jac.opacity)];
    for (weights, rows) in terms {
        for (w, row) in weights.iter().zip(rows) {
            for k in 0..6 {
                forward_mode[k] += *w as f64 * row[k] as f64;
            }
        }
    }
    // The backward needs the forward of the same view just before it.
    let (_, reverse) = analytic(&mut r, scene, f);
    let norm = |v: &[f64; 6]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let diff: [f64; 6] = std::array::from_fn(|k| forward_mode[k] - reverse[k]);
    let scale = norm(&reverse);
    if !(norm(&diff) <= 1e-4 * scale + 1e-9) {
        return Err(format!("seed {seed} n {n} deg {degree} {cutoff:?}: forward mode {forward_mode:?} vs reverse {reverse:?}"));
    }
    if !(scale > 1e-6) {
        return Err(format!("seed {seed}: a scene without pose gradient tests nothing"));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn pose_jacobians_match_finite_differences(seed in any::<u64>(), n in 1usize..=12, degree in 0u32..=3) {
        let failures = check_against_finite_differences(seed, n, degree);
        prop_assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
    }

    #[test]
    fn forward_mode_agrees_with_reverse_mode(seed in any::<u64>(), n in 1usize..=24, degree in 0u32..=3, hard in any::<bool>()) {
        let cutoff = if hard { Cutoff::Hard } else { Cutoff::Smooth };
        let r = check_forward_reverse_identity(seed, n, degree, cutoff);
        prop_assert!(r.is_ok(), "{}", r.unwrap_err());
    }
}

/// A fixed scene of both kinds (degree 3, 10 Gaussians), for quick reruns.
#[test]
fn fixed_scene_pose_jacobians() {
    let failures = check_against_finite_differences(7, 10, 3);
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
    for cutoff in [Cutoff::Hard, Cutoff::Smooth] {
        check_forward_reverse_identity(7, 10, 3, cutoff).unwrap();
    }
}

/// Nearly opaque Gaussians (opacity 0.9975 > the 0.99 clamp) under the hard cutoff: where alpha
/// is clamped neither mode may see a pose derivative of it.
#[test]
fn clamped_alpha_has_no_pose_derivative_in_either_mode() {
    for seed in 0..4 {
        let mut rng = common::Rng::new(100 + seed);
        let mut scene = random_scene(&mut rng, 8, 0, MaskMode::Unmasked, Cutoff::Hard);
        scene.cloud.params_mut().opacity_logits.iter_mut().for_each(|o| *o = 6.0);
        identity_on(scene, &mut rng, seed, 8, 0, Cutoff::Hard).unwrap();
    }
}

/// Buffers are sized by the call, and a second call of another size reuses them correctly.
#[test]
fn jacobian_buffers_follow_the_image_size() {
    for path in SimdPath::available() {
        let mut rng = common::Rng::new(3);
        let a = random_scene(&mut rng, 6, 0, MaskMode::Unmasked, Cutoff::Hard);
        let b = random_scene(&mut rng, 6, 0, MaskMode::Unmasked, Cutoff::Hard);
        let mut r = CpuRasterizer::with_simd(path).unwrap();
        assert!(r.capabilities().pose_jacobians);
        let (_, ja) = jacobians(&mut r, &a);
        let (_, jb) = jacobians(&mut r, &b);
        for (s, j) in [(&a, &ja), (&b, &jb)] {
            let px = (s.view.intrinsics.width * s.view.intrinsics.height) as usize;
            assert_eq!((j.color.len(), j.depth.len(), j.opacity.len()), (3 * px, px, px));
            assert!(j.depth.iter().flatten().any(|v| *v != 0.0), "some pixel depends on the pose");
        }
    }
}

/// The pose-only backward gives the full backward's twist gradient, bit for bit.
#[test]
fn pose_only_backward_equals_the_full_backwards_twist() {
    for path in SimdPath::available() {
        for (seed, cutoff) in [(11, Cutoff::Hard), (12, Cutoff::Smooth)] {
            let mut rng = common::Rng::new(seed);
            let scene = random_scene(&mut rng, 10, 2, MaskMode::Masked, cutoff);
            let pixels = (scene.view.intrinsics.width * scene.view.intrinsics.height) as usize;
            let f = Functional::random(&mut rng, pixels);
            let mut r = CpuRasterizer::with_simd(path).unwrap();
            let (_, full) = analytic(&mut r, &scene, &f);
            let mut scratch = motiongs_core::GaussianGrads::default();
            let pose_only = r.backward_pose(&scene.view, &scene.cloud, &f.grads(), &mut scratch).unwrap();
            assert_eq!(full, pose_only, "{path} seed {seed}");
            assert!(full.iter().any(|x| *x != 0.0));
        }
    }
}
