//! The configuration: one serde struct, TOML in and out, defaults per dataset family, checked
//! once into a [`ValidConfig`] (`validate`); `[keyframes]` is the policy enum (`keyframes`).

mod keyframes;
mod loop_closure;
mod presets;
mod validate;

pub use keyframes::{DUAL_POLICY, DualConfig, EVERY_K_POLICY, EveryKConfig, KeyframeConfig, KeyframePolicyConfig};
pub use loop_closure::{LoopConfig, LoopStage};
pub use presets::Preset;
pub use validate::ValidConfig;

use serde::{Deserialize, Serialize};

/// Input modality.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Colour and depth.
    Rgbd,
    /// Colour only (depth initialised around the median scene depth; Sim(3) evaluation).
    Mono,
}

/// Threading of the system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Threads {
    /// Tracking and mapping interleaved on the calling thread: the same input gives the same
    /// output (run it inside a one-thread rayon pool for bit-identical results).
    Single,
    /// Tracking and mapping on two threads talking through channels: with
    /// `mapping.max_keyframes_ahead` above 0, mapping a keyframe overlaps tracking the frames
    /// after it. The same output as `Single` for the same input (tracking takes each map at a
    /// point the frames fix), on a loaded machine too; only the time differs.
    Dual,
}

/// Everything the system can be told. Every field has a default; see [`SlamConfig::tum`],
/// [`SlamConfig::replica`] and [`SlamConfig::synthetic`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlamConfig {
    /// RGB-D or monocular.
    pub mode: Mode,
    /// Single- or two-thread system.
    pub threads: Threads,
    /// Seed of every random choice (older keyframes, pixel subsets).
    pub seed: u64,
    /// What the session does to each frame before using it.
    pub input: InputConfig,
    /// Tracking.
    pub tracking: TrackingConfig,
    /// Keyframe policy.
    pub keyframes: KeyframeConfig,
    /// Mapping.
    pub mapping: MappingConfig,
    /// Loop closure (the `[loop]` section).
    #[serde(rename = "loop")]
    pub loop_closure: LoopConfig,
    /// Evaluation: protocol and LPIPS weights.
    pub eval: crate::EvalConfig,
}

/// The session's working resolution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputConfig {
    /// Every frame (and every frame the evaluation compares against) is used at `1/downscale`
    /// of the camera's resolution: colour area-averaged, depth averaged only within blocks
    /// that hold no depth edge ([`motiongs_core::DepthImage::downsampled_edge_aware`]). The
    /// map, the poses and the trajectories do not depend on the resolution; tracking, mapping
    /// and the evaluation's renders cost about `1/downscale^2`. 1 = the camera's resolution.
    pub downscale: u32,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self { downscale: 1 }
    }
}

/// The pose optimiser of tracking.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Solver {
    /// The project's pick after the ablations of `docs/paper.md` (the default): Gauss-Newton
    /// for every frame. Until the monocular bootstrap (2026-12-16) it was Adam for frames
    /// without depth; with the bootstrap's geometry Gauss-Newton is the more accurate there too
    /// (room, 300 frames, monocular: 3.1 against 13.1 cm, BENCHMARKS.md).
    Auto,
    /// Levenberg-Marquardt on the per-pixel pose Jacobians (robust Huber weights, exposure in
    /// the same system); needs a backend with [`motiongs_core::Capabilities::pose_jacobians`],
    /// and falls back to Adam on one without.
    GaussNewton,
    /// Adam on the rasterizer's twist gradient (the paper's choice, MonoGS-style).
    Adam,
}

impl Solver {
    /// The solver a frame is tracked with: [`Solver::Auto`] resolved; the others as they are.
    pub fn resolve(self) -> Solver {
        match self {
            Solver::Auto => Solver::GaussNewton,
            other => other,
        }
    }
}

/// What mapping's refinement of an information keyframe's pose does to the frames tracked
/// after it (until the next information keyframe), the other motion keyframes of the output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FramePoses {
    /// [`FramePoses::FollowKeyframe`] monocular, [`FramePoses::AsTracked`] with depth (the
    /// default). Monocular refinements are systematic (the window bundle adjustment corrects
    /// the drift the map carries): with the adjustment's first build, following them took the
    /// 300-frame room's keyframe ATE from 1.28 to 0.64 cm and its PSNR from 28.3 to 30.5 dB.
    /// With depth they are noise-level and following them measured worse (0.313 against 0.274
    /// cm; BENCHMARKS.md, "Monocular: a window bundle adjustment").
    Auto,
    /// Each frame keeps the pose tracking gave it.
    AsTracked,
    /// A frame keeps its pose relative to the newest information keyframe it was tracked
    /// after (`T_cw = T_rel T_cw(keyframe)`), as ORB-SLAM's trajectory follows its reference
    /// keyframes; the motion model then predicts from the refined poses.
    FollowKeyframe,
}

impl FramePoses {
    /// [`FramePoses::Auto`] resolved for `mode`; the others as they are.
    pub fn resolve(self, mode: Mode) -> FramePoses {
        match (self, mode) {
            (FramePoses::Auto, Mode::Mono) => FramePoses::FollowKeyframe,
            (FramePoses::Auto, Mode::Rgbd) => FramePoses::AsTracked,
            (other, _) => other,
        }
    }
}

/// What the Gauss-Newton tracker does before its rasterizer solve.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WarmStart {
    /// Render the map once at the initial pose and align the frame to that render by image
    /// warping on the pyramid levels at most `warm_start_max_width` wide (no render per
    /// iteration); the rasterizer's solve then
    /// runs on the `rasterizer_levels` finest levels (the default: the coarse levels cost the
    /// rasterizer's solve most of its evaluations).
    #[default]
    RenderAlign,
    /// The rasterizer's solve on every pyramid level from the initial pose.
    None,
}

/// The initial pose of a new motion keyframe.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionModel {
    /// The motion between the last two motion keyframes, scaled to the frame gap (the
    /// default: motion keyframes are irregularly spaced). On the synthetic loop (320x240, 600
    /// frames, 3.4 cm a frame) the motion applied once predicted a frame six frames after the
    /// last ten centimetres short, the solve settled 12 cm off, and keyframe ATE was 1.77 cm
    /// against 0.61 cm scaled (BENCHMARKS.md, "The motion model on a fast camera").
    #[default]
    ScaledToGap,
    /// That motion applied once, as the paper states it (Sec. III-B).
    LastMotion,
}

/// A second start for a frame's pose solve: the previous tracked frame's pose (the camera
/// held still since), beside the motion model's prediction; the solve with the lower loss
/// that passes the failure checks is kept.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StillStart {
    /// The prediction only.
    #[default]
    Never,
    /// When the motion filter skipped frames since the previous tracked one: it judged their
    /// motion small, so the last motion says little about the gap (a camera that reverses
    /// slows down there, and the prediction carries it on the other way).
    AfterGap,
    /// Every frame (twice the tracking cost).
    Always,
}

/// Direct pose optimisation (MonoGS-style).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingConfig {
    /// The pose optimiser.
    pub solver: Solver,
    /// Gauss-Newton: evaluations (renders with Jacobians) at most per pyramid level.
    pub gauss_newton_iterations: usize,
    /// Gauss-Newton: the warm start before the rasterizer's solve (`render-align` or `none`).
    pub warm_start: WarmStart,
    /// Gauss-Newton warm start: image-alignment iterations at most per pyramid level.
    pub warm_start_iterations: usize,
    /// Gauss-Newton warm start: the alignment runs on the pyramid levels at most this wide
    /// (px; the coarsest level always), leaving wider ones to the rasterizer's solve. At the
    /// default 320, a 640x480 frame aligns down to 320x240: aligning at full resolution cost
    /// it 12 ms and moved the pose towards the warp's optimum rather than the rasterizer's;
    /// smaller frames align at full resolution, where one rasterizer step from a half-
    /// resolution alignment was not enough for monocular tracking at 160x120
    /// (BENCHMARKS.md, "Tracking: one rasterizer step").
    pub warm_start_max_width: u32,
    /// Gauss-Newton after a warm start: the rasterizer's solve runs on this many finest
    /// pyramid levels (1 = full resolution only)...
    pub rasterizer_levels: u32,
    /// ... with at most this many evaluations a level (instead of `gauss_newton_iterations`:
    /// from the aligned pose the remaining steps are small, and further evaluations mostly
    /// creep along directions the cost hardly constrains). The default 2 is one step from the
    /// aligned pose, judged by a plain render; 3 (the default until 2026-12-16) adds a second
    /// step with its Jacobian render: better on fine texture, worse on smooth walls, 1.5x the
    /// cost of a frame (BENCHMARKS.md, "Tracking: one rasterizer step").
    pub rasterizer_evaluations: usize,
    /// Gauss-Newton: Huber threshold of the colour residuals (intensity units, 0..1).
    pub huber_color: f32,
    /// Gauss-Newton: Huber threshold of the depth residuals (m).
    pub huber_depth: f32,
    /// Gauss-Newton: initial Levenberg-Marquardt damping (times the diagonal of `J^T W J`).
    pub damping: f64,
    /// Gauss-Newton: longest translation of one step (m); longer steps are shortened.
    pub max_step_translation: f64,
    /// Gauss-Newton: largest rotation of one step (rad); larger steps are shortened.
    pub max_step_rotation: f64,
    /// Adam learning rate of the rotation part of the twist.
    pub lr_rotation: f64,
    /// Adam learning rate of the translation part.
    pub lr_translation: f64,
    /// Adam: iterations at most (per pyramid level).
    pub iterations: usize,
    /// Stop a level when the norm of the twist update falls below this (both solvers;
    /// Gauss-Newton scales it by `2^l` at pyramid level `l`).
    pub convergence: f64,
    /// Weight of the colour term (`a`); depth gets `1 - a`.
    pub color_weight: f32,
    /// Depth residuals only where the rendered opacity exceeds this.
    pub depth_opacity_min: f32,
    /// Weighting of the depth residual: `opacity-mask` (MonoGS, the default: unweighted where
    /// the rendered opacity exceeds `depth_opacity_min`), `opacity-weighted` (the paper's
    /// Eq. 13; see `docs/paper.md`) or `normalised` (the rendered depth over the rendered
    /// opacity, where it exceeds `depth_opacity_min`: the surface's depth, not short of it
    /// where the map is not yet opaque; worse on fr1_rpy, BENCHMARKS.md).
    pub depth_residual: crate::losses::DepthResidual,
    /// Noise model of the measured depth for the Gauss-Newton solver's depth residuals:
    /// `uniform` (every residual in metres) or `kinect` (in units of Kinect v1's axial noise,
    /// which grows with the square of the distance; unit weight at 1 m).
    pub depth_noise: crate::losses::DepthNoise,
    /// Initial pose of a new motion keyframe: `scaled-to-gap` (the default) or `last-motion`
    /// (the paper's; the `tum-mono` preset's).
    pub motion_model: MotionModel,
    /// A second start at the previous tracked frame's pose: `never` (the default), `after-gap`
    /// (when the motion filter skipped frames since it; the `tum` preset) or `always`.
    pub still_start: StillStart,
    /// Colour residuals only where the image gradient is above its median.
    pub gradient_mask: bool,
    /// Optimise an affine exposure `exp(a) I + b` per frame.
    pub exposure: bool,
    /// Most coarse-to-fine levels (1 = full resolution only; 2 adds half resolution first).
    pub pyramid_levels: u32,
    /// Levels are halved until one is at most this many pixels wide (or `pyramid_levels` is
    /// reached): the convergence basin of a photometric solve is a few pixels of the coarsest
    /// level, and a camera's motion between tracked frames grows in pixels with the
    /// resolution. 80 gives 640 -> 320 -> 160 -> 80, 320 -> 160 -> 80 and 160 -> 80; see
    /// [`TrackingConfig::levels_for`].
    pub pyramid_coarsest_width: u32,
    /// A frame whose final loss exceeds this many times the running median is a failure.
    pub failure_ratio: f64,
    /// A solve that turns the camera further than this from its initial pose (degrees) is a
    /// failure: a frame's correction of the motion model is a few degrees even on TUM's
    /// fastest rotations (fr1_rpy: at most 4.4 deg between consecutive frames), while a solve
    /// that slides into another part of the map jumps tens of degrees.
    pub max_correction_rotation_deg_per_frame: f64,
    /// ... or moves it further than this (m), each times the frames since the previous tracked
    /// frame (the motion filter skips frames; a prediction further ahead is less sure).
    pub max_correction_translation_per_frame: f64,
    /// A solve whose result leaves less than this share of the frame covered by the map is a
    /// failure (too little of the map in view to trust the pose).
    pub min_tracking_coverage: f32,
    /// Gauss-Newton: stiffness of a prior that pulls the translation towards the motion
    /// model's prediction (DVO's temporal prior), relative to the data: the prior's Hessian is
    /// this times the mean diagonal of the translation block of `J^T W J` at a level's first
    /// linearisation. Well-measured directions move by about this fraction towards the
    /// prediction; directions the images hardly constrain (the rotation-translation ambiguity
    /// of a narrow view) stay near it. 0 = none. Not applied when relocalising, nor by Adam.
    pub motion_prior_translation: f64,
    /// ... and of the rotation (same form, the rotation block).
    pub motion_prior_rotation: f64,
    /// RGB-D, Gauss-Newton: weight of a point-to-plane term against the newest information
    /// keyframe's measured depth (projective ICP, in the warm start and the rasterizer's
    /// solve; Huber threshold `huber_depth`), beside the colour term's `color_weight` and the
    /// depth term's `1 - color_weight`. 0 = none (the map's rendered depth alone).
    pub keyframe_depth_weight: f32,
}

/// Mapping: growth, joint optimisation, compact mask, densification, refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingConfig {
    /// Joint-optimisation iterations per new information keyframe.
    pub iterations: usize,
    /// How many information keyframes the map tracking renders lags behind: right after
    /// keyframe `n` is handed to mapping, tracking takes the maps of keyframes up to
    /// `n - max_keyframes_ahead` (with two threads waiting for mapping to publish them) and no
    /// newer one, so that the output does not depend on the threads' timing. With two threads
    /// mapping overlaps tracking by this many keyframes. The first keyframe and a monocular
    /// map's initial phase (`mono_init_keyframes`) always lag 0.
    ///
    /// The default 0 tracks every frame against the newest keyframe's map. On the synthetic
    /// rooms mapping a keyframe takes 20-50 times as long as tracking a frame, so the overlap of
    /// 1 saved no time (dev-2c-epyc: 228.8 s at 0 against 234.8 s for the old two-thread
    /// schedule on the room 300, monocular), and with 1 that room's monocular run drifted to
    /// 25.2 cm keyframe ATE against 3.31 cm at 0 (BENCHMARKS.md, "Two threads, one output").
    /// A live camera whose frames must not wait for mapping wants 1 or more.
    pub max_keyframes_ahead: usize,
    /// Stop a keyframe's joint optimisation after this many seconds (0: no time budget; the
    /// iteration count alone bounds it). A budget makes runs depend on the machine's speed.
    pub seconds_per_keyframe: f64,
    /// Random older keyframes added to the window each iteration.
    pub random_older: usize,
    /// Views rendered per joint-optimisation iteration (0: all of the window and the random
    /// older keyframes, as MonoGS). Fewer: the newest keyframe and a random draw of the
    /// others, without replacement (SplaTAM draws one keyframe an iteration), so an iteration
    /// costs that many forward+backward renders instead of up to `window_size +
    /// random_older`. The default 3 with 75 iterations renders 225 views a keyframe where the
    /// whole window with 60 rendered 600, at equal quality (BENCHMARKS.md, "Mapping on a draw
    /// of the window").
    pub views_per_iteration: usize,
    /// Keep one in this many candidate pixels when growing the map.
    pub subsample: usize,
    /// Grow where the rendered opacity is below this...
    pub grow_opacity: f32,
    /// ... or where the depth error exceeds this many times its median.
    pub grow_depth_ratio: f32,
    /// Monocular: the map's scale. The bootstrap scales its two-view translation so that the
    /// median triangulated depth is this; without a bootstrap, new Gaussians start at this
    /// depth.
    pub mono_initial_depth: f32,
    /// Monocular bootstrap: median parallax (degrees) of the feature tracks at which the first
    /// keyframe's geometry is triangulated against the current frame.
    pub mono_init_parallax_deg: f64,
    /// Monocular bootstrap: frames after the first within which it must succeed; after them
    /// the map starts at `mono_initial_depth` (and a frame issue says so).
    pub mono_init_max_frames: usize,
    /// Monocular: the initial phase. While the map holds at most this many information
    /// keyframes, each tracked pose is checked against the image motion, and a camera lost
    /// that early discards the map and restarts the bootstrap (0: never checked).
    pub mono_init_keyframes: usize,
    /// Monocular: earlier keyframes the depth search of a new keyframe matches against.
    pub mono_stereo_sources: usize,
    /// Monocular: the depth search runs on images halved until at most this wide (pixels).
    pub mono_search_width: u32,
    /// Monocular: Levenberg-Marquardt iterations of the window's photometric bundle adjustment
    /// ([`crate::photo_ba`]) each information keyframe runs before its depth search (0: none).
    pub mono_ba_iterations: usize,
    /// Monocular: most points the bundle adjustment takes from each host keyframe.
    pub mono_ba_points: usize,
    /// Monocular: the bundle adjustment moves the newest this many window members (never the
    /// oldest member or the first keyframe); the others are held. The default, 10000, is more
    /// than any window holds: every member but those two moves.
    pub mono_ba_free_poses: usize,
    /// What a keyframe's refined pose does to the frames tracked after it.
    pub frame_poses: FramePoses,
    /// Scale regulariser weight `beta`.
    pub isotropic_weight: f32,
    /// Form of the scale regulariser: `isotropic` (MonoGS, the default) or `global-mean`
    /// (the paper's `L_map` read literally; see `docs/paper.md`).
    pub scale_regulariser: crate::losses::ScaleRegulariser,
    /// Colour term weight in mapping (depth gets the rest).
    pub color_weight: f32,
    /// Learning rate of the means, times the scene extent.
    pub lr_means: f32,
    /// Learning rate of the SH band 0.
    pub lr_color: f32,
    /// Learning rate of the opacity logits.
    pub lr_opacity: f32,
    /// Learning rate of the log-scales (dimensionless, so not scaled by the scene extent):
    /// 3DGS's 0.005; MonoGS's 0.001 times its constant extent 6 is about the same. 0.001 (until
    /// 2026-12-17) left textured maps blurry: -2.4 dB on the textured 640 room (BENCHMARKS.md,
    /// "The log-scale learning rate"). Both modes: monocular runs kept 0.001 (a separate
    /// `mono_lr_scales`) until the window bundle adjustment; with it 0.005 gave the room's
    /// monocular seeds 0.44 / 0.53 / 0.59 cm keyframe ATE against 0.64 / 0.54 / 0.59 cm, and
    /// +1.3 to +2.5 dB (BENCHMARKS.md, "One log-scale rate for both modes").
    pub lr_scales: f32,
    /// Learning rate of the quaternions.
    pub lr_rotation: f32,
    /// Pose learning rates of the newest window keyframes, as a fraction of tracking's.
    pub pose_lr_fraction: f64,
    /// How many of the newest window keyframes have their poses optimised.
    pub optimised_poses: usize,
    /// Use the compact mask.
    pub mask: bool,
    /// Mask learning rate.
    pub lr_mask: f32,
    /// Mask threshold `eps`.
    pub mask_threshold: f32,
    /// Mask loss weight `lambda_mask` (`l2` in the colour refinement loss).
    pub mask_weight: f32,
    /// Densify and prune every this many iterations (0 = never).
    pub densify_every: usize,
    /// Clone or split when the mean gradient norm of the projected mean exceeds this, in
    /// normalised device coordinates (as 3DGS: 0.0002).
    pub densify_grad: f32,
    /// Densification never takes the map past this many Gaussians: when more candidates pass
    /// the gradient threshold than there is room for, the strongest gradients are taken
    /// (0 = no bound). Growth into unmapped parts of the view is not bounded by it.
    pub max_gaussians: usize,
    /// Prune below this opacity.
    pub prune_opacity: f32,
    /// Prune above this screen radius (pixels).
    pub prune_screen_radius: f32,
    /// Prune above this world size, times the scene extent.
    pub prune_world_size: f32,
    /// Colour refinement every this many information keyframes (0 = never).
    pub color_refine_every: usize,
    /// Colour refinement iterations.
    pub color_refine_iterations: usize,
    /// SSIM weight `l1` of the colour refinement loss.
    pub ssim_weight: f32,
    /// Final refinement iterations over all keyframes (800 since 2026-12-24: on the
    /// photo-textured room +0.86 dB over 400 for 42 s more, the map the same, its first 100
    /// iterations unchanged; 400 before it, since mapping's view draw made time for them:
    /// +0.66 dB on the textured 640 room. BENCHMARKS.md, "Photographs on every surface" and
    /// "A longer final refinement"). The `tum` presets keep 400, chosen on fr1_rpy.
    pub final_iterations: usize,
    /// Densification runs in this leading fraction of the final refinement only (3DGS
    /// densifies in the first half of its schedule and then only optimises; the default
    /// eighth densifies three times in 800 iterations, as a quarter of 400 did).
    pub final_densify_fraction: f32,
    /// The leading fraction of the final refinement that keeps the compact mask: after it the
    /// masked-out Gaussians are dropped, the masks discarded and the rest of the refinement
    /// lets the remaining Gaussians make up for the dropped ones (1 = mask to the end). The
    /// default eighth (100 of 800 iterations) ends right after the last densification.
    pub final_mask_fraction: f32,
    /// Where the final refinement's masked phase ends, Gaussians whose largest contribution to
    /// a keyframe (the sum over its pixels of their blending weight `alpha * T`, LightGaussian's
    /// significance) is below this fraction of the keyframe's pixels are dropped too (0 =
    /// never). A fraction of the image, not pixels, because PSNR averages over the pixels: a
    /// Gaussian of 0.5 px matters 16 times more at 160x120 than at 640x480. The default is
    /// 1 px at 640x480 (0.5 px until 2026-12-17, when the faster log-scale rate left PSNR to
    /// spare): against 0.5 px, -21% of the Gaussians on the textured 640 room at -0.29 dB (5.73
    /// MB), -5% on the smooth one at +0.02 dB (BENCHMARKS.md, "The log-scale learning rate").
    pub prune_contribution: f32,
}

impl TrackingConfig {
    /// Coarse-to-fine levels for images `width` pixels wide: halving while the level is wider
    /// than `pyramid_coarsest_width`, at most `pyramid_levels`.
    pub fn levels_for(&self, width: u32) -> u32 {
        let (mut levels, mut w) = (1, width);
        while levels < self.pyramid_levels && w > self.pyramid_coarsest_width {
            w /= 2;
            levels += 1;
        }
        levels
    }
}

impl Default for SlamConfig {
    fn default() -> Self {
        Self::tum()
    }
}

impl SlamConfig {

    /// Parses TOML; fields it leaves out come from the TUM preset of the text's mode
    /// ([`SlamConfig::tum`], or [`SlamConfig::tum_mono`] for `mode = "mono"`). The result is
    /// [validated](SlamConfig::validated).
    pub fn from_toml(text: &str) -> Result<ValidConfig, crate::SlamError> {
        Ok(Self::from_toml_in_family(text, Preset::Tum)?.0)
    }

    /// Parses TOML, taking every field the text leaves out from `base` (usually the preset of
    /// the dataset's family). Unknown fields, wrong types and out-of-range values are errors
    /// naming the field.
    pub fn from_toml_over(text: &str, base: &SlamConfig) -> Result<ValidConfig, crate::SlamError> {
        let config_err = |e: toml::de::Error| crate::SlamError::Config(e.to_string().trim_end().to_string());
        // First pass: types and field names, with the line of the error.
        toml::from_str::<SlamConfig>(text).map_err(config_err)?;
        let given: toml::Table = toml::from_str(text).map_err(config_err)?;
        let mut merged = toml::Table::try_from(base).expect("a configuration serialises to a table");
        // A file that names another keyframe policy merges over that policy's defaults.
        merged.insert("keyframes".into(), toml::Value::Table(KeyframeConfig::base_table_for(&base.keyframes, given.get("keyframes"))));
        merge_tables(&mut merged, given);
        let cfg: SlamConfig = toml::Value::Table(merged).try_into().map_err(config_err)?;
        cfg.validated()
    }

    /// Parses TOML over the preset of `family` in the mode the text names (its `mode` field;
    /// the family's own mode when it names none): a file with `mode = "mono"` run on TUM takes
    /// its other fields from [`Preset::TumMono`]. Returns the configuration and that preset.
    pub fn from_toml_in_family(text: &str, family: Preset) -> Result<(ValidConfig, Preset), crate::SlamError> {
        let first = Self::from_toml_over(text, &family.config())?;
        let preset = family.with_mode(first.mode);
        if preset == family {
            return Ok((first, preset));
        }
        Ok((Self::from_toml_over(text, &preset.config())?, preset))
    }

    /// Formats as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("configuration serialises")
    }
}

/// Overwrites `base` with `given`, table by table (a sub-table merges; any other value replaces).
fn merge_tables(base: &mut toml::Table, given: toml::Table) {
    for (key, value) in given {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(g)) => merge_tables(b, g),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use presets::TUM_MAPPING_ITERATIONS;

    #[test]
    fn toml_roundtrip_and_unknown_fields() {
        let c = SlamConfig::synthetic();
        assert_eq!(SlamConfig::from_toml(&c.to_toml()).unwrap().into_inner(), c);
        let partial = SlamConfig::from_toml("mode = \"mono\"\n[tracking]\niterations = 7\n").unwrap();
        assert_eq!(partial.mode, Mode::Mono);
        assert_eq!(partial.tracking.iterations, 7);
        assert_eq!(partial.mapping, SlamConfig::tum_mono().mapping);
        assert_eq!((partial.input.downscale, partial.mapping.iterations), (2, TUM_MAPPING_ITERATIONS));
        assert!(SlamConfig::from_toml("[tracking]\niteration = 7\n").is_err());
    }

    #[test]
    fn a_file_naming_another_policy_takes_its_defaults_and_the_presets_window() {
        let c = SlamConfig::from_toml_over("[keyframes]\npolicy = \"every-k\"\nk = 3\n", &SlamConfig::replica()).unwrap();
        assert_eq!(c.keyframes, KeyframeConfig { window_size: 10, policy: KeyframePolicyConfig::EveryK(EveryKConfig { k: 3 }) });
        let c = SlamConfig::from_toml_over("[keyframes]\npolicy = \"mine\"\nstride = 2\n", &SlamConfig::tum()).unwrap();
        let KeyframePolicyConfig::Custom { name, table } = &c.keyframes.policy else { panic!("{:?}", c.keyframes) };
        assert_eq!((name.as_str(), table.len(), c.keyframes.window_size), ("mine", 1, 8), "only the file's fields, not the dual preset's");
        // The same policy merges field by field over the preset's settings.
        let c = SlamConfig::from_toml_over("[keyframes]\nrc_threshold = 0.5\n", &SlamConfig::tum()).unwrap();
        let expected = DualConfig { rc_threshold: 0.5, ..SlamConfig::tum().keyframes.dual().unwrap().clone() };
        assert_eq!(c.keyframes.dual(), Some(&expected));
        let e = SlamConfig::from_toml_over("[keyframes]\npolicy = \"every-k\"\nmotion_threshold = 1.0\n", &SlamConfig::tum()).unwrap_err();
        assert!(e.to_string().contains("motion_threshold"), "{e}");
    }

    #[test]
    fn a_file_in_another_mode_takes_that_modes_preset() {
        let families = [Preset::Tum, Preset::Replica, Preset::Synthetic, Preset::TumMono, Preset::ReplicaMono, Preset::SyntheticMono];
        let mut failures = Vec::new();
        for family in families {
            for mode in [Mode::Rgbd, Mode::Mono] {
                let preset = family.with_mode(mode);
                if preset.mode() != mode || preset.with_mode(family.mode()) != family {
                    failures.push(format!("{} in {mode:?}: {}", family.name(), preset.name()));
                }
                let text = format!("mode = \"{}\"\n[tracking]\niterations = 7\n", if mode == Mode::Mono { "mono" } else { "rgbd" });
                let (c, got) = SlamConfig::from_toml_in_family(&text, family).unwrap();
                let mut expected = preset.config();
                expected.tracking.iterations = 7;
                if got != preset || *c != expected {
                    failures.push(format!("{} with {text:?}: preset {}", family.name(), got.name()));
                }
            }
        }
        // The monocular TUM preset differs from the RGB-D one (the still start), so the test
        // above can tell which filled the fields.
        assert_ne!(SlamConfig::tum_mono().tracking, SlamConfig::tum().tracking);
        assert_eq!(SlamConfig::from_toml("mode = \"mono\"\n").unwrap().into_inner(), SlamConfig::tum_mono());
        assert!(failures.is_empty(), "{failures:#?}");
    }

    #[test]
    fn pyramid_levels_halve_down_to_the_coarsest_width() {
        let t = TrackingConfig::default();
        let cases = [(1200, 4), (640, 4), (320, 3), (160, 2), (96, 2), (80, 1), (64, 1)];
        let got: Vec<(u32, u32)> = cases.iter().map(|&(w, _)| (w, t.levels_for(w))).collect();
        assert_eq!(got, cases.to_vec());
        let capped = TrackingConfig { pyramid_levels: 2, ..TrackingConfig::default() };
        assert_eq!(capped.levels_for(640), 2);
        let fine = TrackingConfig { pyramid_coarsest_width: 40, ..TrackingConfig::default() };
        assert_eq!(fine.levels_for(320), 4);
    }

    #[test]
    fn missing_fields_come_from_the_given_preset() {
        let text = "[tracking]\niterations = 7\n";
        let c = SlamConfig::from_toml_over(text, &Preset::Synthetic.config()).unwrap();
        let mut expected = SlamConfig::synthetic();
        expected.tracking.iterations = 7;
        assert_eq!(*c, expected);
        // The TUM preset differs from the synthetic one in these fields: they were filled from
        // the base, not from the TUM defaults.
        assert_ne!(SlamConfig::tum().keyframes.dual().map(|d| d.motion_threshold), c.keyframes.dual().map(|d| d.motion_threshold));
        let e = SlamConfig::from_toml_over("[tracking]\niterations = \"many\"\n", &SlamConfig::replica()).unwrap_err();
        assert!(e.to_string().contains("iterations"), "{e}");
    }

    #[test]
    fn nonsense_values_are_rejected_naming_the_field() {
        let cases = [
            ("[mapping]\nlr_color = nan\n", "mapping.lr_color = NaN"),
            ("[mapping]\nlr_means = -1.0\n", "mapping.lr_means = -1"),
            ("[tracking]\nlr_rotation = inf\n", "tracking.lr_rotation = inf"),
            ("[keyframes]\nwindow_size = 0\n", "keyframes.window_size = 0"),
            ("[tracking]\npyramid_levels = 0\n", "tracking.pyramid_levels = 0"),
            ("[tracking]\npyramid_coarsest_width = 2\n", "tracking.pyramid_coarsest_width = 2"),
            ("[keyframes]\nmotion_threshold = -0.5\n", "keyframes.motion_threshold = -0.5"),
            ("[tracking]\ncolor_weight = 1.5\n", "tracking.color_weight = 1.5"),
            ("[mapping]\nsubsample = 0\n", "mapping.subsample = 0"),
            ("[keyframes]\npolicy = \"\"\n", "keyframes.policy is empty"),
        ];
        let mut failures = Vec::new();
        for (text, expected) in cases {
            match SlamConfig::from_toml(text) {
                Ok(_) => failures.push(format!("accepted {text:?}")),
                Err(e) if !e.to_string().contains(expected) => failures.push(format!("{text:?}: {e}")),
                Err(_) => {}
            }
        }
        // Several bad fields are all named at once.
        let e = SlamConfig::from_toml("[mapping]\nlr_color = nan\nlr_opacity = -2.0\n").unwrap_err().to_string();
        if !(e.contains("lr_color") && e.contains("lr_opacity")) {
            failures.push(e);
        }
        for preset in [Preset::Tum, Preset::Replica, Preset::Synthetic, Preset::TumMono, Preset::ReplicaMono, Preset::SyntheticMono] {
            if let Err(e) = preset.config().validated() {
                failures.push(format!("preset {}: {e}", preset.name()));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }
}
