//! The second start of a pose solve (`tracking.still_start`) through a whole session: the
//! synthetic room at 96x72 runs forward for 24 frames and then back the way it came (a
//! reversal), and `every-k` tracks every third frame, so every tracked frame follows a gap.
//! At the reversal the motion model's prediction carries the camera on the old way, two steps
//! from the truth, while the previous tracked pose is one step from it: with `after-gap` the
//! session must solve from it and keep that solve; with `never`, or with no gap to start
//! after (every frame tracked), it must not.

use motiongs_core::{Frame, InMemoryDataset, SyntheticConfig};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{EveryKConfig, KeyframePolicyConfig, PolicyRegistry, SlamConfig, SlamMetrics, StillStart, Threads, run};

/// Frames 0..=23 of the room, then 22..=0, renumbered at 30 Hz.
fn there_and_back() -> InMemoryDataset {
    let room = SyntheticConfig { width: 96, height: 72, frames: 24, ..Default::default() }.generate().unwrap();
    let order = (0..24).chain((0..23).rev());
    let frames = order.enumerate().map(|(k, i)| Frame { index: k, timestamp: 1.0 + k as f64 / 30.0, ..room.frames[i].clone() }).collect();
    InMemoryDataset { name: "there-and-back".into(), intrinsics: room.intrinsics, frames }
}

fn metrics(seq: &InMemoryDataset, still_start: StillStart, k: usize) -> SlamMetrics {
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    cfg.keyframes.policy = KeyframePolicyConfig::EveryK(EveryKConfig { k });
    cfg.tracking.still_start = still_start;
    cfg.mapping.iterations = 10;
    cfg.mapping.final_iterations = 5;
    run(seq, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap().metrics
}

#[test]
fn the_still_start_is_kept_at_a_reversal_after_a_gap() {
    let seq = there_and_back();
    let gap = metrics(&seq, StillStart::AfterGap, 3);
    let never = metrics(&seq, StillStart::Never, 3);
    let no_gap = metrics(&seq, StillStart::AfterGap, 1);
    let kept = |m: &SlamMetrics| m.per_frame.still_starts_kept;
    println!(
        "after-gap, k 3: kept {}, {} solves, ATE {:?}; never: {} solves, ATE {:?}; after-gap, k 1: kept {}",
        kept(&gap),
        gap.per_frame.pose_solves,
        gap.ate_keyframes_m,
        never.per_frame.pose_solves,
        never.ate_keyframes_m,
        kept(&no_gap)
    );
    let mut failures = Vec::new();
    if kept(&gap) == 0 {
        failures.push("after a gap the still start's solve was never kept, not even at the reversal".to_string());
    }
    // Each tracked frame after the first two was solved twice.
    if gap.per_frame.pose_solves <= never.per_frame.pose_solves {
        failures.push(format!("{} solves with the still start, {} without", gap.per_frame.pose_solves, never.per_frame.pose_solves));
    }
    if kept(&never) != 0 || kept(&no_gap) != 0 {
        failures.push(format!("kept {} times with `never`, {} times without a gap", kept(&never), kept(&no_gap)));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
