//! The configuration: one serde struct, TOML in and out, defaults per dataset family.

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
    /// Tracking and mapping on two threads talking through channels.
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
    /// Tracking.
    pub tracking: TrackingConfig,
    /// Keyframe policy.
    pub keyframes: KeyframeConfig,
    /// Mapping.
    pub mapping: MappingConfig,
}

/// Direct pose optimisation (MonoGS-style).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingConfig {
    /// Adam learning rate of the rotation part of the twist.
    pub lr_rotation: f64,
    /// Adam learning rate of the translation part.
    pub lr_translation: f64,
    /// Iterations at most (per pyramid level).
    pub iterations: usize,
    /// Stop when the norm of the update falls below this.
    pub convergence: f64,
    /// Weight of the colour term (`a`); depth gets `1 - a`.
    pub color_weight: f32,
    /// Depth residuals only where the rendered opacity exceeds this.
    pub depth_opacity_min: f32,
    /// Colour residuals only where the image gradient is above its median.
    pub gradient_mask: bool,
    /// Optimise an affine exposure `exp(a) I + b` per frame.
    pub exposure: bool,
    /// Coarse-to-fine levels (1 = full resolution only; 2 adds half resolution first).
    pub pyramid_levels: u32,
    /// A frame whose final loss exceeds this many times the running median is a failure.
    pub failure_ratio: f64,
}

/// Which keyframe policy, and its settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyframeConfig {
    /// Policy name: `dual` (motion filter + information filter, the paper's) or `every-k`.
    pub policy: String,
    /// Motion filter threshold, 1/8-resolution pixels.
    pub motion_threshold: f32,
    /// Motion filter maximum frame interval.
    pub max_motion_interval: usize,
    /// Information filter: relative complement threshold for a new information keyframe.
    pub rc_threshold: f32,
    /// Information filter: a motion keyframe this many frames after the last information
    /// keyframe enters the window anyway (minimum mapping frame distance).
    pub min_mapping_distance: usize,
    /// Window size.
    pub window_size: usize,
    /// A window member leaves when its overlap coefficient with the new keyframe is at most this.
    pub overlap_threshold: f32,
    /// ... or when its displacement from the previous information keyframe is below this (m).
    pub min_displacement: f64,
    /// `every-k`: track every k-th frame and make every tracked frame a window keyframe.
    pub k: usize,
    /// `dual`: a safetensors file with DROID-SLAM's network weights (`fnet.*`, `cnet.*`,
    /// `update.*`) for the motion filter; absent: the weight-free features. A relative path
    /// is taken from the working directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub droid_weights: Option<std::path::PathBuf>,
}

/// Mapping: growth, joint optimisation, compact mask, densification, refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingConfig {
    /// Joint-optimisation iterations per new information keyframe.
    pub iterations: usize,
    /// Random older keyframes added to the window each iteration.
    pub random_older: usize,
    /// Keep one in this many candidate pixels when growing the map.
    pub subsample: usize,
    /// Grow where the rendered opacity is below this...
    pub grow_opacity: f32,
    /// ... or where the depth error exceeds this many times its median.
    pub grow_depth_ratio: f32,
    /// Monocular: initial depth of new Gaussians when the map has none (m).
    pub mono_initial_depth: f32,
    /// Isotropic scale regulariser weight `beta`.
    pub isotropic_weight: f32,
    /// Colour term weight in mapping (depth gets the rest).
    pub color_weight: f32,
    /// Learning rate of the means, times the scene extent.
    pub lr_means: f32,
    /// Learning rate of the SH band 0.
    pub lr_color: f32,
    /// Learning rate of the opacity logits.
    pub lr_opacity: f32,
    /// Learning rate of the log-scales.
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
    /// Densify and prune every this many iterations.
    pub densify_every: usize,
    /// Clone or split when the mean gradient norm of the projected mean exceeds this, in
    /// normalised device coordinates (as 3DGS: 0.0002).
    pub densify_grad: f32,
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
    /// Final refinement iterations over all keyframes.
    pub final_iterations: usize,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            lr_rotation: 0.003,
            lr_translation: 0.001,
            iterations: 100,
            convergence: 1e-4,
            color_weight: 0.9,
            depth_opacity_min: 0.95,
            gradient_mask: true,
            exposure: true,
            pyramid_levels: 2,
            failure_ratio: 10.0,
        }
    }
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self {
            policy: "dual".into(),
            motion_threshold: 1.5,
            max_motion_interval: 10,
            rc_threshold: 0.15,
            min_mapping_distance: 30,
            window_size: 8,
            overlap_threshold: 0.3,
            min_displacement: 0.02,
            k: 5,
            droid_weights: None,
        }
    }
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            iterations: 60,
            random_older: 2,
            subsample: 16,
            grow_opacity: 0.5,
            grow_depth_ratio: 10.0,
            mono_initial_depth: 2.0,
            isotropic_weight: 10.0,
            color_weight: 0.9,
            lr_means: 1.6e-4,
            lr_color: 0.0025,
            lr_opacity: 0.05,
            lr_scales: 0.001,
            lr_rotation: 0.001,
            pose_lr_fraction: 0.5,
            optimised_poses: 3,
            mask: true,
            lr_mask: 0.01,
            mask_threshold: 0.01,
            mask_weight: 5e-4,
            densify_every: 30,
            densify_grad: 0.0002,
            prune_opacity: 0.005,
            prune_screen_radius: 20.0,
            prune_world_size: 0.1,
            color_refine_every: 4,
            color_refine_iterations: 20,
            ssim_weight: 0.2,
            final_iterations: 200,
        }
    }
}

impl Default for SlamConfig {
    fn default() -> Self {
        Self::tum()
    }
}

impl SlamConfig {
    /// TUM RGB-D defaults (window 8, overlap 0.3, colour weight 0.9, exposure on).
    pub fn tum() -> Self {
        Self {
            mode: Mode::Rgbd,
            threads: Threads::Dual,
            seed: 0,
            tracking: TrackingConfig::default(),
            keyframes: KeyframeConfig::default(),
            mapping: MappingConfig::default(),
        }
    }

    /// Replica defaults (window 10, overlap 0.4, colour weight 0.95).
    pub fn replica() -> Self {
        let mut c = Self::tum();
        c.tracking.color_weight = 0.95;
        c.tracking.exposure = false;
        c.keyframes.window_size = 10;
        c.keyframes.overlap_threshold = 0.4;
        c.mapping.color_weight = 0.95;
        c
    }

    /// Synthetic room defaults (exact depth, fixed exposure, small images).
    pub fn synthetic() -> Self {
        let mut c = Self::replica();
        c.keyframes.motion_threshold = 1.0;
        c.keyframes.max_motion_interval = 6;
        c.keyframes.min_mapping_distance = 12;
        c.keyframes.window_size = 8;
        c.mapping.subsample = 8;
        c
    }

    /// Parses TOML.
    pub fn from_toml(text: &str) -> Result<Self, crate::SlamError> {
        toml::from_str(text).map_err(|e| crate::SlamError::Config(e.to_string()))
    }

    /// Formats as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("configuration serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_roundtrip_and_unknown_fields() {
        let c = SlamConfig::synthetic();
        assert_eq!(SlamConfig::from_toml(&c.to_toml()).unwrap(), c);
        let partial = SlamConfig::from_toml("mode = \"mono\"\n[tracking]\niterations = 7\n").unwrap();
        assert_eq!(partial.mode, Mode::Mono);
        assert_eq!(partial.tracking.iterations, 7);
        assert_eq!(partial.mapping, MappingConfig::default());
        assert!(SlamConfig::from_toml("[tracking]\niteration = 7\n").is_err());
    }
}
