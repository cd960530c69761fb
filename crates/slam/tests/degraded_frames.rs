//! Per-frame problems during a run degrade that frame and are reported with its index; they
//! do not end the run (issue: late failures that throw away the run).

use motiongs_core::{CoreError, Dataset, Frame, InMemoryDataset, Intrinsics, SyntheticConfig, Trajectory};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{DepthlessHandling, FrameProblem, PolicyRegistry, Session, SlamConfig, SlamError, SlamOutput, Threads, run};

fn config() -> SlamConfig {
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    cfg.tracking.iterations = 10;
    cfg.mapping.iterations = 5;
    cfg.mapping.final_iterations = 5;
    cfg
}

fn sequence(frames: usize) -> InMemoryDataset {
    SyntheticConfig { width: 64, height: 48, frames, ..Default::default() }.generate().unwrap()
}

fn slam(ds: &dyn Dataset) -> Result<SlamOutput, SlamError> {
    let cfg = config();
    run(ds, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {})
}

/// A dataset whose listed frames fail to load (as a corrupt file on disk would).
struct Unreadable {
    inner: InMemoryDataset,
    broken: Vec<usize>,
}

impl Dataset for Unreadable {
    fn name(&self) -> String {
        "unreadable".into()
    }
    fn camera(&self) -> Intrinsics {
        self.inner.camera()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn has_depth(&self) -> bool {
        true
    }
    fn frame(&self, index: usize) -> Result<Frame, CoreError> {
        if self.broken.contains(&index) {
            return Err(CoreError::InvalidInput(format!("frame{index:04}.png: corrupt")));
        }
        self.inner.frame(index)
    }
    fn ground_truth(&self) -> Result<Trajectory, CoreError> {
        self.inner.ground_truth()
    }
}

#[test]
fn frames_without_valid_depth_are_degraded_and_reported() {
    let mut seq = sequence(24);
    // The first frame (which would start the map) and frames 4-9 (at least one of which are tracked
    // whatever the policy picks) lose all depth.
    let zeroed: Vec<usize> = [0].into_iter().chain(4..=9).collect();
    for &i in &zeroed {
        seq.frames[i].depth.as_mut().unwrap().data_mut().fill(0.0);
    }
    let out = slam(&seq).expect("the run survives frames without depth");
    let m = &out.metrics;
    assert!(m.degraded_frames.iter().all(|f| zeroed.contains(&f.frame)), "{:?}", m.degraded_frames);
    let has = |frame: Option<usize>, wanted: &dyn Fn(&FrameProblem) -> bool| m.degraded_frames.iter().any(|f| frame.is_none_or(|i| f.frame == i) && wanted(&f.problem));
    let depthless = |handling| move |p: &FrameProblem| matches!(p, FrameProblem::LittleDepth { valid_fraction: 0.0, handling: h } if *h == handling);
    assert!(has(Some(0), &depthless(DepthlessHandling::Skipped)), "{:?}", m.degraded_frames);
    assert!(has(None, &depthless(DepthlessHandling::ColourOnly)), "{:?}", m.degraded_frames);
    // Frame 0 was not tracked, so it is held out for evaluation, where it has no pixel to compare.
    assert!(has(Some(0), &|p| *p == FrameProblem::EvaluationWithoutDepth), "{:?}", m.degraded_frames);
    // No frame without depth is mapped, and the trajectory still covers every frame.
    assert!(!out.information_keyframes.iter().any(|i| zeroed.contains(i)), "{:?}", out.information_keyframes);
    assert_eq!(out.trajectory.len(), 24);
    assert!(m.psnr_db.is_some_and(f64::is_finite) && m.ate_keyframes_m.is_some_and(f64::is_finite), "{m:?}");
}

#[test]
fn frames_that_fail_to_load_are_skipped_and_reported() {
    let ds = Unreadable { inner: sequence(10), broken: vec![3, 7] };
    let out = slam(&ds).expect("the run survives unreadable frames");
    let issues = &out.metrics.degraded_frames;
    assert!(issues.iter().any(|f| f.frame == 3 && matches!(&f.problem, FrameProblem::NotLoaded { reason } if reason.contains("frame0003.png: corrupt"))), "{issues:?}");
    assert!(issues.iter().any(|f| f.frame == 7), "{issues:?}");
    assert_eq!(out.trajectory.len(), 8, "the two unreadable frames have no pose");
    // Nothing readable at all is an error that names the first problems.
    let none = Unreadable { inner: sequence(4), broken: (0..4).collect() };
    let e = slam(&none).err().expect("no frame can be tracked").to_string();
    assert!(e.contains("no frame could be tracked") && e.contains("frame 0"), "{e}");
}

/// A run takes only a [`motiongs_slam::ValidConfig`]: a bad value is refused when the
/// configuration is validated, naming the field, before any run can start.
#[test]
fn an_invalid_configuration_is_refused_before_the_run() {
    let mut cfg = config();
    cfg.mapping.lr_color = f32::NAN;
    let e = cfg.validated().expect_err("NaN learning rate refused").to_string();
    assert!(e.contains("mapping.lr_color = NaN"), "{e}");
}

/// A monocular start whose bootstrap cannot succeed (the parallax it asks for is never
/// reached) holds its frames for `mono_init_max_frames`, then starts the map at a constant
/// depth: the run goes on, every frame is in the trajectory, and the frame where it gave up
/// is reported. Without held frames given back, the trajectory would miss them.
#[test]
fn a_monocular_bootstrap_that_finds_no_pose_falls_back_and_says_so() {
    let seq = SyntheticConfig { width: 160, height: 120, frames: 14, ..Default::default() }.generate().unwrap();
    let mut cfg = config();
    cfg.mode = motiongs_slam::Mode::Mono;
    cfg.mapping.mono_init_parallax_deg = 89.0;
    cfg.mapping.mono_init_max_frames = 8;
    let out = run(&seq, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap();
    assert_eq!(out.trajectory.len(), 14);
    let issues = &out.metrics.degraded_frames;
    assert!(issues.len() == 1 && issues[0].frame == 8 && matches!(issues[0].problem, FrameProblem::NoTwoViewPose { by_frame: 8, .. }), "{issues:?}");
    assert!(out.metrics.gaussians > 0);
}

/// The room at 160x120 with a cut: frames 0..before of its trajectory, then frames 150-209 (a
/// view the first frames never mapped), renumbered at 30 Hz.
fn cut_sequence(before: usize) -> InMemoryDataset {
    let full = SyntheticConfig { width: 160, height: 120, frames: 210, speed: 1.0, ..Default::default() }.generate().unwrap();
    let frames = full.frames[..before].iter().chain(&full.frames[150..]).cloned().enumerate().map(|(k, f)| Frame { index: k, timestamp: 1.0 + k as f64 / 30.0, ..f }).collect();
    InMemoryDataset { name: "cut".into(), intrinsics: full.intrinsics, frames }
}

fn mono_config() -> SlamConfig {
    let mut cfg = SlamConfig::synthetic();
    cfg.mode = motiongs_slam::Mode::Mono;
    cfg.threads = Threads::Single;
    cfg.mapping.iterations = 30;
    cfg.mapping.final_iterations = 60;
    cfg
}

/// A young monocular map that loses the camera (here at a cut) is discarded and the bootstrap
/// starts again at the lost frame, which is reported; the new map tracks the rest. Without the
/// initial phase's check the run goes on against the old map and its keyframes drift.
#[test]
fn a_monocular_map_that_loses_the_camera_early_starts_again_and_says_so() {
    let seq = cut_sequence(25);
    let slam = |cfg: &SlamConfig| run(&seq, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap();
    let restarted = |out: &SlamOutput| {
        let m = &out.metrics;
        let restarts: Vec<_> = m.degraded_frames.iter().filter(|f| matches!(f.problem, FrameProblem::MonocularTrackingLost { .. })).collect();
        assert!(restarts.len() == 1 && restarts[0].frame == 25, "{:?}", m.degraded_frames);
        // The map is the new one: every information keyframe comes after the cut.
        assert!(!out.information_keyframes.is_empty() && out.information_keyframes.iter().all(|&i| i >= 25), "{:?}", out.information_keyframes);
        m.ate_keyframes_m.unwrap()
    };
    let ate = restarted(&slam(&mono_config()));
    // With its own mapping thread the session drains the thread's queue before the reset.
    let dual_ate = restarted(&slam(&SlamConfig { threads: Threads::Dual, ..mono_config() }));
    assert!(dual_ate < 0.02, "two threads: keyframe ATE with the restart {dual_ate} m");

    let mut blind = mono_config();
    blind.mapping.mono_init_keyframes = 0; // no initial phase: nothing checks the poses
    let without = slam(&blind);
    assert!(
        without.metrics.degraded_frames.iter().all(|f| !matches!(f.problem, FrameProblem::MonocularTrackingLost { .. } | FrameProblem::BootstrapRestarted { .. })),
        "{:?}",
        without.metrics.degraded_frames
    );
    let drifted = without.metrics.ate_keyframes_m.unwrap();
    println!("keyframe ATE with the restart {ate} m, without {drifted} m");
    assert!(ate < 0.02 && drifted > 0.05, "keyframe ATE with the restart {ate} m, without {drifted} m");
}

/// Frame by frame through a [`Session`], the same cut: `push` reports the frame it was given,
/// with its motion stage's seconds (also the frame that ends a bootstrap, whose report comes
/// from the queue of released frames) and a pose exactly when tracked; held frames are
/// untracked, the first bootstrap ends before the cut, the cut is reported as the young map's
/// loss and held by the new bootstrap, and frames after it are tracked again. A session that
/// returned another frame's report (the first released frame's: checked) or dropped the seconds
/// (checked) fails it.
#[test]
fn a_monocular_session_reports_each_pushed_frame_through_bootstrap_and_loss() {
    let seq = cut_sequence(25);
    let cfg = mono_config();
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let mut session = Session::new(seq.camera(), cfg.validated().unwrap(), || Ok::<_, std::convert::Infallible>(CpuRasterizer::new()), policy).unwrap();
    let reports: Vec<_> = (0..seq.len()).map(|i| session.push(seq.frame(i).unwrap()).unwrap()).collect();
    let mut failures = Vec::new();
    for (i, r) in reports.iter().enumerate() {
        if r.frame != i || !(r.seconds.keyframe_policy > 0.0) || r.tracked != r.world_from_camera.is_some() {
            failures.push(format!("push({i}) reported frame {}, policy {} s, tracked {} with pose {:?}", r.frame, r.seconds.keyframe_policy, r.tracked, r.world_from_camera.is_some()));
        }
    }
    let first = reports.iter().position(|r| r.tracked).expect("the bootstrap ends");
    if !(first > 0 && first < 25) {
        failures.push(format!("the first bootstrap ended at frame {first}"));
    }
    let cut = &reports[25];
    if cut.tracked || !cut.issue.as_ref().is_some_and(|f| matches!(f.problem, FrameProblem::MonocularTrackingLost { .. })) {
        failures.push(format!("the cut: tracked {}, issue {:?}", cut.tracked, cut.issue));
    }
    if !reports[26..].iter().any(|r| r.tracked) {
        failures.push("no frame after the cut is tracked".into());
    }
    assert!(failures.is_empty(), "{failures:#?}");
    let out = session.finish().unwrap().into_output();
    assert_eq!(out.trajectory.len(), seq.len());
}

/// A cut inside the bootstrap (before its two-view pose) loses the corner tracks: the bootstrap
/// starts again at the frame after the cut, drops the frames before it (reported) and the run
/// initialises from the new view.
#[test]
fn a_monocular_bootstrap_that_loses_its_tracks_starts_again() {
    let seq = cut_sequence(5);
    let cfg = mono_config();
    let out = run(&seq, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap();
    let m = &out.metrics;
    assert!(
        m.degraded_frames.len() == 1 && m.degraded_frames[0].frame == 5 && matches!(m.degraded_frames[0].problem, FrameProblem::BootstrapRestarted { dropped: (0, 4), .. }),
        "{:?}",
        m.degraded_frames
    );
    assert!(out.information_keyframes.first() == Some(&5), "{:?}", out.information_keyframes);
    let ate = m.ate_keyframes_m.unwrap();
    assert!(ate < 0.02, "keyframe ATE {ate} m");
}

/// A monocular sequence that ends before the bootstrap finds its two-view pose is not lost:
/// its frames start from the constant depth, as after `mono_init_max_frames`.
#[test]
fn a_monocular_sequence_shorter_than_the_bootstrap_still_gives_a_trajectory() {
    let seq = SyntheticConfig { width: 64, height: 48, frames: 4, ..Default::default() }.generate().unwrap();
    let mut cfg = config();
    cfg.mode = motiongs_slam::Mode::Mono;
    let out = run(&seq, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap();
    assert_eq!(out.trajectory.len(), 4);
    assert!(out.metrics.degraded_frames.iter().any(|f| f.frame == 3 && matches!(f.problem, FrameProblem::NoTwoViewPose { .. })), "{:?}", out.metrics.degraded_frames);
}

/// Tracks the first frame only, and keeps every information keyframe.
struct FirstOnly;

impl motiongs_slam::KeyframePolicy for FirstOnly {
    fn name(&self) -> String {
        "first-only".into()
    }
    fn motion_stage(&mut self, frame: usize, _rgb: &motiongs_core::RgbImage) -> Result<motiongs_slam::MotionVerdict, SlamError> {
        Ok(motiongs_slam::MotionVerdict { track: frame == 0, motion: None })
    }
    fn window_stage(&mut self, _candidate: &motiongs_slam::KeyframeInfo, _window: &[motiongs_slam::KeyframeInfo]) -> motiongs_slam::WindowDecision {
        motiongs_slam::WindowDecision::Add { evict: Vec::new() }
    }
}

/// The input ends on frames the motion filter let pass, with depth and monocular (inside the
/// bootstrap, whose held frames are released at the end): the newest is tracked, so the
/// trajectory does not end at an older frame's pose.
#[test]
fn the_last_frame_is_tracked_where_the_motion_filter_let_it_pass() {
    let seq = SyntheticConfig { width: 64, height: 48, frames: 4, ..Default::default() }.generate().unwrap();
    for mode in [motiongs_slam::Mode::Rgbd, motiongs_slam::Mode::Mono] {
        let mut cfg = config();
        cfg.mode = mode;
        let out = run(&seq, CpuRasterizer::new, Box::new(FirstOnly), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap();
        let tracked: Vec<String> = out.keyframes.stamps.iter().map(|t| format!("{t:.3}")).collect();
        assert_eq!(out.keyframes.stamps.last(), out.trajectory.stamps.last(), "{mode:?}: {tracked:?}");
        if mode == motiongs_slam::Mode::Rgbd {
            assert_eq!(out.keyframes.stamps.len(), 2, "the first and the last frame: {tracked:?}");
            let (end, start) = (out.trajectory.poses[3].translation, out.trajectory.poses[0].translation);
            assert!((end - start).length() > 1e-3, "the last pose moved from the first: {end:?}");
        }
    }
}
