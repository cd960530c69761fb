//! End-to-end SLAM on short synthetic sequences (CPU backend), with bounds a broken tracker or
//! mapper misses (checked here too: the same run without pose optimisation fails them).

use motiongs::core::{Dataset, InMemoryDataset, SyntheticConfig};
use motiongs::raster_cpu::CpuRasterizer;
use motiongs::slam::{Mode, PolicyRegistry, SlamConfig, SlamOutput, Solver, Threads, run};

fn small_config() -> SlamConfig {
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    cfg.mapping.iterations = 30;
    cfg.mapping.final_iterations = 60;
    cfg.tracking.iterations = 50;
    cfg
}

fn sequence(frames: usize) -> InMemoryDataset {
    SyntheticConfig { width: 160, height: 120, frames, speed: 1.0, ..Default::default() }.generate().unwrap()
}

fn slam(seq: &InMemoryDataset, cfg: &SlamConfig) -> SlamOutput {
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    run(seq, CpuRasterizer::new, policy, &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap()
}

/// The keyframe ATE of `cfg` without pose optimisation (the motion model's poses only: no
/// tracking solve, no pose refinement in mapping, no monocular bundle adjustment).
fn blind_ate(seq: &InMemoryDataset, cfg: &SlamConfig) -> f64 {
    let mut blind = cfg.clone();
    blind.tracking.iterations = 0;
    blind.tracking.gauss_newton_iterations = 0;
    blind.mapping.optimised_poses = 0;
    blind.mapping.mono_ba_iterations = 0;
    let ate = slam(seq, &blind).metrics.ate_keyframes_m.unwrap();
    println!("no tracking: ATE {ate} m");
    ate
}

#[test]
fn rgbd_slam_localises_and_maps() {
    let seq = sequence(40);
    let cfg = small_config();
    let out = slam(&seq, &cfg);
    let m = &out.metrics;
    println!("{}", serde_json::to_string_pretty(m).unwrap());
    let (ate, psnr) = (m.ate_keyframes_m.unwrap(), m.psnr_db.unwrap());
    // 160x120 tracks to about 1 cm here (320x240 reaches about 1 mm, BENCHMARKS.md).
    assert!(ate < 0.02, "keyframe ATE {ate} m");
    assert!(m.ate_all_frames_m.unwrap() < 0.025);
    assert!(psnr > 26.0, "PSNR {psnr}");
    assert_eq!(out.trajectory.len(), seq.len());
    assert_eq!(m.tracking_failures, 0);
    assert!(m.gaussians > 1000);

    // Without pose optimisation (constant-velocity poses only) the same bounds fail.
    assert!(blind_ate(&seq, &cfg) > 0.02, "the bound must catch a broken tracker");
}

#[test]
fn single_thread_mode_is_deterministic() {
    let seq = sequence(12);
    let mut cfg = small_config();
    cfg.mapping.iterations = 5;
    cfg.mapping.final_iterations = 5;
    cfg.tracking.iterations = 10;
    let (a, b) = (slam(&seq, &cfg), slam(&seq, &cfg));
    assert_eq!(a.trajectory, b.trajectory);
    assert_eq!(a.map, b.map);
}

#[test]
fn dual_thread_mode_runs_and_localises() {
    let seq = sequence(24);
    let mut cfg = small_config();
    cfg.threads = Threads::Dual;
    let out = slam(&seq, &cfg);
    assert!(out.metrics.ate_keyframes_m.unwrap() < 0.02, "{:?}", out.metrics.ate_keyframes_m);
}

#[test]
fn monocular_slam_localises_from_its_own_depth() {
    let seq = sequence(60);
    let mut cfg = small_config();
    cfg.mode = Mode::Mono;
    cfg.tracking.solver = Solver::GaussNewton;
    let out = slam(&seq, &cfg);
    let m = &out.metrics;
    println!("{}", serde_json::to_string_pretty(m).unwrap());
    assert_eq!(m.mode, Mode::Mono);
    // The frames the bootstrap held are tracked once it ends.
    assert_eq!(out.trajectory.len(), seq.len());
    assert!(m.degraded_frames.is_empty(), "the bootstrap must find its two-view pose: {:?}", m.degraded_frames);
    assert!(m.mapping.depth_found > 0, "the depth search gave no depth");
    assert!(m.mapping.bundle_adjustments > 0, "no window bundle adjustment ran");
    let ate = m.ate_keyframes_m.unwrap();
    assert!(ate < MONO_ATE_BOUND_M, "Sim(3) keyframe ATE {ate} m");
    assert!(m.ate_scale.is_some_and(|s| s.is_finite() && s > 0.0));

    // Without pose optimisation the bound fails.
    assert!(blind_ate(&seq, &cfg) > MONO_ATE_BOUND_M, "the bound must catch a broken tracker");
}

/// Monocular bound of the test above (Sim(3)-aligned keyframe ATE, m): the run reaches about
/// 0.73 cm (1.03 cm with the old monocular log-scale rate, 0.87 cm before the window bundle
/// adjustment), the blind tracker about 2.6 cm (60 frames at 160x120).
const MONO_ATE_BOUND_M: f64 = 0.015;
