//! Loop closure's settings: the `[loop]` section ([`crate::loop_closure`] says what each stage
//! does).

use serde::{Deserialize, Serialize};

/// Whether the loop-closure stage runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopStage {
    /// No place recognition, no pose graph (the paper's system).
    #[default]
    Off,
    /// After every information keyframe: place candidates, verification, and on a verified
    /// loop the pose graph and the map's correction. RGB-D only (a monocular loop needs Sim(3)).
    On,
}

/// Place recognition, verification and the pose graph of [`crate::loop_closure`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    /// Whether the stage runs (`enabled = "on"`).
    pub enabled: LoopStage,
    /// Candidates only among keyframes at least this many frames older (neighbours are not
    /// revisits).
    pub min_frame_gap: usize,
    /// Candidates only at this descriptor similarity (cosine) or more.
    pub min_similarity: f32,
    /// At most this many candidates verified per keyframe, the most similar first.
    pub max_candidates: usize,
    /// Levenberg-Marquardt iterations per pyramid level of the verification's alignment.
    pub verify_iterations: usize,
    /// A reference pixel is an inlier where the aligned depths agree within this fraction of
    /// its depth...
    pub inlier_depth_fraction: f32,
    /// ...and the exposure-corrected colours within this (mean over channels, colour in [0, 1]).
    pub inlier_color: f32,
    /// A verified loop: at least this fraction of the candidate's depth pixels lands on the new
    /// keyframe's depth...
    pub min_overlap: f32,
    /// ...and at least this fraction of those are inliers.
    pub min_inlier_fraction: f32,
    /// A verified loop moves the new keyframe by at most this much (m) from its tracked pose.
    pub max_correction_translation: f64,
    /// ...and by at most this rotation (degrees).
    pub max_correction_rotation_deg: f64,
    /// Odometry edges' standard deviations: translation (m) and rotation (rad).
    pub odometry_sigma_translation: f64,
    /// See `odometry_sigma_translation`.
    pub odometry_sigma_rotation: f64,
    /// Loop edges' standard deviations: translation (m) and rotation (rad).
    pub loop_sigma_translation: f64,
    /// See `loop_sigma_translation`.
    pub loop_sigma_rotation: f64,
    /// Joint-optimisation iterations over the window after a correction moved the map.
    pub refine_iterations: usize,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            enabled: LoopStage::Off,
            min_frame_gap: 60,
            min_similarity: 0.7,
            max_candidates: 2,
            verify_iterations: 20,
            inlier_depth_fraction: 0.03,
            inlier_color: 0.08,
            min_overlap: 0.3,
            min_inlier_fraction: 0.6,
            max_correction_translation: 0.3,
            max_correction_rotation_deg: 15.0,
            odometry_sigma_translation: 0.01,
            odometry_sigma_rotation: 0.01,
            loop_sigma_translation: 0.005,
            loop_sigma_rotation: 0.005,
            refine_iterations: 20,
        }
    }
}
