//! Keyframe policies: which frames are tracked (motion keyframes) and which enter the mapping
//! window (information keyframes), behind one [`KeyframePolicy`] trait.
//!
//! Adding a policy is one type implementing the trait plus one
//! [`PolicyRegistry::register`] call; the configuration then selects it by name
//! (`keyframes.policy`, a [`KeyframePolicyConfig::Custom`] with the section's other fields).

use crate::{DUAL_POLICY, DualConfig, EVERY_K_POLICY, KeyframeConfig, KeyframePolicyConfig, SlamError};
use glam::DVec3;
use motiongs_core::RgbImage;
use motiongs_features::{DroidNet, FeatureNet, GradientFeatures, MotionFilter, MotionFilterConfig};
use std::collections::{BTreeMap, VecDeque};

/// What the policy knows of a tracked frame when deciding about the window.
#[derive(Debug, Clone)]
pub struct KeyframeInfo {
    /// Frame index in the sequence.
    pub frame: usize,
    /// Sorted lineage ids ([`motiongs_core::GaussianCloud::ids`]) of the Gaussians visible from
    /// it (the set `G_i`): comparable across map revisions (pruning compacts indices).
    pub visible: Vec<u32>,
    /// Camera centre in the world.
    pub position: DVec3,
    /// Share of the frame's pixels the map covered at its tracked pose
    /// ([`crate::tracking::coverage`]; 1 for a frame with nothing to compare against).
    pub coverage: f32,
}

/// The motion stage's verdict on a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionVerdict {
    /// Track this frame (it is a motion keyframe).
    pub track: bool,
    /// Measured motion, when the policy measures one.
    pub motion: Option<f32>,
}

/// The window stage's decision on a tracked frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WindowDecision {
    /// Not an information keyframe.
    Skip,
    /// Enters the window; these frames (ids) leave it.
    Add {
        /// Frames leaving the window.
        evict: Vec<usize>,
    },
}

/// A keyframe policy: the two stages of the dual keyframe strategy.
pub trait KeyframePolicy: Send {
    /// Name for reports.
    fn name(&self) -> String;
    /// Called for every frame, in order: should it be tracked?
    fn motion_stage(&mut self, frame: usize, rgb: &RgbImage) -> Result<MotionVerdict, SlamError>;
    /// Called for every tracked frame after tracking: does it enter the window (the window's
    /// members are given oldest first), and which members leave?
    fn window_stage(&mut self, candidate: &KeyframeInfo, window: &[KeyframeInfo]) -> WindowDecision;
    /// Tracking failed and recovered: the next frame should be tracked.
    fn reset_motion(&mut self) {}
}

/// `|a ∩ b|` of two sorted id lists.
pub fn intersection_size(a: &[u32], b: &[u32]) -> usize {
    let (mut i, mut j, mut n) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                n += 1;
                i += 1;
                j += 1;
            }
        }
    }
    n
}

/// Relative complement as the paper defines it: `RC(i, j) = |G_i - G_i ∩ G_j| / |G_i ∪ G_j|`.
pub fn relative_complement(gi: &[u32], gj: &[u32]) -> f32 {
    let inter = intersection_size(gi, gj);
    let union = gi.len() + gj.len() - inter;
    if union == 0 { 0.0 } else { (gi.len() - inter) as f32 / union as f32 }
}

/// Overlap coefficient: `OC(i, j) = |G_i ∩ G_j| / min(|G_i|, |G_j|)`.
pub fn overlap_coefficient(gi: &[u32], gj: &[u32]) -> f32 {
    let m = gi.len().min(gj.len());
    if m == 0 { 0.0 } else { intersection_size(gi, gj) as f32 / m as f32 }
}

/// Frames before a candidate whose median sharpness the blur check of the dual policy
/// compares it with (`keyframes.min_relative_sharpness`): half a second at 30 fps, longer than
/// fr1_rpy's blurred runs (2-6 frames) and short enough for the scene to change little.
pub const SHARPNESS_HISTORY: usize = 15;

/// Information keyframes the blur check defers at most in a row: a view leaving the map
/// cannot wait long for a sharp frame.
pub const MAX_BLUR_DEFERRALS: usize = 3;

/// The paper's dual keyframe strategy: the motion filter of `motiongs-features` picks motion
/// keyframes; the information filter keeps the window, optionally deferring motion-blurred
/// frames (`keyframes.min_relative_sharpness`).
pub struct DualKeyframes {
    motion: MotionFilter<Box<dyn FeatureNet>>,
    cfg: DualConfig,
    window_size: usize,
    /// `(frame, sharpness)` of the newest frames the motion stage saw, oldest first (only
    /// with the blur check on).
    sharpness: VecDeque<(usize, f32)>,
    /// Candidates the blur check deferred since the last one that entered the window.
    deferred: usize,
}

impl DualKeyframes {
    /// From its settings and the window size: the DROID-style network when `droid_weights`
    /// names a file, the weight-free features otherwise.
    pub fn new(cfg: &DualConfig, window_size: usize) -> Result<Self, SlamError> {
        let net: Box<dyn FeatureNet> = match &cfg.droid_weights {
            Some(path) => Box::new(DroidNet::load(path)?),
            None => Box::new(GradientFeatures::default()),
        };
        Ok(Self::with_net(cfg, window_size, net))
    }

    /// With any feature network.
    pub fn with_net(cfg: &DualConfig, window_size: usize, net: Box<dyn FeatureNet>) -> Self {
        let mf = MotionFilterConfig {
            threshold: cfg.motion_threshold,
            max_interval: cfg.max_motion_interval,
            ..MotionFilterConfig::default()
        };
        Self { motion: MotionFilter::new(net, mf), cfg: cfg.clone(), window_size, sharpness: VecDeque::new(), deferred: 0 }
    }

    /// Whether `frame` is blurred against the frames before it: its sharpness below
    /// `min_relative_sharpness` times their median (false when unknown, or the check is off).
    fn blurred(&self, frame: usize) -> bool {
        let Some(&(_, own)) = self.sharpness.iter().find(|(f, _)| *f == frame) else { return false };
        // The history holds at most SHARPNESS_HISTORY frames besides the candidate.
        let mut before = [0.0f32; SHARPNESS_HISTORY + 1];
        let mut n = 0;
        for &(_, s) in self.sharpness.iter().filter(|(f, _)| *f < frame) {
            before[n] = s;
            n += 1;
        }
        if n == 0 {
            return false;
        }
        let median = *before[..n].select_nth_unstable_by(n / 2, f32::total_cmp).1;
        own < self.cfg.min_relative_sharpness * median
    }
}

impl KeyframePolicy for DualKeyframes {
    fn name(&self) -> String {
        DUAL_POLICY.into()
    }

    fn motion_stage(&mut self, frame: usize, rgb: &RgbImage) -> Result<MotionVerdict, SlamError> {
        if self.cfg.min_relative_sharpness > 0.0 {
            if self.sharpness.len() > SHARPNESS_HISTORY {
                self.sharpness.pop_front();
            }
            self.sharpness.push_back((frame, rgb.sharpness()));
        }
        let d = self.motion.process(rgb)?;
        Ok(MotionVerdict { track: d.is_keyframe, motion: d.motion })
    }

    fn window_stage(&mut self, candidate: &KeyframeInfo, window: &[KeyframeInfo]) -> WindowDecision {
        let Some(last) = window.last() else { return WindowDecision::Add { evict: Vec::new() } };
        let rc = relative_complement(&candidate.visible, &last.visible);
        let far = candidate.frame.saturating_sub(last.frame) >= self.cfg.min_mapping_distance;
        // The view leaves the map: RC cannot see it (only mapped Gaussians are visible).
        let uncovered = !(candidate.coverage >= self.cfg.min_coverage);
        if !(rc > self.cfg.rc_threshold || far || uncovered) {
            return WindowDecision::Skip;
        }
        if self.deferred < MAX_BLUR_DEFERRALS && self.blurred(candidate.frame) {
            self.deferred += 1;
            return WindowDecision::Skip;
        }
        self.deferred = 0;
        // Removal: never the two newest (the candidate and the last member).
        let mut evict = Vec::new();
        let n = window.len();
        for (k, m) in window.iter().enumerate().take(n.saturating_sub(1)) {
            let oc = overlap_coefficient(&m.visible, &candidate.visible);
            let next = &window[k + 1];
            let small_move = (next.position - m.position).length() < self.cfg.min_displacement;
            if oc <= self.cfg.overlap_threshold || small_move {
                evict.push(m.frame);
            }
        }
        // Keep the window at its size: drop the least overlapping of the remaining old ones.
        let mut remaining: Vec<&KeyframeInfo> =
            window[..n.saturating_sub(1)].iter().filter(|m| !evict.contains(&m.frame)).collect();
        while remaining.len() + 2 > self.window_size && !remaining.is_empty() {
            let (idx, _) = remaining
                .iter()
                .enumerate()
                .map(|(i, m)| (i, overlap_coefficient(&m.visible, &candidate.visible)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("non-empty");
            evict.push(remaining.remove(idx).frame);
        }
        WindowDecision::Add { evict }
    }

    fn reset_motion(&mut self) {
        self.motion.reset();
    }
}

/// Every k-th frame is tracked and enters the window (the oldest member leaves when full):
/// the simplest policy, for ablations and as an example of the extension point.
pub struct EveryK {
    k: usize,
    window_size: usize,
}

impl EveryK {
    /// Every `k`-th frame, window of `window_size`.
    pub fn new(k: usize, window_size: usize) -> Self {
        Self { k: k.max(1), window_size: window_size.max(2) }
    }
}

impl KeyframePolicy for EveryK {
    fn name(&self) -> String {
        format!("every-{}", self.k)
    }
    fn motion_stage(&mut self, frame: usize, _rgb: &RgbImage) -> Result<MotionVerdict, SlamError> {
        Ok(MotionVerdict { track: frame.is_multiple_of(self.k), motion: None })
    }
    fn window_stage(&mut self, _candidate: &KeyframeInfo, window: &[KeyframeInfo]) -> WindowDecision {
        let over = (window.len() + 1).saturating_sub(self.window_size);
        WindowDecision::Add { evict: window.iter().take(over).map(|m| m.frame).collect() }
    }
}

type PolicyMaker = Box<dyn Fn(&KeyframeConfig) -> Result<Box<dyn KeyframePolicy>, SlamError> + Send + Sync>;

/// Policies by name: the built-in `dual` and `every-k`, and the user's, registered under names
/// of their own.
#[derive(Default)]
pub struct PolicyRegistry {
    makers: BTreeMap<String, PolicyMaker>,
}

impl PolicyRegistry {
    /// Adds (or replaces) a policy under `name`; `make` may fail (a file it needs, say). It is
    /// given the whole `[keyframes]` section: `window_size`, and its own fields as the table of
    /// [`KeyframePolicyConfig::Custom`].
    ///
    /// Panics when `name` is a built-in policy's (`dual`, `every-k`): the configuration parses
    /// those into their own settings, so a maker under that name could never be reached.
    pub fn register(
        &mut self,
        name: &str,
        make: impl Fn(&KeyframeConfig) -> Result<Box<dyn KeyframePolicy>, SlamError> + Send + Sync + 'static,
    ) {
        assert!(name != DUAL_POLICY && name != EVERY_K_POLICY, "'{name}' is a built-in keyframe policy: register yours under another name");
        self.makers.insert(name.to_string(), Box::new(make));
    }

    /// The names of every policy it can build, the built-in ones first.
    pub fn names(&self) -> Vec<&str> {
        [DUAL_POLICY, EVERY_K_POLICY].into_iter().chain(self.makers.keys().map(String::as_str)).collect()
    }

    /// Builds the policy the configuration names.
    pub fn build(&self, cfg: &KeyframeConfig) -> Result<Box<dyn KeyframePolicy>, SlamError> {
        match &cfg.policy {
            KeyframePolicyConfig::Dual(d) => Ok(Box::new(DualKeyframes::new(d, cfg.window_size)?)),
            KeyframePolicyConfig::EveryK(e) => Ok(Box::new(EveryK::new(e.k, cfg.window_size))),
            KeyframePolicyConfig::Custom { name, .. } => {
                let make = self.makers.get(name).ok_or_else(|| {
                    SlamError::Config(format!("unknown keyframe policy '{name}' (known: {})", self.names().join(", ")))
                })?;
                make(cfg)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(frame: usize, visible: &[u32], x: f64) -> KeyframeInfo {
        KeyframeInfo { frame, visible: visible.to_vec(), position: DVec3::new(x, 0.0, 0.0), coverage: 1.0 }
    }

    #[test]
    fn set_measures_as_the_paper_defines() {
        let a = [1, 2, 3, 4];
        let b = [3, 4, 5, 6, 7, 8];
        // |A - A∩B| = 2, |A ∪ B| = 8
        assert!((relative_complement(&a, &b) - 0.25).abs() < 1e-6);
        // |A ∩ B| = 2, min = 4
        assert!((overlap_coefficient(&a, &b) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn information_filter_adds_and_evicts() {
        let cfg = DualConfig { rc_threshold: 0.2, min_mapping_distance: 100, ..Default::default() };
        let mut p = DualKeyframes::new(&cfg, 3).unwrap();
        let window = vec![info(0, &[1, 2, 3, 4, 5], 0.0), info(5, &[3, 4, 5, 6, 7], 0.5), info(10, &[5, 6, 7, 8, 9], 1.0)];
        // Nearly the same view as the last member: skipped.
        assert_eq!(p.window_stage(&info(12, &[5, 6, 7, 8, 9], 1.1), &window), WindowDecision::Skip);
        // New content (RC 3/8 against frame 10): added; frame 0 overlaps it by OC 1/5 <= 0.3 and
        // leaves, frame 5 (OC 3/5) stays; the window stays at 3.
        match p.window_stage(&info(15, &[5, 6, 7, 8, 9, 10, 11, 12], 1.5), &window) {
            WindowDecision::Add { evict } => assert_eq!(evict, vec![0]),
            other => panic!("{other:?}"),
        }
        // The two newest never leave, even with no overlap.
        match p.window_stage(&info(20, &[100, 101], 2.0), &window[1..]) {
            WindowDecision::Add { evict } => assert_eq!(evict, vec![5]),
            other => panic!("{other:?}"),
        }
    }

    /// A 64x48 checkerboard of 4-pixel cells, shifted by `shift` pixels, box-blurred
    /// horizontally over `blur` pixels (1 = sharp).
    fn board(shift: usize, blur: usize) -> RgbImage {
        let (w, h) = (64usize, 48usize);
        let cell = |x: usize, y: usize| (((x + shift) / 4 + y / 4) % 2) as f32;
        let data = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                let v = (0..blur).map(|d| cell(x + d, y)).sum::<f32>() / blur as f32;
                [v; 3]
            })
            .collect();
        RgbImage::from_vec(w as u32, h as u32, data).unwrap()
    }

    #[test]
    fn a_blurred_frame_defers_the_window_a_bounded_number_of_times() {
        let cfg = DualConfig { rc_threshold: 0.2, min_mapping_distance: 100, min_relative_sharpness: 0.5, ..Default::default() };
        let mut p = DualKeyframes::new(&cfg, 8).unwrap();
        assert!(board(0, 6).sharpness() < 0.5 * board(0, 1).sharpness());
        for f in 0..10 {
            p.motion_stage(f, &board(f, 1)).unwrap();
        }
        let window = vec![info(0, &[1, 2, 3, 4], 0.0)];
        // New content (RC 1) on a blurred frame: deferred; on the sharp one after it: added.
        p.motion_stage(10, &board(10, 6)).unwrap();
        assert_eq!(p.window_stage(&info(10, &[5, 6, 7, 8], 0.5), &window), WindowDecision::Skip);
        p.motion_stage(11, &board(11, 1)).unwrap();
        assert!(matches!(p.window_stage(&info(11, &[5, 6, 7, 8], 0.5), &window), WindowDecision::Add { .. }));
        // A run of blurred frames: deferred MAX_BLUR_DEFERRALS times, then the next enters.
        let mut decisions = Vec::new();
        for f in 12..12 + MAX_BLUR_DEFERRALS + 1 {
            p.motion_stage(f, &board(f, 6)).unwrap();
            decisions.push(matches!(p.window_stage(&info(f, &[5, 6, 7, 8], 0.5), &window), WindowDecision::Add { .. }));
        }
        let mut expected = vec![false; MAX_BLUR_DEFERRALS];
        expected.push(true);
        assert_eq!(decisions, expected);
        // Off (the default): the blurred frame enters at once.
        let mut off = DualKeyframes::new(&DualConfig { min_relative_sharpness: 0.0, ..cfg }, 8).unwrap();
        for f in 0..10 {
            off.motion_stage(f, &board(f, 1)).unwrap();
        }
        off.motion_stage(10, &board(10, 6)).unwrap();
        assert!(matches!(off.window_stage(&info(10, &[5, 6, 7, 8], 0.5), &window), WindowDecision::Add { .. }));
    }

    #[test]
    fn a_view_leaving_the_map_enters_the_window() {
        let cfg = DualConfig { rc_threshold: 0.2, min_mapping_distance: 100, min_coverage: 0.9, ..Default::default() };
        let mut p = DualKeyframes::new(&cfg, 8).unwrap();
        let window = vec![info(0, &[1, 2, 3, 4, 5, 6, 7, 8], 0.0)];
        // Turning away from the map: it sees a subset of what the keyframe saw (RC 0), but the
        // map covers only 60% of the frame.
        let turning = KeyframeInfo { coverage: 0.6, ..info(4, &[5, 6, 7, 8], 0.0) };
        assert_eq!(relative_complement(&turning.visible, &window[0].visible), 0.0);
        assert!(matches!(p.window_stage(&turning, &window), WindowDecision::Add { .. }));
        // Covered well enough, and NaN coverage counts as not covered.
        let covered = KeyframeInfo { coverage: 0.95, ..turning.clone() };
        assert_eq!(p.window_stage(&covered, &window), WindowDecision::Skip);
        let unknown = KeyframeInfo { coverage: f32::NAN, ..turning };
        assert!(matches!(p.window_stage(&unknown, &window), WindowDecision::Add { .. }));
        // Off: only RC and the frame distance decide.
        let mut off = DualKeyframes::new(&DualConfig { min_coverage: 0.0, ..cfg }, 8).unwrap();
        let turning = KeyframeInfo { coverage: 0.6, ..info(4, &[5, 6, 7, 8], 0.0) };
        assert_eq!(off.window_stage(&turning, &window), WindowDecision::Skip);
    }

    #[test]
    fn registry_knows_policies_and_rejects_unknown() {
        let mut r = PolicyRegistry::default();
        let every = KeyframeConfig { window_size: 8, policy: KeyframePolicyConfig::EveryK(crate::EveryKConfig { k: 3 }) };
        let mut p = r.build(&every).unwrap();
        let img = RgbImage::new(8, 8);
        let tracked: Vec<bool> = (0..7).map(|i| p.motion_stage(i, &img).unwrap().track).collect();
        assert_eq!(tracked, [true, false, false, true, false, false, true]);
        let custom = KeyframeConfig { window_size: 8, policy: KeyframePolicyConfig::named("nope") };
        let e = r.build(&custom).err().expect("not registered").to_string();
        assert!(e.contains("unknown keyframe policy 'nope' (known: dual, every-k)"), "{e}");
        // A registered policy gets its own fields from the section's table.
        r.register("nope", |c| match &c.policy {
            KeyframePolicyConfig::Custom { table, .. } => {
                let k = table.get("stride").and_then(toml::Value::as_integer).ok_or_else(|| SlamError::Config("nope needs a stride".into()))?;
                Ok(Box::new(EveryK::new(k as usize, c.window_size)))
            }
            other => Err(SlamError::Config(format!("not mine: {other:?}"))),
        });
        let with_stride: KeyframeConfig = toml::from_str("policy = \"nope\"\nstride = 2\n").unwrap();
        let mut p = r.build(&with_stride).unwrap();
        let tracked: Vec<bool> = (0..4).map(|i| p.motion_stage(i, &img).unwrap().track).collect();
        assert_eq!(tracked, [true, false, true, false]);
        assert!(r.build(&custom).is_err(), "no stride");
        assert_eq!(r.names(), ["dual", "every-k", "nope"]);
    }

    #[test]
    #[should_panic(expected = "built-in keyframe policy")]
    fn a_built_in_name_cannot_be_registered() {
        PolicyRegistry::default().register("dual", |c| Ok(Box::new(EveryK::new(1, c.window_size))));
    }

    #[test]
    fn dual_policy_runs_the_droid_network_the_config_names() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("droid.safetensors");
        let mut cfg = KeyframeConfig::default();
        cfg.dual_mut().unwrap().droid_weights = Some(path.clone());
        let err = PolicyRegistry::default().build(&cfg).err().expect("no file yet").to_string();
        assert!(err.contains("droid.safetensors"), "{err}");
        std::fs::write(&path, motiongs_features::DroidWeights::seeded(1).to_safetensors()).unwrap();
        let mut p = PolicyRegistry::default().build(&cfg).unwrap();
        let img = RgbImage::new(64, 48);
        assert!(p.motion_stage(0, &img).unwrap().motion.is_none());
        // One update step of untrained weights: some finite motion, not the weight-free 0.
        let m = p.motion_stage(1, &img).unwrap().motion.unwrap();
        assert!(m.is_finite() && m > 0.0, "{m}");
        cfg.dual_mut().unwrap().droid_weights = None;
        let mut p = PolicyRegistry::default().build(&cfg).unwrap();
        p.motion_stage(0, &img).unwrap();
        assert_eq!(p.motion_stage(1, &img).unwrap().motion, Some(0.0));
    }
}
