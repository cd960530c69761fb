//! Closed-form checks of the forward pass and of the pose gradient.

mod common;

use motiongs_core::{
    Cutoff, Gaussian, GaussianCloud, GaussianGrads, Intrinsics, MaskMode, OutputGrads, Rasterizer, RenderOutput, Se3,
    View,
};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};

fn k(w: u32, h: u32, f: f64) -> Intrinsics {
    Intrinsics { width: w, height: h, fx: f, fy: f, cx: (w as f64 - 1.0) / 2.0, cy: (h as f64 - 1.0) / 2.0 }
}

/// Every test runs on every SIMD path of the machine.
fn render(path: SimdPath, view: &View, cloud: &GaussianCloud) -> RenderOutput {
    let mut out = RenderOutput::default();
    CpuRasterizer::with_simd(path).unwrap().forward(view, cloud, &mut out).unwrap();
    out
}

#[test]
fn isotropic_gaussian_renders_the_analytic_2d_gaussian() {
    for path in SimdPath::available() {
        let (z, sigma, o) = (2.0f32, 0.05f32, 0.6f32);
        let cloud = GaussianCloud::from_gaussians(&[Gaussian::isotropic([0.0, 0.0, z], sigma, o, [0.2, 0.5, 0.8])], MaskMode::Unmasked).unwrap();
        let kk = k(48, 40, 60.0);
        let out = render(path, &View::new(Se3::IDENTITY, kk), &cloud);
        let var = (60.0 * sigma / z).powi(2) + 0.3; // screen variance + low-pass
        // 3DGS's radius: 3 sqrt(lambda_max) with lambda_max = mid + sqrt(max(0.1, mid^2 - det)).
        let radius = (3.0 * (var + 0.1f32.sqrt()).sqrt()).ceil();
        let mut worst = 0.0f32;
        for y in 0..40u32 {
            for x in 0..48u32 {
                let (dx, dy) = (x as f32 - kk.cx as f32, y as f32 - kk.cy as f32);
                let alpha = o * (-0.5 * (dx * dx + dy * dy) / var).exp();
                let expected = if alpha >= 1.0 / 255.0 { alpha } else { 0.0 };
                let i = (y * 48 + x) as usize;
                worst = worst.max((out.opacity[i] - expected).abs());
                // colour = c * alpha over a black background; depth = z * alpha
                assert!((out.color[3 * i + 1] - 0.5 * expected).abs() < 1e-5);
                assert!((out.depth[i] - z * expected).abs() < 1e-5);
            }
        }
        assert!(worst < 1e-5, "worst opacity error {worst}");
        assert!(out.visible[0]);
        assert_eq!(out.radii[0], radius);
    }
}

#[test]
fn opaque_gaussian_hides_the_one_behind_and_sets_depth() {
    for path in SimdPath::available() {
        // Front: 18 px standard deviation on screen; back: 3 px, entirely behind the front's core.
        let front = Gaussian::isotropic([0.0, 0.0, 1.0], 0.6, 0.999, [1.0, 0.0, 0.0]);
        let back = Gaussian::isotropic([0.0, 0.0, 3.0], 0.3, 0.999, [0.0, 1.0, 0.0]);
        // Insertion order must not matter: sorting is by depth.
        let cloud = GaussianCloud::from_gaussians(&[back, front], MaskMode::Unmasked).unwrap();
        let out = render(path, &View::new(Se3::IDENTITY, k(32, 32, 30.0)), &cloud);
        let c = 16 * 32 + 16;
        let px = &out.color[3 * c..3 * c + 3];
        assert!(px[0] > 0.98 && px[1] < 0.011, "{px:?}");
        // Alpha is clamped at 0.99, so the back one shows through by 1%.
        assert!((out.opacity[c] - (1.0 - 0.01 * 0.01)).abs() < 1e-3, "{}", out.opacity[c]);
        // Normalised depth is the front Gaussian's z (plus 1% of the back one's).
        let d = out.depth[c] / out.opacity[c];
        assert!((d - (0.99 * 1.0 + 0.0099 * 3.0) / 0.9999).abs() < 1e-3, "{d}");
        assert!(out.visible[1], "front is visible");
        assert!(!out.visible[0], "back contributes only below T = 0.5");
        // The threshold is the view's: below the 1% the front leaves, the back counts too.
        let mut view = View::new(Se3::IDENTITY, k(32, 32, 30.0));
        view.options.visibility_transmittance = 0.005;
        let out = render(path, &view, &cloud);
        assert!(out.visible[0] && out.visible[1], "{path}: both visible below T = 0.005");
    }
}

#[test]
fn depth_of_one_opaque_gaussian_is_its_z() {
    for path in SimdPath::available() {
        let cloud = GaussianCloud::from_gaussians(&[Gaussian::isotropic([0.1, -0.05, 2.5], 0.3, 0.999, [0.5; 3])], MaskMode::Unmasked).unwrap();
        let out = render(path, &View::new(Se3::IDENTITY, k(32, 24, 25.0)), &cloud);
        let (u, v): (f64, f64) = (25.0 * 0.1 / 2.5 + 15.5, 25.0 * -0.05 / 2.5 + 11.5);
        let i = (v.round() as usize) * 32 + u.round() as usize;
        assert!((out.depth[i] / out.opacity[i] - 2.5).abs() < 1e-5);
    }
}

#[test]
fn camera_translation_moves_the_image_as_predicted() {
    for path in SimdPath::available() {
        // Moving the camera right by d moves a Gaussian at depth z left by f d / z pixels.
        let z = 2.0f32;
        let cloud = GaussianCloud::from_gaussians(&[Gaussian::isotropic([0.0, 0.0, z], 0.08, 0.5, [1.0; 3])], MaskMode::Unmasked).unwrap();
        let kk = k(64, 48, 50.0);
        let centroid = |out: &RenderOutput| {
            let (mut sx, mut sw) = (0.0f64, 0.0f64);
            for (i, o) in out.opacity.iter().enumerate() {
                sx += (i % 64) as f64 * *o as f64;
                sw += *o as f64;
            }
            sx / sw
        };
        let base = centroid(&render(path, &View::new(Se3::IDENTITY, kk), &cloud));
        // camera_from_world of a camera at x = +0.1: p_c = p_w - (0.1, 0, 0).
        let moved = Se3::exp([-0.1, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let shifted = centroid(&render(path, &View::new(moved, kk), &cloud));
        assert!((shifted - base + 50.0 * 0.1 / z as f64).abs() < 0.05, "{base} -> {shifted}");
    }
}

#[test]
fn pose_gradient_of_the_image_moment_is_closed_form() {
    for path in SimdPath::available() {
        // L = sum_x (x - cx) * opacity(x, y), the first moment of one small Gaussian on the optical axis.
        // Translating the camera frame by rho_x shifts the image by f rho_x / z pixels, rotating it
        // by theta_y by f theta_y pixels (first order): dL/drho_x = (f / z) sum O, dL/dtheta_y = f sum O,
        // and the other components vanish by symmetry.
        let (z, f) = (2.0f32, 50.0f64);
        let (w, h) = (64u32, 48u32);
        let cloud = GaussianCloud::from_gaussians(&[Gaussian::isotropic([0.0, 0.0, z], 0.1, 0.6, [1.0; 3])], MaskMode::Unmasked).unwrap();
        let mut failures = Vec::new();
        // The hard cutoff drops the tails where alpha < 1/255 (3.4 sigma here), which the closed
        // form ignores: 5% slack there (measured 3.2%).
        for (cutoff, tol) in [(Cutoff::Smooth, 1e-3), (Cutoff::Hard, 5e-2)] {
            let mut view = View::new(Se3::IDENTITY, k(w, h, f));
            view.options.cutoff = cutoff;
            let mut r = CpuRasterizer::with_simd(path).unwrap();
            let mut out = RenderOutput::default();
            r.forward(&view, &cloud, &mut out).unwrap();
            let sum_o: f64 = out.opacity.iter().map(|&o| o as f64).sum();
            let cx = view.intrinsics.cx as f32;
            let d_opacity: Vec<f32> = (0..(w * h) as usize).map(|i| (i % w as usize) as f32 - cx).collect();
            let d_color = vec![0.0f32; 3 * (w * h) as usize];
            let mut g = GaussianGrads::default();
            let tw = r
                .backward(&view, &cloud, &OutputGrads { color: &d_color, depth: None, opacity: Some(&d_opacity) }, &mut g)
                .unwrap();
            let expected = [f / z as f64 * sum_o, 0.0, 0.0, 0.0, f * sum_o, 0.0];
            for k in 0..6 {
                if !((tw[k] - expected[k]).abs() <= tol * expected[k].abs().max(expected[0].abs())) {
                    failures.push(format!("{path} {cutoff:?} tau[{k}]: {} vs {}", tw[k], expected[k]));
                }
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }
}
