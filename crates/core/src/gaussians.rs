//! The Gaussian cloud: structure of arrays of **pre-activation** parameters.
//!
//! | field | stored as | activation |
//! | --- | --- | --- |
//! | `means` | world position, metres | none |
//! | `log_scales` | log of the axis standard deviations | `exp` |
//! | `rotations` | quaternion `w x y z`, any norm | normalise |
//! | `opacity_logits` | logit of opacity | `sigmoid` |
//! | `sh` | SH coefficients `[n][k][rgb]`, `k < (degree + 1)^2` | colour `= C0 * sh_0 + 0.5 + ...`, clamped at 0 |
//! | `mask_logits` (optional) | compact-mask logit `b` | straight-through `1[sigmoid(b) > eps]` |
//!
//! Every mutation gives the cloud a new [`GaussianCloud::revision`], unique across all clouds of
//! the process, so a backend that keeps a copy on a device can tell when to upload again.

use crate::CoreError;
use std::sync::atomic::{AtomicU64, Ordering};
use rayon::prelude::*;

/// SH band-0 constant `1 / (2 sqrt(pi))`.
pub const SH_C0: f32 = 0.282_094_8;

/// Number of SH coefficients per colour channel for a degree.
pub const fn sh_coeffs_for_degree(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

static NEXT_REVISION: AtomicU64 = AtomicU64::new(1);

fn next_revision() -> u64 {
    NEXT_REVISION.fetch_add(1, Ordering::Relaxed)
}

/// Sigmoid.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Inverse of the sigmoid, for `p` in `(0, 1)`.
pub fn logit(p: f32) -> f32 {
    (p / (1.0 - p)).ln()
}

/// One Gaussian with activated-space constructors, for building clouds by hand.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    /// World position.
    pub mean: [f32; 3],
    /// Log standard deviations.
    pub log_scale: [f32; 3],
    /// Quaternion `w x y z`.
    pub rotation: [f32; 4],
    /// Opacity logit.
    pub opacity_logit: f32,
    /// SH coefficients `[k][rgb]`; length must match the cloud's degree.
    pub sh: Vec<[f32; 3]>,
    /// Mask logit (used only when the cloud carries masks).
    pub mask_logit: f32,
}

impl Gaussian {
    /// An isotropic Gaussian of standard deviation `sigma`, opacity `opacity` and RGB colour
    /// `rgb` (SH degree 0), mask logit 1 (sigmoid 0.73).
    pub fn isotropic(mean: [f32; 3], sigma: f32, opacity: f32, rgb: [f32; 3]) -> Self {
        let ls = sigma.ln();
        Self {
            mean,
            log_scale: [ls; 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
            opacity_logit: logit(opacity),
            sh: vec![rgb.map(|c| (c - 0.5) / SH_C0)],
            mask_logit: 1.0,
        }
    }
}

/// The Gaussian map. See the module docs for the stored parameters. Equality compares
/// contents, not revisions.
#[derive(Debug, Clone)]
pub struct GaussianCloud {
    means: Vec<[f32; 3]>,
    log_scales: Vec<[f32; 3]>,
    rotations: Vec<[f32; 4]>,
    opacity_logits: Vec<f32>,
    sh: Vec<[f32; 3]>,
    mask_logits: Option<Vec<f32>>,
    sh_degree: u32,
    revision: u64,
    /// Lineage id of each Gaussian: unique when it is added, kept through pruning (which
    /// compacts indices), inherited by the Gaussians densification derives from it.
    ids: Vec<u32>,
    next_id: u32,
}

impl PartialEq for GaussianCloud {
    fn eq(&self, other: &Self) -> bool {
        self.sh_degree == other.sh_degree
            && self.means == other.means
            && self.log_scales == other.log_scales
            && self.rotations == other.rotations
            && self.opacity_logits == other.opacity_logits
            && self.sh == other.sh
            && self.mask_logits == other.mask_logits
    }
}

/// Mutable views of all parameters (taking one gives the cloud a new revision).
pub struct GaussianParamsMut<'a> {
    /// Means.
    pub means: &'a mut [[f32; 3]],
    /// Log-scales.
    pub log_scales: &'a mut [[f32; 3]],
    /// Quaternions `w x y z`.
    pub rotations: &'a mut [[f32; 4]],
    /// Opacity logits.
    pub opacity_logits: &'a mut [f32],
    /// SH coefficients, `n * coeffs` entries of RGB.
    pub sh: &'a mut [[f32; 3]],
    /// Mask logits, when the cloud has them.
    pub mask_logits: Option<&'a mut [f32]>,
}

/// Whether a cloud carries compact-mask logits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaskMode {
    /// No mask: every Gaussian is fully on.
    Unmasked,
    /// A learnable mask logit per Gaussian.
    Masked,
}

impl GaussianCloud {
    /// An empty cloud of the given SH degree (0 to 3).
    pub fn new(sh_degree: u32, mask: MaskMode) -> Self {
        assert!(sh_degree <= 3, "SH degree must be 0 to 3");
        Self {
            means: Vec::new(),
            log_scales: Vec::new(),
            rotations: Vec::new(),
            opacity_logits: Vec::new(),
            sh: Vec::new(),
            mask_logits: (mask == MaskMode::Masked).then(Vec::new),
            sh_degree,
            revision: next_revision(),
            ids: Vec::new(),
            next_id: 0,
        }
    }

    /// Fresh lineage ids for `count` new Gaussians.
    fn new_ids(&mut self, count: usize) {
        for _ in 0..count {
            self.ids.push(self.next_id);
            self.next_id = self.next_id.wrapping_add(1);
        }
    }

    /// Lineage ids, one per Gaussian (see [`GaussianCloud::append_derived`]): unlike indices,
    /// they stay valid across pruning, so sets of visible Gaussians taken at different map
    /// revisions can be compared.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// The lineage id the next Gaussian added (not derived) will get: ids grow from it, so the
    /// Gaussians a step adds are those with ids from the value before it.
    pub fn next_lineage_id(&self) -> u32 {
        self.next_id
    }

    /// Appends Gaussians derived from existing ones (clones and splits of densification):
    /// Gaussian `k` of `other` takes the lineage id of this cloud's Gaussian `parents[k]`.
    pub fn append_derived(&mut self, other: &GaussianCloud, parents: &[usize]) -> Result<(), CoreError> {
        if parents.len() != other.len() || parents.iter().any(|&p| p >= self.len()) {
            return Err(CoreError::InvalidInput(format!(
                "{} parents for {} derived Gaussians of a cloud of {}",
                parents.len(),
                other.len(),
                self.len()
            )));
        }
        let inherited: Vec<u32> = parents.iter().map(|&p| self.ids[p]).collect();
        self.append(other)?;
        let n = self.ids.len();
        self.ids[n - inherited.len()..].copy_from_slice(&inherited);
        Ok(())
    }

    /// A cloud from Gaussians (SH degree inferred from the first; all must agree).
    pub fn from_gaussians(gaussians: &[Gaussian], mask: MaskMode) -> Result<Self, CoreError> {
        let coeffs = gaussians.first().map_or(1, |g| g.sh.len());
        let degree = (0..=3).find(|&d| sh_coeffs_for_degree(d) == coeffs).ok_or_else(|| {
            CoreError::InvalidInput(format!("{coeffs} SH coefficients is not a degree 0-3 layout"))
        })?;
        let mut c = Self::new(degree, mask);
        for g in gaussians {
            c.push(g)?;
        }
        Ok(c)
    }

    /// Appends one Gaussian.
    pub fn push(&mut self, g: &Gaussian) -> Result<(), CoreError> {
        if g.sh.len() != self.coeffs() {
            return Err(CoreError::InvalidInput(format!(
                "Gaussian has {} SH coefficients, cloud of degree {} needs {}",
                g.sh.len(),
                self.sh_degree,
                self.coeffs()
            )));
        }
        self.new_ids(1);
        self.means.push(g.mean);
        self.log_scales.push(g.log_scale);
        self.rotations.push(g.rotation);
        self.opacity_logits.push(g.opacity_logit);
        self.sh.extend_from_slice(&g.sh);
        if let Some(m) = &mut self.mask_logits {
            m.push(g.mask_logit);
        }
        self.revision = next_revision();
        Ok(())
    }

    /// Appends every Gaussian of `other` (same degree; masks are added or dropped to match).
    pub fn append(&mut self, other: &GaussianCloud) -> Result<(), CoreError> {
        if other.sh_degree != self.sh_degree {
            return Err(CoreError::InvalidInput(format!(
                "cannot append SH degree {} to a cloud of degree {}",
                other.sh_degree, self.sh_degree
            )));
        }
        self.new_ids(other.len());
        self.means.extend_from_slice(&other.means);
        self.log_scales.extend_from_slice(&other.log_scales);
        self.rotations.extend_from_slice(&other.rotations);
        self.opacity_logits.extend_from_slice(&other.opacity_logits);
        self.sh.extend_from_slice(&other.sh);
        if let Some(m) = &mut self.mask_logits {
            match &other.mask_logits {
                Some(o) => m.extend_from_slice(o),
                None => m.extend(std::iter::repeat_n(DEFAULT_MASK_LOGIT, other.len())),
            }
        }
        self.revision = next_revision();
        Ok(())
    }

    /// Keeps Gaussian `i` where `keep[i]`; returns how many were removed.
    pub fn retain(&mut self, keep: &[bool]) -> usize {
        assert_eq!(keep.len(), self.len(), "retain mask length");
        let before = self.len();
        retain_flagged(&mut self.means, keep, 1);
        retain_flagged(&mut self.log_scales, keep, 1);
        retain_flagged(&mut self.rotations, keep, 1);
        retain_flagged(&mut self.opacity_logits, keep, 1);
        let k = self.coeffs();
        retain_flagged(&mut self.sh, keep, k);
        if let Some(m) = &mut self.mask_logits {
            retain_flagged(m, keep, 1);
        }
        retain_flagged(&mut self.ids, keep, 1);
        self.revision = next_revision();
        before - self.len()
    }

    /// Drops the mask logits (after the final refinement): Gaussians whose mask was off should
    /// have been pruned before.
    pub fn discard_masks(&mut self) {
        self.mask_logits = None;
        self.revision = next_revision();
    }

    /// Adds mask logits initialised to `logit` where the cloud has none.
    pub fn enable_masks(&mut self, logit: f32) {
        if self.mask_logits.is_none() {
            self.mask_logits = Some(vec![logit; self.len()]);
            self.revision = next_revision();
        }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.means.len()
    }
    /// Whether the cloud is empty.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }
    /// SH degree (0 to 3).
    pub fn sh_degree(&self) -> u32 {
        self.sh_degree
    }
    /// SH coefficients per channel, `(degree + 1)^2`.
    pub fn coeffs(&self) -> usize {
        sh_coeffs_for_degree(self.sh_degree)
    }
    /// The revision: changes on every mutation, unique in the process.
    pub fn revision(&self) -> u64 {
        self.revision
    }
    /// Means.
    pub fn means(&self) -> &[[f32; 3]] {
        &self.means
    }
    /// Log-scales.
    pub fn log_scales(&self) -> &[[f32; 3]] {
        &self.log_scales
    }
    /// Quaternions `w x y z` (not necessarily normalised).
    pub fn rotations(&self) -> &[[f32; 4]] {
        &self.rotations
    }
    /// Opacity logits.
    pub fn opacity_logits(&self) -> &[f32] {
        &self.opacity_logits
    }
    /// SH coefficients `[n * coeffs]` RGB.
    pub fn sh(&self) -> &[[f32; 3]] {
        &self.sh
    }
    /// SH coefficients of Gaussian `i`.
    pub fn sh_of(&self, i: usize) -> &[[f32; 3]] {
        let k = self.coeffs();
        &self.sh[i * k..(i + 1) * k]
    }
    /// Mask logits, when present.
    pub fn mask_logits(&self) -> Option<&[f32]> {
        self.mask_logits.as_deref()
    }
    /// Gaussian `i` as a value.
    pub fn gaussian(&self, i: usize) -> Gaussian {
        Gaussian {
            mean: self.means[i],
            log_scale: self.log_scales[i],
            rotation: self.rotations[i],
            opacity_logit: self.opacity_logits[i],
            sh: self.sh_of(i).to_vec(),
            mask_logit: self.mask_logits.as_ref().map_or(DEFAULT_MASK_LOGIT, |m| m[i]),
        }
    }

    /// Mutable access to all parameters; the cloud gets a new revision.
    pub fn params_mut(&mut self) -> GaussianParamsMut<'_> {
        self.revision = next_revision();
        GaussianParamsMut {
            means: &mut self.means,
            log_scales: &mut self.log_scales,
            rotations: &mut self.rotations,
            opacity_logits: &mut self.opacity_logits,
            sh: &mut self.sh,
            mask_logits: self.mask_logits.as_deref_mut(),
        }
    }

    /// Whether every parameter is finite.
    pub fn is_finite(&self) -> bool {
        self.means.iter().flatten().all(|x| x.is_finite())
            && self.log_scales.iter().flatten().all(|x| x.is_finite())
            && self.rotations.iter().flatten().all(|x| x.is_finite())
            && self.opacity_logits.iter().all(|x| x.is_finite())
            && self.sh.iter().flatten().all(|x| x.is_finite())
            && self.mask_logits.iter().flatten().all(|x| x.is_finite())
    }

    /// Bytes of the parameters as stored (f32), the map-size figure reported in metrics.
    pub fn storage_bytes(&self) -> usize {
        let per = 3 + 3 + 4 + 1 + 3 * self.coeffs() + usize::from(self.mask_logits.is_some());
        per * 4 * self.len()
    }
}

/// Mask logit given to Gaussians that enter a masked cloud without one: sigmoid(1) ~ 0.73.
pub const DEFAULT_MASK_LOGIT: f32 = 1.0;

/// Keeps the `stride` consecutive values of item `i` of `v` where `keep[i]`, in order, for
/// everything stored per Gaussian (the cloud's parameters, optimizer state, statistics).
/// `v` holds exactly one item a flag of `keep` (asserted).
pub fn retain_flagged<T: Copy>(v: &mut Vec<T>, keep: &[bool], stride: usize) {
    assert!(v.len() == keep.len() * stride, "{} values for {} items of {stride}", v.len(), keep.len());
    let mut w = 0;
    for (i, &k) in keep.iter().enumerate() {
        if k {
            if w != i {
                v.copy_within(i * stride..(i + 1) * stride, w * stride);
            }
            w += 1;
        }
    }
    v.truncate(w * stride);
}

/// Gradients of a scalar loss with respect to every parameter of a cloud, same layout.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GaussianGrads {
    /// d/d means.
    pub means: Vec<[f32; 3]>,
    /// d/d log-scales.
    pub log_scales: Vec<[f32; 3]>,
    /// d/d quaternion components `w x y z`.
    pub rotations: Vec<[f32; 4]>,
    /// d/d opacity logits.
    pub opacity_logits: Vec<f32>,
    /// d/d SH coefficients.
    pub sh: Vec<[f32; 3]>,
    /// d/d mask logits (zeros when the cloud has no mask).
    pub mask_logits: Vec<f32>,
}

impl GaussianGrads {
    /// Zero gradients shaped like `cloud`.
    pub fn zeros_like(cloud: &GaussianCloud) -> Self {
        let mut g = Self::default();
        g.reset_for(cloud);
        g
    }

    /// Resizes to `cloud` and zeroes, reusing allocations.
    pub fn reset_for(&mut self, cloud: &GaussianCloud) {
        let n = cloud.len();
        fn fill<T: Copy>(v: &mut Vec<T>, n: usize, z: T) {
            v.clear();
            v.resize(n, z);
        }
        fill(&mut self.means, n, [0.0; 3]);
        fill(&mut self.log_scales, n, [0.0; 3]);
        fill(&mut self.rotations, n, [0.0; 4]);
        fill(&mut self.opacity_logits, n, 0.0);
        fill(&mut self.sh, n * cloud.coeffs(), [0.0; 3]);
        fill(&mut self.mask_logits, n, 0.0);
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.means.len()
    }

    /// Whether there are no Gaussians.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// `self += other` (same shape). Element-wise, so it runs in parallel chunks with the
    /// serial result.
    pub fn add_assign(&mut self, other: &GaussianGrads) {
        assert_eq!(self.len(), other.len(), "gradient shapes differ");
        assert_eq!(self.sh.len(), other.sh.len(), "gradient shapes differ");
        /// Numbers per parallel task.
        const CHUNK: usize = 8192;
        fn add(a: &mut [f32], b: &[f32]) {
            a.par_chunks_mut(CHUNK).zip(b.par_chunks(CHUNK)).for_each(|(a, b)| {
                for (x, y) in a.iter_mut().zip(b) {
                    *x += y;
                }
            });
        }
        add(self.means.as_flattened_mut(), other.means.as_flattened());
        add(self.log_scales.as_flattened_mut(), other.log_scales.as_flattened());
        add(self.rotations.as_flattened_mut(), other.rotations.as_flattened());
        add(self.sh.as_flattened_mut(), other.sh.as_flattened());
        add(&mut self.opacity_logits, &other.opacity_logits);
        add(&mut self.mask_logits, &other.mask_logits);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lineage_ids_survive_pruning_and_pass_to_derived_gaussians() {
        let g = |x: f32| Gaussian::isotropic([x, 0.0, 1.0], 0.1, 0.5, [0.5; 3]);
        let mut c = GaussianCloud::from_gaussians(&[g(0.0), g(1.0), g(2.0), g(3.0)], MaskMode::Masked).unwrap();
        assert_eq!(c.ids(), &[0, 1, 2, 3]);
        c.retain(&[true, false, true, true]);
        assert_eq!(c.ids(), &[0, 2, 3], "pruning compacts indices, not ids");
        let more = GaussianCloud::from_gaussians(&[g(4.0)], MaskMode::Masked).unwrap();
        c.append(&more).unwrap();
        assert_eq!(c.ids(), &[0, 2, 3, 4], "appended Gaussians are new");
        let children = GaussianCloud::from_gaussians(&[g(2.1), g(2.2)], MaskMode::Masked).unwrap();
        c.append_derived(&children, &[1, 1]).unwrap();
        assert_eq!(c.ids(), &[0, 2, 3, 4, 2, 2], "derived Gaussians inherit their parent's id");
        assert!(c.append_derived(&children, &[0]).is_err());
        assert!(c.append_derived(&children, &[0, 99]).is_err());
        assert_eq!(c.ids().len(), c.len());
    }

    fn cloud(n: usize) -> GaussianCloud {
        let gs: Vec<_> = (0..n).map(|i| Gaussian::isotropic([i as f32, 0.0, 2.0], 0.1, 0.5, [0.2, 0.4, 0.6])).collect();
        GaussianCloud::from_gaussians(&gs, MaskMode::Masked).unwrap()
    }

    #[test]
    fn revision_changes_on_every_mutation() {
        let mut c = cloud(3);
        let mut seen = vec![c.revision()];
        c.push(&Gaussian::isotropic([0.0; 3], 0.1, 0.5, [0.0; 3])).unwrap();
        seen.push(c.revision());
        c.retain(&[true, false, true, true]);
        seen.push(c.revision());
        let _ = c.params_mut();
        seen.push(c.revision());
        c.append(&cloud(1)).unwrap();
        seen.push(c.revision());
        c.discard_masks();
        seen.push(c.revision());
        let mut dedup = seen.clone();
        dedup.dedup();
        assert_eq!(dedup.len(), seen.len(), "{seen:?}");
        // A clone has the same contents, hence the same revision.
        assert_eq!(c.clone().revision(), c.revision());
    }

    #[test]
    fn retain_keeps_the_right_rows() {
        let mut c = cloud(4);
        let removed = c.retain(&[false, true, false, true]);
        assert_eq!(removed, 2);
        assert_eq!(c.means()[0][0], 1.0);
        assert_eq!(c.means()[1][0], 3.0);
        assert_eq!(c.mask_logits().unwrap().len(), 2);
        assert_eq!(c.sh().len(), 2);
    }

    #[test]
    fn colour_of_isotropic_gaussian() {
        let g = Gaussian::isotropic([0.0; 3], 0.1, 0.25, [0.2, 0.4, 0.6]);
        let rgb = g.sh[0].map(|s| s * SH_C0 + 0.5);
        assert!((rgb[1] - 0.4).abs() < 1e-6);
        assert!((sigmoid(g.opacity_logit) - 0.25).abs() < 1e-6);
    }

    #[test]
    fn rejects_wrong_sh_length() {
        let mut c = GaussianCloud::new(1, MaskMode::Unmasked);
        assert!(c.push(&Gaussian::isotropic([0.0; 3], 0.1, 0.5, [0.0; 3])).is_err());
    }
}
