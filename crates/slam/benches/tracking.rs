//! Tracking one frame against a map: `motiongs_slam::tracking::track` with each solver.
//!
//! Scene: `motiongs_core::benchmark_scene` (the rasterizer benchmarks' "SLAM-like" cloud); the
//! frame to track is the map's own render (colour and expected depth normalised by opacity) at
//! the identity pose, and tracking starts 1 cm and about 0.5 degrees away. The TUM defaults
//! (exposure on, gradient mask), and the pyramid the session builds for the width
//! (`TrackingConfig::levels_for`: 3 levels at 320, 4 at 640). Until 2026-12-16 the bench built
//! two levels whatever the width; at 640 the coarsest was then 320x240, where the 1 cm start
//! lies outside the warm start's basin, so the full-resolution alignment did most of the work. The figure of issue #13 is
//! `gauss_newton` at 640x480 / 100k.
//!
//! Run: `cargo bench -p motiongs-slam --bench tracking`.

use motiongs_core::{DepthImage, Rasterizer, RenderOutput, RgbImage, Se3};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::tracking::{FramePyramid, PoseTarget, TrackScratch, track};
use motiongs_slam::{SlamConfig, Solver};

fn main() {
    divan::main();
}

const SIZES: [(u32, u32, usize); 2] = [(320, 240, 30_000), (640, 480, 100_000)];

fn bench_solver(bencher: divan::Bencher, i: usize, solver: Solver) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = motiongs_core::benchmark_scene(w, h, n);
    let mut raster = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    raster.forward(&view, &cloud, &mut out).expect("renders");
    let depth: Vec<f32> = out.depth.iter().zip(&out.opacity).map(|(d, o)| if *o > 0.5 { d / o } else { 0.0 }).collect();
    let rgb = RgbImage::from_vec(w, h, out.color.clone()).expect("sized");
    let depth = DepthImage::from_vec(w, h, depth).expect("sized");
    let mut cfg = SlamConfig::tum().tracking;
    // The pyramid the session builds for this width.
    let pyramid = FramePyramid::new(&rgb, Some(&depth), view.intrinsics, cfg.levels_for(w));
    cfg.solver = solver;
    let init = Se3::exp([0.006, -0.005, 0.006, 0.005, -0.004, 0.004]);
    let mut scratch = TrackScratch::default();
    let r = track(&mut raster, &PoseTarget { cloud: &cloud, frame: &pyramid, cfg: &cfg, base_view: &view, surface: None }, init, None, [0.0; 2], &mut scratch).expect("tracks");
    let err = r.camera_from_world.log().iter().map(|x| x * x).sum::<f64>().sqrt();
    eprintln!("{solver:?} {w}x{h} {n}: {} iterations, {} alignment iterations, twist error {err:.2e} (from {:.2e})", r.iterations, r.alignment_iterations, init.log().iter().map(|x| x * x).sum::<f64>().sqrt());
    bencher.bench_local(|| track(&mut raster, &PoseTarget { cloud: &cloud, frame: &pyramid, cfg: &cfg, base_view: &view, surface: None }, init, None, [0.0; 2], &mut scratch).expect("tracks"));
}

#[divan::bench(args = 0..2, sample_count = 5)]
fn gauss_newton(bencher: divan::Bencher, i: usize) {
    bench_solver(bencher, i, Solver::GaussNewton);
}

#[divan::bench(args = 0..2, sample_count = 3)]
fn adam(bencher: divan::Bencher, i: usize) {
    bench_solver(bencher, i, Solver::Adam);
}
