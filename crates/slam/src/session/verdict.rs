//! Whether a pose solve is to be trusted, and which starts a frame's solve is tried from.

use crate::tracking::{Divergence, TrackResult};
use crate::{StillStart, TrackingConfig};
use motiongs_core::Se3;
use motiongs_core::metrics;

/// What a solve's result is compared with for a jump.
#[derive(Debug, Clone, Copy)]
pub(super) enum JumpCheck {
    /// The motion model's prediction for a frame `frames` after the previous tracked one: the
    /// correction may be `tracking.max_correction_*_per_frame` times `frames`.
    Against { prediction: Se3, frames: usize },
    /// A relocalisation from a keyframe's pose, which may lie anywhere in the window: no jump
    /// check (the loss and the coverage still judge it).
    Unchecked,
}

/// Why a pose solve is not to be trusted ([`judge_solve`]).
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Distrust {
    /// The solver diverged (its reason).
    Diverged(Divergence),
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
pub(super) fn judge_solve(solve: &Result<TrackResult, Divergence>, jump: JumpCheck, median_loss: Option<f64>, cfg: &TrackingConfig) -> Option<Distrust> {
    let r = match solve {
        Ok(r) => r,
        Err(why) => return Some(Distrust::Diverged(*why)),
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
pub(super) fn still_start(policy: StillStart, frames: usize, previous: Option<Se3>, init: Se3) -> Option<Se3> {
    let wanted = match policy {
        StillStart::Never => false,
        StillStart::AfterGap => frames > 1,
        StillStart::Always => true,
    };
    previous.filter(|p| wanted && *p != init)
}

/// Whether a solve that passed the checks replaces the `best` so far: it does when that failed
/// them, or when its loss is lower (the same frame and map, so the losses compare).
pub(super) fn improves_on<E>(best: &Result<TrackResult, E>, candidate: &TrackResult) -> bool {
    best.as_ref().map_or(true, |b| candidate.loss < b.loss)
}

/// The median of `values` (the upper one of an even count), by selection; `None` when empty.
pub(super) fn median(values: &[f64]) -> Option<f64> {
    metrics::upper_median(&mut values.to_vec(), f64::total_cmp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use motiongs_core::So3;

    #[test]
    fn a_solve_is_judged_by_its_jump_loss_and_coverage() {
        let cfg = crate::TrackingConfig::default();
        let init = Se3::new(So3::exp(DVec3::new(0.1, 0.0, 0.0)), DVec3::new(0.5, 0.0, 0.0));
        let one = JumpCheck::Against { prediction: init, frames: 1 };
        let result = |turn_deg: f64, shift: f64, loss: f64, coverage: f32| -> Result<TrackResult, Divergence> {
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
        assert_eq!(judge_solve(&Err(Divergence::GaussNewtonStep), one, None, &cfg), Some(Distrust::Diverged(Divergence::GaussNewtonStep)));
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
}
