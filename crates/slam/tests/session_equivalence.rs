//! The streaming `Session` gives exactly what the one-shot `run` gave before it existed: the
//! fixture was written by the pre-`Session` `run` (commit "slam: session equivalence fixture",
//! `MOTIONGS_BLESS=1 cargo test --release -p motiongs-slam --test session_equivalence`), and
//! `run` is now a loop over `Session::push`. Single-thread mode in a one-thread rayon pool, so
//! every float operation happens in the same order. The CPU rasterizer runs its portable SIMD
//! path (the AVX2 and AVX-512 paths fuse multiply-adds, which rounds differently).
//!
//! Re-blessed on 2026-12-15, when the backward tile kernel changed its rounding (it
//! accumulates `g . S` of the colour behind instead of the normalised colour, and the moments
//! of `d_power` instead of the conic gradients themselves): at the commit
//! before that change the Session still matched the pre-Session fixture bit for bit, on the
//! portable path, and the dispatch work before it had kept the portable kernels' float
//! operations. Re-blessed again the same day when the forward's projection moved to SIMD lanes
//! (`project_batch`: polynomial `exp` / `ln` / sigmoid instead of libm's, within 2e-7 relative),
//! the tile kernels' exponent was regrouped into column and row terms, and the per-Gaussian
//! backward moved to SIMD lanes (rounding only; each checked by its own tests). Re-blessed on 2026-12-16 when the backward tile
//! kernel took one reciprocal of `1 - alpha` instead of two divisions (poses moved by 1e-5 m), and
//! again that day when the colour refinements began visiting keyframes in shuffled passes
//! instead of drawing them with replacement (a different random stream; at the commit before,
//! the fixture still matched). Re-blessed on 2026-12-17 when the tile kernels' vectors began to
//! cover 4x2-pixel blocks instead of runs of 8 pixels of a tile row: every pixel's forward outputs
//! (colour, depth, opacity, visibility, pose Jacobians) stayed the same bits on every path, at
//! sizes with partial tiles too; only the order in which the backward sums an entry's gradient
//! over its pixels changed (Gaussian gradients within 3e-7 of their largest, the twist within
//! 9e-6 relative). Since then the fixture guards the Session against unintended changes.
//! Re-blessed on 2026-12-24 when the session began to track the newest frame at the end of the
//! input if the motion filter had let it pass (`Session::end_input`): every pose and the map
//! stayed the same bits, except the trajectory's last five frames, which had all kept the pose
//! of the last tracked frame (2.8 s) and now end at the tracked last frame, the four between
//! interpolated.

use motiongs_core::{SyntheticConfig, ply};
use motiongs_raster_cpu::{CpuRasterizer, SimdPath};
use motiongs_slam::{PolicyRegistry, SlamConfig, Threads, run};
use std::path::PathBuf;

fn fnv1a64(bytes: &[u8]) -> String {
    let h = bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100000001b3));
    format!("{h:016x}")
}

#[test]
fn session_reproduces_the_pre_session_run_bit_for_bit() {
    let seq = SyntheticConfig { width: 96, height: 72, frames: 60, ..Default::default() }.generate().unwrap();
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    // The fixture was written with Adam, the only solver of the pre-Session code.
    cfg.tracking.solver = motiongs_slam::Solver::Adam;
    cfg.tracking.iterations = 12;
    cfg.mapping.iterations = 8;
    cfg.mapping.final_iterations = 10;
    // A small window, so that keyframes leave it (the window has one owner now).
    cfg.keyframes.window_size = 3;
    // Every view of the window an iteration, as the pre-Session code rendered them.
    cfg.mapping.views_per_iteration = 0;
    // The mask to the end of the final refinement and no pruning by contribution, as then.
    cfg.mapping.final_mask_fraction = 1.0;
    cfg.mapping.prune_contribution = 0.0;
    // The log-scale rate of then (the default became 0.005 on 2026-12-17).
    cfg.mapping.lr_scales = 0.001;
    // Tracking rendered the newest keyframe's map then (since 2026-12-17 it takes the map
    // `max_keyframes_ahead` keyframes back with either threading; the default 0 is then's).
    cfg.mapping.max_keyframes_ahead = 0;
    // The motion applied once, as then (the default since 2026-12-25 scales it to the frame
    // gap; here only the last frame, tracked at the end of the input 5 frames after the last
    // motion keyframe where the others are 6 apart, would move).
    cfg.tracking.motion_model = motiongs_slam::MotionModel::LastMotion;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let out = pool.install(|| {
        let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
        run(&seq, || CpuRasterizer::with_simd(SimdPath::Portable).expect("the portable path runs everywhere"), policy, &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap()
    });
    // The sequence ends with frames the motion filter let pass (2.833-2.967 s): the newest is
    // tracked when the input ends, so the trajectory does not stop at the pose of 2.8 s (before
    // 2026-12-24 the last five frames all kept it). Its motion since 2.8 s is the ground
    // truth's (5.5 cm) within half of it (this small run's poses drift by centimetres).
    let gt = motiongs_core::Dataset::ground_truth(&seq).unwrap();
    assert_eq!(out.keyframes.stamps.last(), out.trajectory.stamps.last(), "the last frame is tracked");
    // Translations in the first camera's frame, the estimate's world.
    let in_first = |p: &motiongs_core::Se3| (gt.poses[0].inverse() * *p).translation;
    let n = out.trajectory.len();
    let moved = out.trajectory.poses[n - 1].translation - out.trajectory.poses[n - 6].translation;
    let gt_moved = in_first(&gt.poses[n - 1]) - in_first(&gt.poses[n - 6]);
    assert!(gt_moved.length() > 0.03 && (moved - gt_moved).length() < 0.5 * gt_moved.length(), "{moved:?} against {gt_moved:?}");
    let got = serde_json::json!({
        "trajectory_tum": out.trajectory.to_tum(),
        "keyframes_tum": out.keyframes.to_tum(),
        "information_keyframes": out.information_keyframes,
        "map_gaussians": out.map.len(),
        "map_ply_fnv1a64": fnv1a64(&ply::encode_ply(&out.map)),
    });
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/session_equivalence.json");
    if std::env::var("MOTIONGS_BLESS").as_deref() == Ok("1") {
        std::fs::write(&path, serde_json::to_string_pretty(&got).unwrap()).unwrap();
    }
    let expected: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(got, expected);
}
