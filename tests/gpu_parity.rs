//! The wgpu backend against the CPU reference on random scenes: forward outputs within 1e-4
//! absolute, gradients within 1e-3 relative (per parameter group and for the twist:
//! `max |gpu - cpu| <= 1e-3 * max |cpu|` over the group), hard and smooth cutoffs.
//!
//! Without an adapter the tests print why and pass, unless `MOTIONGS_REQUIRE_GPU=1` (set by
//! `.ci/run`), where they fail.

use motiongs::core::{
    Cutoff, Gaussian, GaussianCloud, GaussianGrads, Intrinsics, MaskMode, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, Se3,
    SplitMix64, View,
};
use motiongs::raster_cpu::{CpuRasterizer, SimdPath};
use motiongs::raster_gpu::{AdapterChoice, GpuError, GpuOptions, GpuRasterizer, Subgroups, Variant};

fn gpu() -> Option<GpuRasterizer> {
    gpu_with(Subgroups::Auto)
}

fn gpu_with(subgroups: Subgroups) -> Option<GpuRasterizer> {
    match GpuRasterizer::with_options(GpuOptions { subgroups, ..Default::default() }) {
        Ok(r) => {
            println!("adapter: {} ({:?} kernels)", r.adapter(), r.variant());
            Some(r)
        }
        Err(e) => {
            if std::env::var("MOTIONGS_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("MOTIONGS_REQUIRE_GPU=1 but no GPU rasterizer: {e}");
            }
            eprintln!("skipping the GPU parity test: {e}");
            None
        }
    }
}

/// A random scene in front of a random camera: `n` Gaussians, SH degree `degree`.
fn scene(seed: u64, n: usize, degree: u32, masked: bool) -> (GaussianCloud, View) {
    let mut rng = SplitMix64::new(seed);
    let mut cloud = GaussianCloud::new(degree, if masked { MaskMode::Masked } else { MaskMode::Unmasked });
    let coeffs = ((degree + 1) * (degree + 1)) as usize;
    for _ in 0..n {
        let mut g = Gaussian::isotropic(
            [rng.range(-1.2, 1.2) as f32, rng.range(-0.9, 0.9) as f32, rng.range(1.5, 4.0) as f32],
            rng.range(0.03, 0.25) as f32,
            rng.range(0.05, 0.95) as f32,
            [rng.uniform(), rng.uniform(), rng.uniform()],
        );
        g.log_scale = [0, 1, 2].map(|_| rng.range(-3.5, -1.4) as f32);
        g.rotation = [0, 1, 2, 3].map(|_| rng.range(-1.0, 1.0) as f32);
        g.sh.resize(coeffs, [0.0; 3]);
        for c in g.sh.iter_mut().skip(1) {
            *c = [0, 1, 2].map(|_| rng.range(-0.3, 0.3) as f32);
        }
        if masked {
            g.mask_logit = rng.range(-1.0, 3.0) as f32;
        }
        cloud.push(&g).unwrap();
    }
    let pose = Se3::exp([
        rng.range(-0.1, 0.1),
        rng.range(-0.1, 0.1),
        rng.range(-0.1, 0.1),
        rng.range(-0.1, 0.1),
        rng.range(-0.1, 0.1),
        rng.range(-0.1, 0.1),
    ]);
    let k = Intrinsics { width: 70, height: 50, fx: 60.0, fy: 62.0, cx: 34.7, cy: 24.2 };
    let mut view = View::new(pose, k);
    view.background = [0.1, 0.3, 0.2];
    (cloud, view)
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn compare_group(name: &str, gpu: &[f32], cpu: &[f32], failures: &mut Vec<String>) {
    let scale = cpu.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let err = max_abs_diff(gpu, cpu);
    WORST_REL.with(|w| w.set(w.get().max(err / scale.max(f32::MIN_POSITIVE))));
    if !(err <= 1e-3 * scale) && scale > 0.0 {
        failures.push(format!("{name}: max error {err:e}, scale {scale:e} (relative {:e})", err / scale));
    }
}

thread_local!(static WORST_REL: std::cell::Cell<f32> = const { std::cell::Cell::new(0.0) });
thread_local!(static WORST_JAC: std::cell::Cell<f32> = const { std::cell::Cell::new(0.0) });

fn flat3(v: &[[f32; 3]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

/// Every kernel variant the adapter can run: the subgroup ones (the generic and, on a CPU
/// adapter, the broadcast sums) and the portable ones.
#[test]
fn gpu_matches_cpu_forward_and_gradients() {
    let Some(auto) = gpu() else { return };
    let variant = auto.variant();
    matches_cpu(auto);
    if variant == Variant::CpuSubgroups {
        let generic = gpu_with(Subgroups::Generic).expect("the same adapter");
        assert_eq!(generic.variant(), Variant::Subgroups);
        matches_cpu(generic);
    }
    if variant != Variant::Portable {
        matches_cpu(gpu_with(Subgroups::Off).expect("the same adapter"));
    }
}

fn matches_cpu(mut g: GpuRasterizer) {
    let variant = g.variant();
    let mut failures = Vec::new();
    let mut worst_fwd = 0.0f32;
    let mut cases = 0;
    // Against every SIMD path of the CPU backend.
    for (seed, path) in (0..12u64).flat_map(|seed| SimdPath::available().into_iter().map(move |p| (seed, p))) {
        let mut c = CpuRasterizer::with_simd(path).unwrap();
        let degree = (seed % 4) as u32;
        let masked = seed % 3 == 1;
        let (cloud, mut view) = scene(seed, 40 + 25 * seed as usize, degree, masked);
        view.options.cutoff = if seed % 2 == 0 { Cutoff::Hard } else { Cutoff::Smooth };
        let (mut og, mut oc) = (RenderOutput::default(), RenderOutput::default());
        g.forward(&view, &cloud, &mut og).unwrap();
        c.forward(&view, &cloud, &mut oc).unwrap();
        for (what, a, b) in [("color", &og.color, &oc.color), ("depth", &og.depth, &oc.depth), ("opacity", &og.opacity, &oc.opacity)] {
            let e = max_abs_diff(a, b);
            worst_fwd = worst_fwd.max(e);
            if !(e <= 1e-4) {
                failures.push(format!("seed {seed} {path}: forward {what} differs by {e:e}"));
            }
        }
        let vis_diff = og.visible.iter().zip(&oc.visible).filter(|(a, b)| a != b).count();
        if vis_diff > 0 || og.radii != oc.radii {
            failures.push(format!("seed {seed} {path}: {vis_diff} visibility flags differ / radii equal: {}", og.radii == oc.radii));
        }
        // A random linear loss of colour, depth and opacity.
        let mut rng = SplitMix64::new(1000 + seed);
        let npix = oc.pixels();
        let dc: Vec<f32> = (0..3 * npix).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        let dd: Vec<f32> = (0..npix).map(|_| rng.range(-0.3, 0.3) as f32).collect();
        let dop: Vec<f32> = (0..npix).map(|_| rng.range(-0.5, 0.5) as f32).collect();
        let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dop) };
        let (mut gg, mut gc) = (GaussianGrads::default(), GaussianGrads::default());
        let tg = g.backward(&view, &cloud, &d_out, &mut gg).unwrap();
        let tc = c.backward(&view, &cloud, &d_out, &mut gc).unwrap();
        let tag = |s: &str| format!("seed {seed} {path} ({:?}, degree {degree}, masked {masked}): {s}", view.options.cutoff);
        compare_group(&tag("means"), &flat3(&gg.means), &flat3(&gc.means), &mut failures);
        compare_group(&tag("log_scales"), &flat3(&gg.log_scales), &flat3(&gc.log_scales), &mut failures);
        let rot = |v: &[[f32; 4]]| v.iter().flatten().copied().collect::<Vec<f32>>();
        compare_group(&tag("rotations"), &rot(&gg.rotations), &rot(&gc.rotations), &mut failures);
        compare_group(&tag("opacity_logits"), &gg.opacity_logits, &gc.opacity_logits, &mut failures);
        compare_group(&tag("sh"), &flat3(&gg.sh), &flat3(&gc.sh), &mut failures);
        if masked {
            compare_group(&tag("mask_logits"), &gg.mask_logits, &gc.mask_logits, &mut failures);
        }
        compare_group(&tag("twist"), &tg.map(|v| v as f32), &tc.map(|v| v as f32), &mut failures);
        // The per-pixel pose Jacobians (and the same outputs from that forward).
        let (mut jg, mut jc) = (PoseJacobians::default(), PoseJacobians::default());
        let mut ojg = RenderOutput::default();
        g.forward_with_pose_jacobians(&view, &cloud, &mut ojg, &mut jg).expect("the wgpu backend has pose Jacobians").unwrap();
        c.forward_with_pose_jacobians(&view, &cloud, &mut oc, &mut jc).expect("the CPU backend has pose Jacobians").unwrap();
        if !(max_abs_diff(&ojg.color, &oc.color) <= 1e-4) {
            failures.push(tag("the forward with Jacobians renders differently"));
        }
        let flat6 = |v: &[[f32; 6]]| v.iter().flatten().copied().collect::<Vec<f32>>();
        for (what, a, b) in [("colour", &jg.color, &jc.color), ("depth", &jg.depth, &jc.depth), ("opacity", &jg.opacity, &jc.opacity)] {
            let (a, b) = (flat6(a), flat6(b));
            let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let err = max_abs_diff(&a, &b);
            WORST_JAC.with(|w| w.set(w.get().max(err / scale.max(f32::MIN_POSITIVE))));
            if !(err <= 1e-4 * scale) || !(scale > 0.0) {
                failures.push(tag(&format!("pose Jacobian of {what}: max error {err:e}, scale {scale:e}")));
            }
        }
        // The pose-only backward: the same twist, only the twist read back.
        let tp = g.backward_pose(&view, &cloud, &d_out, &mut gg).unwrap();
        compare_group(&tag("pose-only twist"), &tp.map(|v| v as f32), &tc.map(|v| v as f32), &mut failures);
        let down = g.transfers().backward_down;
        if down > 1024 {
            failures.push(tag(&format!("the pose-only backward read back {down} bytes")));
        }
        cases += 1;
    }
    println!(
        "{variant:?}: {cases} scenes; worst forward difference {worst_fwd:e}; worst gradient relative difference {:e}; worst pose-Jacobian relative difference {:e}; transfers of the last: {:?}",
        WORST_REL.with(|w| w.get()),
        WORST_JAC.with(|w| w.get()),
        g.transfers()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn gpu_bad_input_is_handled() {
    let Some(mut g) = gpu() else { return };
    let mut c = CpuRasterizer::new();
    // Zero Gaussians: the background, like the CPU, and zero gradients.
    let (_, view) = scene(1, 0, 0, false);
    let empty = GaussianCloud::new(0, MaskMode::Unmasked);
    let (mut og, mut oc) = (RenderOutput::default(), RenderOutput::default());
    g.forward(&view, &empty, &mut og).unwrap();
    c.forward(&view, &empty, &mut oc).unwrap();
    assert_eq!(og, oc);
    let dc = vec![1.0; og.color.len()];
    let mut grads = GaussianGrads::default();
    assert_eq!(g.backward(&view, &empty, &OutputGrads { color: &dc, depth: None, opacity: None }, &mut grads).unwrap(), [0.0; 6]);
    // Stale backward and mis-sized gradients.
    let (cloud, view) = scene(2, 30, 1, false);
    assert!(matches!(g.backward(&view, &cloud, &OutputGrads { color: &dc, depth: None, opacity: None }, &mut grads), Err(GpuError::StaleForward)));
    g.forward(&view, &cloud, &mut og).unwrap();
    let short = vec![0.0; 5];
    assert!(matches!(g.backward(&view, &cloud, &OutputGrads { color: &short, depth: None, opacity: None }, &mut grads), Err(GpuError::GradientShape { .. })));
    // A bad view.
    let mut bad = view;
    bad.intrinsics.fx = f64::NAN;
    assert!(matches!(g.forward(&bad, &cloud, &mut og), Err(GpuError::InvalidView(_))));
    // A map beyond the adapter's buffer limit: a clear error, and the rasterizer still works.
    let big = scene(3, 5000, 3, false).0;
    g.limit_buffer_bytes(256 * 1024);
    let e = g.forward(&view, &big, &mut og).unwrap_err();
    assert!(matches!(e, GpuError::TooLarge { .. }), "{e}");
    assert!(e.to_string().contains("allows"), "{e}");
    g.forward(&view, &cloud, &mut og).unwrap();
}

#[cfg(target_os = "linux")]
#[test]
fn no_adapter_is_a_clear_error() {
    // No Metal on Linux.
    let e = GpuRasterizer::with_adapter(AdapterChoice::Metal).unwrap_err();
    assert!(matches!(e, GpuError::NoAdapter { .. }), "{e}");
    assert!(e.to_string().contains("no GPU adapter"));
}
