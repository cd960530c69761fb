//! What a session reports: per frame ([`FrameReport`]) and for the run ([`SlamMetrics`] in
//! [`SlamOutput`]).

use crate::mapping::MappingStats;
use crate::{EvalDescription, FrameIssue, Mode};
use motiongs_core::metrics::Alignment;
use motiongs_core::{GaussianCloud, RgbImage, Se3, Sim3, Trajectory};
use serde::Serialize;

/// Seconds spent per stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StageTimes {
    /// Loading frames (by the caller's source; see [`Session::add_loading_time`](super::Session::add_loading_time)).
    pub loading: f64,
    /// Keyframe policy (motion filter).
    pub keyframe_policy: f64,
    /// Pose optimisation.
    pub tracking: f64,
    /// Mapping the information keyframes (the mapper's own time, on its thread in dual mode).
    /// It overlaps tracking only with `mapping.max_keyframes_ahead` above 0; at the default 0
    /// tracking waits for each keyframe's map.
    pub mapping: f64,
    /// Final refinement.
    pub final_refinement: f64,
    /// Evaluation renders.
    pub evaluation: f64,
    /// Wall clock of the whole run.
    pub total: f64,
}

/// Where the time of a run went, per unit of work (written in `metrics.json` as `per_frame`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct PerFrameFigures {
    /// Pose solves run (tracked frames after the first, and the extra solves of
    /// `tracking.still_start` and of relocalisations).
    pub pose_solves: usize,
    /// Frames whose pose came from the solve started at the previous tracked frame's pose
    /// (`tracking.still_start`) rather than from the motion model's prediction.
    pub still_starts_kept: usize,
    /// Milliseconds of pose optimisation per pose solve.
    pub tracking_ms_per_tracked_frame: f64,
    /// Optimiser iterations (renders) per pose solve.
    pub tracking_iterations_per_tracked_frame: f64,
    /// Iterations of the Gauss-Newton warm start's image alignment per pose solve (a pass over
    /// the pixels each, no render).
    pub alignment_iterations_per_tracked_frame: f64,
    /// Milliseconds of mapping per information keyframe (growth, joint optimisation, colour
    /// refinement; on the mapping thread in two-thread mode).
    pub mapping_ms_per_keyframe: f64,
    /// Mean and largest number of keyframes the mapping thread had not published a map for
    /// after a tracked frame.
    pub mapping_queue_mean: f64,
    /// See `mapping_queue_mean`.
    pub mapping_queue_max: usize,
}

/// One evaluated frame's figures (`metrics.json`'s `eval_per_frame`), under the run's protocol.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalFrame {
    /// The frame's index.
    pub frame: usize,
    /// Its timestamp (s).
    pub timestamp: f64,
    /// PSNR of the render at the frame's estimated pose (dB).
    pub psnr_db: f64,
    /// SSIM.
    pub ssim: f64,
    /// LPIPS, when a network was given.
    pub lpips: Option<f64>,
}

/// What a run reports (written as `metrics.json`).
#[derive(Debug, Clone, Serialize)]
pub struct SlamMetrics {
    /// Dataset name.
    pub dataset: String,
    /// `rgbd` or `mono`.
    pub mode: Mode,
    /// Keyframe policy.
    pub policy: String,
    /// Rasterizer backend.
    pub backend: String,
    /// Frames processed.
    pub frames: usize,
    /// Frames tracked (motion keyframes).
    pub tracked_frames: usize,
    /// Information keyframes (mapped).
    pub information_keyframes: usize,
    /// Tracked frames whose pose no solve could be trusted for (kept at the motion model's
    /// prediction and not mapped).
    pub tracking_failures: usize,
    /// Those frames as runs of consecutive frames of the sequence (a span ends at the first
    /// frame that is tracked again, or at the end).
    pub lost_spans: Vec<LostSpan>,
    /// Frames whose solve from the motion model failed but which were relocalised from a
    /// window keyframe's pose.
    pub relocalised_frames: Vec<usize>,
    /// Whether the run was measured against a ground truth (`false`: the ATE fields are
    /// absent because the data has none, not because they failed).
    pub has_ground_truth: bool,
    /// ATE RMSE over the tracked frames (the motion keyframes; the paper's "keyframes") (m),
    /// when ground truth exists.
    pub ate_keyframes_m: Option<f64>,
    /// ATE RMSE over the information keyframes only (the mapped subset of the tracked frames,
    /// at least 3 needed) (m).
    pub ate_information_keyframes_m: Option<f64>,
    /// ATE RMSE over all frames (non-keyframe poses interpolated) (m).
    pub ate_all_frames_m: Option<f64>,
    /// Alignment used for the ATE.
    pub ate_alignment: Alignment,
    /// Scale of the all-frame ATE's alignment `reference_from_estimate` (1 with SE(3);
    /// monocular: metres of the ground truth per unit of the map).
    pub ate_scale: Option<f64>,
    /// RPE between consecutive tracked frames (the keyframes of `ate_keyframes_m`): RMSE of
    /// the relative translation error (m, in the ATE alignment's scale) ...
    pub rpe_keyframes_translation_m: Option<f64>,
    /// ... and of the relative rotation error (degrees). A monocular run whose rotation
    /// drifts (BENCHMARKS.md, "Monocular drift") shows here before it shows in the ATE.
    pub rpe_keyframes_rotation_deg: Option<f64>,
    /// PSNR (dB) on the evaluation frames, over the pixels of the protocol (`evaluation`).
    pub psnr_db: Option<f64>,
    /// SSIM on the same frames.
    pub ssim: Option<f64>,
    /// LPIPS (AlexNet) on the same frames, when LPIPS weights were given.
    pub lpips: Option<f64>,
    /// Where the LPIPS weights came from, or why there is no LPIPS figure.
    pub lpips_source: String,
    /// Frames rendered for PSNR/SSIM (and LPIPS).
    pub eval_frames: usize,
    /// Each of those frames' figures, in order (`psnr_db`, `ssim` and `lpips` are their means):
    /// for figures over a part of a run (the second lap of a loop, a fast turn).
    pub eval_per_frame: Vec<EvalFrame>,
    /// The evaluation protocol of the ATE and rendering figures.
    pub evaluation: EvalDescription,
    /// Gaussians in the final map.
    pub gaussians: usize,
    /// Bytes of the final map's parameters.
    pub map_bytes: usize,
    /// Frames per second of the whole run.
    pub fps: f64,
    /// Time per stage.
    pub seconds: StageTimes,
    /// Time per tracked frame and per keyframe, iterations, the mapping queue.
    pub per_frame: PerFrameFigures,
    /// Mapping counters.
    pub mapping: MappingStats,
    /// The loop-closure stage's counters and each candidate's outcome.
    pub loop_closure: crate::loop_closure::LoopStats,
    /// Frames that could not be loaded or used fully (each with its index), in order.
    pub degraded_frames: Vec<FrameIssue>,
    /// Input files that are not frames of the run, with the reason (a plain folder's unpaired,
    /// empty or unreadable images, repeated timestamps, late frames).
    pub skipped_inputs: Vec<motiongs_core::SkippedInput>,
    /// Whether the run took every frame of its input or was stopped early.
    pub completion: Completion,
}

/// How a run ended, in `metrics.json` (`{"state": "complete"}` or `{"state": "interrupted",
/// "frames_processed": 11, "frames_in_input": 20}`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum Completion {
    /// Every frame of the input was taken (a followed folder: up to its stop file or timeout).
    Complete,
    /// Stopped on request (Ctrl-C) before the input's end.
    Interrupted {
        /// Frames taken before the stop.
        frames_processed: usize,
        /// Frames the input had, when known in advance.
        frames_in_input: Option<usize>,
    },
}

/// A run of frames tracking lost, in `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LostSpan {
    /// First lost frame (index in the sequence).
    pub first_frame: usize,
    /// Last lost frame.
    pub last_frame: usize,
    /// Lost frames in the span.
    pub frames: usize,
    /// Seconds from the first to the last lost frame.
    pub seconds: f64,
}

impl LostSpan {
    /// `lost` (increasing frame indices) as spans: lost frames with no frame tracked well
    /// between them (`tracked`: every tracked frame, lost ones included, increasing; frames
    /// the motion filter passed over do not end a span).
    pub(super) fn spans(lost: &[usize], tracked: &[usize], stamps: &[(usize, f64)]) -> Vec<LostSpan> {
        let time = |f: usize| stamps.iter().find(|s| s.0 == f).map_or(0.0, |s| s.1);
        let mut out: Vec<LostSpan> = Vec::new();
        for &f in lost {
            let continues = out.last().is_some_and(|span| {
                let (a, b) = (span.last_frame, f);
                !tracked.iter().any(|&t| t > a && t < b && lost.binary_search(&t).is_err())
            });
            match out.last_mut() {
                Some(span) if continues => {
                    span.last_frame = f;
                    span.frames += 1;
                    span.seconds = time(f) - time(span.first_frame);
                }
                _ => out.push(LostSpan { first_frame: f, last_frame: f, frames: 1, seconds: 0.0 }),
            }
        }
        out
    }
}

/// Everything a run produces.
pub struct SlamOutput {
    /// Tracked frames, `world_from_camera` (information keyframes with mapping's refinement).
    pub keyframes: Trajectory,
    /// Every frame (non-keyframes interpolated).
    pub trajectory: Trajectory,
    /// Frame indices of the information keyframes.
    pub information_keyframes: Vec<usize>,
    /// The final map.
    pub map: GaussianCloud,
    /// Figures.
    pub metrics: SlamMetrics,
    /// The similarity that aligns [`SlamOutput::trajectory`] to the ground truth (what the
    /// all-frame ATE used), when there is a ground truth.
    pub alignment: Option<Sim3>,
    /// A few `(frame, rendered, ground truth)` views for reports.
    pub views: Vec<(usize, RgbImage, RgbImage)>,
}

/// How a frame entered the keyframe strategy.
#[derive(Debug, Clone, PartialEq)]
pub enum KeyframeDecision {
    /// Not tracked (the motion filter let it pass).
    None,
    /// Tracked (a motion keyframe), not added to the window.
    Motion,
    /// Tracked and added to the window as an information keyframe; `evicted` left it.
    Information {
        /// Frames that left the window.
        evicted: Vec<usize>,
    },
}

/// Seconds one frame spent per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameSeconds {
    /// The keyframe policy's motion stage.
    pub keyframe_policy: f64,
    /// Pose optimisation.
    pub tracking: f64,
    /// Mapping its keyframe: handing it over and waiting for the maps tracking takes next
    /// (`mapping.max_keyframes_ahead`). At the default 0 that is the whole mapping of this
    /// keyframe in either thread mode; with a lag above 0 and two threads, the hand-over and
    /// the wait for an older keyframe's map.
    pub mapping: f64,
}

/// What [`Session::push`](super::Session::push) did with one frame.
#[derive(Debug, Clone)]
pub struct FrameReport {
    /// The frame's index.
    pub frame: usize,
    /// Its timestamp.
    pub timestamp: f64,
    /// Whether its pose was optimised (it is a motion keyframe).
    pub tracked: bool,
    /// Its camera pose in the world, when tracked.
    pub world_from_camera: Option<Se3>,
    /// Keyframe decisions.
    pub keyframe: KeyframeDecision,
    /// Tracking failed and the motion-model pose was kept.
    pub tracking_failure: bool,
    /// The frame was degraded (no usable depth, ...).
    pub issue: Option<FrameIssue>,
    /// Optimiser iterations spent on the pose (renders: with Jacobians for Gauss-Newton,
    /// forward+backward for Adam).
    pub tracking_iterations: usize,
    /// Keyframes the mapping thread still had to publish a map for after this frame (0 with
    /// inline mapping; at most `mapping.max_keyframes_ahead` once the first map exists).
    /// It depends on the threads' timing; what tracking renders does not.
    pub mapping_queue: usize,
    /// Where this frame's time went.
    pub seconds: FrameSeconds,
    /// Running ATE RMSE (m) of the tracked poses so far against the ground truth given with
    /// [`Session::set_ground_truth`](super::Session::set_ground_truth), once enough poses match.
    pub running_ate_m: Option<f64>,
    /// What the loop-closure stage made of the candidates of the keyframes whose maps tracking
    /// took at this frame (`[loop] enabled = "on"`), in order; each is also in the run's
    /// `loop_closure.events`. With `mapping.max_keyframes_ahead = 0` (the default) a
    /// keyframe's events are in its own frame's report; with a lag, in the report of the frame
    /// that took its map; those of keyframes whose maps no frame took (the last ones) are in
    /// the metrics only. A verified loop has moved the trajectory before this report.
    pub loop_events: Vec<crate::loop_closure::LoopEvent>,
}

impl FrameReport {
    /// The report of a frame nothing has been done with yet.
    pub(super) fn untracked(frame: usize, timestamp: f64) -> Self {
        Self {
            frame,
            timestamp,
            tracked: false,
            world_from_camera: None,
            keyframe: KeyframeDecision::None,
            tracking_failure: false,
            issue: None,
            tracking_iterations: 0,
            mapping_queue: 0,
            seconds: FrameSeconds::default(),
            running_ate_m: None,
            loop_events: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lost_frames_form_spans_that_a_tracked_frame_ends() {
        let stamps: Vec<(usize, f64)> = (0..20).map(|i| (i, 0.1 * i as f64)).collect();
        // Tracked: 2, 4 (lost), 5 (lost), 7 (lost; 6 passed over by the motion filter), 8, 9
        // (lost), 12 (lost).
        let tracked = [2, 4, 5, 7, 8, 9, 12];
        let spans = LostSpan::spans(&[4, 5, 7, 9, 12], &tracked, &stamps);
        let firsts: Vec<(usize, usize, usize)> = spans.iter().map(|s| (s.first_frame, s.last_frame, s.frames)).collect();
        assert_eq!(firsts, [(4, 7, 3), (9, 12, 2)]);
        assert!((spans[0].seconds - 0.3).abs() < 1e-12);
        assert!(LostSpan::spans(&[], &tracked, &stamps).is_empty());
    }
}
