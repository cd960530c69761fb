//! Runs one rasterizer pass on the benchmark scene a given number of times, for profilers
//! (`perf record`, `valgrind --tool=callgrind`, whose instruction counts do not depend on the
//! machine's load).
//!
//! `cargo run --release -p motiongs-raster-cpu --example raster_profile -- [forward|backward|jacobians] [portable|avx2|avx512] [WIDTH HEIGHT GAUSSIANS] [REPEATS]`
//!
//! `backward` times forward + backward. Example:
//! `RAYON_NUM_THREADS=1 valgrind --tool=callgrind target/release/examples/raster_profile forward avx512 640 480 100000 3`

use motiongs_core::{GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let pass = args.first().map_or("forward", String::as_str);
    let path: SimdPath = args.get(1).map_or(Ok(SimdPath::best()), |s| s.parse())?;
    let num = |i: usize, default: usize| args.get(i).map_or(Ok(default), |s| s.parse::<usize>());
    let (w, h, n, repeats) = (num(2, 640)?, num(3, 480)?, num(4, 100_000)?, num(5, 3)?);
    let (view, cloud) = motiongs_core::benchmark_scene(w as u32, h as u32, n);
    let mut r = CpuRasterizer::with_simd(path)?;
    let mut out = RenderOutput::default();
    let mut jac = PoseJacobians::default();
    let mut grads = GaussianGrads::default();
    let px = w * h;
    let dc: Vec<f32> = (0..3 * px).map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0).collect();
    let dd: Vec<f32> = (0..px).map(|i| ((i * 53) % 97) as f32 / 48.0 - 1.0).collect();
    let d_out = OutputGrads { color: &dc, depth: Some(&dd), opacity: Some(&dd) };
    let start = std::time::Instant::now();
    for _ in 0..repeats {
        match pass {
            "forward" => r.forward(&view, &cloud, &mut out)?,
            "backward" => {
                r.forward(&view, &cloud, &mut out)?;
                r.backward(&view, &cloud, &d_out, &mut grads)?;
            }
            "jacobians" => r.forward_with_pose_jacobians(&view, &cloud, &mut out, &mut jac).ok_or("no Jacobians")??,
            other => return Err(format!("unknown pass '{other}' (forward, backward, jacobians)").into()),
        }
    }
    println!("{pass} on {path}, {w}x{h}, {n} Gaussians: {:.2} ms per pass", start.elapsed().as_secs_f64() * 1e3 / repeats as f64);
    Ok(())
}
