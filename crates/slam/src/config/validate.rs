//! Range checks of every numeric field: a configuration's errors name each bad field with its
//! value and range.

use super::{DUAL_POLICY, EVERY_K_POLICY, KeyframeConfig, KeyframePolicyConfig, LoopConfig, LoopStage, MappingConfig, SlamConfig, TrackingConfig};
use crate::Mode;

/// The range a numeric field must lie in (NaN is outside every range).
#[derive(Clone, Copy)]
enum Range {
    /// Finite and `> 0`.
    Positive,
    /// Finite and `>= 0`.
    NonNegative,
    /// Within `[0, 1]`.
    Unit,
    /// Finite and `>= lo`.
    AtLeast(f64),
    /// Within `[lo, hi]`.
    Within(f64, f64),
}

impl Range {
    fn holds(self, v: f64) -> bool {
        // Phrased so that NaN fails every arm.
        match self {
            Range::Positive => v > 0.0 && v.is_finite(),
            Range::NonNegative => v >= 0.0 && v.is_finite(),
            Range::Unit => (0.0..=1.0).contains(&v),
            Range::AtLeast(lo) => v >= lo && v.is_finite(),
            Range::Within(lo, hi) => v >= lo && v <= hi,
        }
    }
    fn describe(self) -> String {
        match self {
            Range::Positive => "must be a finite positive number".into(),
            Range::NonNegative => "must be a finite number >= 0".into(),
            Range::Unit => "must be within [0, 1]".into(),
            Range::AtLeast(lo) => format!("must be a finite number >= {lo}"),
            Range::Within(lo, hi) => format!("must be within [{lo}, {hi}]"),
        }
    }
}

/// Collects every out-of-range field of a configuration.
#[derive(Default)]
struct Checker(Vec<String>);

impl Checker {
    fn check(&mut self, field: &str, value: impl Into<f64> + std::fmt::Debug + Copy, range: Range) {
        if !range.holds(value.into()) {
            // Debug: `1e30` rather than thirty zeros, `NaN` and `inf` as TOML spells them.
            self.0.push(format!("{field} = {value:?}: {}", range.describe()));
        }
    }
    fn count(&mut self, field: &str, value: usize, lo: usize, hi: usize) {
        if !(lo..=hi).contains(&value) {
            self.0.push(format!("{field} = {value}: must be within [{lo}, {hi}]"));
        }
    }
}

/// Upper bound of iteration counts, window sizes and intervals: far beyond any useful value,
/// low enough that a typo cannot make a run last forever or allocate without bound.
const MAX_COUNT: usize = 1_000_000;

/// A configuration whose every field was checked once ([`SlamConfig::validated`], or the TOML
/// parsers): what a [`crate::Session`] and [`crate::run`] take, so that nothing downstream
/// checks it again. Read it through `Deref`; to change a field, take the [`SlamConfig`] out
/// ([`ValidConfig::into_inner`]) and validate it again.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(transparent)]
pub struct ValidConfig(SlamConfig);

impl ValidConfig {
    /// The configuration, to change and validate again.
    pub fn into_inner(self) -> SlamConfig {
        self.0
    }
}

impl std::ops::Deref for ValidConfig {
    type Target = SlamConfig;
    fn deref(&self) -> &SlamConfig {
        &self.0
    }
}

impl TryFrom<SlamConfig> for ValidConfig {
    type Error = crate::SlamError;
    fn try_from(cfg: SlamConfig) -> Result<Self, Self::Error> {
        cfg.validated()
    }
}

impl SlamConfig {
    /// Checks every numeric field for finiteness and its range, and the keyframe policy's
    /// name; the error lists each bad field (`mapping.lr_color = NaN: must be a finite number
    /// >= 0`).
    pub fn validated(self) -> Result<ValidConfig, crate::SlamError> {
        let mut c = Checker::default();
        c.count("input.downscale", self.input.downscale as usize, 1, 16);
        check_tracking(&mut c, &self.tracking);
        check_keyframes(&mut c, &self.keyframes);
        check_mapping(&mut c, &self.mapping);
        check_loop(&mut c, &self.loop_closure);
        if self.loop_closure.enabled == LoopStage::On && self.mode == Mode::Mono {
            c.0.push("loop.enabled = \"on\" needs mode = \"rgbd\": a monocular loop needs a Sim(3) graph, which is not built yet".into());
        }
        if c.0.is_empty() { Ok(ValidConfig(self)) } else { Err(crate::SlamError::Config(c.0.join("; "))) }
    }
}

/// The `tracking` fields' ranges.
fn check_tracking(c: &mut Checker, t: &TrackingConfig) {
    c.check("tracking.lr_rotation", t.lr_rotation, Range::NonNegative);
    c.check("tracking.lr_translation", t.lr_translation, Range::NonNegative);
    c.count("tracking.iterations", t.iterations, 0, MAX_COUNT);
    c.count("tracking.gauss_newton_iterations", t.gauss_newton_iterations, 0, MAX_COUNT);
    c.count("tracking.warm_start_iterations", t.warm_start_iterations, 1, MAX_COUNT);
    c.count("tracking.warm_start_max_width", t.warm_start_max_width as usize, 1, 1 << 16);
    c.check("tracking.rasterizer_levels", t.rasterizer_levels, Range::Within(1.0, 8.0));
    c.count("tracking.rasterizer_evaluations", t.rasterizer_evaluations, 1, MAX_COUNT);
    c.check("tracking.huber_color", t.huber_color, Range::Positive);
    c.check("tracking.huber_depth", t.huber_depth, Range::Positive);
    c.check("tracking.damping", t.damping, Range::Within(0.0, 1e6));
    c.check("tracking.max_step_translation", t.max_step_translation, Range::Positive);
    c.check("tracking.max_step_rotation", t.max_step_rotation, Range::Positive);
    c.check("tracking.convergence", t.convergence, Range::NonNegative);
    c.check("tracking.color_weight", t.color_weight, Range::Unit);
    c.check("tracking.depth_opacity_min", t.depth_opacity_min, Range::Unit);
    c.check("tracking.pyramid_levels", t.pyramid_levels, Range::Within(1.0, 8.0));
    c.check("tracking.pyramid_coarsest_width", t.pyramid_coarsest_width, Range::Within(8.0, 65536.0));
    c.check("tracking.failure_ratio", t.failure_ratio, Range::AtLeast(1.0));
    c.check("tracking.max_correction_rotation_deg_per_frame", t.max_correction_rotation_deg_per_frame, Range::Within(0.0, 180.0));
    c.check("tracking.max_correction_translation_per_frame", t.max_correction_translation_per_frame, Range::Positive);
    c.check("tracking.min_tracking_coverage", t.min_tracking_coverage, Range::Unit);
    c.check("tracking.motion_prior_translation", t.motion_prior_translation, Range::NonNegative);
    c.check("tracking.motion_prior_rotation", t.motion_prior_rotation, Range::NonNegative);
    c.check("tracking.keyframe_depth_weight", t.keyframe_depth_weight, Range::Within(0.0, 100.0));
}

/// The `keyframes` fields' ranges.
fn check_keyframes(c: &mut Checker, k: &KeyframeConfig) {
    c.count("keyframes.window_size", k.window_size, 1, 10_000);
    match &k.policy {
        KeyframePolicyConfig::Dual(d) => {
            c.check("keyframes.motion_threshold", d.motion_threshold, Range::NonNegative);
            c.count("keyframes.max_motion_interval", d.max_motion_interval, 1, MAX_COUNT);
            c.check("keyframes.rc_threshold", d.rc_threshold, Range::Unit);
            c.count("keyframes.min_mapping_distance", d.min_mapping_distance, 0, MAX_COUNT);
            c.check("keyframes.min_coverage", d.min_coverage, Range::Unit);
            c.check("keyframes.min_relative_sharpness", d.min_relative_sharpness, Range::Unit);
            c.check("keyframes.overlap_threshold", d.overlap_threshold, Range::Unit);
            c.check("keyframes.min_displacement", d.min_displacement, Range::NonNegative);
        }
        KeyframePolicyConfig::EveryK(e) => c.count("keyframes.k", e.k, 1, MAX_COUNT),
        KeyframePolicyConfig::Custom { name, .. } if name.trim().is_empty() => {
            c.0.push(format!("keyframes.policy is empty: name a registered policy ({DUAL_POLICY}, {EVERY_K_POLICY})"));
        }
        KeyframePolicyConfig::Custom { name, .. } if name == DUAL_POLICY || name == EVERY_K_POLICY => {
            c.0.push(format!("keyframes.policy '{name}' is built in: its settings are KeyframePolicyConfig::named(\"{name}\"), not a custom table"));
        }
        KeyframePolicyConfig::Custom { .. } => {}
    }
}

/// The `mapping` fields' ranges.
fn check_mapping(c: &mut Checker, m: &MappingConfig) {
    c.count("mapping.iterations", m.iterations, 0, MAX_COUNT);
    c.count("mapping.max_keyframes_ahead", m.max_keyframes_ahead, 0, 10_000);
    c.check("mapping.seconds_per_keyframe", m.seconds_per_keyframe, Range::NonNegative);
    c.count("mapping.random_older", m.random_older, 0, 10_000);
    c.count("mapping.views_per_iteration", m.views_per_iteration, 0, 10_000);
    c.count("mapping.subsample", m.subsample, 1, MAX_COUNT);
    c.check("mapping.grow_opacity", m.grow_opacity, Range::Unit);
    c.check("mapping.grow_depth_ratio", m.grow_depth_ratio, Range::Positive);
    c.check("mapping.mono_initial_depth", m.mono_initial_depth, Range::Positive);
    c.check("mapping.mono_init_parallax_deg", m.mono_init_parallax_deg, Range::Positive);
    c.count("mapping.mono_init_max_frames", m.mono_init_max_frames, 0, MAX_COUNT);
    c.count("mapping.mono_init_keyframes", m.mono_init_keyframes, 0, MAX_COUNT);
    c.count("mapping.mono_stereo_sources", m.mono_stereo_sources, 0, 64);
    c.count("mapping.mono_search_width", m.mono_search_width as usize, 16, 1 << 16);
    c.count("mapping.mono_ba_iterations", m.mono_ba_iterations, 0, MAX_COUNT);
    c.count("mapping.mono_ba_points", m.mono_ba_points, 0, MAX_COUNT);
    c.count("mapping.mono_ba_free_poses", m.mono_ba_free_poses, 0, MAX_COUNT);
    c.check("mapping.isotropic_weight", m.isotropic_weight, Range::NonNegative);
    c.check("mapping.color_weight", m.color_weight, Range::Unit);
    for (name, lr) in [
        ("mapping.lr_means", m.lr_means),
        ("mapping.lr_color", m.lr_color),
        ("mapping.lr_opacity", m.lr_opacity),
        ("mapping.lr_scales", m.lr_scales),
        ("mapping.lr_rotation", m.lr_rotation),
        ("mapping.lr_mask", m.lr_mask),
    ] {
        c.check(name, lr, Range::NonNegative);
    }
    c.check("mapping.pose_lr_fraction", m.pose_lr_fraction, Range::NonNegative);
    c.count("mapping.optimised_poses", m.optimised_poses, 0, 10_000);
    c.check("mapping.mask_threshold", m.mask_threshold, Range::Unit);
    c.check("mapping.mask_weight", m.mask_weight, Range::NonNegative);
    c.count("mapping.densify_every", m.densify_every, 0, MAX_COUNT);
    c.check("mapping.densify_grad", m.densify_grad, Range::Positive);
    c.count("mapping.max_gaussians", m.max_gaussians, 0, 100_000_000);
    c.check("mapping.prune_opacity", m.prune_opacity, Range::Unit);
    c.check("mapping.prune_screen_radius", m.prune_screen_radius, Range::Positive);
    c.check("mapping.prune_world_size", m.prune_world_size, Range::Positive);
    c.count("mapping.color_refine_every", m.color_refine_every, 0, MAX_COUNT);
    c.count("mapping.color_refine_iterations", m.color_refine_iterations, 0, MAX_COUNT);
    c.check("mapping.ssim_weight", m.ssim_weight, Range::Unit);
    c.count("mapping.final_iterations", m.final_iterations, 0, MAX_COUNT);
    c.check("mapping.final_densify_fraction", m.final_densify_fraction, Range::Unit);
    c.check("mapping.final_mask_fraction", m.final_mask_fraction, Range::Unit);
    c.check("mapping.prune_contribution", m.prune_contribution, Range::Unit);
}

/// The `loop` fields' ranges.
fn check_loop(c: &mut Checker, l: &LoopConfig) {
    c.count("loop.min_frame_gap", l.min_frame_gap, 1, MAX_COUNT);
    c.check("loop.min_similarity", l.min_similarity, Range::Within(-1.0, 1.0));
    c.count("loop.max_candidates", l.max_candidates, 1, 1000);
    c.count("loop.verify_iterations", l.verify_iterations, 1, MAX_COUNT);
    c.check("loop.inlier_depth_fraction", l.inlier_depth_fraction, Range::Positive);
    c.check("loop.inlier_color", l.inlier_color, Range::Positive);
    c.check("loop.min_overlap", l.min_overlap, Range::Unit);
    c.check("loop.min_inlier_fraction", l.min_inlier_fraction, Range::Unit);
    c.check("loop.max_correction_translation", l.max_correction_translation, Range::Positive);
    c.check("loop.max_correction_rotation_deg", l.max_correction_rotation_deg, Range::Within(0.0, 180.0));
    for (name, sigma) in [
        ("loop.odometry_sigma_translation", l.odometry_sigma_translation),
        ("loop.odometry_sigma_rotation", l.odometry_sigma_rotation),
        ("loop.loop_sigma_translation", l.loop_sigma_translation),
        ("loop.loop_sigma_rotation", l.loop_sigma_rotation),
    ] {
        c.check(name, sigma, Range::Positive);
    }
    c.count("loop.refine_iterations", l.refine_iterations, 0, MAX_COUNT);
}
