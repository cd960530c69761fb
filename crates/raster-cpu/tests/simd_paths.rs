//! Every SIMD path of the machine against the portable path: images, gradients and pose
//! Jacobians agree (FMA changes the rounding, nothing else), and paths are selected as asked.
//!
//! Tolerance of a group (colour, depth, one gradient group, ...): every entry within
//! `rel * max(|a|, |b|) + rel * (largest |value| of the group)`, with `rel = 1e-6` for the
//! forward outputs and `1e-5` for gradients and Jacobians (the figures). The second term
//! keeps sums that cancel to nearly zero from demanding more than their inputs' rounding.

mod common;

use common::*;
use motiongs_core::{Cutoff, GaussianGrads, MaskMode, PoseJacobians, Rasterizer, RenderOutput};
use motiongs_raster_cpu::{CpuRasterizer, RasterError, SimdPath};

fn compare(path: SimdPath, what: &str, rel: f64, a: &[f32], b: &[f32], failures: &mut Vec<String>) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = a.iter().chain(b).fold(0.0f64, |m, x| m.max(x.abs() as f64));
    let mut worst = (0.0f64, 0usize);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let (x, y) = (*x as f64, *y as f64);
        let excess = (x - y).abs() - rel * x.abs().max(y.abs()) - rel * scale;
        if !(excess <= 0.0) && !(excess <= worst.0) {
            worst = (excess, i);
        }
    }
    if worst.0 > 0.0 {
        let i = worst.1;
        failures.push(format!("{path} {what}[{i}]: {} vs portable {} (group max {scale:.3e})", a[i], b[i]));
    }
}

struct Run {
    out: RenderOutput,
    grads: GaussianGrads,
    twist: [f64; 6],
    jac: PoseJacobians,
}

fn run(path: SimdPath, scene: &Scene, f: &Functional) -> Run {
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    assert_eq!(r.simd_path(), path);
    let mut jac = PoseJacobians::default();
    let mut out = RenderOutput::default();
    r.forward_with_pose_jacobians(&scene.view, &scene.cloud, &mut out, &mut jac).expect("capability").unwrap();
    let (grads, twist) = analytic(&mut r, scene, f);
    let mut plain = RenderOutput::default();
    r.forward(&scene.view, &scene.cloud, &mut plain).unwrap();
    assert_eq!(plain, out, "{path}: the Jacobian forward's outputs equal the plain forward's");
    Run { out, grads, twist, jac }
}

/// A scene larger than the gradient tests' (several full tiles and partial edge tiles).
fn big_scene(seed: u64, cutoff: Cutoff) -> Scene {
    let mut rng = Rng::new(seed);
    let mut scene = random_scene(&mut rng, 40, 2, MaskMode::Masked, cutoff);
    // Spread the same Gaussians over a 3x wider, 2x taller image.
    let k = &mut scene.view.intrinsics;
    k.width = 3 * k.width + 5;
    k.height = 2 * k.height + 3;
    k.cx = k.width as f64 / 2.0;
    k.cy = k.height as f64 / 2.0;
    k.fx *= 2.5;
    k.fy *= 2.5;
    scene
}

fn flat<const N: usize>(v: &[[f32; N]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

#[test]
fn every_path_agrees_with_the_portable_path() {
    let mut failures = Vec::new();
    let mut compared = 0;
    for (seed, cutoff) in [(1, Cutoff::Hard), (2, Cutoff::Smooth), (3, Cutoff::Hard), (4, Cutoff::Smooth)] {
        let scene = big_scene(seed, cutoff);
        let pixels = (scene.view.intrinsics.width * scene.view.intrinsics.height) as usize;
        let f = Functional::random(&mut Rng::new(seed + 100), pixels);
        let reference = run(SimdPath::Portable, &scene, &f);
        assert!(reference.out.opacity.iter().any(|o| *o > 0.5), "the scene shows something");
        for path in SimdPath::available().into_iter().filter(|p| *p != SimdPath::Portable) {
            compared += 1;
            let got = run(path, &scene, &f);
            let c = &mut failures;
            let tag = format!("seed {seed} {cutoff:?}");
            compare(path, &format!("{tag} colour"), 1e-6, &got.out.color, &reference.out.color, c);
            compare(path, &format!("{tag} depth"), 1e-6, &got.out.depth, &reference.out.depth, c);
            compare(path, &format!("{tag} opacity"), 1e-6, &got.out.opacity, &reference.out.opacity, c);
            if got.out.visible != reference.out.visible {
                c.push(format!("{path} {tag}: visibility differs"));
            }
            let (g, rg) = (&got.grads, &reference.grads);
            compare(path, &format!("{tag} d means"), 1e-5, &flat(&g.means), &flat(&rg.means), c);
            compare(path, &format!("{tag} d log_scales"), 1e-5, &flat(&g.log_scales), &flat(&rg.log_scales), c);
            compare(path, &format!("{tag} d rotations"), 1e-5, &flat(&g.rotations), &flat(&rg.rotations), c);
            compare(path, &format!("{tag} d opacity_logits"), 1e-5, &g.opacity_logits, &rg.opacity_logits, c);
            compare(path, &format!("{tag} d mask_logits"), 1e-5, &g.mask_logits, &rg.mask_logits, c);
            compare(path, &format!("{tag} d sh"), 1e-5, &flat(&g.sh), &flat(&rg.sh), c);
            let tw = |t: &[f64; 6]| t.map(|x| x as f32);
            compare(path, &format!("{tag} d twist"), 1e-5, &tw(&got.twist), &tw(&reference.twist), c);
            compare(path, &format!("{tag} J colour"), 1e-5, &flat(&got.jac.color), &flat(&reference.jac.color), c);
            compare(path, &format!("{tag} J depth"), 1e-5, &flat(&got.jac.depth), &flat(&reference.jac.depth), c);
            compare(path, &format!("{tag} J opacity"), 1e-5, &flat(&got.jac.opacity), &flat(&reference.jac.opacity), c);
        }
    }
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
    // On a machine with only the portable path this test compares nothing; say so.
    if compared == 0 {
        eprintln!("only the portable SIMD path is available here: nothing to compare");
    }
}

#[test]
fn the_portable_path_runs_everywhere_and_the_best_path_is_available() {
    assert!(SimdPath::Portable.is_available());
    assert!(SimdPath::available().contains(&SimdPath::best()));
    assert_eq!(CpuRasterizer::new().simd_path(), SimdPath::best());
    assert_eq!(SimdPath::available().last(), Some(&SimdPath::Portable));
}

#[test]
fn path_names_parse_and_unknown_or_unavailable_paths_are_errors() {
    for path in SimdPath::ALL {
        assert_eq!(path.name().parse::<SimdPath>().unwrap(), path);
        assert_eq!(path.to_string(), path.name());
    }
    let err = "avx9".parse::<SimdPath>().unwrap_err();
    assert!(matches!(err, RasterError::UnknownSimd(ref s) if s == "avx9"), "{err}");
    assert!(err.to_string().contains("portable, avx2, avx512"), "{err}");
    for path in SimdPath::ALL {
        match CpuRasterizer::with_simd(path) {
            Ok(r) => assert!(path.is_available() && r.simd_path() == path),
            Err(RasterError::UnsupportedSimd { path: p, available }) => {
                assert!(!path.is_available() && p == path);
                assert!(available.contains("portable"), "{available}");
            }
            Err(e) => panic!("unexpected error {e}"),
        }
    }
}
