//! Forward and forward+backward of the wgpu rasterizer on `motiongs_core::benchmark_scene`
//! (the CPU benchmark's scene), including the host read-back the trait requires, beside the
//! CPU backend on the same scenes in the same run (`cpu_*` rows: the ratio the issue tracks).
//! Before the table: the host-device traffic and, where the adapter has timestamp queries,
//! the device time of every kernel of one 640x480 / 100k forward+backward.
//! Run: `cargo bench -p motiongs-raster-gpu --bench gpu_raster` (prints the adapter; skips
//! without one).

use motiongs_core::{GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, benchmark_scene};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_raster_gpu::{GpuOptions, GpuRasterizer, KernelTime, Profiling, Subgroups};

fn main() {
    match GpuRasterizer::new() {
        Ok(r) => eprintln!("adapter: {}", r.adapter()),
        Err(e) => {
            eprintln!("no adapter, nothing to measure: {e}");
            return;
        }
    }
    report_transfers();
    report_kernel_times();
    divan::main();
}

/// Device time per kernel of a forward, a backward, a pose-only backward and a forward with
/// pose Jacobians (timestamp queries; each dispatch in its own pass, so the sum exceeds an
/// unprofiled run a little), for each kernel variant the adapter runs.
fn report_kernel_times() {
    for subgroups in [Subgroups::Auto, Subgroups::Generic, Subgroups::Off] {
        kernel_times(subgroups);
    }
}

fn kernel_times(subgroups: Subgroups) {
    let (view, cloud) = benchmark_scene(640, 480, 100_000);
    let mut r = GpuRasterizer::with_options(GpuOptions { profiling: Profiling::Timestamps, subgroups, ..Default::default() }).unwrap();
    eprintln!("kernels: {:?}", r.variant());
    let (mut out, mut g) = (RenderOutput::default(), GaussianGrads::default());
    let dc = vec![0.5f32; 3 * 640 * 480];
    let d_out = OutputGrads { color: &dc, depth: None, opacity: None };
    r.forward(&view, &cloud, &mut out).unwrap();
    r.backward(&view, &cloud, &d_out, &mut g).unwrap();
    drop(r.take_timings());
    // The run of 5 with the least device time (the machine's noise is large).
    let phase = |what: &str, r: &mut GpuRasterizer, f: &mut dyn FnMut(&mut GpuRasterizer)| {
        let mut best: Option<(f64, f64, Vec<KernelTime>)> = None;
        for _ in 0..5 {
            let t = std::time::Instant::now();
            f(r);
            let wall = t.elapsed().as_secs_f64() * 1e3;
            let times = r.take_timings();
            let device: f64 = times.iter().map(|t| t.ms).sum();
            if best.as_ref().is_none_or(|b| device < b.1 || (times.is_empty() && wall < b.0)) {
                best = Some((wall, device, times));
            }
        }
        let (wall, device, times) = best.expect("five runs");
        if times.is_empty() {
            eprintln!("{what}: {wall:.1} ms wall (the adapter has no timestamp queries)");
            return;
        }
        let list: Vec<String> = times.iter().map(|t| format!("{} {:.2} ms ({}x)", t.kernel.name(), t.ms, t.dispatches)).collect();
        eprintln!("{what}, best of 5: {wall:.1} ms wall, {device:.1} ms in kernels: {}", list.join(", "));
    };
    phase("640x480, 100k forward", &mut r, &mut |r| r.forward(&view, &cloud, &mut out).unwrap());
    phase("640x480, 100k backward", &mut r, &mut |r| {
        r.backward(&view, &cloud, &d_out, &mut g).unwrap();
    });
    phase("640x480, 100k pose-only backward", &mut r, &mut |r| {
        r.backward_pose(&view, &cloud, &d_out, &mut g).unwrap();
    });
    let mut jac = PoseJacobians::default();
    phase("640x480, 100k forward with pose Jacobians", &mut r, &mut |r| {
        r.forward_with_pose_jacobians(&view, &cloud, &mut out, &mut jac).unwrap().unwrap();
    });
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
    // A mutable borrow of the parameters bumps the revision: the next call uploads the map.
    cloud.params_mut();
    let (mu, md) = step(&cloud, &mut r);
    r.forward(&view, &cloud, &mut out).unwrap();
    r.backward_pose(&view, &cloud, &d_out, &mut g).unwrap();
    let pose = r.transfers();
    eprintln!(
        "640x480, 100k: tracking-like iteration {tu} B up, {td} B down; mapping-like iteration {mu} B up, {md} B down; \
         pose-only backward {} B up, {} B down",
        pose.backward_up, pose.backward_down
    );
}

const SIZES: [(u32, u32, usize); 3] = [(160, 120, 20_000), (320, 240, 100_000), (640, 480, 100_000)];

fn bench_forward<R: Rasterizer>(bencher: divan::Bencher, mut r: R, i: usize) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = benchmark_scene(w, h, n);
    let mut out = RenderOutput::default();
    r.forward(&view, &cloud, &mut out).unwrap();
    bencher.bench_local(|| r.forward(&view, &cloud, &mut out).unwrap());
}

fn bench_forward_backward<R: Rasterizer>(bencher: divan::Bencher, mut r: R, i: usize) {
    let (w, h, n) = SIZES[i];
    let (view, cloud) = benchmark_scene(w, h, n);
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

#[divan::bench(args = 0..3, sample_count = 10)]
fn forward(bencher: divan::Bencher, i: usize) {
    bench_forward(bencher, GpuRasterizer::new().unwrap(), i);
}

#[divan::bench(args = 0..3, sample_count = 10)]
fn forward_backward(bencher: divan::Bencher, i: usize) {
    bench_forward_backward(bencher, GpuRasterizer::new().unwrap(), i);
}

#[divan::bench(args = 0..3, sample_count = 10)]
fn cpu_forward(bencher: divan::Bencher, i: usize) {
    bench_forward(bencher, CpuRasterizer::new(), i);
}

#[divan::bench(args = 0..3, sample_count = 10)]
fn cpu_forward_backward(bencher: divan::Bencher, i: usize) {
    bench_forward_backward(bencher, CpuRasterizer::new(), i);
}
