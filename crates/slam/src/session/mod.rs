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
//! let cfg = cfg.validated()?;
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

mod finish;
mod mapping_handle;
mod monocular;
mod report;
mod track;
mod verdict;

pub use finish::Finished;
pub use report::{Completion, EvalFrame, FrameReport, FrameSeconds, KeyframeDecision, LostSpan, PerFrameFigures, SlamMetrics, SlamOutput, StageTimes};

use crate::mapping::{Keyframe, Mapper};
use crate::policy::{KeyframeInfo, KeyframePolicy, MotionVerdict, WindowDecision};
use motiongs_core::GrayImage;
use crate::tracking::{FramePyramid, KeyframeSurface, TrackScratch};
use crate::{DepthlessHandling, FrameIssue, FrameProblem, FramePoses, LoopStage, MIN_VALID_DEPTH_FRACTION, Mode, SlamError, ValidConfig};
use mapping_handle::MappingHandle;
use monocular::{MonoFrontend, Pending, Route};
use motiongs_core::metrics::Alignment;
use motiongs_core::{DepthImage, Frame, GaussianCloud, Intrinsics, Rasterizer, RenderOptions, RenderOutput, Se3, Trajectory, View};
use motiongs_features::Lpips;
use std::collections::VecDeque;
use std::time::Instant;
use track::{Tracked, TrackedPoses};

fn valid_depth_fraction(depth: &DepthImage) -> f64 {
    let valid = depth.data().iter().filter(|z| DepthImage::is_valid(**z)).count();
    valid as f64 / depth.data().len().max(1) as f64
}

/// A session's counters, for the metrics.
#[derive(Debug, Default)]
struct Counters {
    /// Sum of the keyframes without a published map after each tracked frame, and its maximum.
    queue_sum: usize,
    queue_max: usize,
    /// Tracking iterations and warm-start alignment iterations summed over the pose solves,
    /// and their number.
    tracking_iterations: usize,
    alignment_iterations: usize,
    pose_solves: usize,
    /// Solves kept from the still start (`tracking.still_start`).
    still_starts_kept: usize,
    /// Tracked frames no start gave a pose to trust for.
    failures: usize,
    /// Frames the caller could not load ([`Session::skip_frame`]).
    skipped: usize,
}

/// A running SLAM session over frames pushed one at a time (see the module docs).
pub struct Session<R: Rasterizer + Send + 'static> {
    cfg: ValidConfig,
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
    /// Mapping, and the newest map it published that tracking has taken (what it renders).
    mapping: MappingHandle<R>,
    counts: Counters,
    tracked: TrackedPoses,
    /// The keyframe window: its one owner (mapping is told its members with each keyframe).
    window: Vec<KeyframeInfo>,
    info_frames: Vec<usize>,
    /// Frames tracking lost (no start gave a pose to trust), and frames relocalised.
    lost: Vec<usize>,
    relocalised: Vec<usize>,
    losses: Vec<f64>,
    scratch: TrackScratch,
    /// The newest information keyframe's measured depth, the target of tracking's keyframe
    /// surface term (`tracking.keyframe_depth_weight`; RGB-D only).
    surface: Option<KeyframeSurface>,
    /// `(frame, timestamp)` of every frame pushed, in order.
    stamps: Vec<(usize, f64)>,
    issues: Vec<FrameIssue>,
    times: StageTimes,
    start: Instant,
    dataset_name: String,
    /// The monocular front-end's state (idle in RGB-D mode).
    mono: MonoFrontend,
    /// Frames waiting to be tracked or held ([`Session::drain`]; empty between calls).
    pending: VecDeque<Pending>,
    /// The newest frame when the motion filter let it pass untracked: if the input ends there,
    /// [`Session::end_input`] tracks it, so that the trajectory does not end at the pose of
    /// an older frame (there is no later tracked frame to interpolate towards).
    untracked_newest: Option<Frame>,
}

impl<R: Rasterizer + Send + 'static> Session<R> {
    /// A session for frames of camera `intrinsics`, with rasterizers from `make_raster` (one
    /// for tracking, one for mapping) and the given keyframe policy.
    pub fn new<F, E>(intrinsics: Intrinsics, cfg: ValidConfig, make_raster: F, policy: Box<dyn KeyframePolicy>) -> Result<Self, SlamError>
    where
        F: Fn() -> Result<R, E>,
        E: std::error::Error + Send + Sync + 'static,
    {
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
        let mut mapper = Mapper::new(make()?, cfg.mapping.clone(), cfg.mode, intrinsics, base_view, tracking_lr, cfg.seed);
        if cfg.loop_closure.enabled == LoopStage::On {
            mapper.enable_loop_closure(cfg.loop_closure.clone(), cfg.tracking.clone());
        }
        let mapping = MappingHandle::start(mapper, cfg.threads)?;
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
            counts: Counters::default(),
            tracked: TrackedPoses::default(),
            window: Vec::new(),
            info_frames: Vec::new(),
            lost: Vec::new(),
            relocalised: Vec::new(),
            losses: Vec::new(),
            scratch: TrackScratch::default(),
            surface: None,
            stamps: Vec::new(),
            issues: Vec::new(),
            times: StageTimes::default(),
            start: Instant::now(),
            dataset_name: "session".into(),
            mono: MonoFrontend::default(),
            pending: VecDeque::new(),
            untracked_newest: None,
        })
    }

    /// Names the data in reports (default `session`).
    pub fn set_name(&mut self, name: impl Into<String>) {
        self.dataset_name = name.into();
    }

    /// A ground truth to report a running ATE against in each [`FrameReport`].
    pub fn set_ground_truth(&mut self, ground_truth: Trajectory) {
        let align = if self.cfg.mode == Mode::Rgbd { Alignment::Se3 } else { Alignment::Sim3 };
        self.tracked.measure_against((!ground_truth.is_empty()).then_some(ground_truth), align);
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
        self.counts.skipped += 1;
        self.issues.push(FrameIssue { frame, problem });
    }

    /// The newest map tracking renders against (mapping's latest published state).
    pub fn map(&self) -> &GaussianCloud {
        self.mapping.map()
    }

    /// The tracked poses so far (`world_from_camera`, mapping's refinements applied).
    pub fn trajectory(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for k in self.tracked.iter() {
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
        self.tracker.forward(&view, self.mapping.map(), out).map_err(SlamError::raster)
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
        self.mapping.poll()?;
        let route = if self.cfg.mode == Mode::Mono && self.tracked.is_empty() { Route::Bootstrap } else { Route::Track };
        self.pending.push_back(Pending { frame, verdict, report, route });
        Ok(self.drain(i)?.expect("every frame pushed is reported: held, tracked or skipped"))
    }

    /// Runs the queue of waiting frames to its end, each in order to the bootstrap or to
    /// tracking (either may put frames at the queue's front: a bootstrap its released frames, a
    /// lost young map its frame); the last report of frame `frame`.
    fn drain(&mut self, frame: usize) -> Result<Option<FrameReport>, SlamError> {
        let mut out = None;
        while let Some(Pending { frame: next, verdict, report, route }) = self.pending.pop_front() {
            let to_bootstrap = match route {
                Route::Bootstrap => true,
                Route::Track => false,
                Route::Released => self.tracked.is_empty() && self.mono.held.is_some(),
            };
            let index = next.index;
            let done = if to_bootstrap { self.bootstrap(next, verdict, report)? } else { self.process(next, verdict, report)? };
            if index == frame && done.is_some() {
                out = done;
            }
        }
        Ok(out)
    }

    /// Tracks a frame the motion stage has judged, maps it if it becomes an information
    /// keyframe.
    /// `None` when the frame went back to the queue (a lost young map: to the bootstrap).
    fn process(&mut self, frame: Frame, verdict: MotionVerdict, mut report: FrameReport) -> Result<Option<FrameReport>, SlamError> {
        let i = frame.index;
        if !(verdict.track || self.tracked.is_empty()) {
            self.untracked_newest = Some(frame);
            return Ok(Some(report));
        }
        self.untracked_newest = None;
        let depth_usable = self.check_depth(&frame, &mut report);
        if !depth_usable && self.tracked.is_empty() {
            return Ok(Some(report));
        }
        let t2 = Instant::now();
        // Corner tracks for the initial phase's check.
        let checked = self.mono.bootstrapped && self.in_initial_phase();
        if checked {
            self.mono.frame_tracks.follow(GrayImage::from_rgb(&frame.rgb));
        }
        let depth = if self.cfg.mode == Mode::Rgbd && depth_usable { frame.depth.as_ref() } else { None };
        let solved = self.track_pose(&frame, depth, &mut report)?;
        let lost = if checked && !self.tracked.is_empty() { self.young_map_lost(solved.camera_from_world, report.tracking_failure) } else { None };
        report.seconds.tracking = t2.elapsed().as_secs_f64();
        self.times.tracking += report.seconds.tracking;
        if let Some(why) = lost {
            report.issue = Some(self.reinitialise(i, why)?);
            self.pending.push_front(Pending { frame, verdict, report, route: Route::Bootstrap });
            return Ok(None);
        }
        let pose = solved.camera_from_world;
        let follows = self.cfg.mapping.frame_poses.resolve(self.cfg.mode) == FramePoses::FollowKeyframe;
        let reference = self.info_frames.last().copied().filter(|_| follows);
        self.tracked.push(Tracked { frame: i, timestamp: frame.timestamp, camera_from_world: pose, reference });
        report.tracked = true;
        report.keyframe = KeyframeDecision::Motion;
        let info = KeyframeInfo { frame: i, visible: solved.visible, position: pose.inverse().translation, coverage: solved.coverage };
        let decision = if self.info_frames.is_empty() {
            WindowDecision::Add { evict: Vec::new() }
        } else if info.visible.is_empty() || !depth_usable {
            WindowDecision::Skip // a failed frame, or one without depth, is not mapped
        } else {
            self.policy.window_stage(&info, &self.window)
        };
        if let WindowDecision::Add { evict } = decision {
            let t3 = Instant::now();
            self.add_information_keyframe(frame, info, &evict, solved.exposure, &solved.pyramid)?;
            report.seconds.mapping = t3.elapsed().as_secs_f64();
            report.keyframe = KeyframeDecision::Information { evicted: evict };
        }
        if checked && self.in_initial_phase() {
            // At the pose mapping may just have refined.
            let newest = self.tracked.last().expect("just pushed").camera_from_world;
            self.anchor(newest)?;
        }
        self.close_report(&mut report);
        Ok(Some(report))
    }

    /// Whether an RGB-D frame has usable depth (monocular frames need none). A frame without
    /// it is tracked from colour alone and not mapped; before the map exists it cannot start
    /// one, so it is skipped. Either is recorded as the frame's issue.
    fn check_depth(&mut self, frame: &Frame, report: &mut FrameReport) -> bool {
        let depth_fraction = match (self.cfg.mode, &frame.depth) {
            (Mode::Rgbd, Some(d)) => valid_depth_fraction(d),
            _ => 1.0,
        };
        let depth_usable = depth_fraction >= MIN_VALID_DEPTH_FRACTION;
        if !depth_usable {
            let handling = if self.tracked.is_empty() { DepthlessHandling::Skipped } else { DepthlessHandling::ColourOnly };
            let problem = FrameProblem::LittleDepth { valid_fraction: depth_fraction, handling };
            tracing::warn!(frame = frame.index, %problem, "degraded frame");
            let issue = FrameIssue { frame: frame.index, problem };
            self.issues.push(issue.clone());
            report.issue = Some(issue);
        }
        depth_usable
    }

    /// Makes the tracked frame an information keyframe: the window takes it (and drops
    /// `evict`), mapping gets it, and tracking takes the maps the schedule fixes. `pyramid`:
    /// the frame's tracking pyramid.
    fn add_information_keyframe(&mut self, frame: Frame, info: KeyframeInfo, evict: &[usize], exposure: [f32; 2], pyramid: &FramePyramid) -> Result<(), SlamError> {
        let i = frame.index;
        let pose = self.tracked.last().expect("the keyframe was just tracked").camera_from_world;
        self.window.retain(|m| !evict.contains(&m.frame));
        self.window.push(info);
        self.info_frames.push(i);
        self.tracked.make_newest_a_keyframe();
        let members: Vec<usize> = self.window.iter().map(|m| m.frame).collect();
        let first = self.info_frames.len() == 1;
        let stereo_partner = if first { self.mono.partner.take() } else { None };
        // Monocular mapping never sees a sensor's depth, even where the data has one.
        let depth = if self.cfg.mode == Mode::Rgbd { frame.depth } else { None };
        if self.cfg.tracking.keyframe_depth_weight > 0.0 {
            // The pyramid has depth only where tracking used it (RGB-D, usable depth).
            self.surface = KeyframeSurface::new(i, pyramid);
        }
        let kf = Keyframe { frame: i, timestamp: frame.timestamp, camera_from_world: pose, rgb: frame.rgb, depth, exposure, stereo_partner, estimated_depth: None };
        // Nothing to track against before the first map exists, and a young monocular map
        // (the initial phase) needs each keyframe's geometry before the next frame; later,
        // tracking takes the map of the keyframe `max_keyframes_ahead` before this one
        // (waiting for it), so that the map it tracks against stays fresh and does not
        // depend on timing.
        let limit = if first || self.in_initial_phase() { 0 } else { self.cfg.mapping.max_keyframes_ahead };
        self.mapping.submit(kf, members, limit, &mut self.tracked)
    }

    /// The figures of a tracked frame's report that come after its mapping: the mapping queue,
    /// the pose, the running ATE.
    fn close_report(&mut self, report: &mut FrameReport) {
        let queue = self.mapping.unpublished();
        report.mapping_queue = queue;
        self.counts.queue_sum += queue;
        self.counts.queue_max = self.counts.queue_max.max(queue);
        let newest = self.tracked.last().expect("just pushed");
        report.world_from_camera = Some(newest.camera_from_world.inverse());
        report.running_ate_m = self.tracked.running_ate();
        report.loop_events = self.mapping.take_loop_events();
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
        if let Some(held) = &self.mono.held {
            // The sequence ended inside the bootstrap: its frames start from the constant depth.
            let newest = held.newest();
            self.release_held(None, 0.0);
            report = self.drain(newest)?;
        }
        if let Some(frame) = self.untracked_newest.take() {
            self.mapping.poll()?;
            let (i, untracked) = (frame.index, FrameReport::untracked(frame.index, frame.timestamp));
            self.pending.push_back(Pending { frame, verdict: MotionVerdict { track: true, motion: None }, report: untracked, route: Route::Track });
            report = self.drain(i)?;
        }
        Ok(report)
    }
}
