//! End-to-end SLAM on a short synthetic sequence (CPU backend): a broken tracker or mapper
//! misses these bounds.

use motiongs::core::SyntheticConfig;
use motiongs::raster_cpu::CpuRasterizer;
use motiongs::slam::{Mode, PolicyRegistry, SlamConfig, Threads, run};

fn small_config() -> SlamConfig {
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    cfg.mapping.iterations = 30;
    cfg.mapping.final_iterations = 60;
    cfg.tracking.iterations = 60;
    cfg
}

#[test]
fn rgbd_slam_localises_and_maps() {
    let seq = SyntheticConfig { width: 96, height: 72, frames: 40, speed: 1.5, ..Default::default() }.generate().unwrap();
    let cfg = small_config();
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let out = run(&seq, CpuRasterizer::new, policy, &cfg, &mut |_| {}).unwrap();
    let m = &out.metrics;
    println!("{}", serde_json::to_string_pretty(m).unwrap());
    let ate = m.ate_keyframes_m.unwrap();
    let psnr = m.psnr_db.unwrap();
    assert!(ate < 0.01, "keyframe ATE {ate} m");
    assert!(m.ate_all_frames_m.unwrap() < 0.015);
    assert!(psnr > 24.0, "PSNR {psnr}");
    assert_eq!(out.trajectory.len(), 40);
    assert_eq!(m.tracking_failures, 0);
}
