//! Forward and forward+backward of the wgpu rasterizer on `motiongs_core::benchmark_scene`
//! (the CPU benchmark's scene), including the host read-back the trait requires.
//! Run: `cargo bench -p motiongs-raster-gpu --bench gpu_raster` (prints the adapter; skips
//! without one).

use motiongs_core::{GaussianGrads, OutputGrads, Rasterizer, RenderOutput, benchmark_scene};
use motiongs_raster_gpu::GpuRasterizer;

fn main() {
    match GpuRasterizer::new() {
        Ok(r) => eprintln!("adapter: {}", r.adapter()),
        Err(e) => {
            eprintln!("no adapter, nothing to measure: {e}");
            return;
        }
    }
    report_transfers();
    divan::main();
}

/// Host-device traffic of one forward+backward at 640x480 with 100k Gaussians: as in tracking
/// (same map, the pose changes) and as in mapping (the map changed since the last call).
fn report_transfers() {
    let (view, mut cloud) = benchmark_scene(640, 480, 100_000);
    let mut r = GpuRasterizer::new().unwrap();
    let (mut out, mut g) = (RenderOutput::default(), GaussianGrads::default());
    let dc = vec![0.5f32; 3 * 640 * 480];
    let d_out = OutputGrads { color: &dc, depth: None, opacity: None };
    let mut step = |cloud: &motiongs_core::GaussianCloud, r: &mut GpuRasterizer| {
        r.forward(&view, cloud, &mut out).unwrap();
        r.backward(&view, cloud, &d_out, &mut g).unwrap();
        let t = r.transfers();
        (t.forward_up + t.backward_up, t.forward_down + t.backward_down)
    };
    step(&cloud, &mut r);
    let (tu, td) = step(&cloud, &mut r);
    let _ = cloud.params_mut();
    let (mu, md) = step(&cloud, &mut r);
    eprintln!("640x480, 100k: tracking-like iteration {tu} B up, {td} B down; mapping-like iteration {mu} B up, {md} B down");
}

const SIZES: [(u32, u32, usize); 3] = [(160, 120, 20_000), (320, 240, 100_000), (640, 480, 100_000)];

#[divan::bench(args = 0..3, sample_count = 10)]
fn forward(bencher: divan::Bencher, i: usize) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = benchmark_scene(w, h, n);
    let mut r = GpuRasterizer::new().unwrap();
    let mut out = RenderOutput::default();
    r.forward(&view, &cloud, &mut out).unwrap();
    bencher.bench_local(|| r.forward(&view, &cloud, &mut out).unwrap());
}

#[divan::bench(args = 0..3, sample_count = 10)]
fn forward_backward(bencher: divan::Bencher, i: usize) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = benchmark_scene(w, h, n);
    let mut r = GpuRasterizer::new().unwrap();
    let mut out = RenderOutput::default();
    let mut g = GaussianGrads::default();
    let px = (w * h) as usize;
    let dc: Vec<f32> = (0..3 * px).map(|i| ((i * 7919) % 200) as f32 / 100.0 - 1.0).collect();
    let dd: Vec<f32> = (0..px).map(|i| ((i * 104729) % 200) as f32 / 100.0 - 1.0).collect();
    let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dd) };
    r.forward(&view, &cloud, &mut out).unwrap();
    bencher.bench_local(|| {
        r.forward(&view, &cloud, &mut out).unwrap();
        r.backward(&view, &cloud, &d_out, &mut g).unwrap()
    });
}
