//! The end of a session: the final refinement, the trajectories and the metrics
//! ([`Session::finish`]), and their evaluation against a dataset ([`Finished`]).

use super::report::{Completion, EvalFrame, LostSpan, PerFrameFigures, SlamMetrics, SlamOutput};
use super::track::Tracked;
use super::Session;
use crate::eval::PsnrPixels;
use crate::mapping::Mapper;
use crate::{EVAL_INTERVAL, EvalProtocol, FrameIssue, FrameProblem, Mode, SlamError};
use motiongs_core::metrics::{self, Alignment};
use motiongs_core::{Dataset, DepthImage, Downscaled, Rasterizer, RenderOutput, RgbImage, Trajectory, interpolate_pose};
use motiongs_features::Lpips;
use std::time::Instant;

impl<R: Rasterizer + Send + 'static> Session<R> {
    /// Stops mapping (waiting for the keyframes it holds), runs the final refinement, and
    /// builds the trajectories and the map. Evaluation against a dataset is
    /// [`Finished::evaluate`].
    pub fn finish(mut self) -> Result<Finished<R>, SlamError> {
        // The newest frame's report is the caller's to see before (`end_input` is idempotent).
        self.end_input()?;
        let (mut mapper, mapping_secs) = self.mapping.finish(&mut self.tracked)?;
        if self.tracked.is_empty() {
            let first: Vec<String> = self.issues.iter().take(3).map(|f| format!("frame {}: {}", f.frame, f.problem)).collect();
            return Err(SlamError::Input(format!("no frame could be tracked ({})", first.join("; "))));
        }
        self.times.mapping = mapping_secs;
        let t3 = Instant::now();
        mapper.final_refine()?;
        self.times.final_refinement = t3.elapsed().as_secs_f64();
        self.tracked.refine(&mapper.poses());
        let keyframes = keyframe_trajectory(&self.tracked);
        let trajectory = all_frames_trajectory(&self.tracked, &self.stamps);
        self.issues.sort_by_key(|f| f.frame);
        self.times.total = self.start.elapsed().as_secs_f64();
        let tracked = &self.tracked;
        let n = self.stamps.len() + self.counts.skipped;
        let c = &self.counts;
        let solves = c.pose_solves.max(1) as f64;
        let metrics = SlamMetrics {
            dataset: self.dataset_name,
            mode: self.cfg.mode,
            policy: self.policy.name(),
            backend: self.backend,
            frames: n,
            tracked_frames: tracked.len(),
            information_keyframes: self.info_frames.len(),
            tracking_failures: c.failures,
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
            eval_per_frame: Vec::new(),
            evaluation: EvalProtocol::default().describe(),
            gaussians: mapper.cloud.len(),
            map_bytes: mapper.cloud.storage_bytes(),
            fps: n as f64 / self.times.total.max(1e-9),
            per_frame: PerFrameFigures {
                pose_solves: c.pose_solves,
                still_starts_kept: c.still_starts_kept,
                tracking_ms_per_tracked_frame: 1e3 * self.times.tracking / solves,
                tracking_iterations_per_tracked_frame: c.tracking_iterations as f64 / solves,
                alignment_iterations_per_tracked_frame: c.alignment_iterations as f64 / solves,
                mapping_ms_per_keyframe: 1e3 * self.times.mapping / self.info_frames.len().max(1) as f64,
                mapping_queue_mean: c.queue_sum as f64 / tracked.len().max(1) as f64,
                mapping_queue_max: c.queue_max,
            },
            seconds: self.times,
            mapping: mapper.stats.clone(),
            loop_closure: mapper.loop_stats(),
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

/// The tracked frames' poses (`world_from_camera`).
fn keyframe_trajectory(tracked: &[Tracked]) -> Trajectory {
    let mut keyframes = Trajectory::default();
    for k in tracked {
        keyframes.push(k.timestamp, k.camera_from_world.inverse());
    }
    keyframes
}

/// Every frame's pose: a tracked frame's own, an untracked one's interpolated between the
/// tracked frames on either side (the newest tracked pose after the last; `tracked` non-empty).
fn all_frames_trajectory(tracked: &[Tracked], stamps: &[(usize, f64)]) -> Trajectory {
    let mut trajectory = Trajectory::default();
    let mut j = 0;
    for &(i, ts) in stamps {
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
    trajectory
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
    pub fn evaluate_with(&mut self, dataset: &dyn Dataset, protocol: EvalProtocol, lpips: Option<&mut Lpips>) -> Result<(), SlamError> {
        let t4 = Instant::now();
        // The frames as the session used them: at the working resolution.
        let dataset = &Downscaled::new(dataset, self.downscale)?;
        let gt = dataset.ground_truth()?;
        self.trajectory_figures(&gt);
        let m = &mut self.output.metrics;
        m.has_ground_truth = !gt.is_empty();
        m.evaluation = protocol.describe();
        // The protocol's frames: `(frame, position in the trajectory)`.
        let mapped: std::collections::HashSet<usize> = self.output.information_keyframes.iter().copied().collect();
        let end = self.stamps.last().map_or(0, |s| s.0 + 1);
        let accepted = self
            .stamps
            .iter()
            .enumerate()
            .filter(|(_, (i, _))| protocol.considers(*i, end, self.tracked_frames.contains(i), mapped.contains(i)))
            .map(|(pos, &(i, _))| (i, pos));
        let eval_ids: Vec<(usize, usize)> = if protocol.thins() { accepted.step_by(EVAL_INTERVAL).collect() } else { accepted.collect() };
        self.render_figures(dataset, protocol, &eval_ids, lpips)?;
        let m = &mut self.output.metrics;
        m.dataset = dataset.name();
        m.seconds.evaluation = t4.elapsed().as_secs_f64();
        m.seconds.total = self.start.elapsed().as_secs_f64();
        m.fps = m.frames as f64 / (m.seconds.total - m.seconds.evaluation).max(1e-9);
        Ok(())
    }

    /// ATE of the keyframes, of the information keyframes and of all frames, and RPE of the
    /// keyframes, against `gt` (at least 3 poses; the all-frame alignment is kept in
    /// [`SlamOutput::alignment`]).
    fn trajectory_figures(&mut self, gt: &Trajectory) {
        let out = &mut self.output;
        let m = &mut out.metrics;
        let ate = |est: &Trajectory| (gt.len() >= 3).then(|| metrics::ate(gt, est, m.ate_alignment, metrics::DEFAULT_MAX_TIME_DIFF).ok()).flatten();
        m.ate_keyframes_m = ate(&out.keyframes).map(|r| r.rmse);
        let rpe = (gt.len() >= 3).then(|| metrics::rpe(gt, &out.keyframes, m.ate_alignment, 1, metrics::DEFAULT_MAX_TIME_DIFF).ok()).flatten();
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
    }

    /// PSNR, SSIM and (with `lpips`) LPIPS over `eval_ids` (`(frame, position in the
    /// trajectory)`) under `protocol`'s pixels, and a few views; a frame that cannot be loaded,
    /// or that has no valid depth where the protocol masks by depth, is left out and reported.
    fn render_figures(&mut self, dataset: &dyn Dataset, protocol: EvalProtocol, eval_ids: &[(usize, usize)], mut lpips: Option<&mut Lpips>) -> Result<(), SlamError> {
        let out = &mut self.output;
        let m = &mut out.metrics;
        let k = dataset.camera();
        m.eval_per_frame.clear();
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
            let ssim = metrics::ssim(&rendered, &reference)?.mean;
            let distance = match lpips.as_deref_mut() {
                // LPIPS sees the render clamped to [0, 1], whatever PSNR and SSIM saw.
                Some(net) if protocol.clamps() => Some(net.distance(&rendered, &reference)?),
                Some(net) => {
                    let mut clamped = rendered.clone();
                    clamp_unit(&mut clamped);
                    Some(net.distance(&clamped, &reference)?)
                }
                None => None,
            };
            m.eval_per_frame.push(EvalFrame { frame: i, timestamp: frame.timestamp, psnr_db: psnr, ssim, lpips: distance });
            if e % (eval_ids.len() / 3).max(1) == 0 && out.views.len() < 3 {
                out.views.push((i, rendered, reference));
            }
        }
        m.degraded_frames.sort_by_key(|f| f.frame);
        let per = &m.eval_per_frame;
        let ne = per.len();
        let mean = |x: f64| (ne > 0).then(|| x / ne as f64);
        m.psnr_db = mean(per.iter().map(|f| f.psnr_db).sum());
        m.ssim = mean(per.iter().map(|f| f.ssim).sum());
        (m.lpips, m.lpips_source) = match &lpips {
            Some(l) => (mean(per.iter().filter_map(|f| f.lpips).sum()), l.source().to_string()),
            None => (None, NO_LPIPS_WEIGHTS.into()),
        };
        m.eval_frames = ne;
        Ok(())
    }

    /// The output.
    pub fn into_output(self) -> SlamOutput {
        self.output
    }
}
