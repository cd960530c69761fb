//! One-shot runs over a whole dataset: a loop over [`Session::push`], then the final
//! refinement and the evaluation against the dataset's ground truth.

use crate::policy::KeyframePolicy;
use crate::session::{Finished, FrameReport, Session, SlamOutput};
use crate::{SlamError, ValidConfig};
use motiongs_core::{Dataset, DatasetFrames, Frame, FrameSource, Rasterizer, Se3, Trajectory};
use std::time::Instant;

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
    /// Running ATE RMSE (m) of the tracked poses against the dataset's ground truth.
    pub running_ate_m: Option<f64>,
}

/// Watches a run: each frame before it is pushed, each report after, and the progress. Every
/// method has a default that does nothing; any `FnMut(Progress)` closure is an observer that
/// only watches the progress.
pub trait RunObserver<R: Rasterizer + Send + 'static> {
    /// A frame about to be pushed.
    fn frame_in(&mut self, _frame: &Frame) {}
    /// What the session did with it; the session can be asked for its map or a render.
    fn frame_done(&mut self, _report: &FrameReport, _session: &mut Session<R>) {}
    /// Progress after each frame.
    fn progress(&mut self, _progress: Progress) {}
}

impl<R: Rasterizer + Send + 'static, F: FnMut(Progress)> RunObserver<R> for F {
    fn progress(&mut self, progress: Progress) {
        self(progress)
    }
}

/// Runs MotionGS on `dataset` with rasterizers from `make_raster` (one per thread) and the given
/// keyframe policy.
pub fn run<R, F>(
    dataset: &dyn Dataset,
    make_raster: F,
    policy: Box<dyn KeyframePolicy>,
    cfg: &ValidConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<SlamOutput, SlamError>
where
    R: Rasterizer + Send + 'static,
    F: Fn() -> R,
{
    try_run(dataset, || Ok::<_, std::convert::Infallible>(make_raster()), policy, cfg, &mut |p| progress(p), &|| false)
}

/// [`run`] with a fallible rasterizer constructor (a GPU backend that may find no adapter) and
/// a stop request: when `stop()` turns true the run stops taking frames and finishes with the
/// frames processed so far (Ctrl-C in the CLI). Evaluated against the dataset.
pub fn try_run<R, F, E>(
    dataset: &dyn Dataset,
    make_raster: F,
    policy: Box<dyn KeyframePolicy>,
    cfg: &ValidConfig,
    observer: &mut dyn RunObserver<R>,
    stop: &dyn Fn() -> bool,
) -> Result<SlamOutput, SlamError>
where
    R: Rasterizer + Send + 'static,
    F: Fn() -> Result<R, E>,
    E: std::error::Error + Send + Sync + 'static,
{
    if dataset.is_empty() {
        return Err(SlamError::Input("the dataset has no frame".into()));
    }
    let gt = dataset.ground_truth()?;
    let mut finished = run_source(&mut DatasetFrames::new(dataset), Some(gt), make_raster, policy, cfg, observer, stop)?;
    finished.evaluate(dataset)?;
    Ok(finished.into_output())
}

/// Adds a frame's report to the counts of tracked frames and information keyframes, and tells
/// the observer the progress (`done` of `frames` pushed).
fn tally_and_report<R: Rasterizer + Send + 'static>(
    report: &crate::FrameReport,
    done: usize,
    frames: usize,
    tracked: &mut usize,
    information: &mut usize,
    observer: &mut dyn RunObserver<R>,
) {
    *tracked += report.tracked as usize;
    *information += matches!(report.keyframe, crate::KeyframeDecision::Information { .. }) as usize;
    let tracked_pose = report.world_from_camera.map(|p| (report.timestamp, p));
    observer.progress(Progress { frame: done, frames: frames.max(done), tracked: *tracked, information: *information, tracked_pose, running_ate_m: report.running_ate_m });
}

/// The loop every run is: frames from `source` pushed into a [`Session`] until the source ends
/// or `stop()` turns true, then [`Session::finish`]. Frames the source cannot load are
/// reported and skipped. `ground_truth` gives the progress a running ATE.
pub fn run_source<R, F, E>(
    source: &mut dyn FrameSource,
    ground_truth: Option<Trajectory>,
    make_raster: F,
    policy: Box<dyn KeyframePolicy>,
    cfg: &ValidConfig,
    observer: &mut dyn RunObserver<R>,
    stop: &dyn Fn() -> bool,
) -> Result<Finished<R>, SlamError>
where
    R: Rasterizer + Send + 'static,
    F: Fn() -> Result<R, E>,
    E: std::error::Error + Send + Sync + 'static,
{
    if cfg.mode == crate::Mode::Rgbd && !source.has_depth() {
        return Err(SlamError::Input("RGB-D mode needs depth; use mono mode for colour-only data".into()));
    }
    let mut session = Session::new(source.camera(), cfg.clone(), make_raster, policy)?;
    session.set_name(source.name());
    if let Some(gt) = ground_truth {
        session.set_ground_truth(gt);
    }
    let frames = source.len_hint().unwrap_or(0);
    let (mut done, mut tracked, mut information) = (0, 0, 0);
    let mut completion = crate::Completion::Complete;
    loop {
        if stop() {
            tracing::info!(frames = done, "stop requested: finishing with the frames processed so far");
            completion = crate::Completion::Interrupted { frames_processed: done, frames_in_input: source.len_hint() };
            break;
        }
        let t0 = Instant::now();
        let Some(next) = source.next_frame() else {
            // A source that ends because of the stop request (a followed folder) ended early.
            if stop() {
                completion = crate::Completion::Interrupted { frames_processed: done, frames_in_input: source.len_hint() };
            }
            break;
        };
        session.add_loading_time(t0.elapsed().as_secs_f64());
        done += 1;
        let report = match next {
            Ok(frame) => {
                observer.frame_in(&frame);
                let report = session.push(frame)?;
                observer.frame_done(&report, &mut session);
                report
            }
            Err((i, e)) => {
                session.skip_frame(i, e.to_string());
                observer.progress(Progress { frame: done, frames: frames.max(done), tracked, information, tracked_pose: None, running_ate_m: None });
                continue;
            }
        };
        tally_and_report(&report, done, frames, &mut tracked, &mut information, observer);
    }
    // Frames still held by the monocular bootstrap, and the newest frame when the motion filter
    // let it pass: tracked now that nothing follows them.
    if let Some(report) = session.end_input()? {
        observer.frame_done(&report, &mut session);
        tally_and_report(&report, done, frames, &mut tracked, &mut information, observer);
    }
    let mut finished = session.finish()?;
    finished.output.metrics.skipped_inputs = source.skipped_inputs();
    finished.output.metrics.completion = completion;
    Ok(finished)
}
