//! The motion model on a fast camera whose motion keyframes are unevenly spaced: the synthetic
//! loop (320x240, 3.4 cm and about 1.2 deg a frame), the first 60 frames, where the motion
//! filter tracks frames 3 to 6 frames apart. The default (`scaled-to-gap`) predicts a frame six
//! frames after the last from the motion over the gap before it scaled to the gap; the
//! paper's motion applied once (`last-motion`) predicts it 10 cm short there, and its solve
//! settles 11 cm off (keyframe ATE 4.0 cm in this test's configuration against 0.8 cm scaled;
//! BENCHMARKS.md, "The motion model on a fast camera").

use motiongs_core::{CameraPath, SyntheticConfig};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{MotionModel, PolicyRegistry, SlamConfig, Threads, run};

/// Keyframe ATE (SE(3)-aligned RMSE) this test allows: between the two models' 0.8 and 4.0 cm.
const MAX_KEYFRAME_ATE_M: f64 = 0.02;

#[test]
fn uneven_keyframe_gaps_are_predicted_by_the_scaled_motion() {
    let synthetic = SyntheticConfig { width: 320, height: 240, frames: 60, path: CameraPath::Loop, ..Default::default() };
    let seq = synthetic.generate().unwrap();
    let mut cfg = SlamConfig::synthetic();
    assert_eq!(cfg.tracking.motion_model, MotionModel::ScaledToGap, "the default");
    cfg.threads = Threads::Single;
    cfg.mapping.iterations = 20;
    cfg.mapping.final_iterations = 0;
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let out = run(&seq, CpuRasterizer::new, policy, &cfg.validated().unwrap(), &mut |_| {}).unwrap();
    // The gaps between tracked frames must differ, or both models predict alike.
    let frames: Vec<usize> = out.keyframes.stamps.iter().map(|t| (0..synthetic.frames).find(|&i| (synthetic.timestamp(i) - t).abs() < 1e-6).unwrap()).collect();
    let gaps: Vec<usize> = frames.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.windows(2).any(|g| g[1] >= 2 * g[0]), "no gap twice the one before it: {gaps:?}");
    let ate = out.metrics.ate_keyframes_m.unwrap();
    assert!(ate < MAX_KEYFRAME_ATE_M, "keyframe ATE {:.2} cm (bound {:.2} cm), tracked frames {frames:?}", ate * 100.0, MAX_KEYFRAME_ATE_M * 100.0);
}
