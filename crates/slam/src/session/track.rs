//! The tracking step of a session: the motion model's prediction, the pose solve from it and
//! from the still start, relocalisation against window keyframes, and the poses mapping refines.

use super::{FrameReport, Session};
use super::verdict::{Distrust, JumpCheck, improves_on, judge_solve, median, still_start};
use crate::tracking::{Divergence, FramePyramid, PoseTarget, SurfaceTarget, TrackResult, track};
use crate::mapping::KeyframeCorrection;
use crate::{MotionModel, SlamError};
use glam::DVec3;
use motiongs_core::metrics::{self, Alignment, RunningAte};
use motiongs_core::{DepthImage, Frame, Rasterizer, Se3, Trajectory};

pub(super) struct Tracked {
    pub(super) frame: usize,
    pub(super) timestamp: f64,
    pub(super) camera_from_world: Se3,
    /// With [`FramePoses::FollowKeyframe`], the newest information keyframe when this frame was
    /// tracked: mapping's refinements of that keyframe move this frame with it (`None` for an
    /// information keyframe itself, and with [`FramePoses::AsTracked`]).
    pub(super) reference: Option<usize>,
}

pub(super) fn predict(tracked: &[Tracked], frame: usize, model: MotionModel) -> Se3 {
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

/// Sets the keyframes' refined poses; a frame tracked against a keyframe keeps its pose
/// relative to it (`T_cw = T_rel T_cw(keyframe)`, ORB-SLAM's reference keyframes).
/// The tracked frames in order and the running ATE of their poses, owned together: every pose
/// added or moved (mapping's refinements) is added or moved in the ATE, which so costs a
/// constant per pose instead of a pass over the trajectory per frame.
#[derive(Default)]
pub(super) struct TrackedPoses {
    entries: Vec<Tracked>,
    ate: Option<RunningAte>,
}

impl std::ops::Deref for TrackedPoses {
    type Target = [Tracked];
    fn deref(&self) -> &[Tracked] {
        &self.entries
    }
}

/// A tracked frame's camera centre in the world.
fn position(t: &Tracked) -> DVec3 {
    t.camera_from_world.inverse().translation
}

impl TrackedPoses {
    /// Measures the running ATE against `ground_truth` (none: no running ATE) under `alignment`.
    pub(super) fn measure_against(&mut self, ground_truth: Option<Trajectory>, alignment: Alignment) {
        self.ate = ground_truth.map(|gt| {
            let mut ate = RunningAte::new(gt, alignment, metrics::DEFAULT_MAX_TIME_DIFF);
            for t in &self.entries {
                ate.push(t.timestamp, position(t));
            }
            ate
        });
    }

    /// The RMSE of the poses so far against the ground truth, after the alignment.
    pub(super) fn running_ate(&self) -> Option<f64> {
        self.ate.as_ref().and_then(RunningAte::rmse)
    }

    pub(super) fn push(&mut self, t: Tracked) {
        if let Some(ate) = &mut self.ate {
            ate.push(t.timestamp, position(&t));
        }
        self.entries.push(t);
    }

    pub(super) fn clear(&mut self) {
        self.entries.clear();
        if let Some(ate) = &mut self.ate {
            ate.clear();
        }
    }

    /// The newest frame is an information keyframe: it follows no other keyframe.
    pub(super) fn make_newest_a_keyframe(&mut self) {
        self.entries.last_mut().expect("a frame was tracked").reference = None;
    }

    /// Sets the keyframes' refined poses; a frame tracked against a keyframe keeps its pose
    /// relative to it (`T_cw = T_rel T_cw(keyframe)`, ORB-SLAM's reference keyframes).
    pub(super) fn refine(&mut self, poses: &[(usize, Se3)]) {
        for &(frame, pose) in poses {
            let Some(old) = self.entries.iter().find(|t| t.frame == frame).map(|t| t.camera_from_world) else {
                continue;
            };
            if old.translation == pose.translation && old.rotation.quat() == pose.rotation.quat() {
                continue;
            }
            let old_from_new = old.inverse() * pose;
            for k in 0..self.entries.len() {
                let t = &self.entries[k];
                if t.frame == frame {
                    self.set(k, pose);
                } else if t.reference == Some(frame) {
                    self.set(k, t.camera_from_world * old_from_new);
                }
            }
        }
    }

    /// One loop closure's corrections (every keyframe, in order): each frame that is neither a
    /// keyframe (mapping's poses set those, [`TrackedPoses::refine`]) nor follows one moves with
    /// the newest keyframe at or before it, keeping its pose relative to that keyframe.
    pub(super) fn follow_loop(&mut self, closure: &[KeyframeCorrection]) {
        for k in 0..self.entries.len() {
            let t = &self.entries[k];
            let after = closure.partition_point(|c| c.frame <= t.frame);
            if t.reference.is_some() || after == 0 || closure[after - 1].frame == t.frame {
                continue;
            }
            let c = &closure[after - 1];
            self.set(k, t.camera_from_world * c.old.inverse() * c.new);
        }
    }

    /// Moves entry `k` to `camera_from_world`, in the running ATE too.
    fn set(&mut self, k: usize, camera_from_world: Se3) {
        let t = &mut self.entries[k];
        t.camera_from_world = camera_from_world;
        if let Some(ate) = &mut self.ate {
            ate.update(k, position(t));
        }
    }
}

/// How many of the newest window keyframes a failed frame is relocalised from.
const RELOCALISE_KEYFRAMES: usize = 3;

/// A frame whose pose could not be trusted from any start.
pub(super) struct TrackingFailure {
    /// Why the solve from the motion model failed.
    pub(super) why: Distrust,
    /// Renders spent on it and on the relocalisation attempts.
    pub(super) iterations: usize,
}

impl std::fmt::Display for TrackingFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Display::fmt(&self.why, f)
    }
}

/// A frame's solved pose and what the keyframe policy needs of it.
pub(super) struct SolvedPose {
    pub(super) camera_from_world: Se3,
    /// Lineage ids of the Gaussians visible at the pose (empty for a lost frame).
    pub(super) visible: Vec<u32>,
    pub(super) exposure: [f32; 2],
    pub(super) coverage: f32,
    /// The frame's tracking pyramid (the keyframe surface term's source when the frame
    /// becomes an information keyframe).
    pub(super) pyramid: FramePyramid,
}

impl<R: Rasterizer + Send + 'static> Session<R> {
    /// The frame's pose: the identity for the first frame, otherwise solved from the motion
    /// model's prediction (or the bootstrap's guess) by [`Session::track_or_relocalise`]; a
    /// lost frame keeps the prediction, is counted and reported, and resets the motion filter.
    pub(super) fn track_pose(&mut self, frame: &Frame, depth: Option<&DepthImage>, report: &mut FrameReport) -> Result<SolvedPose, SlamError> {
        let (i, k) = (frame.index, self.intrinsics);
        let pyramid = FramePyramid::new(&frame.rgb, depth, k, self.cfg.tracking.levels_for(k.width));
        if self.tracked.is_empty() {
            return Ok(SolvedPose { camera_from_world: Se3::IDENTITY, visible: Vec::new(), exposure: [0.0f32; 2], coverage: 1.0, pyramid });
        }
        let init = match self.mono.guesses.iter().position(|g| g.0 == i) {
            Some(g) => self.mono.guesses.swap_remove(g).1,
            None => predict(&self.tracked, i, self.cfg.tracking.motion_model),
        };
        Ok(match self.track_or_relocalise(i, &pyramid, init)? {
            Ok(r) => {
                report.tracking_iterations = r.iterations;
                self.losses.push(r.loss);
                SolvedPose { camera_from_world: r.camera_from_world, visible: r.visible, exposure: r.exposure, coverage: r.coverage, pyramid }
            }
            Err(failure) => {
                tracing::warn!(frame = i, %failure, "tracking failure; keeping the motion-model pose, not mapped");
                self.counts.failures += 1;
                self.lost.push(i);
                report.tracking_failure = true;
                report.tracking_iterations = failure.iterations;
                self.policy.reset_motion();
                SolvedPose { camera_from_world: init, visible: Vec::new(), exposure: [0.0; 2], coverage: 0.0, pyramid }
            }
        })
    }

    /// Tracks a frame from the motion model's `init` and, where `tracking.still_start` asks,
    /// also from the previous tracked pose ([`still_start`]), keeping the lower-loss solve
    /// that passes the checks of [`Session::judge`] ([`improves_on`]). When neither passes, the
    /// frame is tried again from the poses of the newest window keyframes (relocalisation:
    /// render-align from each, newest first), and the first that passes is kept. `Err` (inside
    /// `Ok`) carries why the solve from `init` failed when none passes.
    pub(super) fn track_or_relocalise(&mut self, i: usize, pyramid: &FramePyramid, init: Se3) -> Result<Result<TrackResult, TrackingFailure>, SlamError> {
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
                    self.counts.still_starts_kept += 1;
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
    pub(super) fn solve(&mut self, pyramid: &FramePyramid, init: Se3, prediction: Option<Se3>) -> Result<Result<TrackResult, Divergence>, SlamError> {
        self.counts.pose_solves += 1;
        let cfg = &self.cfg.tracking;
        // The surface term's keyframe where tracking still holds its pose (a reinitialisation
        // drops the poses).
        let surface = self.surface.as_ref().and_then(|surface| {
            let keyframe = self.tracked.iter().rev().find(|t| t.frame == surface.frame())?;
            Some(SurfaceTarget { surface, keyframe_from_world: keyframe.camera_from_world })
        });
        let target = PoseTarget { cloud: self.mapping.map(), frame: pyramid, cfg, base_view: &self.base_view, surface };
        match track(&mut self.tracker, &target, init, prediction, [0.0f32; 2], &mut self.scratch) {
            Ok(r) => {
                self.counts.tracking_iterations += r.iterations;
                self.counts.alignment_iterations += r.alignment_iterations;
                Ok(Ok(r))
            }
            Err(SlamError::TrackingDiverged(why)) => Ok(Err(why)),
            Err(e) => Err(e),
        }
    }

    /// [`judge_solve`] against this session's running median loss.
    pub(super) fn judge(&self, solve: &Result<TrackResult, Divergence>, jump: JumpCheck) -> Option<Distrust> {
        judge_solve(solve, jump, median(&self.losses), &self.cfg.tracking)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    /// A keyframe's refinement moves the frames tracked against it (their pose relative to it
    /// kept) and nothing else: not a frame without a reference, not one of another keyframe.
    #[test]
    fn frames_follow_their_reference_keyframe() {
        let pose = |x: f64, yaw: f64| Se3::exp([x, 0.1 * x, 0.0, 0.0, yaw, 0.0]);
        let at = |frame, camera_from_world, reference| Tracked { frame, timestamp: frame as f64, camera_from_world, reference };
        let mut tracked = TrackedPoses::default();
        for t in [at(0, pose(0.0, 0.0), None), at(1, pose(0.01, 0.01), Some(0)), at(2, pose(0.02, 0.02), None), at(3, pose(0.03, 0.03), Some(2)), at(4, pose(0.04, 0.04), None)] {
            tracked.push(t);
        }
        let before: Vec<Se3> = tracked.iter().map(|t| t.camera_from_world).collect();
        let refined = pose(0.025, 0.05);
        tracked.refine(&[(2, refined)]);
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
