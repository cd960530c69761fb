//! Bad input: errors or defined skips, never NaN and never a panic.

use motiongs_core::{
    Gaussian, GaussianCloud, GaussianGrads, Intrinsics, MaskMode, OutputGrads, Rasterizer, RenderOutput, Se3, View,
};
use motiongs_raster_cpu::{CpuRasterizer, RasterError, SimdPath};

fn k() -> Intrinsics {
    Intrinsics { width: 24, height: 20, fx: 20.0, fy: 20.0, cx: 11.5, cy: 9.5 }
}

fn good() -> Gaussian {
    Gaussian::isotropic([0.0, 0.0, 2.0], 0.2, 0.7, [0.3, 0.6, 0.9])
}

/// Renders and back-propagates; returns the output and gradients, asserting all finite.
fn run(cloud: &GaussianCloud) -> (RenderOutput, GaussianGrads) {
    let view = View::new(Se3::IDENTITY, k());
    let mut r = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    r.forward(&view, cloud, &mut out).unwrap();
    assert!(out.color.iter().chain(&out.depth).chain(&out.opacity).all(|x| x.is_finite()));
    let ones = vec![1.0f32; out.color.len()];
    let ones1 = vec![1.0f32; out.depth.len()];
    let mut g = GaussianGrads::default();
    let twist = r
        .backward(&view, cloud, &OutputGrads { color: &ones, depth: Some(&ones1), opacity: Some(&ones1) }, &mut g)
        .unwrap();
    assert!(twist.iter().all(|x| x.is_finite()));
    let all = g.means.iter().flatten().chain(g.log_scales.iter().flatten()).chain(g.rotations.iter().flatten())
        .chain(&g.opacity_logits).chain(g.sh.iter().flatten()).chain(&g.mask_logits);
    for x in all {
        assert!(x.is_finite());
    }
    (out, g)
}

#[test]
fn non_finite_parameters_are_skipped() {
    let mut nan_mean = good();
    nan_mean.mean[1] = f32::NAN;
    let mut inf_scale = good();
    inf_scale.log_scale[0] = f32::INFINITY;
    let mut nan_opacity = good();
    nan_opacity.opacity_logit = f32::NAN;
    let mut nan_sh = good();
    nan_sh.sh[0][2] = f32::NAN;
    let cloud = GaussianCloud::from_gaussians(&[nan_mean, inf_scale, nan_opacity, nan_sh, good()], MaskMode::Unmasked).unwrap();
    let (out, g) = run(&cloud);
    for i in 0..4 {
        assert_eq!(out.radii[i], 0.0, "Gaussian {i} must be culled");
        assert!(!out.visible[i]);
        assert_eq!(g.means[i], [0.0; 3]);
    }
    assert!(out.visible[4] && g.opacity_logits[4] != 0.0);
}

#[test]
fn zero_quaternion_is_skipped() {
    let mut z = good();
    z.rotation = [0.0; 4];
    let cloud = GaussianCloud::from_gaussians(&[z], MaskMode::Unmasked).unwrap();
    let (out, _) = run(&cloud);
    assert_eq!(out.radii[0], 0.0);
    assert!(out.opacity.iter().all(|&o| o == 0.0));
}

#[test]
fn behind_camera_and_near_plane() {
    let mut behind = good();
    behind.mean = [0.0, 0.0, -2.0];
    let mut at_camera = good();
    at_camera.mean = [0.0, 0.0, 0.0];
    // Mean in front of the near plane, ellipsoid reaching behind the camera.
    let mut straddling = Gaussian::isotropic([0.0, 0.0, 0.05], 1.0, 0.5, [0.5; 3]);
    straddling.log_scale = [0.0, 0.0, 0.0];
    let cloud = GaussianCloud::from_gaussians(&[behind, at_camera, straddling], MaskMode::Unmasked).unwrap();
    let (out, _) = run(&cloud);
    assert_eq!(out.radii[0], 0.0);
    assert_eq!(out.radii[1], 0.0);
    assert!(out.radii[2] > 0.0, "straddling Gaussian is rendered (its mean is in front)");
}

#[test]
fn bad_views_are_errors() {
    let cloud = GaussianCloud::from_gaussians(&[good()], MaskMode::Unmasked).unwrap();
    let mut r = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    let mut bad = Se3::IDENTITY;
    bad.translation.x = f64::NAN;
    assert!(matches!(r.forward(&View::new(bad, k()), &cloud, &mut out), Err(RasterError::InvalidView(_))));
    let zero = Intrinsics { width: 0, ..k() };
    assert!(matches!(r.forward(&View::new(Se3::IDENTITY, zero), &cloud, &mut out), Err(RasterError::InvalidView(_))));
    let nan_f = Intrinsics { fx: f64::NAN, ..k() };
    assert!(matches!(r.forward(&View::new(Se3::IDENTITY, nan_f), &cloud, &mut out), Err(RasterError::InvalidView(_))));
}

#[test]
fn backward_needs_a_matching_forward_and_sized_gradients() {
    let mut cloud = GaussianCloud::from_gaussians(&[good()], MaskMode::Unmasked).unwrap();
    let view = View::new(Se3::IDENTITY, k());
    let mut r = CpuRasterizer::new();
    let mut g = GaussianGrads::default();
    let d = vec![0.0f32; 3 * 24 * 20];
    let grads = OutputGrads { color: &d, depth: None, opacity: None };
    assert!(matches!(r.backward(&view, &cloud, &grads, &mut g), Err(RasterError::StaleForward)));
    let mut out = RenderOutput::default();
    r.forward(&view, &cloud, &mut out).unwrap();
    let short = OutputGrads { color: &d[..10], depth: None, opacity: None };
    assert!(matches!(r.backward(&view, &cloud, &short, &mut g), Err(RasterError::GradientShape { .. })));
    r.backward(&view, &cloud, &grads, &mut g).unwrap();
    cloud.params_mut().means[0][0] += 0.1;
    assert!(matches!(r.backward(&view, &cloud, &grads, &mut g), Err(RasterError::StaleForward)));
}

#[test]
fn empty_cloud_renders_the_background() {
    let cloud = GaussianCloud::new(0, MaskMode::Unmasked);
    let mut view = View::new(Se3::IDENTITY, k());
    view.background = [0.1, 0.2, 0.3];
    let mut r = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    r.forward(&view, &cloud, &mut out).unwrap();
    assert!(out.color.chunks(3).all(|p| p == [0.1, 0.2, 0.3]));
    assert!(out.opacity.iter().all(|&o| o == 0.0));
}

#[test]
fn masked_out_gaussians_vanish() {
    let mut off = good();
    off.mask_logit = -10.0; // sigmoid ~ 4.5e-5 < eps 0.01
    let cloud = GaussianCloud::from_gaussians(&[off, good()], MaskMode::Masked).unwrap();
    let (out, g) = run(&cloud);
    assert_eq!(out.radii[0], 0.0);
    assert!(out.radii[1] > 0.0);
    // The straight-through gradient reaches the mask of the live Gaussian.
    assert!(g.mask_logits[1] != 0.0);
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // A scene of many overlapping Gaussians across tiles, rendered in pools of 1 and 3 threads,
    // on every SIMD path.
    let gs: Vec<Gaussian> = (0..200)
        .map(|i| {
            let f = i as f32;
            Gaussian::isotropic([(f * 0.37).sin() * 0.8, (f * 0.23).cos() * 0.6, 2.0 + (f * 0.11).sin()], 0.08, 0.6, [0.5 + 0.4 * (f * 0.7).sin(), 0.4, 0.6])
        })
        .collect();
    let cloud = GaussianCloud::from_gaussians(&gs, MaskMode::Unmasked).unwrap();
    let view = View::new(Se3::IDENTITY, Intrinsics { width: 70, height: 50, fx: 40.0, fy: 40.0, cx: 34.5, cy: 24.5 });
    for path in SimdPath::available() {
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
                let mut r = CpuRasterizer::with_simd(path).unwrap();
                let mut out = RenderOutput::default();
                r.forward(&view, &cloud, &mut out).unwrap();
                let d: Vec<f32> = (0..out.color.len()).map(|i| ((i * 31) % 17) as f32 / 17.0 - 0.5).collect();
                let mut g = GaussianGrads::default();
                let tw = r.backward(&view, &cloud, &OutputGrads { color: &d, depth: None, opacity: None }, &mut g).unwrap();
                (out, g, tw)
            })
        };
        let (a, b) = (run(1), run(3));
        assert!(a.0.opacity.iter().any(|o| *o > 0.5), "the scene shows something");
        assert_eq!(a.0, b.0, "{path}");
        assert_eq!(a.1, b.1, "{path}");
        assert_eq!(a.2, b.2, "{path}");
    }
}
