//! The loop-closure stage in whole sessions (RGB-D, 160x120): no loop where the camera never
//! comes back, a loop where it does, its events in the metrics, and the same bytes from one
//! thread and two.

use motiongs_core::{CameraPath, Dataset, InMemoryDataset, SyntheticConfig, ply};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::loop_closure::{LoopEvent, LoopOutcome};
use motiongs_slam::{FrameReport, KeyframeDecision, LoopStage, PolicyRegistry, RunObserver, Session, SlamConfig, SlamOutput, Threads, run, try_run};

fn slam(seq: &InMemoryDataset, cfg: &SlamConfig) -> SlamOutput {
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    run(seq, CpuRasterizer::new, policy, &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap()
}

/// Every frame report's loop events, with the report's frame and whether it was an information
/// keyframe.
#[derive(Default)]
struct ReportedEvents(Vec<(usize, bool, LoopEvent)>);

impl RunObserver<CpuRasterizer> for ReportedEvents {
    fn frame_done(&mut self, report: &FrameReport, _session: &mut Session<CpuRasterizer>) {
        let information = matches!(report.keyframe, KeyframeDecision::Information { .. });
        self.0.extend(report.loop_events.iter().map(|e| (report.frame, information, e.clone())));
    }
}

/// [`slam`] with the loop events of the frame reports.
fn slam_reporting(seq: &InMemoryDataset, cfg: &SlamConfig) -> (SlamOutput, ReportedEvents) {
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let mut reported = ReportedEvents::default();
    let make = || Ok::<_, std::convert::Infallible>(CpuRasterizer::new());
    let out = try_run(seq, make, policy, &cfg.clone().validated().unwrap(), &mut reported, &|| false).unwrap();
    (out, reported)
}

/// Tracking waits for each keyframe's map (the default schedule): every event of the metrics
/// is in the report of the keyframe that queried, once, in order.
fn assert_reported_at_their_keyframes(out: &SlamOutput, reported: &ReportedEvents) {
    let events: Vec<&LoopEvent> = reported.0.iter().map(|(_, _, e)| e).collect();
    assert_eq!(events, out.metrics.loop_closure.events.iter().collect::<Vec<_>>(), "the reports' events are the metrics' events");
    let misplaced: Vec<_> = reported.0.iter().filter(|(frame, information, e)| !(*information && *frame == e.frame)).collect();
    assert!(misplaced.is_empty(), "events reported away from their keyframe: {misplaced:#?}");
}

/// The fraction of frame `older`'s depth pixels (every fourth column and row) that land on frame
/// `newer`'s depth within 3% at the ground-truth poses.
fn true_overlap(seq: &InMemoryDataset, synthetic: &SyntheticConfig, older: usize, newer: usize) -> f64 {
    let k = seq.camera();
    let (a, b) = (seq.frame(older).unwrap(), seq.frame(newer).unwrap());
    let (da, db) = (a.depth.unwrap(), b.depth.unwrap());
    let newer_from_older = synthetic.pose(newer).inverse() * synthetic.pose(older);
    let (mut with_depth, mut landed) = (0usize, 0usize);
    for v in (0..k.height).step_by(4) {
        for u in (0..k.width).step_by(4) {
            let z = da.get(u, v) as f64;
            if !(z > 0.0) {
                continue;
            }
            with_depth += 1;
            let p = newer_from_older.act(glam::DVec3::new((u as f64 - k.cx) / k.fx * z, (v as f64 - k.cy) / k.fy * z, z));
            let (x, y) = ((k.fx * p.x / p.z + k.cx).round(), (k.fy * p.y / p.z + k.cy).round());
            if p.z > 0.0 && x >= 0.0 && y >= 0.0 && x < k.width as f64 && y < k.height as f64 {
                let measured = db.get(x as u32, y as u32) as f64;
                if measured > 0.0 && (measured - p.z).abs() < 0.03 * p.z {
                    landed += 1;
                }
            }
        }
    }
    landed as f64 / with_depth.max(1) as f64
}

fn config(stage: LoopStage) -> SlamConfig {
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    // 20, not 10: at 10, on an AVX-512 EPYC, the loop test's run lost the camera at its first
    // tracked frame (6 frames, 20 cm and 6.6 deg on; keyframe ATE 21 cm) and verified no loop;
    // at 20 it drifts 9 cm and its revisits verify (and the CLI's run of the same sequence
    // from disk verifies 5 of 5 with the portable, AVX2 and AVX-512 kernels).
    cfg.mapping.iterations = 20;
    cfg.mapping.final_iterations = 0;
    cfg.loop_closure.enabled = stage;
    cfg.loop_closure.min_frame_gap = 60;
    cfg
}

/// The orbit turns 0.18 rad/s and never comes back within its 180 frames (6 s), but views 60
/// frames (20 degrees) apart still overlap: with every older keyframe a candidate, each loop
/// verification accepts must be true (at the ground-truth poses, at least half the overlap
/// verification asks for), and the trajectory must be no worse for them.
#[test]
fn every_verified_loop_is_true_and_none_hurts() {
    let synthetic = SyntheticConfig { width: 160, height: 120, frames: 180, ..Default::default() };
    let seq = synthetic.generate().unwrap();
    let mut cfg = config(LoopStage::On);
    // Every older keyframe a candidate, the five most similar verified.
    cfg.loop_closure.min_similarity = -1.0;
    cfg.loop_closure.max_candidates = 5;
    let (out, reported) = slam_reporting(&seq, &cfg);
    assert_reported_at_their_keyframes(&out, &reported);
    let stats = &out.metrics.loop_closure;
    assert!(stats.enabled);
    assert_eq!(stats.queries, out.information_keyframes.len());
    assert!(stats.verified > 0, "no loop verified: the test tests nothing (rejections: the verification unit test)");
    assert_eq!(stats.verified + stats.rejected, stats.candidates);
    let mut false_loops = Vec::new();
    for e in stats.events.iter().filter(|e| matches!(e.outcome, LoopOutcome::Verified { .. })) {
        let overlap = true_overlap(&seq, &synthetic, e.candidate_frame, e.frame);
        if !(overlap >= 0.5 * cfg.loop_closure.min_overlap as f64) {
            false_loops.push(format!("{e:?}: at the true poses {overlap:.2} of the candidate lands on the frame's depth"));
        }
    }
    assert!(false_loops.is_empty(), "{false_loops:#?}");
    let off = slam(&seq, &config(LoopStage::Off));
    let ate = |o: &SlamOutput| o.metrics.ate_keyframes_m.unwrap();
    assert!(ate(&out) <= ate(&off), "keyframe ATE {} m with the stage, {} m without", ate(&out), ate(&off));
}

/// The loop (a lap in 300 frames) for 1.13 laps: the second lap's keyframes are verified
/// against the first's, and the trajectory is no worse for it. The stage is off by
/// default and reports so; one thread and two give the same bytes with it on.
#[test]
fn a_revisit_closes_a_loop_and_threads_agree() {
    let seq = SyntheticConfig { width: 160, height: 120, frames: 340, path: CameraPath::Loop, ..Default::default() }.generate().unwrap();
    let off = slam(&seq, &config(LoopStage::Off));
    assert!(!off.metrics.loop_closure.enabled && off.metrics.loop_closure.events.is_empty());
    let on = slam(&seq, &config(LoopStage::On));
    let stats = &on.metrics.loop_closure;
    assert!(stats.verified >= 1, "{:#?}", stats.events);
    let verified: Vec<_> = stats.events.iter().filter(|e| matches!(e.outcome, LoopOutcome::Verified { .. })).collect();
    assert!(verified.iter().any(|e| e.frame >= 300 && e.candidate_frame < 40), "no revisit of the first lap's start: {verified:#?}");
    let ate = |o: &SlamOutput| o.metrics.ate_keyframes_m.unwrap();
    assert!(ate(&on) <= ate(&off) + 1e-3, "keyframe ATE {} m with the stage, {} m without", ate(&on), ate(&off));

    let (dual, reported) = slam_reporting(&seq, &SlamConfig { threads: Threads::Dual, ..config(LoopStage::On) });
    assert_reported_at_their_keyframes(&dual, &reported);
    assert_eq!(on.trajectory.to_tum(), dual.trajectory.to_tum());
    assert_eq!(ply::encode_ply(&on.map), ply::encode_ply(&dual.map));
    assert_eq!(on.metrics.loop_closure.events, dual.metrics.loop_closure.events);
}
