//! What a run could not do with a frame, as typed outcomes: [`FrameIssue`] (written in
//! `metrics.json`'s `degraded_frames` as `{"frame": N, "problem": "<text>"}`, the text being
//! [`FrameProblem`]'s `Display`).

use serde::{Serialize, Serializer};

/// An RGB-D frame with fewer valid depth pixels than this fraction is treated as having no
/// depth: it is tracked from colour alone (once a map exists) and not mapped.
pub const MIN_VALID_DEPTH_FRACTION: f64 = 0.01;

/// A frame the run could not use fully, and what was done instead.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameIssue {
    /// Index in the (strided) sequence.
    pub frame: usize,
    /// What was wrong and how the frame was degraded.
    pub problem: FrameProblem,
}

/// What was wrong with a frame, and what the run did about it.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameProblem {
    /// The caller could not load the frame ([`crate::Session::skip_frame`]); it has no pose.
    NotLoaded {
        /// The loader's error.
        reason: String,
    },
    /// An RGB-D frame with too little valid depth ([`MIN_VALID_DEPTH_FRACTION`]).
    LittleDepth {
        /// Share of its pixels with valid depth.
        valid_fraction: f64,
        /// What was done with it.
        handling: DepthlessHandling,
    },
    /// The monocular bootstrap lost its corner tracks and restarts at this frame.
    BootstrapRestarted {
        /// Tracks left when it gave up.
        tracks_left: usize,
        /// The held frames dropped, first and last.
        dropped: (usize, usize),
    },
    /// The monocular bootstrap found no two-view pose; the map starts at a constant depth.
    NoTwoViewPose {
        /// The frame where it gave up.
        by_frame: usize,
        /// Tracks left then.
        tracks_left: usize,
        /// The constant depth (m), `mapping.mono_initial_depth`.
        depth_m: f32,
    },
    /// A young monocular map lost the camera: the map and its poses are discarded and the
    /// bootstrap restarts at this frame.
    MonocularTrackingLost {
        /// What showed the loss.
        why: String,
        /// Information keyframes the discarded map had.
        keyframes: usize,
        /// First and last frame of the discarded poses (`None`: none had been tracked).
        discarded: Option<(usize, usize)>,
    },
    /// A frame held out for evaluation could not be loaded; left out of PSNR/SSIM.
    EvaluationNotLoaded {
        /// The loader's error.
        reason: String,
    },
    /// A frame held out for evaluation has no valid depth to mask by; left out of PSNR/SSIM.
    EvaluationWithoutDepth,
}

/// What is done with an RGB-D frame without usable depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthlessHandling {
    /// Before the map exists: skipped (the map starts at the first frame with depth).
    Skipped,
    /// Tracked from colour alone and not mapped.
    ColourOnly,
}

impl std::fmt::Display for FrameProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NotLoaded { reason } => write!(f, "not loaded ({reason}); skipped"),
            Self::LittleDepth { valid_fraction, handling } => {
                write!(f, "{:.2}% valid depth (below {}%); ", 100.0 * valid_fraction, 100.0 * MIN_VALID_DEPTH_FRACTION)?;
                f.write_str(match handling {
                    DepthlessHandling::Skipped => "skipped: the map starts at the first frame with depth",
                    DepthlessHandling::ColourOnly => "tracked from colour only, not mapped",
                })
            }
            Self::BootstrapRestarted { tracks_left, dropped: (first, last) } => {
                write!(f, "monocular bootstrap lost its tracks ({tracks_left} left): frames {first}-{last} are dropped and it restarts here")
            }
            Self::NoTwoViewPose { by_frame, tracks_left, depth_m } => {
                write!(f, "monocular bootstrap found no two-view pose by frame {by_frame} ({tracks_left} tracks left); the map starts at depth {depth_m} m")
            }
            Self::MonocularTrackingLost { why, keyframes, discarded } => {
                let span = discarded.map_or_else(|| "none".to_string(), |(a, b)| format!("{a}-{b}"));
                write!(
                    f,
                    "monocular tracking lost ({why}) with {keyframes} information keyframes mapped: the map and the poses of frames {span} are discarded and the bootstrap restarts here"
                )
            }
            Self::EvaluationNotLoaded { reason } => write!(f, "not loaded for evaluation ({reason}); left out of PSNR/SSIM"),
            Self::EvaluationWithoutDepth => f.write_str("no valid depth; left out of PSNR/SSIM"),
        }
    }
}

/// Written as its text, as `metrics.json` had it before the problem was typed.
impl Serialize for FrameProblem {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each problem's text is the one `metrics.json` and the logs had, and the JSON keeps it
    /// under `problem`.
    #[test]
    fn problems_read_as_before() {
        let cases = [
            (FrameProblem::NotLoaded { reason: "a.png: corrupt".into() }, "not loaded (a.png: corrupt); skipped"),
            (
                FrameProblem::LittleDepth { valid_fraction: 0.001, handling: DepthlessHandling::Skipped },
                "0.10% valid depth (below 1%); skipped: the map starts at the first frame with depth",
            ),
            (FrameProblem::LittleDepth { valid_fraction: 0.0, handling: DepthlessHandling::ColourOnly }, "0.00% valid depth (below 1%); tracked from colour only, not mapped"),
            (FrameProblem::BootstrapRestarted { tracks_left: 7, dropped: (0, 4) }, "monocular bootstrap lost its tracks (7 left): frames 0-4 are dropped and it restarts here"),
            (
                FrameProblem::NoTwoViewPose { by_frame: 8, tracks_left: 30, depth_m: 2.0 },
                "monocular bootstrap found no two-view pose by frame 8 (30 tracks left); the map starts at depth 2 m",
            ),
            (
                FrameProblem::MonocularTrackingLost { why: "the pose solve failed".into(), keyframes: 3, discarded: Some((0, 24)) },
                "monocular tracking lost (the pose solve failed) with 3 information keyframes mapped: the map and the poses of frames 0-24 are discarded and the bootstrap restarts here",
            ),
            (FrameProblem::EvaluationNotLoaded { reason: "gone".into() }, "not loaded for evaluation (gone); left out of PSNR/SSIM"),
            (FrameProblem::EvaluationWithoutDepth, "no valid depth; left out of PSNR/SSIM"),
        ];
        let mut failures = Vec::new();
        for (problem, text) in &cases {
            if problem.to_string() != *text {
                failures.push(format!("{problem:?}: {problem} against {text}"));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
        let json = serde_json::to_string(&FrameIssue { frame: 3, problem: FrameProblem::EvaluationWithoutDepth }).unwrap();
        assert_eq!(json, r#"{"frame":3,"problem":"no valid depth; left out of PSNR/SSIM"}"#);
    }
}
