//! The monocular lifecycle of a session: the bootstrap holding the first frames until a
//! two-view pose is found, the initial phase's check of each pose against the image motion, and
//! the re-initialisation of a young map that lost the camera.

use super::{FrameReport, Session};
use crate::mapping::StereoPartner;
use crate::frontend::bootstrap::{self, Bootstrap, TwoViewPose};
use crate::frontend::frame_tracks::FrameTracks;
use crate::policy::MotionVerdict;
use motiongs_core::GrayImage;
use crate::{FrameIssue, FrameProblem, Mode, SlamError};
use motiongs_core::{Frame, Rasterizer, RenderOutput, Se3, View};
use std::time::Instant;

/// Monocular corner tracks read the map's depth where its rendered opacity exceeds this.
const CHECK_MIN_OPACITY: f32 = 0.5;

/// A frame waiting in the session's queue ([`Session::drain`]): the frame pushed, the frames a
/// bootstrap releases, a frame whose young map was lost.
pub(super) struct Pending {
    pub(super) frame: Frame,
    pub(super) verdict: MotionVerdict,
    pub(super) report: FrameReport,
    pub(super) route: Route,
}

/// Where a waiting frame goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Route {
    /// To the monocular bootstrap: a frame before any map, or one whose young map was lost.
    Bootstrap,
    /// To tracking.
    Track,
    /// A frame the bootstrap held and released: tracked, unless an earlier released frame lost
    /// the young map and a new bootstrap holds frames again (then to it).
    Released,
}

/// The monocular front-end's state in a session (idle in RGB-D mode).
pub(super) struct MonoFrontend {
    /// Frames held by the bootstrap until the first keyframe's depth can be found.
    pub(super) held: Option<Held>,
    /// The bootstrap's second view, for the first keyframe.
    pub(super) partner: Option<Box<StereoPartner>>,
    /// Initial poses of the frames the bootstrap held, in place of the motion model.
    pub(super) guesses: Vec<(usize, Se3)>,
    /// Corner tracks from the previous tracked frame (the initial phase's check), and the
    /// render of the map they read depth from.
    pub(super) frame_tracks: FrameTracks,
    anchor_render: RenderOutput,
    /// The map started from a two-view pose (not from the constant-depth fallback).
    pub(super) bootstrapped: bool,
}

impl Default for MonoFrontend {
    fn default() -> Self {
        Self { held: None, partner: None, guesses: Vec::new(), frame_tracks: FrameTracks::new(), anchor_render: RenderOutput::default(), bootstrapped: false }
    }
}

/// The monocular bootstrap's tracks and the frames it holds, with their motion verdicts.
pub(super) struct Held {
    tracks: Bootstrap,
    frames: Vec<(Frame, MotionVerdict)>,
    /// Frames dropped by earlier restarts of this bootstrap (they count towards
    /// `mapping.mono_init_max_frames`).
    dropped: usize,
}

impl Held {
    /// The newest frame held.
    pub(super) fn newest(&self) -> usize {
        self.frames.last().expect("a bootstrap holds at least one frame").0.index
    }
}

impl<R: Rasterizer + Send + 'static> Session<R> {
    /// Monocular, before the map exists: follows the bootstrap's tracks into `frame` and holds
    /// it; once the two-view pose is found (or `mapping.mono_init_max_frames` have passed, or
    /// too few tracks are left), the held frames go back to the queue to be tracked and mapped
    /// in order, the first keyframe matching the newest one for its depth (then `None`: the
    /// frame's report comes when it is tracked). Held frames are reported untracked when they
    /// arrive; they are in the trajectory once the bootstrap ends.
    pub(super) fn bootstrap(&mut self, frame: Frame, verdict: MotionVerdict, report: FrameReport) -> Result<Option<FrameReport>, SlamError> {
        let t = Instant::now();
        let gray = GrayImage::from_rgb(&frame.rgb);
        let m = &self.cfg.mapping;
        let Some(state) = self.mono.held.as_mut() else {
            let tracks = Bootstrap::new(gray, self.intrinsics, self.cfg.seed);
            tracing::info!(frame = frame.index, tracks = tracks.tracks(), "monocular bootstrap: tracking corners for the first keyframe's depth");
            self.mono.held = Some(Held { tracks, frames: vec![(frame, verdict)], dropped: 0 });
            self.times.tracking += t.elapsed().as_secs_f64();
            return Ok(Some(report));
        };
        let found = state.tracks.push(gray, m.mono_init_parallax_deg, m.mono_initial_depth as f64);
        state.frames.push((frame, verdict));
        let tracks_left = state.tracks.tracks();
        let out_of_frames = state.frames.len() + state.dropped > m.mono_init_max_frames;
        if found.is_none() && tracks_left < bootstrap::MIN_INLIERS && !out_of_frames {
            // The tracks are lost (a cut, fast motion): start again at the newest frame.
            let Held { mut frames, dropped, .. } = self.mono.held.take().expect("held frames");
            let (newest, newest_verdict) = frames.pop().expect("just pushed");
            let problem = FrameProblem::BootstrapRestarted { tracks_left, dropped: (frames[0].0.index, frames.last().expect("the first frame stays").0.index) };
            tracing::warn!(frame = newest.index, %problem, "bootstrap restart");
            self.issues.push(FrameIssue { frame: newest.index, problem });
            let tracks = Bootstrap::new(GrayImage::from_rgb(&newest.rgb), self.intrinsics, self.cfg.seed);
            self.mono.held = Some(Held { tracks, frames: vec![(newest, newest_verdict)], dropped: dropped + frames.len() });
            self.times.tracking += t.elapsed().as_secs_f64();
            return Ok(Some(report));
        }
        self.times.tracking += t.elapsed().as_secs_f64();
        if found.is_none() && !out_of_frames {
            return Ok(Some(report));
        }
        // The newest frame's report keeps the motion stage's seconds it was pushed with.
        self.release_held(found, report.seconds.keyframe_policy);
        Ok(None)
    }

    /// Ends the bootstrap: the held frames go to the front of the session's queue, in order, to
    /// be tracked and mapped from the two-view pose `found` or, without one, from the
    /// constant-depth start (reported). The newest one's report starts with `policy_seconds`.
    pub(super) fn release_held(&mut self, found: Option<TwoViewPose>, policy_seconds: f64) {
        let Held { frames, tracks, .. } = self.mono.held.take().expect("held frames");
        let newest = frames.last().expect("at least one frame").0.index;
        self.mono.bootstrapped = found.is_some();
        match found {
            Some(pose) => {
                tracing::info!(frame = newest, parallax_deg = pose.parallax_deg, inliers = pose.inliers, "monocular bootstrap: two-view pose found");
                let rgb = frames.last().expect("non-empty").0.rgb.clone();
                let partner = pose.current_from_reference;
                self.mono.partner = Some(Box::new(StereoPartner { rgb, camera_from_world: partner }));
                // The held frames start tracking from the two-view motion spread over time.
                let (t0, t1) = (frames[0].0.timestamp, frames.last().expect("non-empty").0.timestamp);
                let tau = partner.log();
                self.mono.guesses = frames[1..].iter().map(|(f, _)| (f.index, Se3::exp(tau.map(|v| v * (f.timestamp - t0) / (t1 - t0))))).collect();
            }
            None => {
                let problem = FrameProblem::NoTwoViewPose { by_frame: newest, tracks_left: tracks.tracks(), depth_m: self.cfg.mapping.mono_initial_depth };
                tracing::warn!(frame = newest, %problem, "degraded start");
                self.issues.push(FrameIssue { frame: newest, problem });
            }
        }
        for (frame, verdict) in frames.into_iter().rev() {
            let mut report = FrameReport::untracked(frame.index, frame.timestamp);
            if frame.index == newest {
                report.seconds.keyframe_policy = policy_seconds;
            }
            self.pending.push_front(Pending { frame, verdict, report, route: Route::Released });
        }
    }

    /// Monocular initial phase: whether the young map lost the camera at the frame just solved
    /// (`failed`, or a pose `camera_from_world` the image motion contradicts), and why; it is
    /// then discarded and the bootstrap restarts at the frame. A map started at a constant
    /// depth (no two-view pose) is not checked: its depth is a guess the image motion would
    /// contradict (the caller checks only a bootstrapped map).
    pub(super) fn young_map_lost(&self, camera_from_world: Se3, failed: bool) -> Option<String> {
        if failed {
            return Some("the pose solve failed".to_string());
        }
        let c = self.mono.frame_tracks.check(camera_from_world, &self.intrinsics);
        c.lost().then(|| {
            format!(
                "{} of {} corners followed from the previous tracked frame, {} of {} with map depth where the tracked pose puts them",
                c.followed, c.corners, c.consistent, c.compared
            )
        })
    }

    /// Monocular, while the map holds at most `mapping.mono_init_keyframes` information
    /// keyframes: each tracked pose is checked, and a lost camera restarts the bootstrap.
    pub(super) fn in_initial_phase(&self) -> bool {
        self.cfg.mode == Mode::Mono && self.info_frames.len() <= self.cfg.mapping.mono_init_keyframes
    }

    /// Monocular: makes the frame just tracked (at `camera_from_world`) the one the next
    /// frame's corners are followed from, with the newest map's depth.
    pub(super) fn anchor(&mut self, camera_from_world: Se3) -> Result<(), SlamError> {
        let k = self.intrinsics;
        let view = View { camera_from_world, ..self.base_view };
        self.tracker.forward(&view, self.mapping.map(), &mut self.mono.anchor_render).map_err(SlamError::raster)?;
        let out = &self.mono.anchor_render;
        let w = k.width as usize;
        let depth_at = |u: usize, v: usize| {
            let o = out.opacity[v * w + u];
            (o > CHECK_MIN_OPACITY).then(|| (out.depth[v * w + u] / o) as f64)
        };
        self.mono.frame_tracks.anchor(camera_from_world, &k, depth_at);
        Ok(())
    }

    /// Discards the map and the poses tracked in it (the mapping thread's queue is drained
    /// first), so that the bootstrap can start again at `frame`; the issue says what was lost.
    pub(super) fn reinitialise(&mut self, frame: usize, why: String) -> Result<FrameIssue, SlamError> {
        self.mapping.reset()?;
        let discarded = self.tracked.first().zip(self.tracked.last()).map(|(a, b)| (a.frame, b.frame));
        let problem = FrameProblem::MonocularTrackingLost { why, keyframes: self.info_frames.len(), discarded };
        tracing::warn!(frame, %problem, "re-initialisation");
        self.tracked.clear();
        self.window.clear();
        self.info_frames.clear();
        self.losses.clear();
        self.mono.partner = None;
        self.mono.guesses.clear();
        self.mono.bootstrapped = false;
        self.mono.frame_tracks = FrameTracks::new();
        self.policy.reset_motion();
        let issue = FrameIssue { frame, problem };
        self.issues.push(issue.clone());
        Ok(issue)
    }
}
