//! The default configurations: each section's defaults (the paper's reference values where it
//! gives them), and one preset per dataset family with the constants it was chosen by (each with
//! its measurement).

use super::{DualConfig, FramePoses, InputConfig, KeyframeConfig, KeyframePolicyConfig, MappingConfig, Mode, MotionModel, SlamConfig, Solver, StillStart, Threads, TrackingConfig, WarmStart};
use serde::{Deserialize, Serialize};

/// The default configurations, one per dataset family. A configuration file fills the fields it
/// leaves out from the preset of the dataset it runs on ([`SlamConfig::from_toml_over`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// [`SlamConfig::tum`].
    Tum,
    /// [`SlamConfig::replica`].
    Replica,
    /// [`SlamConfig::synthetic`].
    Synthetic,
    /// [`SlamConfig::tum_mono`]: the TUM defaults in monocular mode.
    TumMono,
    /// [`SlamConfig::replica`] in monocular mode.
    ReplicaMono,
    /// [`SlamConfig::synthetic`] in monocular mode.
    SyntheticMono,
}

impl Preset {
    /// The configuration of this preset.
    pub fn config(self) -> SlamConfig {
        match self {
            Preset::Tum => SlamConfig::tum(),
            Preset::Replica => SlamConfig::replica(),
            Preset::Synthetic => SlamConfig::synthetic(),
            Preset::TumMono => SlamConfig::tum_mono(),
            Preset::ReplicaMono => SlamConfig { mode: Mode::Mono, ..SlamConfig::replica() },
            Preset::SyntheticMono => SlamConfig { mode: Mode::Mono, ..SlamConfig::synthetic() },
        }
    }
    /// The mode this preset runs in.
    pub fn mode(self) -> Mode {
        match self {
            Preset::Tum | Preset::Replica | Preset::Synthetic => Mode::Rgbd,
            Preset::TumMono | Preset::ReplicaMono | Preset::SyntheticMono => Mode::Mono,
        }
    }
    /// The preset of the same dataset family for `mode` (`Tum` with [`Mode::Mono`] is
    /// `TumMono`): a run in another mode than its family's preset takes that mode's defaults.
    pub fn with_mode(self, mode: Mode) -> Preset {
        match (self, mode) {
            (Preset::Tum | Preset::TumMono, Mode::Rgbd) => Preset::Tum,
            (Preset::Tum | Preset::TumMono, Mode::Mono) => Preset::TumMono,
            (Preset::Replica | Preset::ReplicaMono, Mode::Rgbd) => Preset::Replica,
            (Preset::Replica | Preset::ReplicaMono, Mode::Mono) => Preset::ReplicaMono,
            (Preset::Synthetic | Preset::SyntheticMono, Mode::Rgbd) => Preset::Synthetic,
            (Preset::Synthetic | Preset::SyntheticMono, Mode::Mono) => Preset::SyntheticMono,
        }
    }
    /// Lower-case name, as in TOML and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tum => "tum",
            Preset::Replica => "replica",
            Preset::Synthetic => "synthetic",
            Preset::TumMono => "tum-mono",
            Preset::ReplicaMono => "replica-mono",
            Preset::SyntheticMono => "synthetic-mono",
        }
    }
}

/// Joint-optimisation iterations per keyframe of the `tum` preset: the coverage trigger makes
/// keyframes several times as frequent on fast rotations, and on fr1_rpy's first 60 frames 40
/// iterations gave 2.69 cm keyframe ATE in 186 s where 75 gave 4.38 cm in 324 s
/// (BENCHMARKS.md, "Real data: TUM fr1_rpy").
pub(super) const TUM_MAPPING_ITERATIONS: usize = 40;

/// The `tum` preset's densification budget (`mapping.max_gaussians`; 5.6 MB at SH degree 0).
/// Without one, fr1_rpy's first 455 frames densified 898k times (Kinect noise, blur and
/// exposure keep the gradients high), ended at 226k Gaussians and 19.6 s of mapping a keyframe
/// (BENCHMARKS.md, "Real data: TUM fr1_rpy").
const TUM_MAX_GAUSSIANS: usize = 100_000;

/// The `tum` preset's final refinement (`mapping.final_iterations`, densifying and masking in
/// the first quarter: the same first 100 iterations as the other presets' 800 with an eighth).
/// On fr1_rpy 800 iterations gave 17.72 dB against 17.80 on the held-out frames (LPIPS 0.270),
/// the trajectory the same, 23 s more: on real frames, with blur, exposure and depth noise, the
/// longer refinement fits the keyframes more than the views between them, where the synthetic
/// sequences gained 0.1-0.9 dB (BENCHMARKS.md, "Photographs on every surface; ...").
const TUM_FINAL_ITERATIONS: usize = 400;
/// See [`TUM_FINAL_ITERATIONS`]: `mapping.final_densify_fraction` and `final_mask_fraction`.
const TUM_FINAL_FRACTION: f32 = 0.25;

/// Window keyframes whose poses the `tum` preset's mapping optimises with the map
/// (`mapping.optimised_poses`): none, tracking's poses stand. A keyframe's pose optimised
/// against Gaussians it has just grown (40 iterations, not yet fit) drifts: a real fr1_rpy
/// frame tracked against a one-keyframe map of itself came back 0.4-0.65 cm off with 3 (0.06-
/// 0.08 cm with none), a synthetic one 1.3 cm (towards the zoom-out an under-fit, blurry map
/// prefers). On the whole fr1_rpy none gave 2.12 cm keyframe ATE against 2.22 (all frames
/// 1.98 against 2.11 cm), the same PSNR, 1.23 against 1.27 fps (BENCHMARKS.md, "Mapping's pose
/// optimisation on young Gaussians").
const TUM_OPTIMISED_POSES: usize = 0;

/// The `tum` preset's jump bounds per frame since the previous tracked frame
/// (`tracking.max_correction_*_per_frame`): a hand-held Kinect at 30 Hz corrects the motion
/// model by a few degrees and centimetres a frame; on fr1_rpy the default tracker's undetected
/// jumps were 10-20 cm and 3-5 deg within one frame (BENCHMARKS.md, "Real data: TUM fr1_rpy").
const TUM_MAX_CORRECTION_DEG_PER_FRAME: f64 = 8.0;
/// See [`TUM_MAX_CORRECTION_DEG_PER_FRAME`] (metres).
const TUM_MAX_CORRECTION_M_PER_FRAME: f64 = 0.05;

impl SlamConfig {
    /// TUM RGB-D defaults (window 8, overlap 0.3, colour weight 0.9, exposure on), chosen on
    /// the real fr1_rpy sequence (docs/paper.md): frames used at half resolution
    /// (`input.downscale = 2`, 320x240: DVO's and DROID-SLAM's working size on TUM), and a
    /// keyframe whenever the map covers less than 90% of the view (`keyframes.min_coverage`:
    /// without it the map stayed one keyframe wide while fr1_rpy turned 65 deg away).
    pub fn tum() -> Self {
        Self {
            mode: Mode::Rgbd,
            threads: Threads::Dual,
            seed: 0,
            input: InputConfig { downscale: 2 },
            tracking: TrackingConfig {
                max_correction_rotation_deg_per_frame: TUM_MAX_CORRECTION_DEG_PER_FRAME,
                max_correction_translation_per_frame: TUM_MAX_CORRECTION_M_PER_FRAME,
                // A hand-held camera reverses where it slows down, which is where the motion
                // filter skips frames: fr1_rpy's jumps of 5-6.5 cm at frames 165 and 254 went
                // (BENCHMARKS.md, "A second start after untracked frames").
                still_start: StillStart::AfterGap,
                ..TrackingConfig::default()
            },
            // The motion filter measures in cells of 1/8 of the image it sees: at half
            // resolution half the threshold is the same motion (12 px at 640x480, as 1.5 at
            // full resolution was).
            keyframes: KeyframeConfig { policy: KeyframePolicyConfig::Dual(DualConfig { motion_threshold: 0.75, ..DualConfig::default() }), ..KeyframeConfig::default() },
            mapping: MappingConfig {
                iterations: TUM_MAPPING_ITERATIONS,
                optimised_poses: TUM_OPTIMISED_POSES,
                max_gaussians: TUM_MAX_GAUSSIANS,
                final_iterations: TUM_FINAL_ITERATIONS,
                final_densify_fraction: TUM_FINAL_FRACTION,
                final_mask_fraction: TUM_FINAL_FRACTION,
                ..MappingConfig::default()
            },
            loop_closure: crate::LoopConfig::default(),
            eval: crate::EvalConfig::default(),
        }
    }

    /// TUM defaults in monocular mode: [`SlamConfig::tum`] without the still start
    /// (`tracking.still_start = "never"`) and with the paper's motion model
    /// (`tracking.motion_model = "last-motion"`). On the whole monocular fr1_rpy the still start
    /// cost 0.84 cm of Sim(3) keyframe ATE (6.14 against 5.30 cm, all frames 6.20 against 5.78
    /// cm, one run each), although its young map held sooner (BENCHMARKS.md, "Monocular
    /// fr1_rpy with the still start"); the motion scaled to the frame gap lost the camera over
    /// frames 183-593 (ten lost spans, PSNR 7.75 dB, Sim(3) keyframe ATE 6.19 cm) where the
    /// last motion lost none (10.84 dB, 6.15 cm; one run each, an AVX-512 EPYC; BENCHMARKS.md,
    /// "Monocular fr1_rpy and the motion model").
    pub fn tum_mono() -> Self {
        let mut c = Self::tum();
        c.mode = Mode::Mono;
        c.tracking.still_start = StillStart::Never;
        c.tracking.motion_model = MotionModel::LastMotion;
        // Not measured monocularly: the window's poses as before (the map's depth comes from
        // the keyframes' stereo there).
        c.mapping.optimised_poses = MappingConfig::default().optimised_poses;
        c
    }

    /// Replica defaults (window 10, overlap 0.4, colour weight 0.95).
    pub fn replica() -> Self {
        let mut c = Self::tum();
        // Not measured on Replica (nor on the synthetic room that derives from it): the
        // camera's resolution and no coverage trigger, the figures of BENCHMARKS.md as they were.
        c.input.downscale = 1;
        c.mapping.iterations = MappingConfig::default().iterations;
        c.mapping.max_gaussians = MappingConfig::default().max_gaussians;
        c.mapping.optimised_poses = MappingConfig::default().optimised_poses;
        let defaults = MappingConfig::default();
        (c.mapping.final_iterations, c.mapping.final_densify_fraction, c.mapping.final_mask_fraction) =
            (defaults.final_iterations, defaults.final_densify_fraction, defaults.final_mask_fraction);
        c.tracking.max_correction_rotation_deg_per_frame = TrackingConfig::default().max_correction_rotation_deg_per_frame;
        c.tracking.max_correction_translation_per_frame = TrackingConfig::default().max_correction_translation_per_frame;
        c.tracking.still_start = TrackingConfig::default().still_start;
        c.tracking.color_weight = 0.95;
        c.tracking.exposure = false;
        c.keyframes = KeyframeConfig {
            window_size: 10,
            policy: KeyframePolicyConfig::Dual(DualConfig { min_coverage: 0.0, overlap_threshold: 0.4, ..DualConfig::default() }),
        };
        c.mapping.color_weight = 0.95;
        c
    }

    /// Synthetic room defaults (exact depth, fixed exposure, small images).
    pub fn synthetic() -> Self {
        let mut c = Self::replica();
        c.keyframes = KeyframeConfig {
            window_size: 8,
            policy: KeyframePolicyConfig::Dual(DualConfig {
                motion_threshold: 1.0,
                max_motion_interval: 6,
                min_mapping_distance: 12,
                min_coverage: 0.0,
                overlap_threshold: 0.4,
                ..DualConfig::default()
            }),
        };
        c.mapping.subsample = 8;
        c
    }
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            solver: Solver::Auto,
            gauss_newton_iterations: 10,
            warm_start: WarmStart::RenderAlign,
            warm_start_iterations: 20,
            warm_start_max_width: 320,
            rasterizer_levels: 1,
            rasterizer_evaluations: 2,
            huber_color: 0.02,
            huber_depth: 0.01,
            damping: 1e-4,
            max_step_translation: 0.01,
            max_step_rotation: 0.01,
            lr_rotation: 0.003,
            lr_translation: 0.001,
            iterations: 100,
            convergence: 1e-4,
            color_weight: 0.9,
            depth_opacity_min: 0.95,
            depth_residual: crate::losses::DepthResidual::OpacityMask,
            depth_noise: crate::losses::DepthNoise::Uniform,
            motion_model: MotionModel::ScaledToGap,
            still_start: StillStart::Never,
            gradient_mask: true,
            exposure: true,
            pyramid_levels: 4,
            pyramid_coarsest_width: 80,
            failure_ratio: 10.0,
            max_correction_rotation_deg_per_frame: 20.0,
            max_correction_translation_per_frame: 0.2,
            min_tracking_coverage: 0.25,
            motion_prior_translation: 0.0,
            motion_prior_rotation: 0.0,
            keyframe_depth_weight: 0.0,
        }
    }
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            iterations: 75,
            max_keyframes_ahead: 0,
            seconds_per_keyframe: 0.0,
            random_older: 2,
            views_per_iteration: 3,
            subsample: 16,
            grow_opacity: 0.5,
            grow_depth_ratio: 10.0,
            mono_initial_depth: 2.0,
            mono_init_parallax_deg: 2.0,
            mono_init_max_frames: 60,
            mono_init_keyframes: 8,
            mono_stereo_sources: 5,
            mono_search_width: 320,
            mono_ba_iterations: 12,
            mono_ba_points: 400,
            mono_ba_free_poses: 10_000,
            frame_poses: FramePoses::Auto,
            isotropic_weight: 10.0,
            scale_regulariser: crate::losses::ScaleRegulariser::Isotropic,
            color_weight: 0.9,
            lr_means: 1.6e-4,
            lr_color: 0.0025,
            lr_opacity: 0.05,
            lr_scales: 0.005,
            lr_rotation: 0.001,
            pose_lr_fraction: 0.5,
            optimised_poses: 3,
            mask: true,
            lr_mask: 0.01,
            mask_threshold: 0.01,
            mask_weight: 5e-4,
            densify_every: 30,
            densify_grad: 0.0002,
            max_gaussians: 0,
            prune_opacity: 0.005,
            prune_screen_radius: 20.0,
            prune_world_size: 0.1,
            color_refine_every: 4,
            color_refine_iterations: 20,
            ssim_weight: 0.2,
            final_iterations: 800,
            final_densify_fraction: 0.125,
            final_mask_fraction: 0.125,
            prune_contribution: 1.0 / (640.0 * 480.0),
        }
    }
}
