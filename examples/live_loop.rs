//! Embedding MotionGS in a program of your own: frames go in one at a time (from a camera, a
//! network stream, or here the synthetic room), each push reports what the system did, and the
//! map can be read at any moment.
//!
//! `cargo run --release --example live_loop`

use motiongs::core::{Dataset, SyntheticConfig, ply};
use motiongs::raster_cpu::CpuRasterizer;
use motiongs::slam::{KeyframeDecision, PolicyRegistry, Session, SlamConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Stands in for a camera: any source of `Frame`s (colour, depth in metres, timestamp).
    let camera = SyntheticConfig { width: 160, height: 120, frames: 60, ..Default::default() }.generate()?;
    // Any field may be changed first; `validated` checks them all once.
    let cfg = SlamConfig::synthetic().validated()?;
    let policy = PolicyRegistry::default().build(&cfg.keyframes)?;
    let mut session = Session::new(camera.camera(), cfg, || Ok::<_, std::convert::Infallible>(CpuRasterizer::new()), policy)?;
    for i in 0..camera.len() {
        let report = session.push(camera.frame(i)?)?;
        if let Some(pose) = report.world_from_camera {
            let at = pose.translation;
            let kind = match report.keyframe {
                KeyframeDecision::Information { .. } => "information keyframe",
                _ => "tracked",
            };
            println!("frame {:3}: {kind:20} at ({:+.3}, {:+.3}, {:+.3}) m, map {} Gaussians", report.frame, at.x, at.y, at.z, session.map().len());
        }
    }
    let finished = session.finish()?;
    let out = finished.into_output();
    ply::write_ply(&out.map, std::path::Path::new("live_loop_map.ply"))?;
    println!("{} poses, {} Gaussians written to live_loop_map.ply", out.trajectory.len(), out.map.len());
    Ok(())
}
