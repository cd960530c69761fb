//! The system: the tracking loop, the mapping thread (or inline mapping), outputs and metrics.

use crate::mapping::{Keyframe, Mapper, MappingStats};
use crate::policy::{KeyframeInfo, KeyframePolicy, WindowDecision};
use crate::tracking::{FramePyramid, TrackScratch, track};
use crate::{Mode, SlamConfig, SlamError, Threads};
use motiongs_core::metrics::{self, Alignment};
use motiongs_core::{
    Dataset, GaussianCloud, Rasterizer, RenderOptions, RenderOutput, RgbImage, Se3, Trajectory, View, interpolate_pose,
};
use serde::Serialize;
use std::sync::mpsc;
use std::time::Instant;

/// Seconds spent per stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StageTimes {
    /// Loading frames.
    pub loading: f64,
    /// Keyframe policy (motion filter).
    pub keyframe_policy: f64,
    /// Pose optimisation.
    pub tracking: f64,
    /// Mapping (on its thread in dual mode: overlaps tracking).
    pub mapping: f64,
    /// Final refinement.
    pub final_refinement: f64,
    /// Evaluation renders.
    pub evaluation: f64,
    /// Wall clock of the whole run.
    pub total: f64,
}

/// A frame the run could not use fully, and what was done instead.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameIssue {
    /// Index in the (strided) sequence.
    pub frame: usize,
    /// What was wrong and how the frame was degraded.
    pub problem: String,
}

/// An RGB-D frame with fewer valid depth pixels than this fraction is treated as having no
/// depth: it is tracked from colour alone (once a map exists) and not mapped.
pub const MIN_VALID_DEPTH_FRACTION: f64 = 0.01;

fn valid_depth_fraction(depth: &motiongs_core::DepthImage) -> f64 {
    let valid = depth.data().iter().filter(|z| motiongs_core::DepthImage::is_valid(**z)).count();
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
    /// Tracking failures detected and recovered from.
    pub tracking_failures: usize,
    /// ATE RMSE over tracked frames (m), when ground truth exists.
    pub ate_keyframes_m: Option<f64>,
    /// ATE RMSE over all frames (non-keyframe poses interpolated) (m).
    pub ate_all_frames_m: Option<f64>,
    /// Alignment used for the ATE.
    pub ate_alignment: Alignment,
    /// PSNR (dB) on every 5th non-keyframe frame, over pixels with valid depth when depth exists.
    pub psnr_db: Option<f64>,
    /// SSIM on the same frames.
    pub ssim: Option<f64>,
    /// Frames rendered for PSNR/SSIM.
    pub eval_frames: usize,
    /// Gaussians in the final map.
    pub gaussians: usize,
    /// Bytes of the final map's parameters.
    pub map_bytes: usize,
    /// Frames per second of the whole run.
    pub fps: f64,
    /// Time per stage.
    pub seconds: StageTimes,
    /// Mapping counters.
    pub mapping: MappingStats,
    /// Frames that could not be loaded or used fully (each with its index), in order.
    pub degraded_frames: Vec<FrameIssue>,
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
    /// A few `(frame, rendered, ground truth)` views for reports.
    pub views: Vec<(usize, RgbImage, RgbImage)>,
}

/// Progress of a run, for progress bars.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Frames done.
    pub frame: usize,
    /// Frames in all.
    pub frames: usize,
    /// Tracked so far.
    pub tracked: usize,
    /// Information keyframes so far.
    pub information: usize,
    /// The frame just tracked, if this frame was: `(timestamp, world_from_camera)`.
    pub tracked_pose: Option<(f64, Se3)>,
}

enum ToMapper {
    Keyframe(Box<Keyframe>, Vec<usize>),
    Finish,
}

struct FromMapper {
    cloud: GaussianCloud,
    poses: Vec<(usize, Se3)>,
}

struct Tracked {
    frame: usize,
    timestamp: f64,
    camera_from_world: Se3,
}

fn predict(tracked: &[Tracked], frame: usize) -> Se3 {
    match tracked {
        [] => Se3::IDENTITY,
        [only] => only.camera_from_world,
        [.., a, b] => {
            // Constant velocity over the last two motion keyframes, scaled to the frame gap.
            let rel = b.camera_from_world * a.camera_from_world.inverse();
            let s = (frame - b.frame) as f64 / (b.frame - a.frame).max(1) as f64;
            let tau = rel.log().map(|x| x * s);
            Se3::exp(tau) * b.camera_from_world
        }
    }
}

/// Runs MotionGS on `dataset` with rasterizers from `make_raster` (one per thread) and the given
/// keyframe policy.
pub fn run<R, F>(
    dataset: &dyn Dataset,
    make_raster: F,
    policy: Box<dyn KeyframePolicy>,
    cfg: &SlamConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<SlamOutput, SlamError>
where
    R: Rasterizer + Send,
    F: Fn() -> R,
{
    try_run(dataset, || Ok(make_raster()), policy, cfg, progress)
}

/// [`run`] with a fallible rasterizer constructor (a GPU backend that may find no adapter).
pub fn try_run<R, F>(
    dataset: &dyn Dataset,
    make_raster: F,
    mut policy: Box<dyn KeyframePolicy>,
    cfg: &SlamConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<SlamOutput, SlamError>
where
    R: Rasterizer + Send,
    F: Fn() -> Result<R, R::Error>,
{
    let make_raster = || make_raster().map_err(|e| SlamError::Raster(Box::new(e)));
    cfg.validate()?;
    let start = Instant::now();
    let n = dataset.len();
    if n == 0 {
        return Err(SlamError::Input("the dataset has no frame".into()));
    }
    if cfg.mode == Mode::Rgbd && !dataset.has_depth() {
        return Err(SlamError::Input("RGB-D mode needs depth; use mono mode for colour-only data".into()));
    }
    let k = dataset.camera();
    let options = RenderOptions { mask_threshold: cfg.mapping.mask_threshold, ..RenderOptions::default() };
    let base_view = View { camera_from_world: Se3::IDENTITY, intrinsics: k, background: [0.0; 3], options };
    let tracking_lr = (cfg.tracking.lr_translation, cfg.tracking.lr_rotation);
    let mut times = StageTimes::default();
    let mut tracker_raster = make_raster()?;
    let backend = tracker_raster.name();
    let mapper = Mapper::new(make_raster()?, cfg.mapping.clone(), cfg.mode, k, base_view, tracking_lr, cfg.seed);

    let mut tracked: Vec<Tracked> = Vec::new();
    let mut window: Vec<KeyframeInfo> = Vec::new();
    let mut info_frames: Vec<usize> = Vec::new();
    let mut failures = 0usize;
    let mut losses: Vec<f64> = Vec::new();
    let mut scratch = TrackScratch::default();
    let mut map = GaussianCloud::new(0, motiongs_core::MaskMode::Unmasked);
    // (frame index, timestamp) of every frame that loaded.
    let mut stamps: Vec<(usize, f64)> = Vec::with_capacity(n);
    let mut issues: Vec<FrameIssue> = Vec::new();
    let mut mapping_seconds = 0.0;

    let result: Result<(Mapper<R>, f64), SlamError> = std::thread::scope(|scope| {
        let (to_tx, to_rx) = mpsc::channel::<ToMapper>();
        let (from_tx, from_rx) = mpsc::channel::<Result<FromMapper, SlamError>>();
        let mut inline = None;
        let handle = match cfg.threads {
            Threads::Dual => Some(scope.spawn(move || -> Result<(Mapper<R>, f64), SlamError> {
                let mut mapper = mapper;
                let mut secs = 0.0;
                while let Ok(msg) = to_rx.recv() {
                    match msg {
                        ToMapper::Keyframe(kf, evict) => {
                            let t = Instant::now();
                            let r = mapper.add_keyframe(*kf, &evict);
                            secs += t.elapsed().as_secs_f64();
                            let reply = r.map(|_| FromMapper { cloud: mapper.cloud.clone(), poses: mapper.poses() });
                            let failed = reply.is_err();
                            let _ = from_tx.send(reply);
                            if failed {
                                break;
                            }
                        }
                        ToMapper::Finish => break,
                    }
                }
                Ok((mapper, secs))
            })),
            Threads::Single => {
                inline = Some(mapper);
                None
            }
        };
        let apply = |update: FromMapper, tracked: &mut Vec<Tracked>, map: &mut GaussianCloud| {
            *map = update.cloud;
            for (frame, pose) in update.poses {
                if let Some(t) = tracked.iter_mut().find(|t| t.frame == frame) {
                    t.camera_from_world = pose;
                }
            }
        };

        for i in 0..n {
            let t0 = Instant::now();
            let frame = match dataset.frame(i) {
                Ok(f) => f,
                Err(e) => {
                    tracing::warn!(frame = i, error = %e, "frame skipped: it could not be loaded");
                    issues.push(FrameIssue { frame: i, problem: format!("not loaded ({e}); skipped") });
                    progress(Progress { frame: i + 1, frames: n, tracked: tracked.len(), information: info_frames.len(), tracked_pose: None });
                    continue;
                }
            };
            stamps.push((i, frame.timestamp));
            times.loading += t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let verdict = policy.motion_stage(i, &frame.rgb)?;
            times.keyframe_policy += t1.elapsed().as_secs_f64();
            // Newest map from the mapping thread, if any arrived.
            if handle.is_some() {
                while let Ok(update) = from_rx.try_recv() {
                    apply(update?, &mut tracked, &mut map);
                }
            }
            if !(verdict.track || tracked.is_empty()) {
                progress(Progress { frame: i + 1, frames: n, tracked: tracked.len(), information: info_frames.len(), tracked_pose: None });
                continue;
            }
            // An RGB-D frame without usable depth is tracked from colour alone and not mapped;
            // before the map exists it cannot start one, so it is skipped.
            let depth_fraction = match (cfg.mode, &frame.depth) {
                (Mode::Rgbd, Some(d)) => valid_depth_fraction(d),
                _ => 1.0,
            };
            let depth_usable = depth_fraction >= MIN_VALID_DEPTH_FRACTION;
            if !depth_usable {
                let what = format!("{:.2}% valid depth (below {}%)", 100.0 * depth_fraction, 100.0 * MIN_VALID_DEPTH_FRACTION);
                let problem = if tracked.is_empty() {
                    format!("{what}; skipped: the map starts at the first frame with depth")
                } else {
                    format!("{what}; tracked from colour only, not mapped")
                };
                tracing::warn!(frame = i, %problem, "degraded frame");
                issues.push(FrameIssue { frame: i, problem });
                if tracked.is_empty() {
                    progress(Progress { frame: i + 1, frames: n, tracked: 0, information: 0, tracked_pose: None });
                    continue;
                }
            }
            let depth = if cfg.mode == Mode::Rgbd && depth_usable { frame.depth.as_ref() } else { None };
            let t2 = Instant::now();
            let (pose, visible, exposure) = if tracked.is_empty() {
                (Se3::IDENTITY, Vec::new(), [0.0f32; 2])
            } else {
                let init = predict(&tracked, i);
                let pyramid = FramePyramid::new(&frame.rgb, depth, k, cfg.tracking.pyramid_levels);
                let last_exposure = [0.0f32; 2];
                match track(&mut tracker_raster, &map, &pyramid, init, last_exposure, &cfg.tracking, &base_view, &mut scratch) {
                    Ok(r) => {
                        let mut sorted = losses.clone();
                        sorted.sort_by(f64::total_cmp);
                        let median = sorted.get(sorted.len() / 2).copied();
                        if median.is_some_and(|m| r.loss > cfg.tracking.failure_ratio * m) {
                            tracing::warn!(frame = i, loss = r.loss, "tracking failure: loss far above its running level; keeping the motion-model pose");
                            failures += 1;
                            policy.reset_motion();
                            (init, Vec::new(), [0.0; 2])
                        } else {
                            losses.push(r.loss);
                            (r.camera_from_world, r.visible, r.exposure)
                        }
                    }
                    Err(SlamError::TrackingDiverged(why)) => {
                        tracing::warn!(frame = i, %why, "tracking failure; keeping the motion-model pose");
                        failures += 1;
                        policy.reset_motion();
                        (init, Vec::new(), [0.0; 2])
                    }
                    Err(e) => return Err(e),
                }
            };
            times.tracking += t2.elapsed().as_secs_f64();
            tracked.push(Tracked { frame: i, timestamp: frame.timestamp, camera_from_world: pose });
            let info = KeyframeInfo { frame: i, visible, position: pose.inverse().translation };
            let decision = if info_frames.is_empty() {
                WindowDecision::Add { evict: Vec::new() }
            } else if info.visible.is_empty() || !depth_usable {
                WindowDecision::Skip // a failed frame, or one without depth, is not mapped
            } else {
                policy.window_stage(&info, &window)
            };
            if let WindowDecision::Add { evict } = decision {
                window.retain(|m| !evict.contains(&m.frame));
                window.push(info);
                info_frames.push(i);
                let kf = Keyframe {
                    frame: i,
                    timestamp: frame.timestamp,
                    camera_from_world: pose,
                    rgb: frame.rgb,
                    depth: frame.depth,
                    exposure,
                };
                match (&handle, inline.as_mut()) {
                    (Some(_), _) => {
                        to_tx.send(ToMapper::Keyframe(Box::new(kf), evict)).map_err(|_| SlamError::Mapping("mapping thread stopped".into()))?;
                        if info_frames.len() == 1 {
                            // Nothing to track against before the first map exists.
                            let update = from_rx.recv().map_err(|_| SlamError::Mapping("mapping thread stopped".into()))??;
                            apply(update, &mut tracked, &mut map);
                        }
                    }
                    (None, Some(m)) => {
                        let t = Instant::now();
                        m.add_keyframe(kf, &evict)?;
                        mapping_seconds += t.elapsed().as_secs_f64();
                        let update = FromMapper { cloud: m.cloud.clone(), poses: m.poses() };
                        apply(update, &mut tracked, &mut map);
                    }
                    (None, None) => unreachable!("one of the two mapping modes is set"),
                }
            }
            let last = tracked.last().map(|t| (t.timestamp, t.camera_from_world.inverse()));
            progress(Progress { frame: i + 1, frames: n, tracked: tracked.len(), information: info_frames.len(), tracked_pose: last });
        }
        match handle {
            Some(h) => {
                let _ = to_tx.send(ToMapper::Finish);
                drop(to_tx);
                let joined = h.join().map_err(|_| SlamError::Mapping("mapping thread panicked".into()))??;
                while let Ok(update) = from_rx.try_recv() {
                    apply(update?, &mut tracked, &mut map);
                }
                Ok(joined)
            }
            None => Ok((inline.expect("single-thread mapper"), mapping_seconds)),
        }
    });
    let (mut mapper, mapping_secs) = result?;
    if tracked.is_empty() {
        let first: Vec<String> = issues.iter().take(3).map(|f| format!("frame {}: {}", f.frame, f.problem)).collect();
        return Err(SlamError::Input(format!("no frame could be tracked ({})", first.join("; "))));
    }
    times.mapping = mapping_secs;
    let t3 = Instant::now();
    mapper.final_refine()?;
    times.final_refinement = t3.elapsed().as_secs_f64();
    for (frame, pose) in mapper.poses() {
        if let Some(t) = tracked.iter_mut().find(|t| t.frame == frame) {
            t.camera_from_world = pose;
        }
    }

    // Trajectories (world_from_camera).
    let mut keyframes = Trajectory::default();
    for t in &tracked {
        keyframes.push(t.timestamp, t.camera_from_world.inverse());
    }
    let mut trajectory = Trajectory::default();
    let mut j = 0;
    for &(i, ts) in &stamps {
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

    // Evaluation.
    let t4 = Instant::now();
    let alignment = if cfg.mode == Mode::Rgbd { Alignment::Se3 } else { Alignment::Sim3 };
    let gt = dataset.ground_truth()?;
    let ate = |est: &Trajectory| -> Option<f64> {
        (gt.len() >= 3).then(|| metrics::ate(&gt, est, alignment, metrics::DEFAULT_MAX_TIME_DIFF).ok().map(|r| r.rmse)).flatten()
    };
    let (ate_keyframes_m, ate_all_frames_m) = (ate(&keyframes), ate(&trajectory));
    let tracked_set: std::collections::HashSet<usize> = tracked.iter().map(|t| t.frame).collect();
    // Every 5th loaded frame that was not tracked: `(frame, position in the trajectory)`.
    let eval_ids: Vec<(usize, usize)> =
        stamps.iter().enumerate().filter(|(_, (i, _))| !tracked_set.contains(i)).map(|(pos, &(i, _))| (i, pos)).step_by(5).collect();
    let (mut psnr_sum, mut ssim_sum, mut ne, mut views) = (0.0, 0.0, 0usize, Vec::new());
    let mut out = RenderOutput::default();
    for (e, &(i, pos)) in eval_ids.iter().enumerate() {
        let frame = match dataset.frame(i) {
            Ok(f) => f,
            Err(e) => {
                issues.push(FrameIssue { frame: i, problem: format!("not loaded for evaluation ({e}); left out of PSNR/SSIM") });
                continue;
            }
        };
        // PSNR over valid depth when the frame has depth: a frame without valid depth has no
        // pixel to compare and is left out, not fatal.
        let mask: Option<Vec<bool>> = frame.depth.as_ref().map(|d| d.data().iter().map(|z| motiongs_core::DepthImage::is_valid(*z)).collect());
        if mask.as_ref().is_some_and(|m| !m.iter().any(|v| *v)) {
            issues.push(FrameIssue { frame: i, problem: "no valid depth; left out of PSNR/SSIM".into() });
            continue;
        }
        mapper.render(trajectory.poses[pos].inverse(), &mut out)?;
        let rendered = RgbImage::from_vec(k.width, k.height, out.color.clone())?;
        psnr_sum += metrics::psnr(&rendered, &frame.rgb, mask.as_deref())?;
        ssim_sum += metrics::ssim(&rendered, &frame.rgb)?.mean;
        ne += 1;
        if e % (eval_ids.len() / 3).max(1) == 0 && views.len() < 3 {
            views.push((i, rendered, frame.rgb));
        }
    }
    issues.sort_by_key(|f| f.frame);
    times.evaluation = t4.elapsed().as_secs_f64();
    times.total = start.elapsed().as_secs_f64();
    let metrics = SlamMetrics {
        dataset: dataset.name(),
        mode: cfg.mode,
        policy: policy.name(),
        backend,
        frames: n,
        tracked_frames: tracked.len(),
        information_keyframes: info_frames.len(),
        tracking_failures: failures,
        ate_keyframes_m,
        ate_all_frames_m,
        ate_alignment: alignment,
        psnr_db: (ne > 0).then(|| psnr_sum / ne as f64),
        ssim: (ne > 0).then(|| ssim_sum / ne as f64),
        eval_frames: ne,
        gaussians: mapper.cloud.len(),
        map_bytes: mapper.cloud.storage_bytes(),
        fps: n as f64 / (times.total - times.evaluation).max(1e-9),
        seconds: times,
        mapping: mapper.stats.clone(),
        degraded_frames: issues,
    };
    Ok(SlamOutput { keyframes, trajectory, information_keyframes: info_frames, map: mapper.cloud, metrics, views })
}
