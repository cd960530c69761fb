//! Analytic gradients against central finite differences (smooth-cutoff forward), for every
//! parameter group and the six pose-twist components.
//!
//! Tolerance: an entry passes when `|analytic - fd| <= 2e-2 * max(|analytic|, |fd|) + atol`,
//! with `atol = 3e-3 * (largest |fd| of the group in that scene) + 1e-3`. Steps: 1e-3 for
//! Gaussian parameters (metres, logs, logits, SH units), 1e-4 for the twist; quaternions are
//! perturbed in their tangent space (`q * exp(h e_k / 2)`) and along their own direction.

mod common;

use common::*;
use motiongs_core::{Cutoff, GaussianCloud, MaskMode, Se3};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};
use proptest::prelude::*;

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

fn fd<F: FnMut(f32) -> GaussianCloud>(r: &mut CpuRasterizer, scene: &Scene, f: &Functional, h: f32, mut make: F) -> f64 {
    let lp = loss(r, &scene.view, &make(h), f);
    let lm = loss(r, &scene.view, &make(-h), f);
    (lp - lm) / (2.0 * h as f64)
}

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
    let h = 1e-3f32;
    let coeffs = scene.cloud.coeffs();

    let mut means = Vec::new();
    let mut scales = Vec::new();
    let mut quats = Vec::new();
    let mut opac = Vec::new();
    let mut shs = Vec::new();
    let mut masks = Vec::new();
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
                let d = fd(&mut r, &scene, &f, h, |e| {
                    let mut c = scene.cloud.clone();
                    c.params_mut().sh[i * coeffs + kk][ch] += e;
                    c
                });
                shs.push((format!("g{i} k{kk} c{ch}"), g.sh[i * coeffs + kk][ch] as f64, d));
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
    check.group("mask_logit", &masks);

    let ht = 1e-4;
    let mut tw = Vec::new();
    for k in 0..6 {
        let mut tau = [0.0; 6];
        tau[k] = ht;
        let mut vp = scene.view;
        vp.camera_from_world = Se3::exp(tau) * scene.view.camera_from_world;
        tau[k] = -ht;
        let mut vm = scene.view;
        vm.camera_from_world = Se3::exp(tau) * scene.view.camera_from_world;
        let d = (loss(&mut r, &vp, &scene.cloud, &f) - loss(&mut r, &vm, &scene.cloud, &f)) / (2.0 * ht);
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

/// A fixed scene exercising everything at once (degree 3, 12 Gaussians), for quick reruns.
#[test]
fn fixed_scene_gradients() {
    let failures = check_scene(42, 12, 3);
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
}
