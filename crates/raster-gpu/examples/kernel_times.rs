//! Per-kernel device time of the wgpu rasterizer on `motiongs_core::benchmark_scene` (640x480,
//! 100k Gaussians): the best of 10 forwards, backwards and forwards with pose Jacobians, with
//! the process CPU time and wall time per call, and a checksum of the outputs (the sum of the
//! colours and of the mean gradients) to tell a change that keeps the results from one that
//! does not. For comparing kernel changes in alternated builds on a noisy machine, where the
//! benchmark's single "best of 5" is too coarse.
//!
//! Run: `cargo run --release -p motiongs-raster-gpu --example kernel_times` (`-- loop f` or
//! `-- loop b` repeats forwards or backwards until killed, to attach a profiler).

use motiongs_core::{GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, benchmark_scene};
use motiongs_raster_gpu::{GpuOptions, GpuRasterizer, Profiling};

/// User plus system time of this process in clock ticks (Linux `/proc/self/stat`; 0 elsewhere).
fn cpu_ticks() -> u64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return 0 };
    let Some(rest) = stat.rfind(')').map(|i| &stat[i + 2..]) else { return 0 };
    let fields: Vec<&str> = rest.split(' ').collect();
    let field = |i: usize| fields.get(i).and_then(|f| f.parse::<u64>().ok()).unwrap_or(0);
    field(11) + field(12)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let looping = (args.get(1).map(String::as_str) == Some("loop")).then(|| args.get(2).cloned().unwrap_or_default());
    let profiling = if looping.is_some() { Profiling::Off } else { Profiling::Timestamps };
    let (view, cloud) = benchmark_scene(640, 480, 100_000);
    let mut r = match GpuRasterizer::with_options(GpuOptions { profiling, ..Default::default() }) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("no adapter, nothing to measure: {e}");
            return;
        }
    };
    eprintln!("adapter: {} ({:?} kernels)", r.adapter(), r.variant());
    let (mut out, mut g, mut jac) = (RenderOutput::default(), GaussianGrads::default(), PoseJacobians::default());
    let px = 640 * 480;
    let dc: Vec<f32> = (0..3 * px).map(|i| ((i * 7919) % 200) as f32 / 100.0 - 1.0).collect();
    let dd: Vec<f32> = (0..px).map(|i| ((i * 104729) % 200) as f32 / 100.0 - 1.0).collect();
    let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dd) };
    r.forward(&view, &cloud, &mut out).unwrap();
    r.backward(&view, &cloud, &d_out, &mut g).unwrap();
    drop(r.take_timings());
    let checksum = out.color.iter().map(|&v| f64::from(v)).sum::<f64>() + g.means.iter().map(|v| f64::from(v[0] + v[1] + v[2])).sum::<f64>();
    eprintln!("checksum {checksum:.6}");
    if let Some(what) = looping {
        eprintln!("repeating {what} until killed");
        loop {
            if what == "b" {
                r.backward(&view, &cloud, &d_out, &mut g).unwrap();
            } else {
                r.forward(&view, &cloud, &mut out).unwrap();
            }
        }
    }
    for what in ["forward", "backward", "jacobian"] {
        let runs = 10;
        let (mut best, mut kernels) = (f64::MAX, String::new());
        let (c0, w0) = (cpu_ticks(), std::time::Instant::now());
        for _ in 0..runs {
            match what {
                "forward" => r.forward(&view, &cloud, &mut out).unwrap(),
                "backward" => {
                    r.backward(&view, &cloud, &d_out, &mut g).unwrap();
                }
                _ => r.forward_with_pose_jacobians(&view, &cloud, &mut out, &mut jac).unwrap().unwrap(),
            }
            let times = r.take_timings();
            let device: f64 = times.iter().map(|t| t.ms).sum();
            if device < best {
                best = device;
                kernels = times.iter().filter(|t| t.ms > 1.0).map(|t| format!("{} {:.1}x{}", t.kernel.name(), t.ms, t.dispatches)).collect::<Vec<_>>().join(", ");
            }
        }
        // Clock ticks of 10 ms (USER_HZ = 100 on Linux).
        let cpu_ms = (cpu_ticks() - c0) as f64 * 10.0 / f64::from(runs);
        let wall_ms = w0.elapsed().as_secs_f64() * 1e3 / f64::from(runs);
        eprintln!("{what}: cpu {cpu_ms:.1} ms, wall {wall_ms:.1} ms / call; device best {best:.1} ms: {kernels}");
    }
}
