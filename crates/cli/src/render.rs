//! `motiongs render`: a 3DGS PLY map seen from a camera pose, written as PNG.

use anyhow::{Context, Result, bail};
use clap::Args;
use glam::{DQuat, DVec3};
use motiongs_core::{Calibration, DepthImage, Rasterizer, RenderOutput, RgbImage, Se3, So3, View, ply};
use motiongs_raster_cpu::CpuRasterizer;
use std::path::PathBuf;

/// Arguments of `motiongs render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Map in the standard 3DGS PLY layout or PlayCanvas's compressed one.
    #[arg(long)]
    pub map: PathBuf,
    /// Camera pose in the world as in TUM files: "tx ty tz qx qy qz qw" (camera-to-world).
    #[arg(long, allow_hyphen_values = true)]
    pub pose: String,
    /// Camera file (calibration.json: width, height, fx, fy, cx, cy, depth_factor).
    #[arg(long)]
    pub camera: PathBuf,
    /// Output colour image (PNG).
    #[arg(long)]
    pub out: PathBuf,
    /// Output depth image (16-bit PNG, calibration's depth factor; 0 where opacity < 0.5).
    #[arg(long)]
    pub depth_out: Option<PathBuf>,
    /// Background colour "r g b" in [0, 1].
    #[arg(long, default_value = "0 0 0", allow_hyphen_values = true)]
    pub background: String,
}

fn numbers(text: &str, what: &str, n: usize) -> Result<Vec<f64>> {
    let v: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f64>().with_context(|| format!("{what}: '{t}' is not a number")))
        .collect::<Result<_>>()?;
    if v.len() != n || !v.iter().all(|x| x.is_finite()) {
        bail!("{what}: expected {n} finite numbers, got '{text}'");
    }
    Ok(v)
}

/// Parses a TUM pose line body `tx ty tz qx qy qz qw` into `world_from_camera`.
pub fn parse_pose(text: &str) -> Result<Se3> {
    let v = numbers(text, "--pose", 7)?;
    let rotation = So3::from_quat(DQuat::from_xyzw(v[3], v[4], v[5], v[6]))
        .with_context(|| format!("--pose: zero quaternion in '{text}'"))?;
    Ok(Se3::new(rotation, DVec3::new(v[0], v[1], v[2])))
}

pub fn run(args: &RenderArgs, quiet: bool) -> Result<()> {
    let cloud = ply::read_ply(&args.map)?;
    let calib = Calibration::read(&args.camera)?;
    let world_from_camera = parse_pose(&args.pose)?;
    let bg = numbers(&args.background, "--background", 3)?;
    let mut view = View::new(world_from_camera.inverse(), calib.intrinsics());
    view.background = [bg[0] as f32, bg[1] as f32, bg[2] as f32];
    let mut raster = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    raster.forward(&view, &cloud, &mut out)?;
    let (w, h) = (out.width, out.height);
    RgbImage::from_vec(w, h, out.color.clone())?.write(&args.out)?;
    if let Some(p) = &args.depth_out {
        let d: Vec<f32> =
            out.depth.iter().zip(&out.opacity).map(|(d, o)| if *o >= 0.5 { d / o } else { 0.0 }).collect();
        DepthImage::from_vec(w, h, d)?.write_png16(p, calib.depth_factor)?;
    }
    if !quiet {
        let visible = out.visible.iter().filter(|v| **v).count();
        println!("rendered {} Gaussians ({visible} visible) at {w}x{h} to {}", cloud.len(), args.out.display());
    }
    Ok(())
}
