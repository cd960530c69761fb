//! The streaming system: a [`Session`] takes frames one at a time from any source (a dataset,
//! a folder another program writes into, the user's own camera), tracks them, hands information
//! keyframes to mapping (inline or on its own thread), and at [`Session::finish`] runs the final
//! refinement. [`Finished::evaluate`] then measures it against a dataset's ground truth.
//!
//! Which map tracking renders is fixed by the frames, not by the threads' timing: right after
//! information keyframe `n` is handed to mapping, tracking takes the maps published for
//! keyframes up to `n - mapping.max_keyframes_ahead` (waiting for them if mapping has not got
//! that far) and no newer one, even if mapping has already published it. So
//! [`Threads::Single`] and [`Threads::Dual`] give the same output for the same input; the second
//! thread changes only how long it takes (`tests/thread_equivalence.rs`).
//!
//! ```
//! use motiongs_core::{Dataset, SyntheticConfig};
//! use motiongs_raster_cpu::CpuRasterizer;
//! use motiongs_slam::{PolicyRegistry, Session, SlamConfig, Threads};
//!
//! let seq = SyntheticConfig { width: 64, height: 48, frames: 5, ..Default::default() }.generate()?;
//! let mut cfg = SlamConfig::synthetic();
//! cfg.threads = Threads::Single;
//! (cfg.tracking.iterations, cfg.mapping.iterations, cfg.mapping.final_iterations) = (5, 3, 3);
//! let policy = PolicyRegistry::default().build(&cfg.keyframes)?;
//! let mut session = Session::new(seq.camera(), cfg, || Ok::<_, std::convert::Infallible>(CpuRasterizer::new()), policy)?;
//! for i in 0..seq.len() {
//!     let report = session.push(seq.frame(i)?)?;
//!     println!("frame {}: tracked {}", report.frame, report.tracked);
//! }
//! let finished = session.finish()?;
//! assert_eq!(finished.output.trajectory.len(), 5);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::mapping::{Keyframe, Mapper, MappingStats, StereoPartner};
use crate::mono::{self, Bootstrap, FrameTracks, TwoViewPose};
use crate::policy::{KeyframeInfo, KeyframePolicy, MotionVerdict, WindowDecision};
use crate::stereo::GrayImage;
use crate::tracking::{FramePyramid, TrackResult, TrackScratch, track};
use crate::eval::PsnrPixels;
use crate::{DepthlessHandling, FrameIssue, FrameProblem, FramePoses, MotionModel, StillStart};
use crate::{EVAL_INTERVAL, EvalDescription, EvalProtocol, Mode, SlamConfig, SlamError, Threads};
use motiongs_features::Lpips;
use motiongs_core::metrics::{self, Alignment};
use motiongs_core::{
    Dataset, DepthImage, Downscaled, Frame, GaussianCloud, Intrinsics, MaskMode, Rasterizer, RenderOptions, RenderOutput, RgbImage,
    Se3, Sim3, Trajectory, View, interpolate_pose,
};
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

/// Seconds spent per stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StageTimes {
    /// Loading frames (by the caller's source; see [`Session::add_loading_time`]).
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

/// An RGB-D frame with fewer valid depth pixels than this fraction is treated as having no
/// depth: it is tracked from colour alone (once a map exists) and not mapped.
pub const MIN_VALID_DEPTH_FRACTION: f64 = 0.01;

fn valid_depth_fraction(depth: &DepthImage) -> f64 {
    let valid = depth.data().iter().filter(|z| DepthImage::is_valid(**z)).count();
    valid as f64 / depth.data().len().max(1) as f64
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
    fn spans(lost: &[usize], tracked: &[usize], stamps: &[(usize, f64)]) -> Vec<LostSpan> {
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

/// What a solve's result is compared with for a jump.
#[derive(Debug, Clone, Copy)]
enum JumpCheck {
    /// The motion model's prediction for a frame `frames` after the previous tracked one: the
    /// correction may be `tracking.max_correction_*_per_frame` times `frames`.
    Against { prediction: Se3, frames: usize },
    /// A relocalisation from a keyframe's pose, which may lie anywhere in the window: no jump
    /// check (the loss and the coverage still judge it).
    Unchecked,
}

/// Why a pose solve is not to be trusted ([`judge_solve`]).
#[derive(Debug, Clone, PartialEq)]
enum Distrust {
    /// The solver diverged (its reason).
    Diverged(String),
    /// The loss is above `ratio` times the running median.
    Loss { loss: f64, median: f64, ratio: f64 },
    /// The pose moved this far from the prediction `frames` ahead: a jump.
    Jump { degrees: f64, metres: f64, frames: usize },
    /// The map covers this share of the frame at the result.
    Coverage { share: f32 },
}

impl std::fmt::Display for Distrust {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Diverged(why) => write!(f, "the solve diverged ({why})"),
            Self::Loss { loss, median, ratio } => write!(f, "loss {loss:.4} above {ratio} times its running median {median:.4}"),
            Self::Jump { degrees, metres, frames } => write!(f, "the solve moved the pose {degrees:.1} deg and {:.1} cm from the prediction {frames} frame(s) ahead", 100.0 * metres),
            Self::Coverage { share } => write!(f, "the map covers {:.0}% of the frame at the result", 100.0 * share),
        }
    }
}

/// Why a solve is not to be trusted, or `None` when it is: it diverged; its loss is far above
/// `median_loss` (`tracking.failure_ratio`); it moved the pose further from the prediction
/// than the frames since the previous tracked frame allow (`tracking.max_correction_*`: a
/// jump, as when the solve slides into another part of the map); or the map covers less than
/// `tracking.min_tracking_coverage` of the frame at the result. Phrased so that NaN fails.
fn judge_solve(solve: &Result<TrackResult, String>, jump: JumpCheck, median_loss: Option<f64>, cfg: &crate::TrackingConfig) -> Option<Distrust> {
    let r = match solve {
        Ok(r) => r,
        Err(why) => return Some(Distrust::Diverged(why.clone())),
    };
    if let Some(median) = median_loss
        && !(r.loss <= cfg.failure_ratio * median)
    {
        return Some(Distrust::Loss { loss: r.loss, median, ratio: cfg.failure_ratio });
    }
    if let JumpCheck::Against { prediction, frames } = jump {
        let correction = r.camera_from_world * prediction.inverse();
        let degrees = correction.rotation.log().length().to_degrees();
        let metres = correction.translation.length();
        let n = frames.max(1) as f64;
        if !(degrees <= n * cfg.max_correction_rotation_deg_per_frame && metres <= n * cfg.max_correction_translation_per_frame) {
            return Some(Distrust::Jump { degrees, metres, frames });
        }
    }
    if !(r.coverage >= cfg.min_tracking_coverage) {
        return Some(Distrust::Coverage { share: r.coverage });
    }
    None
}

/// The second start of a frame's pose solve that `policy` asks for (`tracking.still_start`):
/// the `previous` tracked frame's pose, `frames` before this one, when it differs from the
/// motion model's prediction `init`.
fn still_start(policy: StillStart, frames: usize, previous: Option<Se3>, init: Se3) -> Option<Se3> {
    let wanted = match policy {
        StillStart::Never => false,
        StillStart::AfterGap => frames > 1,
        StillStart::Always => true,
    };
    previous.filter(|p| wanted && *p != init)
}

/// Whether a solve that passed the checks replaces the `best` so far: it does when that failed
/// them, or when its loss is lower (the same frame and map, so the losses compare).
fn improves_on<E>(best: &Result<TrackResult, E>, candidate: &TrackResult) -> bool {
    best.as_ref().map_or(true, |b| candidate.loss < b.loss)
}

/// The median of `values` (the upper one of an even count), by selection; `None` when empty.
fn median(values: &[f64]) -> Option<f64> {
    metrics::upper_median(&mut values.to_vec(), f64::total_cmp)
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

/// What [`Session::push`] did with one frame.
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
    /// [`Session::set_ground_truth`], once enough poses match.
    pub running_ate_m: Option<f64>,
}

impl FrameReport {
    /// The report of a frame nothing has been done with yet.
    fn untracked(frame: usize, timestamp: f64) -> Self {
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
        }
    }
}

enum ToMapper {
    Keyframe(Box<Keyframe>, Vec<usize>),
    /// Discard the map (a monocular re-initialisation); no reply.
    Reset,
    Finish,
}

struct FromMapper {
    cloud: GaussianCloud,
    poses: Vec<(usize, Se3)>,
}

type MapperResult<R> = Result<(Mapper<R>, f64), SlamError>;

/// Where mapping runs: on the calling thread, or on its own.
enum Mapping<R: Rasterizer + Send + 'static> {
    Inline { mapper: Box<Mapper<R>>, seconds: f64 },
    Thread { to: mpsc::Sender<ToMapper>, from: mpsc::Receiver<Result<FromMapper, SlamError>>, handle: JoinHandle<MapperResult<R>> },
}

fn mapper_thread<R: Rasterizer + Send + 'static>(
    mut mapper: Mapper<R>,
    to_rx: mpsc::Receiver<ToMapper>,
    from_tx: mpsc::Sender<Result<FromMapper, SlamError>>,
) -> MapperResult<R> {
    let mut secs = 0.0;
    while let Ok(msg) = to_rx.recv() {
        match msg {
            ToMapper::Keyframe(kf, window) => {
                let t = Instant::now();
                let r = mapper.add_keyframe(*kf, &window);
                secs += t.elapsed().as_secs_f64();
                let failed = r.is_err();
                let reply = r.map(|_| FromMapper { cloud: mapper.cloud.clone(), poses: mapper.poses() });
                // The session may be gone (dropped without finish): then nobody needs the map.
                if from_tx.send(reply).is_err() || failed {
                    break;
                }
            }
            ToMapper::Reset => mapper.reset(),
            ToMapper::Finish => break,
        }
    }
    Ok((mapper, secs))
}

struct Tracked {
    frame: usize,
    timestamp: f64,
    camera_from_world: Se3,
    /// With [`FramePoses::FollowKeyframe`], the newest information keyframe when this frame was
    /// tracked: mapping's refinements of that keyframe move this frame with it (`None` for an
    /// information keyframe itself, and with [`FramePoses::AsTracked`]).
    reference: Option<usize>,
}

fn predict(tracked: &[Tracked], frame: usize, model: MotionModel) -> Se3 {
    match tracked {
        [] => Se3::IDENTITY,
        [only] => only.camera_from_world,
        [.., a, b] => {
            // The motion between the last two motion keyframes, applied once (the paper) or
            // scaled to the frame gap.
            let rel = b.camera_from_world * a.camera_from_world.inverse();
            let s = match model {
                MotionModel::ScaledToGap => (frame - b.frame) as f64 / (b.frame - a.frame).max(1) as f64,
                MotionModel::LastMotion => 1.0,
            };
            let tau = rel.log().map(|x| x * s);
            Se3::exp(tau) * b.camera_from_world
        }
    }
}

/// Takes a map mapping published: the map, and its refinement of the keyframe poses.
fn apply(update: FromMapper, map: &mut GaussianCloud, tracked: &mut [Tracked]) {
    *map = update.cloud;
    refine_poses(tracked, &update.poses);
}

/// Sets the keyframes' refined poses; a frame tracked against a keyframe keeps its pose
/// relative to it (`T_cw = T_rel T_cw(keyframe)`, ORB-SLAM's reference keyframes).
fn refine_poses(tracked: &mut [Tracked], poses: &[(usize, Se3)]) {
    for &(frame, pose) in poses {
        let Some(old) = tracked.iter().find(|t| t.frame == frame).map(|t| t.camera_from_world) else {
            continue;
        };
        if old.translation == pose.translation && old.rotation.quat() == pose.rotation.quat() {
            continue;
        }
        let old_from_new = old.inverse() * pose;
        for t in tracked.iter_mut() {
            if t.frame == frame {
                t.camera_from_world = pose;
            } else if t.reference == Some(frame) {
                t.camera_from_world = t.camera_from_world * old_from_new;
            }
        }
    }
}

/// Monocular corner tracks read the map's depth where its rendered opacity exceeds this.
const CHECK_MIN_OPACITY: f32 = 0.5;

/// How many of the newest window keyframes a failed frame is relocalised from.
const RELOCALISE_KEYFRAMES: usize = 3;

/// A frame whose pose could not be trusted from any start.
struct TrackingFailure {
    /// Why the solve from the motion model failed.
    why: Distrust,
    /// Renders spent on it and on the relocalisation attempts.
    iterations: usize,
}

impl std::fmt::Display for TrackingFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Display::fmt(&self.why, f)
    }
}

fn mapping_stopped() -> SlamError {
    SlamError::Mapping("mapping thread stopped".into())
}

/// A running SLAM session over frames pushed one at a time (see the module docs).
pub struct Session<R: Rasterizer + Send + 'static> {
    cfg: SlamConfig,
    /// LPIPS for the evaluation, loaded from `eval.lpips_weights` when the session starts (a
    /// bad file fails then, not after the run).
    lpips: Option<Lpips>,
    /// The camera frames arrive in, and the working camera (`input.downscale` applied).
    sensor: Intrinsics,
    intrinsics: Intrinsics,
    base_view: View,
    policy: Box<dyn KeyframePolicy>,
    tracker: R,
    backend: String,
    mapping: Mapping<R>,
    /// The newest map mapping has published (what tracking renders).
    map: GaussianCloud,
    /// Keyframes handed to mapping whose map tracking has not taken yet: published and waiting
    /// in `published`, or still being mapped.
    in_flight: usize,
    /// Maps published (in keyframe order) that tracking has not taken yet: it takes them at
    /// fixed points only ([`Session::take_maps`]), whenever they arrived.
    published: VecDeque<FromMapper>,
    /// Sum of the keyframes without a published map after each tracked frame, and its
    /// maximum (for the metrics).
    queue_sum: usize,
    queue_max: usize,
    /// Tracking iterations and warm-start alignment iterations summed over the pose solves,
    /// and their number.
    tracking_iterations: usize,
    alignment_iterations: usize,
    pose_solves: usize,
    still_starts_kept: usize,
    tracked: Vec<Tracked>,
    /// The keyframe window: its one owner (mapping is told its members with each keyframe).
    window: Vec<KeyframeInfo>,
    info_frames: Vec<usize>,
    failures: usize,
    /// Frames tracking lost (no start gave a pose to trust), and frames relocalised.
    lost: Vec<usize>,
    relocalised: Vec<usize>,
    losses: Vec<f64>,
    scratch: TrackScratch,
    /// `(frame, timestamp)` of every frame pushed, in order.
    stamps: Vec<(usize, f64)>,
    issues: Vec<FrameIssue>,
    /// Frames the caller could not load ([`Session::skip_frame`]).
    skipped: usize,
    times: StageTimes,
    start: Instant,
    ground_truth: Option<Trajectory>,
    dataset_name: String,
    /// Monocular: frames held by the bootstrap until the first keyframe's depth can be found.
    held: Option<Held>,
    /// Monocular: the bootstrap's second view, for the first keyframe.
    partner: Option<Box<StereoPartner>>,
    /// Monocular: initial poses of the frames the bootstrap held, in place of the motion model.
    guesses: Vec<(usize, Se3)>,
    /// Monocular: corner tracks from the previous tracked frame (the initial phase's check),
    /// and the render of the map they read depth from.
    frame_tracks: FrameTracks,
    anchor_render: RenderOutput,
    /// Monocular: the map started from a two-view pose (not from the constant-depth fallback).
    bootstrapped: bool,
    /// The newest frame when the motion filter let it pass untracked: if the input ends there,
    /// [`Session::end_input`] tracks it, so that the trajectory does not end at the pose of
    /// an older frame (there is no later tracked frame to interpolate towards).
    untracked_newest: Option<Frame>,
}

/// The monocular bootstrap's tracks and the frames it holds, with their motion verdicts.
struct Held {
    tracks: Bootstrap,
    frames: Vec<(Frame, MotionVerdict)>,
    /// Frames dropped by earlier restarts of this bootstrap (they count towards
    /// `mapping.mono_init_max_frames`).
    dropped: usize,
}

impl<R: Rasterizer + Send + 'static> Session<R> {
    /// A session for frames of camera `intrinsics`, with rasterizers from `make_raster` (one
    /// for tracking, one for mapping) and the given keyframe policy. The configuration is
    /// validated first.
    pub fn new<F, E>(intrinsics: Intrinsics, cfg: SlamConfig, make_raster: F, policy: Box<dyn KeyframePolicy>) -> Result<Self, SlamError>
    where
        F: Fn() -> Result<R, E>,
        E: std::error::Error + Send + Sync + 'static,
    {
        cfg.validate()?;
        intrinsics.validate()?;
        let sensor = intrinsics;
        let intrinsics = motiongs_core::dataset::downscaled_camera(sensor, cfg.input.downscale)
            .map_err(|e| SlamError::Config(format!("input.downscale: {e}")))?;
        let lpips = cfg.eval.lpips_weights.as_deref().map(Lpips::load).transpose()?;
        let make = || make_raster().map_err(SlamError::raster);
        let options = RenderOptions { mask_threshold: cfg.mapping.mask_threshold, ..RenderOptions::default() };
        let base_view = View { camera_from_world: Se3::IDENTITY, intrinsics, background: [0.0; 3], options };
        let tracking_lr = (cfg.tracking.lr_translation, cfg.tracking.lr_rotation);
        let tracker = make()?;
        let backend = tracker.name();
        let mapper = Mapper::new(make()?, cfg.mapping.clone(), cfg.mode, intrinsics, base_view, tracking_lr, cfg.seed);
        let mapping = match cfg.threads {
            Threads::Single => Mapping::Inline { mapper: Box::new(mapper), seconds: 0.0 },
            Threads::Dual => {
                let (to, to_rx) = mpsc::channel();
                let (from_tx, from) = mpsc::channel();
                let handle = std::thread::Builder::new()
                    .name("motiongs-mapping".into())
                    .spawn(move || mapper_thread(mapper, to_rx, from_tx))
                    .map_err(|e| SlamError::Mapping(format!("cannot start the mapping thread: {e}")))?;
                Mapping::Thread { to, from, handle }
            }
        };
        Ok(Self {
            cfg,
            lpips,
            sensor,
            intrinsics,
            base_view,
            policy,
            tracker,
            backend,
            mapping,
            map: GaussianCloud::new(0, MaskMode::Unmasked),
            in_flight: 0,
            published: VecDeque::new(),
            queue_sum: 0,
            queue_max: 0,
            tracking_iterations: 0,
            alignment_iterations: 0,
            pose_solves: 0,
            still_starts_kept: 0,
            tracked: Vec::new(),
            window: Vec::new(),
            info_frames: Vec::new(),
            failures: 0,
            lost: Vec::new(),
            relocalised: Vec::new(),
            losses: Vec::new(),
            scratch: TrackScratch::default(),
            stamps: Vec::new(),
            issues: Vec::new(),
            skipped: 0,
            times: StageTimes::default(),
            start: Instant::now(),
            ground_truth: None,
            dataset_name: "session".into(),
            held: None,
            untracked_newest: None,
            partner: None,
            guesses: Vec::new(),
            frame_tracks: FrameTracks::new(),
            anchor_render: RenderOutput::default(),
            bootstrapped: false,
        })
    }

    /// Names the data in reports (default `session`).
    pub fn set_name(&mut self, name: impl Into<String>) {
        self.dataset_name = name.into();
    }

    /// A ground truth to report a running ATE against in each [`FrameReport`].
    pub fn set_ground_truth(&mut self, ground_truth: Trajectory) {
        self.ground_truth = (!ground_truth.is_empty()).then_some(ground_truth);
    }

    /// Adds seconds the caller spent loading frames (reported as `seconds.loading`).
    pub fn add_loading_time(&mut self, seconds: f64) {
        self.times.loading += seconds;
    }

    /// Records a frame the caller could not load (`reason`: the loader's error): it is
    /// reported in `degraded_frames`.
    pub fn skip_frame(&mut self, frame: usize, reason: impl Into<String>) {
        let problem = FrameProblem::NotLoaded { reason: reason.into() };
        tracing::warn!(frame, %problem, "frame skipped");
        self.skipped += 1;
        self.issues.push(FrameIssue { frame, problem });
    }

    /// The newest map tracking renders against (mapping's latest published state).
    pub fn map(&self) -> &GaussianCloud {
        &self.map
    }

    /// The tracked poses so far (`world_from_camera`, mapping's refinements applied).
    pub fn trajectory(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for k in &self.tracked {
            t.push(k.timestamp, k.camera_from_world.inverse());
        }
        t
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.stamps.len()
    }

    /// Renders the current map (what tracking sees) from `camera_from_world` with the tracking
    /// rasterizer: for viewers and reports.
    pub fn render(&mut self, camera_from_world: Se3, out: &mut RenderOutput) -> Result<(), SlamError> {
        let view = View { camera_from_world, ..self.base_view };
        self.tracker.forward(&view, &self.map, out).map_err(SlamError::raster)
    }

    /// The working camera of the session: the camera it was made for at `1/input.downscale`
    /// (what [`Session::render`] renders).
    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// Mode, so that a caller can drop depth it does not need.
    pub fn mode(&self) -> Mode {
        self.cfg.mode
    }

    /// Collects the maps the mapping thread has published since the last call (without taking
    /// them: see [`Self::take_maps`]); a mapping error surfaces here.
    fn poll_mapping(&mut self) -> Result<(), SlamError> {
        if let Mapping::Thread { from, .. } = &self.mapping {
            while let Ok(update) = from.try_recv() {
                self.published.push_back(update?);
            }
        }
        Ok(())
    }

    /// Takes the oldest maps, in order, until at most `limit` keyframes handed to mapping have
    /// not been taken, waiting for the mapping thread where it has not published them yet.
    fn take_maps(&mut self, limit: usize) -> Result<(), SlamError> {
        while self.in_flight > limit {
            let update = match self.published.pop_front() {
                Some(u) => u,
                None => match &self.mapping {
                    Mapping::Thread { from, .. } => from.recv().map_err(|_| mapping_stopped())??,
                    Mapping::Inline { .. } => unreachable!("inline mapping publishes every keyframe's map as it is handed over"),
                },
            };
            self.in_flight -= 1;
            apply(update, &mut self.map, &mut self.tracked);
        }
        Ok(())
    }

    /// Keyframes handed to mapping that it has not published a map for yet.
    fn unpublished(&self) -> usize {
        self.in_flight - self.published.len()
    }

    /// Processes one frame: motion filter, tracking, keyframe decisions, mapping. Frames must
    /// come in order of increasing index and timestamp, in the session's camera.
    pub fn push(&mut self, frame: Frame) -> Result<FrameReport, SlamError> {
        let i = frame.index;
        let k = self.sensor;
        if (frame.rgb.width(), frame.rgb.height()) != (k.width, k.height) {
            return Err(SlamError::Input(format!(
                "frame {i} is {}x{}, the session's camera {}x{}",
                frame.rgb.width(),
                frame.rgb.height(),
                k.width,
                k.height
            )));
        }
        let frame = frame.downscaled(self.cfg.input.downscale);
        if let Some(&(last, t)) = self.stamps.last()
            && !(i > last && frame.timestamp > t)
        {
            return Err(SlamError::Input(format!(
                "frame {i} at {} s comes after frame {last} at {t} s: frames must come in order",
                frame.timestamp
            )));
        }
        if self.cfg.mode == Mode::Rgbd && frame.depth.is_none() {
            return Err(SlamError::Input(format!("frame {i} has no depth: RGB-D mode needs depth; use mono mode for colour-only data")));
        }
        self.stamps.push((i, frame.timestamp));
        let mut report = FrameReport::untracked(i, frame.timestamp);
        let t1 = Instant::now();
        let verdict = self.policy.motion_stage(i, &frame.rgb)?;
        report.seconds.keyframe_policy = t1.elapsed().as_secs_f64();
        self.times.keyframe_policy += report.seconds.keyframe_policy;
        self.poll_mapping()?;
        if self.cfg.mode == Mode::Mono && self.tracked.is_empty() {
            return self.bootstrap(frame, verdict, report);
        }
        self.process(frame, verdict, report)
    }

    /// Monocular, before the map exists: follows the bootstrap's tracks into `frame` and holds
    /// it; once the two-view pose is found (or `mapping.mono_init_max_frames` have passed, or
    /// too few tracks are left), the held frames are tracked and mapped in order, the first
    /// keyframe matching the newest one for its depth. Held frames are reported untracked when
    /// they arrive; they are in the trajectory once the bootstrap ends.
    fn bootstrap(&mut self, frame: Frame, verdict: MotionVerdict, report: FrameReport) -> Result<FrameReport, SlamError> {
        let t = Instant::now();
        let gray = GrayImage::from_rgb(&frame.rgb);
        let m = &self.cfg.mapping;
        let Some(state) = self.held.as_mut() else {
            let tracks = Bootstrap::new(gray, self.intrinsics, self.cfg.seed);
            tracing::info!(frame = frame.index, tracks = tracks.tracks(), "monocular bootstrap: tracking corners for the first keyframe's depth");
            self.held = Some(Held { tracks, frames: vec![(frame, verdict)], dropped: 0 });
            self.times.tracking += t.elapsed().as_secs_f64();
            return Ok(report);
        };
        let found = state.tracks.push(gray, m.mono_init_parallax_deg, m.mono_initial_depth as f64);
        state.frames.push((frame, verdict));
        let tracks_left = state.tracks.tracks();
        let out_of_frames = state.frames.len() + state.dropped > m.mono_init_max_frames;
        if found.is_none() && tracks_left < mono::MIN_INLIERS && !out_of_frames {
            // The tracks are lost (a cut, fast motion): start again at the newest frame.
            let Held { mut frames, dropped, .. } = self.held.take().expect("held frames");
            let (newest, newest_verdict) = frames.pop().expect("just pushed");
            let problem = FrameProblem::BootstrapRestarted { tracks_left, dropped: (frames[0].0.index, frames.last().expect("the first frame stays").0.index) };
            tracing::warn!(frame = newest.index, %problem, "bootstrap restart");
            self.issues.push(FrameIssue { frame: newest.index, problem });
            let tracks = Bootstrap::new(GrayImage::from_rgb(&newest.rgb), self.intrinsics, self.cfg.seed);
            self.held = Some(Held { tracks, frames: vec![(newest, newest_verdict)], dropped: dropped + frames.len() });
            self.times.tracking += t.elapsed().as_secs_f64();
            return Ok(report);
        }
        self.times.tracking += t.elapsed().as_secs_f64();
        if found.is_none() && !out_of_frames {
            return Ok(report);
        }
        let r = self.release_held(found)?;
        Ok(FrameReport { seconds: FrameSeconds { keyframe_policy: report.seconds.keyframe_policy, ..r.seconds }, ..r })
    }

    /// Ends the bootstrap: tracks and maps the held frames in order, from the two-view pose
    /// `found` or, without one, from the constant-depth start (reported). The newest frame's
    /// report.
    fn release_held(&mut self, found: Option<TwoViewPose>) -> Result<FrameReport, SlamError> {
        let Held { frames, tracks, .. } = self.held.take().expect("held frames");
        let newest = frames.last().expect("at least one frame").0.index;
        let mut report = FrameReport::untracked(newest, frames.last().expect("non-empty").0.timestamp);
        self.bootstrapped = found.is_some();
        match found {
            Some(pose) => {
                tracing::info!(frame = newest, parallax_deg = pose.parallax_deg, inliers = pose.inliers, "monocular bootstrap: two-view pose found");
                let rgb = frames.last().expect("non-empty").0.rgb.clone();
                let partner = pose.current_from_reference;
                self.partner = Some(Box::new(StereoPartner { rgb, camera_from_world: partner }));
                // The held frames start tracking from the two-view motion spread over time.
                let (t0, t1) = (frames[0].0.timestamp, frames.last().expect("non-empty").0.timestamp);
                let tau = partner.log();
                self.guesses = frames[1..].iter().map(|(f, _)| (f.index, Se3::exp(tau.map(|v| v * (f.timestamp - t0) / (t1 - t0))))).collect();
            }
            None => {
                let problem = FrameProblem::NoTwoViewPose { by_frame: newest, tracks_left: tracks.tracks(), depth_m: self.cfg.mapping.mono_initial_depth };
                tracing::warn!(frame = newest, %problem, "degraded start");
                self.issues.push(FrameIssue { frame: newest, problem });
            }
        }
        for (frame, verdict) in frames {
            let index = frame.index;
            let r = FrameReport::untracked(index, frame.timestamp);
            // A re-initialisation among the held frames restarts the bootstrap at it.
            let r = if self.tracked.is_empty() && self.held.is_some() { self.bootstrap(frame, verdict, r)? } else { self.process(frame, verdict, r)? };
            if index == newest {
                report = r;
            }
        }
        Ok(report)
    }

    /// Tracks a frame the motion stage has judged, maps it if it becomes an information
    /// keyframe.
    fn process(&mut self, frame: Frame, verdict: MotionVerdict, mut report: FrameReport) -> Result<FrameReport, SlamError> {
        let i = frame.index;
        let k = self.intrinsics;
        if !(verdict.track || self.tracked.is_empty()) {
            self.untracked_newest = Some(frame);
            return Ok(report);
        }
        self.untracked_newest = None;
        // An RGB-D frame without usable depth is tracked from colour alone and not mapped;
        // before the map exists it cannot start one, so it is skipped.
        let depth_fraction = match (self.cfg.mode, &frame.depth) {
            (Mode::Rgbd, Some(d)) => valid_depth_fraction(d),
            _ => 1.0,
        };
        let depth_usable = depth_fraction >= MIN_VALID_DEPTH_FRACTION;
        if !depth_usable {
            let handling = if self.tracked.is_empty() { DepthlessHandling::Skipped } else { DepthlessHandling::ColourOnly };
            let problem = FrameProblem::LittleDepth { valid_fraction: depth_fraction, handling };
            tracing::warn!(frame = i, %problem, "degraded frame");
            let issue = FrameIssue { frame: i, problem };
            self.issues.push(issue.clone());
            report.issue = Some(issue);
            if self.tracked.is_empty() {
                return Ok(report);
            }
        }
        let depth = if self.cfg.mode == Mode::Rgbd && depth_usable { frame.depth.as_ref() } else { None };
        let t2 = Instant::now();
        // Corner tracks for the initial phase's check.
        let checked = self.bootstrapped && self.in_initial_phase();
        if checked {
            self.frame_tracks.follow(GrayImage::from_rgb(&frame.rgb));
        }
        let (pose, visible, exposure, coverage) = if self.tracked.is_empty() {
            (Se3::IDENTITY, Vec::new(), [0.0f32; 2], 1.0)
        } else {
            let init = match self.guesses.iter().position(|g| g.0 == i) {
                Some(g) => self.guesses.swap_remove(g).1,
                None => predict(&self.tracked, i, self.cfg.tracking.motion_model),
            };
            let pyramid = FramePyramid::new(&frame.rgb, depth, k, self.cfg.tracking.levels_for(k.width));
            match self.track_or_relocalise(i, &pyramid, init)? {
                Ok(r) => {
                    report.tracking_iterations = r.iterations;
                    self.losses.push(r.loss);
                    (r.camera_from_world, r.visible, r.exposure, r.coverage)
                }
                Err(failure) => {
                    tracing::warn!(frame = i, %failure, "tracking failure; keeping the motion-model pose, not mapped");
                    self.failures += 1;
                    self.lost.push(i);
                    report.tracking_failure = true;
                    report.tracking_iterations = failure.iterations;
                    self.policy.reset_motion();
                    (init, Vec::new(), [0.0; 2], 0.0)
                }
            }
        };
        // Monocular initial phase: a failed solve, or a pose the image motion contradicts,
        // means the young map lost the camera; it is discarded and the bootstrap restarts here.
        // A map started at a constant depth (no two-view pose) is not checked: its depth is a
        // guess the image motion would contradict.
        let lost = match (checked && !self.tracked.is_empty(), report.tracking_failure) {
            (false, _) => None,
            (true, true) => Some("the pose solve failed".to_string()),
            (true, false) => {
                let c = self.frame_tracks.check(pose, &k);
                c.lost().then(|| {
                    format!(
                        "{} of {} corners followed from the previous tracked frame, {} of {} with map depth where the tracked pose puts them",
                        c.followed, c.corners, c.consistent, c.compared
                    )
                })
            }
        };
        report.seconds.tracking = t2.elapsed().as_secs_f64();
        self.times.tracking += report.seconds.tracking;
        if let Some(why) = lost {
            report.issue = Some(self.reinitialise(i, why)?);
            return self.bootstrap(frame, verdict, report);
        }
        let follows = self.cfg.mapping.frame_poses.resolve(self.cfg.mode) == FramePoses::FollowKeyframe;
        let reference = self.info_frames.last().copied().filter(|_| follows);
        self.tracked.push(Tracked { frame: i, timestamp: frame.timestamp, camera_from_world: pose, reference });
        report.tracked = true;
        report.keyframe = KeyframeDecision::Motion;
        let info = KeyframeInfo { frame: i, visible, position: pose.inverse().translation, coverage };
        let decision = if self.info_frames.is_empty() {
            WindowDecision::Add { evict: Vec::new() }
        } else if info.visible.is_empty() || !depth_usable {
            WindowDecision::Skip // a failed frame, or one without depth, is not mapped
        } else {
            self.policy.window_stage(&info, &self.window)
        };
        if let WindowDecision::Add { evict } = decision {
            self.window.retain(|m| !evict.contains(&m.frame));
            self.window.push(info);
            self.info_frames.push(i);
            self.tracked.last_mut().expect("just pushed").reference = None;
            let members: Vec<usize> = self.window.iter().map(|m| m.frame).collect();
            let first = self.info_frames.len() == 1;
            let stereo_partner = if first { self.partner.take() } else { None };
            // Monocular mapping never sees a sensor's depth, even where the data has one.
            let depth = if self.cfg.mode == Mode::Rgbd { frame.depth } else { None };
            let kf = Keyframe { frame: i, timestamp: frame.timestamp, camera_from_world: pose, rgb: frame.rgb, depth, exposure, stereo_partner, estimated_depth: None };
            let t3 = Instant::now();
            match &mut self.mapping {
                Mapping::Thread { to, .. } => {
                    to.send(ToMapper::Keyframe(Box::new(kf), members)).map_err(|_| mapping_stopped())?;
                }
                Mapping::Inline { mapper, seconds } => {
                    mapper.add_keyframe(kf, &members)?;
                    *seconds += t3.elapsed().as_secs_f64();
                    self.published.push_back(FromMapper { cloud: mapper.cloud.clone(), poses: mapper.poses() });
                }
            }
            self.in_flight += 1;
            // Nothing to track against before the first map exists, and a young monocular map
            // (the initial phase) needs each keyframe's geometry before the next frame; later,
            // tracking takes the map of the keyframe `max_keyframes_ahead` before this one
            // (waiting for it), so that the map it tracks against stays fresh and does not
            // depend on timing.
            let limit = if first || self.in_initial_phase() { 0 } else { self.cfg.mapping.max_keyframes_ahead };
            self.take_maps(limit)?;
            report.seconds.mapping = t3.elapsed().as_secs_f64();
            report.keyframe = KeyframeDecision::Information { evicted: evict };
        }
        if checked && self.in_initial_phase() {
            // At the pose mapping may just have refined.
            let newest = self.tracked.last().expect("just pushed").camera_from_world;
            self.anchor(newest)?;
        }
        let queue = self.unpublished();
        report.mapping_queue = queue;
        self.queue_sum += queue;
        self.queue_max = self.queue_max.max(queue);
        let newest = self.tracked.last().expect("just pushed");
        report.world_from_camera = Some(newest.camera_from_world.inverse());
        if let Some(gt) = &self.ground_truth {
            let align = if self.cfg.mode == Mode::Rgbd { Alignment::Se3 } else { Alignment::Sim3 };
            report.running_ate_m = metrics::ate(gt, &self.trajectory(), align, metrics::DEFAULT_MAX_TIME_DIFF).ok().map(|r| r.rmse);
        }
        Ok(report)
    }

    /// Tracks a frame from the motion model's `init` and, where `tracking.still_start` asks,
    /// also from the previous tracked pose ([`still_start`]), keeping the lower-loss solve
    /// that passes the checks of [`Session::judge`] ([`improves_on`]). When neither passes, the
    /// frame is tried again from the poses of the newest window keyframes (relocalisation:
    /// render-align from each, newest first), and the first that passes is kept. `Err` (inside
    /// `Ok`) carries why the solve from `init` failed when none passes.
    fn track_or_relocalise(&mut self, i: usize, pyramid: &FramePyramid, init: Se3) -> Result<Result<TrackResult, TrackingFailure>, SlamError> {
        let first = self.solve(pyramid, init, Some(init))?;
        let frames = self.tracked.last().map_or(1, |t| i.saturating_sub(t.frame));
        let mut iterations = first.as_ref().map_or(0, |r| r.iterations);
        let mut best = match self.judge(&first, JumpCheck::Against { prediction: init, frames }) {
            None => Ok(first.expect("judged good")),
            Some(why) => Err(why),
        };
        let previous = self.tracked.last().map(|t| t.camera_from_world);
        if let Some(previous) = still_start(self.cfg.tracking.still_start, frames, previous, init) {
            let still = self.solve(pyramid, previous, Some(previous))?;
            iterations += still.as_ref().map_or(0, |r| r.iterations);
            if self.judge(&still, JumpCheck::Against { prediction: previous, frames }).is_none() {
                let still = still.expect("judged good");
                if improves_on(&best, &still) {
                    tracing::debug!(frame = i, frames, "the still start's solve kept");
                    self.still_starts_kept += 1;
                    best = Ok(still);
                }
            }
        }
        let failure = match best {
            Ok(r) => return Ok(Ok(TrackResult { iterations, ..r })),
            Err(why) => why,
        };
        let starts: Vec<(usize, Se3)> = self
            .window
            .iter()
            .rev()
            .take(RELOCALISE_KEYFRAMES)
            .filter_map(|m| self.tracked.iter().rev().find(|t| t.frame == m.frame).map(|t| (t.frame, t.camera_from_world)))
            .collect();
        for (keyframe, start) in starts {
            let attempt = self.solve(pyramid, start, None)?;
            iterations += attempt.as_ref().map_or(0, |r| r.iterations);
            if self.judge(&attempt, JumpCheck::Unchecked).is_none() {
                let r = attempt.expect("judged good");
                tracing::info!(frame = i, keyframe, %failure, "relocalised against a window keyframe");
                self.relocalised.push(i);
                return Ok(Ok(TrackResult { iterations, ..r }));
            }
        }
        Ok(Err(TrackingFailure { why: failure, iterations }))
    }

    /// One pose solve from `init` (with the motion prior around `prediction` when there is one);
    /// a diverged solve is `Err(reason)` inside `Ok`.
    fn solve(&mut self, pyramid: &FramePyramid, init: Se3, prediction: Option<Se3>) -> Result<Result<TrackResult, String>, SlamError> {
        self.pose_solves += 1;
        let cfg = &self.cfg.tracking;
        match track(&mut self.tracker, &self.map, pyramid, init, prediction, [0.0f32; 2], cfg, &self.base_view, &mut self.scratch) {
            Ok(r) => {
                self.tracking_iterations += r.iterations;
                self.alignment_iterations += r.alignment_iterations;
                Ok(Ok(r))
            }
            Err(SlamError::TrackingDiverged(why)) => Ok(Err(why)),
            Err(e) => Err(e),
        }
    }

    /// [`judge_solve`] against this session's running median loss.
    fn judge(&self, solve: &Result<TrackResult, String>, jump: JumpCheck) -> Option<Distrust> {
        judge_solve(solve, jump, median(&self.losses), &self.cfg.tracking)
    }

    /// Monocular, while the map holds at most `mapping.mono_init_keyframes` information
    /// keyframes: each tracked pose is checked, and a lost camera restarts the bootstrap.
    fn in_initial_phase(&self) -> bool {
        self.cfg.mode == Mode::Mono && self.info_frames.len() <= self.cfg.mapping.mono_init_keyframes
    }

    /// Monocular: makes the frame just tracked (at `camera_from_world`) the one the next
    /// frame's corners are followed from, with the newest map's depth.
    fn anchor(&mut self, camera_from_world: Se3) -> Result<(), SlamError> {
        let k = self.intrinsics;
        let view = View { camera_from_world, ..self.base_view };
        self.tracker.forward(&view, &self.map, &mut self.anchor_render).map_err(SlamError::raster)?;
        let out = &self.anchor_render;
        let w = k.width as usize;
        let depth_at = |u: usize, v: usize| {
            let o = out.opacity[v * w + u];
            (o > CHECK_MIN_OPACITY).then(|| (out.depth[v * w + u] / o) as f64)
        };
        self.frame_tracks.anchor(camera_from_world, &k, depth_at);
        Ok(())
    }

    /// Discards the map and the poses tracked in it (the mapping thread's queue is drained
    /// first), so that the bootstrap can start again at `frame`; the issue says what was lost.
    fn reinitialise(&mut self, frame: usize, why: String) -> Result<FrameIssue, SlamError> {
        let unpublished = self.unpublished();
        match &mut self.mapping {
            Mapping::Thread { to, from, .. } => {
                for _ in 0..unpublished {
                    from.recv().map_err(|_| mapping_stopped())??;
                }
                to.send(ToMapper::Reset).map_err(|_| mapping_stopped())?;
            }
            Mapping::Inline { mapper, .. } => mapper.reset(),
        }
        self.published.clear();
        self.in_flight = 0;
        let discarded = self.tracked.first().zip(self.tracked.last()).map(|(a, b)| (a.frame, b.frame));
        let problem = FrameProblem::MonocularTrackingLost { why, keyframes: self.info_frames.len(), discarded };
        tracing::warn!(frame, %problem, "re-initialisation");
        self.map = GaussianCloud::new(0, MaskMode::Unmasked);
        self.tracked.clear();
        self.window.clear();
        self.info_frames.clear();
        self.losses.clear();
        self.partner = None;
        self.guesses.clear();
        self.bootstrapped = false;
        self.frame_tracks = FrameTracks::new();
        self.policy.reset_motion();
        let issue = FrameIssue { frame, problem };
        self.issues.push(issue.clone());
        Ok(issue)
    }

    /// Ends the input, and returns the report of the newest frame where this changed what was
    /// done with it (`None` otherwise). Monocular frames the bootstrap still holds are tracked
    /// and mapped from the constant-depth start. Then, when the motion filter let the newest
    /// frame pass untracked, it is tracked now: an untracked frame takes its pose from the
    /// tracked frames on either side, and at the end of the input there is none after it, so it
    /// would keep the pose of the last tracked frame however far the camera had moved since.
    /// [`Session::finish`] calls it; a caller that reports frames calls it first to see this one.
    pub fn end_input(&mut self) -> Result<Option<FrameReport>, SlamError> {
        let mut report = None;
        if self.held.is_some() {
            // The sequence ended inside the bootstrap: its frames start from the constant depth.
            report = Some(self.release_held(None)?);
        }
        if let Some(frame) = self.untracked_newest.take() {
            self.poll_mapping()?;
            let untracked = FrameReport::untracked(frame.index, frame.timestamp);
            report = Some(self.process(frame, MotionVerdict { track: true, motion: None }, untracked)?);
        }
        Ok(report)
    }

    /// Stops mapping (waiting for the keyframes it holds), runs the final refinement, and
    /// builds the trajectories and the map. Evaluation against a dataset is
    /// [`Finished::evaluate`].
    pub fn finish(mut self) -> Result<Finished<R>, SlamError> {
        // The newest frame's report is the caller's to see before (`end_input` is idempotent).
        self.end_input()?;
        let (mut mapper, mapping_secs) = match self.mapping {
            Mapping::Inline { mapper, seconds } => (*mapper, seconds),
            Mapping::Thread { to, from, handle } => {
                // A send error means the thread already ended; join tells why.
                if to.send(ToMapper::Finish).is_err() {
                    tracing::debug!("mapping thread ended before Finish");
                }
                drop(to);
                let joined = handle.join().map_err(|_| SlamError::Mapping("mapping thread panicked".into()))??;
                while let Ok(update) = from.try_recv() {
                    self.published.push_back(update?);
                }
                joined
            }
        };
        for update in std::mem::take(&mut self.published) {
            apply(update, &mut self.map, &mut self.tracked);
        }
        if self.tracked.is_empty() {
            let first: Vec<String> = self.issues.iter().take(3).map(|f| format!("frame {}: {}", f.frame, f.problem)).collect();
            return Err(SlamError::Input(format!("no frame could be tracked ({})", first.join("; "))));
        }
        self.times.mapping = mapping_secs;
        let t3 = Instant::now();
        mapper.final_refine()?;
        self.times.final_refinement = t3.elapsed().as_secs_f64();
        refine_poses(&mut self.tracked, &mapper.poses());
        let mut keyframes = Trajectory::default();
        for k in &self.tracked {
            keyframes.push(k.timestamp, k.camera_from_world.inverse());
        }
        let tracked = &self.tracked;
        let mut trajectory = Trajectory::default();
        let mut j = 0;
        for &(i, ts) in &self.stamps {
            while j + 1 < tracked.len() && tracked[j + 1].frame <= i {
                j += 1;
            }
            let a = &tracked[j];
            let pose = match tracked.get(j + 1) {
                Some(b) if a.frame < i => {
                    let s = (ts - a.timestamp) / (b.timestamp - a.timestamp);
                    interpolate_pose(&a.camera_from_world.inverse(), &b.camera_from_world.inverse(), s)
                }
                _ => a.camera_from_world.inverse(),
            };
            trajectory.push(ts, pose);
        }
        self.issues.sort_by_key(|f| f.frame);
        self.times.total = self.start.elapsed().as_secs_f64();
        let n = self.stamps.len() + self.skipped;
        let metrics = SlamMetrics {
            dataset: self.dataset_name,
            mode: self.cfg.mode,
            policy: self.policy.name(),
            backend: self.backend,
            frames: n,
            tracked_frames: tracked.len(),
            information_keyframes: self.info_frames.len(),
            tracking_failures: self.failures,
            lost_spans: LostSpan::spans(&self.lost, &tracked.iter().map(|t| t.frame).collect::<Vec<_>>(), &self.stamps),
            relocalised_frames: self.relocalised,
            has_ground_truth: false,
            ate_keyframes_m: None,
            ate_information_keyframes_m: None,
            ate_all_frames_m: None,
            ate_scale: None,
            rpe_keyframes_translation_m: None,
            rpe_keyframes_rotation_deg: None,
            ate_alignment: if self.cfg.mode == Mode::Rgbd { Alignment::Se3 } else { Alignment::Sim3 },
            psnr_db: None,
            ssim: None,
            lpips: None,
            lpips_source: NO_EVALUATION.into(),
            eval_frames: 0,
            evaluation: EvalProtocol::default().describe(),
            gaussians: mapper.cloud.len(),
            map_bytes: mapper.cloud.storage_bytes(),
            fps: n as f64 / self.times.total.max(1e-9),
            per_frame: PerFrameFigures {
                pose_solves: self.pose_solves,
                still_starts_kept: self.still_starts_kept,
                tracking_ms_per_tracked_frame: 1e3 * self.times.tracking / self.pose_solves.max(1) as f64,
                tracking_iterations_per_tracked_frame: self.tracking_iterations as f64 / self.pose_solves.max(1) as f64,
                alignment_iterations_per_tracked_frame: self.alignment_iterations as f64 / self.pose_solves.max(1) as f64,
                mapping_ms_per_keyframe: 1e3 * self.times.mapping / self.info_frames.len().max(1) as f64,
                mapping_queue_mean: self.queue_sum as f64 / tracked.len().max(1) as f64,
                mapping_queue_max: self.queue_max,
            },
            seconds: self.times,
            mapping: mapper.stats.clone(),
            degraded_frames: self.issues,
            skipped_inputs: Vec::new(),
            completion: Completion::Complete,
        };
        let tracked_frames = tracked.iter().map(|t| t.frame).collect();
        let map = mapper.cloud.clone();
        Ok(Finished {
            output: SlamOutput { keyframes, trajectory, information_keyframes: self.info_frames, map, metrics, alignment: None, views: Vec::new() },
            mapper,
            stamps: self.stamps,
            tracked_frames,
            start: self.start,
            protocol: self.cfg.eval.protocol,
            lpips: self.lpips,
            downscale: self.cfg.input.downscale,
        })
    }
}

/// `metrics.json`'s `lpips_source` before any evaluation.
const NO_EVALUATION: &str = "not evaluated";
/// `metrics.json`'s `lpips_source` when no weights were given.
const NO_LPIPS_WEIGHTS: &str = "absent: no LPIPS weights were given (--lpips-weights or eval.lpips_weights); no LPIPS figure";

/// Clamps every value to `[0, 1]`.
fn clamp_unit(image: &mut RgbImage) {
    image.data_mut().iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
}

/// Zeroes the pixels outside `mask`.
fn mask_pixels(image: &mut RgbImage, mask: &[bool]) {
    for (px, &keep) in image.data_mut().chunks_exact_mut(3).zip(mask) {
        if !keep {
            px.fill(0.0);
        }
    }
}

/// A finished session: its output, and the final map's renderer for evaluation.
pub struct Finished<R: Rasterizer> {
    /// Trajectories, map and metrics (without the ground-truth figures until
    /// [`Finished::evaluate`]).
    pub output: SlamOutput,
    mapper: Mapper<R>,
    stamps: Vec<(usize, f64)>,
    tracked_frames: std::collections::HashSet<usize>,
    start: Instant,
    /// The configured protocol and LPIPS network (`eval.*`), for [`Finished::evaluate`].
    protocol: EvalProtocol,
    lpips: Option<Lpips>,
    /// `input.downscale`: the evaluation compares at the working resolution.
    downscale: u32,
}

impl<R: Rasterizer> Finished<R> {
    /// Measures the output against `dataset` (the frames the session was given) under the
    /// configured protocol (`eval.protocol`), with LPIPS when `eval.lpips_weights` named
    /// weights: see [`Finished::evaluate_with`].
    pub fn evaluate(&mut self, dataset: &dyn Dataset) -> Result<(), SlamError> {
        let mut lpips = self.lpips.take();
        let result = self.evaluate_with(dataset, self.protocol, lpips.as_mut());
        self.lpips = lpips;
        result
    }

    /// Measures the output against `dataset` under `protocol` (the frames, pixels and
    /// headline ATE of [`EvalProtocol`]): ATE of the keyframes and of all frames against its
    /// ground truth (with the alignment kept in [`SlamOutput::alignment`]), PSNR, SSIM and,
    /// when `lpips` is given, LPIPS on the protocol's frames (a frame that cannot be loaded,
    /// or that has no valid depth where the protocol masks by depth, is left out and
    /// reported), and a few views.
    pub fn evaluate_with(&mut self, dataset: &dyn Dataset, protocol: EvalProtocol, mut lpips: Option<&mut Lpips>) -> Result<(), SlamError> {
        let t4 = Instant::now();
        // The frames as the session used them: at the working resolution.
        let dataset = &Downscaled::new(dataset, self.downscale)?;
        let out = &mut self.output;
        let m = &mut out.metrics;
        let gt = dataset.ground_truth()?;
        m.has_ground_truth = !gt.is_empty();
        m.evaluation = protocol.describe();
        let ate = |est: &Trajectory| (gt.len() >= 3).then(|| metrics::ate(&gt, est, m.ate_alignment, metrics::DEFAULT_MAX_TIME_DIFF).ok()).flatten();
        m.ate_keyframes_m = ate(&out.keyframes).map(|r| r.rmse);
        let rpe = (gt.len() >= 3).then(|| metrics::rpe(&gt, &out.keyframes, m.ate_alignment, 1, metrics::DEFAULT_MAX_TIME_DIFF).ok()).flatten();
        m.rpe_keyframes_translation_m = rpe.as_ref().map(|r| r.translation_rmse);
        m.rpe_keyframes_rotation_deg = rpe.map(|r| r.rotation_rmse_deg);
        // The information keyframes (the mapped subset of the tracked frames), by timestamp.
        let mapped: std::collections::HashSet<usize> = out.information_keyframes.iter().copied().collect();
        let info_stamps: Vec<f64> = self.stamps.iter().filter(|(i, _)| mapped.contains(i)).map(|s| s.1).collect();
        let mut info = Trajectory::default();
        for (&t, &pose) in out.keyframes.stamps.iter().zip(&out.keyframes.poses) {
            if info_stamps.contains(&t) {
                info.push(t, pose);
            }
        }
        m.ate_information_keyframes_m = ate(&info).map(|r| r.rmse);
        let all = ate(&out.trajectory);
        m.ate_all_frames_m = all.as_ref().map(|r| r.rmse);
        m.ate_scale = all.as_ref().map(|r| r.alignment.scale);
        out.alignment = all.map(|r| r.alignment);
        let k = dataset.camera();
        // The protocol's frames: `(frame, position in the trajectory)`.
        let end = self.stamps.last().map_or(0, |s| s.0 + 1);
        let accepted = self
            .stamps
            .iter()
            .enumerate()
            .filter(|(_, (i, _))| protocol.considers(*i, end, self.tracked_frames.contains(i), mapped.contains(i)))
            .map(|(pos, &(i, _))| (i, pos));
        let eval_ids: Vec<(usize, usize)> = if protocol.thins() { accepted.step_by(EVAL_INTERVAL).collect() } else { accepted.collect() };
        let (mut psnr_sum, mut ssim_sum, mut lpips_sum, mut ne) = (0.0, 0.0, 0.0, 0usize);
        let mut render = RenderOutput::default();
        let pixels = protocol.psnr_pixels();
        for (e, &(i, pos)) in eval_ids.iter().enumerate() {
            let frame = match dataset.frame(i) {
                Ok(f) => f,
                Err(err) => {
                    m.degraded_frames.push(FrameIssue { frame: i, problem: FrameProblem::EvaluationNotLoaded { reason: err.to_string() } });
                    continue;
                }
            };
            // A frame without valid depth has no pixel to compare where the protocol masks by
            // depth: left out, not fatal.
            let mask: Option<Vec<bool>> = frame.depth.as_ref().map(|d| d.data().iter().map(|z| DepthImage::is_valid(*z)).collect());
            if pixels != PsnrPixels::PositiveReference && mask.as_ref().is_some_and(|v| !v.iter().any(|x| *x)) {
                m.degraded_frames.push(FrameIssue { frame: i, problem: FrameProblem::EvaluationWithoutDepth });
                continue;
            }
            self.mapper.render(out.trajectory.poses[pos].inverse(), &mut render)?;
            let mut rendered = RgbImage::from_vec(k.width, k.height, render.color.clone())?;
            if protocol.clamps() {
                clamp_unit(&mut rendered);
            }
            let mut reference = frame.rgb;
            let psnr = match pixels {
                PsnrPixels::ValidDepth => metrics::psnr(&rendered, &reference, mask.as_deref())?,
                PsnrPixels::PositiveReference => metrics::psnr_over_positive_reference(&rendered, &reference)?,
                PsnrPixels::MaskedImages => {
                    if let Some(mask) = &mask {
                        mask_pixels(&mut rendered, mask);
                        mask_pixels(&mut reference, mask);
                    }
                    metrics::psnr(&rendered, &reference, None)?
                }
            };
            psnr_sum += psnr;
            ssim_sum += metrics::ssim(&rendered, &reference)?.mean;
            if let Some(lpips) = lpips.as_deref_mut() {
                // LPIPS sees the render clamped to [0, 1], whatever PSNR and SSIM saw.
                lpips_sum += if protocol.clamps() {
                    lpips.distance(&rendered, &reference)?
                } else {
                    let mut clamped = rendered.clone();
                    clamp_unit(&mut clamped);
                    lpips.distance(&clamped, &reference)?
                };
            }
            ne += 1;
            if e % (eval_ids.len() / 3).max(1) == 0 && out.views.len() < 3 {
                out.views.push((i, rendered, reference));
            }
        }
        m.degraded_frames.sort_by_key(|f| f.frame);
        m.psnr_db = (ne > 0).then(|| psnr_sum / ne as f64);
        m.ssim = (ne > 0).then(|| ssim_sum / ne as f64);
        (m.lpips, m.lpips_source) = match &lpips {
            Some(l) => ((ne > 0).then(|| lpips_sum / ne as f64), l.source().to_string()),
            None => (None, NO_LPIPS_WEIGHTS.into()),
        };
        m.eval_frames = ne;
        m.dataset = dataset.name();
        m.seconds.evaluation = t4.elapsed().as_secs_f64();
        m.seconds.total = self.start.elapsed().as_secs_f64();
        m.fps = m.frames as f64 / (m.seconds.total - m.seconds.evaluation).max(1e-9);
        Ok(())
    }

    /// The output.
    pub fn into_output(self) -> SlamOutput {
        self.output
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use motiongs_core::So3;

    /// Two motion keyframes 2 frames apart, 2 cm along x: the next keyframe 6 frames after the
    /// last is predicted 6 cm further when scaled to the gap, 2 cm when the motion is applied
    /// once.
    #[test]
    fn the_motion_model_scales_to_the_gap_or_applies_the_last_motion_once() {
        let at = |x: f64| Se3::exp([x, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let tracked = [Tracked { frame: 10, timestamp: 0.0, camera_from_world: at(0.0), reference: None }, Tracked { frame: 12, timestamp: 0.1, camera_from_world: at(0.02), reference: None }];
        let x = |m| predict(&tracked, 18, m).translation.x;
        assert!((x(MotionModel::ScaledToGap) - 0.08).abs() < 1e-9, "{}", x(MotionModel::ScaledToGap));
        assert!((x(MotionModel::LastMotion) - 0.04).abs() < 1e-9, "{}", x(MotionModel::LastMotion));
    }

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

    #[test]
    fn a_solve_is_judged_by_its_jump_loss_and_coverage() {
        let cfg = crate::TrackingConfig::default();
        let init = Se3::new(So3::exp(DVec3::new(0.1, 0.0, 0.0)), DVec3::new(0.5, 0.0, 0.0));
        let one = JumpCheck::Against { prediction: init, frames: 1 };
        let result = |turn_deg: f64, shift: f64, loss: f64, coverage: f32| -> Result<TrackResult, String> {
            let delta = Se3::new(So3::exp(DVec3::new(0.0, turn_deg.to_radians(), 0.0)), DVec3::new(0.0, 0.0, shift));
            Ok(TrackResult { camera_from_world: delta * init, loss, iterations: 3, alignment_iterations: 0, exposure: [0.0; 2], visible: vec![1], coverage })
        };
        assert_eq!(judge_solve(&result(4.0, 0.02, 0.1, 0.9), one, Some(0.1), &cfg), None);
        // fr1_rpy's jump at frame 27 was 34 degrees.
        let jump = judge_solve(&result(34.0, 0.0, 0.1, 0.9), one, Some(0.1), &cfg);
        assert!(matches!(jump, Some(Distrust::Jump { degrees, frames: 1, .. }) if (degrees - 34.0).abs() < 1e-9), "{jump:?}");
        assert!(jump.expect("a jump").to_string().contains("34.0 deg"), "the message names the turn");
        assert!(matches!(judge_solve(&result(1.0, 0.5, 0.1, 0.9), one, Some(0.1), &cfg), Some(Distrust::Jump { .. })), "half a metre in a frame");
        assert!(matches!(judge_solve(&result(1.0, 0.0, 2.0, 0.9), one, Some(0.1), &cfg), Some(Distrust::Loss { loss: 2.0, median: 0.1, .. })));
        assert!(matches!(judge_solve(&result(1.0, 0.0, f64::NAN, 0.9), one, Some(0.1), &cfg), Some(Distrust::Loss { .. })), "NaN loss");
        assert_eq!(judge_solve(&result(1.0, 0.0, 0.1, 0.1), one, Some(0.1), &cfg), Some(Distrust::Coverage { share: 0.1 }));
        // No median yet (the first frames): the loss is not judged.
        assert_eq!(judge_solve(&result(1.0, 0.0, 2.0, 0.9), one, None, &cfg), None);
        assert_eq!(judge_solve(&Err("non-finite".into()), one, None, &cfg), Some(Distrust::Diverged("non-finite".into())));
        // The bound grows with the frames since the previous tracked frame: 30 deg is a jump
        // one frame ahead, not three frames ahead; a relocalisation is not judged by it.
        let three = JumpCheck::Against { prediction: init, frames: 3 };
        assert!(judge_solve(&result(30.0, 0.0, 0.1, 0.9), one, Some(0.1), &cfg).is_some());
        assert_eq!(judge_solve(&result(30.0, 0.0, 0.1, 0.9), three, Some(0.1), &cfg), None);
        assert!(matches!(judge_solve(&result(70.0, 0.0, 0.1, 0.9), three, Some(0.1), &cfg), Some(Distrust::Jump { frames: 3, .. })));
        assert_eq!(judge_solve(&result(70.0, 0.0, 0.1, 0.9), JumpCheck::Unchecked, Some(0.1), &cfg), None);
        assert!(matches!(judge_solve(&result(70.0, 0.0, 0.1, 0.1), JumpCheck::Unchecked, Some(0.1), &cfg), Some(Distrust::Coverage { .. })), "coverage still counts");
    }

    /// The still start comes when its policy asks for it and differs from the prediction; a
    /// solve from it is kept over a failed one or one with a higher loss.
    #[test]
    fn the_still_start_is_tried_after_a_gap_and_kept_by_its_loss() {
        let (previous, init) = (Se3::exp([0.0, 0.0, 0.0, 0.02, 0.0, 0.0]), Se3::exp([0.0, 0.0, 0.0, 0.04, 0.0, 0.0]));
        let cases = [
            (StillStart::Never, 3, Some(previous), None),
            (StillStart::AfterGap, 1, Some(previous), None),
            (StillStart::AfterGap, 2, Some(previous), Some(previous)),
            (StillStart::Always, 1, Some(previous), Some(previous)),
            (StillStart::Always, 1, Some(init), None),
            (StillStart::Always, 1, None, None),
        ];
        let mut failures = Vec::new();
        for (policy, frames, prev, want) in cases {
            let got = still_start(policy, frames, prev, init);
            if got != want {
                failures.push(format!("{policy:?}, {frames} frame(s), previous {prev:?}: {got:?}, want {want:?}"));
            }
        }
        let solve = |loss: f64| TrackResult { camera_from_world: init, loss, iterations: 3, alignment_iterations: 0, exposure: [0.0; 2], visible: Vec::new(), coverage: 1.0 };
        for (best, candidate, want) in [(Ok(solve(0.1)), 0.05, true), (Ok(solve(0.1)), 0.2, false), (Ok(solve(0.1)), f64::NAN, false), (Err("diverged".to_string()), 0.2, true)] {
            if improves_on(&best, &solve(candidate)) != want {
                failures.push(format!("best {:?}, candidate loss {candidate}: want {want}", best.as_ref().map(|b| b.loss)));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// A keyframe's refinement moves the frames tracked against it (their pose relative to it
    /// kept) and nothing else: not a frame without a reference, not one of another keyframe.
    #[test]
    fn frames_follow_their_reference_keyframe() {
        let pose = |x: f64, yaw: f64| Se3::exp([x, 0.1 * x, 0.0, 0.0, yaw, 0.0]);
        let at = |frame, camera_from_world, reference| Tracked { frame, timestamp: frame as f64, camera_from_world, reference };
        let mut tracked = [at(0, pose(0.0, 0.0), None), at(1, pose(0.01, 0.01), Some(0)), at(2, pose(0.02, 0.02), None), at(3, pose(0.03, 0.03), Some(2)), at(4, pose(0.04, 0.04), None)];
        let before: Vec<Se3> = tracked.iter().map(|t| t.camera_from_world).collect();
        let refined = pose(0.025, 0.05);
        refine_poses(&mut tracked, &[(2, refined)]);
        let close = |a: Se3, b: Se3| a.log().iter().zip(b.log()).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(close(tracked[2].camera_from_world, refined));
        // T_3 T_2^-1 is kept.
        assert!(close(tracked[3].camera_from_world * refined.inverse(), before[3] * before[2].inverse()));
        assert!(!close(tracked[3].camera_from_world, before[3]));
        for i in [0, 1, 4] {
            assert!(close(tracked[i].camera_from_world, before[i]), "frame {i} moved");
        }
    }
}
