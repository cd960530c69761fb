//! The compressed PLY map renders like the map it came from: a 20k-Gaussian scene encoded,
//! decoded and rendered with the CPU backend, against the original's render (PSNR of the
//! difference), and a larger file would mean the quantisation is not happening.

use motiongs::core::ply::{decode_ply, encode_compressed_ply, encode_ply};
use motiongs::core::{Rasterizer, RenderOutput, benchmark_scene};
use motiongs::raster_cpu::CpuRasterizer;

fn psnr(a: &[f32], b: &[f32]) -> f64 {
    let mse = a.iter().zip(b).map(|(x, y)| f64::from((x.clamp(0.0, 1.0) - y.clamp(0.0, 1.0)).powi(2))).sum::<f64>() / a.len() as f64;
    -10.0 * mse.log10()
}

#[test]
fn compressed_map_renders_like_the_original() {
    let (view, cloud) = benchmark_scene(160, 120, 20_000);
    let bytes = encode_compressed_ply(&cloud);
    let back = decode_ply(std::io::Cursor::new(&bytes), std::path::Path::new("map.compressed.ply")).unwrap();
    assert_eq!(back.len(), cloud.len());
    let plain = encode_ply(&cloud).len();
    println!("{} Gaussians: {} bytes compressed, {plain} plain ({:.2}x)", cloud.len(), bytes.len(), plain as f64 / bytes.len() as f64);
    assert!(bytes.len() * 3 < plain, "{} against {plain} bytes", bytes.len());
    let mut r = CpuRasterizer::new();
    let (mut a, mut b) = (RenderOutput::default(), RenderOutput::default());
    r.forward(&view, &cloud, &mut a).unwrap();
    r.forward(&view, &back, &mut b).unwrap();
    let p = psnr(&a.color, &b.color);
    println!("render PSNR, decoded against original: {p:.2} dB");
    assert!(p > 38.0, "{p:.2} dB");
}
