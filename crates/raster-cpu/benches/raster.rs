//! Forward and forward+backward of the CPU rasterizer.
//!
//! Scene ("SLAM-like"): `n` Gaussians whose means project uniformly over the image (10% margin)
//! at depths uniform in [1, 4] m, anisotropic (axis ratios up to 2), random orientations,
//! opacity in [0.3, 0.95], SH degree 0 (as MonoGS), sized so that the screen standard deviation
//! is `sqrt(W H / n)` pixels times a log-uniform factor in [0.7, 1.4] — about three layers of
//! 1-sigma discs over every pixel, like a SLAM map seen from a keyframe.
//!
//! Run: `cargo bench -p motiongs-raster-cpu --bench raster`.

use motiongs_core::{
    Gaussian, GaussianCloud, GaussianGrads, Intrinsics, MaskMode, OutputGrads, Rasterizer, RenderOutput, Se3, View,
};
use motiongs_raster_cpu::CpuRasterizer;

fn main() {
    divan::main();
}

struct Lcg(u64);
impl Lcg {
    fn f(&mut self, lo: f32, hi: f32) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((self.0 >> 40) as f32 / (1u64 << 24) as f32)
    }
}

fn scene(w: u32, h: u32, n: usize) -> (View, GaussianCloud) {
    let f = 525.0 * w as f64 / 640.0;
    let k = Intrinsics { width: w, height: h, fx: f, fy: f, cx: (w as f64 - 1.0) / 2.0, cy: (h as f64 - 1.0) / 2.0 };
    let mut rng = Lcg(12345);
    let sigma_px = ((w * h) as f32 / n as f32).sqrt();
    let mut gs = Vec::with_capacity(n);
    for _ in 0..n {
        let z = rng.f(1.0, 4.0);
        let u = rng.f(-0.1, 1.1) * w as f32;
        let v = rng.f(-0.1, 1.1) * h as f32;
        let x = (u - k.cx as f32) / f as f32 * z;
        let y = (v - k.cy as f32) / f as f32 * z;
        let s = sigma_px * rng.f(0.7f32.ln(), 1.4f32.ln()).exp() * z / f as f32;
        let mut g = Gaussian::isotropic([x, y, z], s, rng.f(0.3, 0.95), [rng.f(0.0, 1.0), rng.f(0.0, 1.0), rng.f(0.0, 1.0)]);
        g.log_scale = [s.ln(), (s * rng.f(0.5, 1.0)).ln(), (s * rng.f(0.5, 1.0)).ln()];
        g.rotation = [rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0)];
        gs.push(g);
    }
    (View::new(Se3::IDENTITY, k), GaussianCloud::from_gaussians(&gs, MaskMode::Unmasked).unwrap())
}

const SIZES: [(u32, u32, usize); 6] =
    [(320, 240, 10_000), (320, 240, 100_000), (320, 240, 300_000), (640, 480, 10_000), (640, 480, 100_000), (640, 480, 300_000)];

fn label(i: usize) -> String {
    let (w, h, n) = SIZES[i];
    format!("{w}x{h} {}k", n / 1000)
}

#[divan::bench(args = 0..6, sample_count = 20)]
fn forward(bencher: divan::Bencher, i: usize) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = scene(w, h, n);
    let mut r = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    r.forward(&view, &cloud, &mut out).unwrap();
    let _ = label(i);
    bencher.bench_local(|| r.forward(&view, &cloud, &mut out).unwrap());
}

#[divan::bench(args = 0..6, sample_count = 20)]
fn forward_backward(bencher: divan::Bencher, i: usize) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = scene(w, h, n);
    let mut r = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    let mut g = GaussianGrads::default();
    let mut rng = Lcg(7);
    let px = (w * h) as usize;
    let dc: Vec<f32> = (0..3 * px).map(|_| rng.f(-1.0, 1.0)).collect();
    let dd: Vec<f32> = (0..px).map(|_| rng.f(-1.0, 1.0)).collect();
    let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dd) };
    r.forward(&view, &cloud, &mut out).unwrap();
    r.backward(&view, &cloud, &d_out, &mut g).unwrap();
    bencher.bench_local(|| {
        r.forward(&view, &cloud, &mut out).unwrap();
        r.backward(&view, &cloud, &d_out, &mut g).unwrap()
    });
}
