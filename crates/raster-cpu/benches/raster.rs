//! Forward and forward+backward of the CPU rasterizer.
//!
//! Scene: `motiongs_core::benchmark_scene` ("SLAM-like": about three layers of 1-sigma discs
//! over every pixel, like a SLAM map seen from a keyframe).
//!
//! Run: `cargo bench -p motiongs-raster-cpu --bench raster`. The size tables run on the fastest
//! SIMD path of the machine (printed first); the `*_per_path` groups run 640x480 / 100k on
//! every path the machine has.

use motiongs_core::{GaussianCloud, GaussianGrads, OutputGrads, Rasterizer, RenderOutput, View};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};

fn main() {
    println!("SIMD path of the size tables: {} (available: {:?})", SimdPath::best(), SimdPath::available());
    divan::main();
}

/// The SIMD paths of this machine, for the `*_per_path` groups.
fn paths() -> Vec<SimdPath> {
    SimdPath::available()
}

/// 640x480 / 100k: the size the targets name.
const TARGET_SIZE: usize = 4;

#[divan::bench(args = paths(), sample_count = 20)]
fn forward_per_path(bencher: divan::Bencher, path: SimdPath) {
    let (w, h, n) = SIZES[TARGET_SIZE];
    let (view, cloud) = scene(w, h, n);
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    let mut out = RenderOutput::default();
    r.forward(&view, &cloud, &mut out).unwrap();
    bencher.bench_local(|| r.forward(&view, &cloud, &mut out).unwrap());
}

#[divan::bench(args = paths(), sample_count = 20)]
fn forward_backward_per_path(bencher: divan::Bencher, path: SimdPath) {
    let (w, h, n) = SIZES[TARGET_SIZE];
    let (view, cloud) = scene(w, h, n);
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    let (dc, dd) = random_output_grads(w, h);
    let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dd) };
    let (mut out, mut g) = (RenderOutput::default(), GaussianGrads::default());
    bencher.bench_local(|| {
        r.forward(&view, &cloud, &mut out).unwrap();
        r.backward(&view, &cloud, &d_out, &mut g).unwrap()
    });
}

#[divan::bench(args = paths(), sample_count = 20)]
fn forward_pose_jacobians_per_path(bencher: divan::Bencher, path: SimdPath) {
    let (w, h, n) = SIZES[TARGET_SIZE];
    let (view, cloud) = scene(w, h, n);
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    let mut out = RenderOutput::default();
    let mut jac = motiongs_core::PoseJacobians::default();
    bencher.bench_local(|| r.forward_with_pose_jacobians(&view, &cloud, &mut out, &mut jac).expect("capability").unwrap());
}

/// Random colour and depth (also used for opacity) gradients, fixed seed.
fn random_output_grads(w: u32, h: u32) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Lcg(7);
    let px = (w * h) as usize;
    let dc: Vec<f32> = (0..3 * px).map(|_| rng.f(-1.0, 1.0)).collect();
    let dd: Vec<f32> = (0..px).map(|_| rng.f(-1.0, 1.0)).collect();
    (dc, dd)
}

struct Lcg(u64);
impl Lcg {
    fn f(&mut self, lo: f32, hi: f32) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((self.0 >> 40) as f32 / (1u64 << 24) as f32)
    }
}

fn scene(w: u32, h: u32, n: usize) -> (View, GaussianCloud) {
    motiongs_core::benchmark_scene(w, h, n)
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
    let (dc, dd) = random_output_grads(w, h);
    let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dd) };
    r.forward(&view, &cloud, &mut out).unwrap();
    r.backward(&view, &cloud, &d_out, &mut g).unwrap();
    bencher.bench_local(|| {
        r.forward(&view, &cloud, &mut out).unwrap();
        r.backward(&view, &cloud, &d_out, &mut g).unwrap()
    });
}

/// The forward that also writes per-pixel pose Jacobians (what the Gauss-Newton tracker runs).
#[divan::bench(args = 0..6, sample_count = 20)]
fn forward_pose_jacobians(bencher: divan::Bencher, i: usize) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = scene(w, h, n);
    let mut r = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    let mut jac = motiongs_core::PoseJacobians::default();
    r.forward_with_pose_jacobians(&view, &cloud, &mut out, &mut jac).expect("capability").unwrap();
    bencher.bench_local(|| r.forward_with_pose_jacobians(&view, &cloud, &mut out, &mut jac).expect("capability").unwrap());
}
