//! Forward and forward+backward of the CPU rasterizer.
//!
//! Scene: `motiongs_core::benchmark_scene` ("SLAM-like": about three layers of 1-sigma discs
//! over every pixel, like a SLAM map seen from a keyframe).
//!
//! Run: `cargo bench -p motiongs-raster-cpu --bench raster`. The size tables (`forward`,
//! `forward_backward`, `forward_pose_jacobians`, args 0..6 = `SIZES`) run on the machine's
//! preferred SIMD path (printed first); the `*_per_path` groups run 640x480 / 100k on every
//! path the machine has.

use motiongs_core::{GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};

fn main() {
    println!("SIMD path of the size tables: {} (available: {:?})", SimdPath::best(), SimdPath::available());
    divan::main();
}

/// Image width, height and Gaussian count of each row of the size tables.
const SIZES: [(u32, u32, usize); 6] =
    [(320, 240, 10_000), (320, 240, 100_000), (320, 240, 300_000), (640, 480, 10_000), (640, 480, 100_000), (640, 480, 300_000)];

/// 640x480 / 100k: the size the targets name.
const TARGET_SIZE: usize = 4;

/// The SIMD paths of this machine, for the `*_per_path` groups.
fn paths() -> Vec<SimdPath> {
    SimdPath::available()
}

/// Which pass a benchmark times.
#[derive(Clone, Copy)]
enum Pass {
    Forward,
    ForwardBackward,
    /// The forward that also writes per-pixel pose Jacobians (what the Gauss-Newton tracker runs).
    PoseJacobians,
}

/// Times `pass` on the benchmark scene of `SIZES[size]` with the kernels on `path`, after one
/// untimed pass (buffers grown).
fn bench_pass(bencher: divan::Bencher, size: usize, path: SimdPath, pass: Pass) {
    let (w, h, n) = SIZES[size];
    let (view, cloud) = motiongs_core::benchmark_scene(w, h, n);
    let mut r = CpuRasterizer::with_simd(path).unwrap();
    let (mut out, mut grads, mut jac) = (RenderOutput::default(), GaussianGrads::default(), PoseJacobians::default());
    let (dc, dd) = random_output_grads(w, h);
    let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dd) };
    let mut run = || match pass {
        Pass::Forward => r.forward(&view, &cloud, &mut out).unwrap(),
        Pass::ForwardBackward => {
            r.forward(&view, &cloud, &mut out).unwrap();
            let twist = r.backward(&view, &cloud, &d_out, &mut grads).unwrap();
            divan::black_box(twist);
        }
        Pass::PoseJacobians => r.forward_with_pose_jacobians(&view, &cloud, &mut out, &mut jac).expect("capability").unwrap(),
    };
    run();
    bencher.bench_local(run);
}

#[divan::bench(args = 0..6, sample_count = 20)]
fn forward(bencher: divan::Bencher, size: usize) {
    bench_pass(bencher, size, SimdPath::best(), Pass::Forward);
}

#[divan::bench(args = 0..6, sample_count = 20)]
fn forward_backward(bencher: divan::Bencher, size: usize) {
    bench_pass(bencher, size, SimdPath::best(), Pass::ForwardBackward);
}

#[divan::bench(args = 0..6, sample_count = 20)]
fn forward_pose_jacobians(bencher: divan::Bencher, size: usize) {
    bench_pass(bencher, size, SimdPath::best(), Pass::PoseJacobians);
}

#[divan::bench(args = paths(), sample_count = 20)]
fn forward_per_path(bencher: divan::Bencher, path: SimdPath) {
    bench_pass(bencher, TARGET_SIZE, path, Pass::Forward);
}

#[divan::bench(args = paths(), sample_count = 20)]
fn forward_backward_per_path(bencher: divan::Bencher, path: SimdPath) {
    bench_pass(bencher, TARGET_SIZE, path, Pass::ForwardBackward);
}

#[divan::bench(args = paths(), sample_count = 20)]
fn forward_pose_jacobians_per_path(bencher: divan::Bencher, path: SimdPath) {
    bench_pass(bencher, TARGET_SIZE, path, Pass::PoseJacobians);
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
