//! Optimizers of the Gaussian parameters.
//!
//! The [`Optimizer`] trait lets the mapping code stay independent of the update rule; its
//! state is per Gaussian and must follow the cloud when Gaussians are pruned or added.
//! [`GaussianAdam`] is Adam (Kingma & Ba) with one learning rate per parameter group, the
//! optimizer of 3DGS.

use crate::{GaussianCloud, GaussianGrads, retain_flagged};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// An optimizer of a Gaussian cloud.
pub trait Optimizer {
    /// Applies one update from `grads` (shaped like `cloud`).
    fn step(&mut self, cloud: &mut GaussianCloud, grads: &GaussianGrads);
    /// Follows a prune: keeps the state of Gaussian `i` where `keep[i]`.
    fn retain(&mut self, keep: &[bool]);
    /// Follows a densification that appended `count` Gaussians: their state starts fresh.
    fn append(&mut self, count: usize);
    /// Number of Gaussians the state covers.
    fn len(&self) -> usize;
    /// Whether the state is empty.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Learning rates per parameter group.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearningRates {
    /// Means (metres per step).
    pub means: f32,
    /// Log-scales.
    pub log_scales: f32,
    /// Quaternion components.
    pub rotations: f32,
    /// Opacity logits.
    pub opacity_logits: f32,
    /// SH band 0.
    pub sh_dc: f32,
    /// SH bands above 0 (3DGS uses the band-0 rate over 20).
    pub sh_rest: f32,
    /// Mask logits.
    pub mask_logits: f32,
}

/// Adam moments for one array of parameters.
#[derive(Debug, Clone, Default)]
struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Moments {
    fn retain(&mut self, keep: &[bool], stride: usize) {
        retain_flagged(&mut self.m, keep, stride);
        retain_flagged(&mut self.v, keep, stride);
    }
    fn append(&mut self, count: usize) {
        self.m.resize(self.m.len() + count, 0.0);
        self.v.resize(self.v.len() + count, 0.0);
    }
}

/// Adam over all parameter groups of a cloud.
#[derive(Debug, Clone)]
pub struct GaussianAdam {
    /// Learning rates.
    pub lr: LearningRates,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator epsilon.
    pub eps: f32,
    steps: u32,
    n: usize,
    coeffs: usize,
    groups: [Moments; 6],
}

impl GaussianAdam {
    /// Fresh state for `cloud`.
    pub fn new(cloud: &GaussianCloud, lr: LearningRates) -> Self {
        let mut s = Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-15,
            steps: 0,
            n: 0,
            coeffs: cloud.coeffs(),
            groups: Default::default(),
        };
        s.append(cloud.len());
        s
    }

    fn strides(&self) -> [usize; 6] {
        [3, 3, 4, 1, 3 * self.coeffs, 1]
    }
}

/// Parameters per parallel task of an update: large enough that a task outweighs its
/// scheduling, small enough to share a 40k-Gaussian map between two cores.
const UPDATE_CHUNK: usize = 8192;

/// One step's Adam constants: the moment decays, epsilon, and the bias corrections
/// `1 - beta^t` of this step.
#[derive(Debug, Clone, Copy)]
struct AdamStep {
    b1: f32,
    b2: f32,
    eps: f32,
    bc1: f32,
    bc2: f32,
}

/// One Adam update of `p` from `g`; `stride` parameters per Gaussian, the `j`-th of which
/// steps at `rate(j)`. Element-wise, so the chunks run in parallel with the serial result.
fn adam_update(p: &mut [f32], g: &[f32], mo: &mut Moments, stride: usize, rate: impl Fn(usize) -> f32 + Sync, step: AdamStep) {
    let AdamStep { b1, b2, eps, bc1, bc2 } = step;
    assert!(p.len() == g.len() && p.len() == mo.m.len() && p.len() == mo.v.len(), "Adam state does not match the parameters");
    let chunk = UPDATE_CHUNK.div_ceil(stride) * stride;
    p.par_chunks_mut(chunk).zip(g.par_chunks(chunk)).zip(mo.m.par_chunks_mut(chunk)).zip(mo.v.par_chunks_mut(chunk)).for_each(|(((p, g), m), v)| {
        for i in 0..p.len() {
            let gi = g[i];
            let mi = b1 * m[i] + (1.0 - b1) * gi;
            let vi = b2 * v[i] + (1.0 - b2) * gi * gi;
            m[i] = mi;
            v[i] = vi;
            p[i] -= rate(i % stride) * (mi / bc1) / ((vi / bc2).sqrt() + eps);
        }
    });
}

impl Optimizer for GaussianAdam {
    fn step(&mut self, cloud: &mut GaussianCloud, grads: &GaussianGrads) {
        assert_eq!(cloud.len(), self.n, "optimizer state does not follow the cloud");
        assert_eq!(grads.len(), self.n, "gradients do not match the cloud");
        self.steps += 1;
        let bc1 = 1.0 - self.beta1.powi(self.steps as i32);
        let bc2 = 1.0 - self.beta2.powi(self.steps as i32);
        let (lr, k) = (self.lr, self.coeffs);
        let s = AdamStep { b1: self.beta1, b2: self.beta2, eps: self.eps, bc1, bc2 };
        let p = cloud.params_mut();
        let [gm, gs, gr, go, gsh, gmask] = &mut self.groups;
        let group = |rate: f32| move |_: usize| rate;
        adam_update(p.means.as_flattened_mut(), grads.means.as_flattened(), gm, 3, group(lr.means), s);
        adam_update(p.log_scales.as_flattened_mut(), grads.log_scales.as_flattened(), gs, 3, group(lr.log_scales), s);
        adam_update(p.rotations.as_flattened_mut(), grads.rotations.as_flattened(), gr, 4, group(lr.rotations), s);
        adam_update(p.opacity_logits, &grads.opacity_logits, go, 1, group(lr.opacity_logits), s);
        // SH: band 0 (the first 3 numbers of a Gaussian) and the rest have different rates.
        let (dc, rest) = (lr.sh_dc, lr.sh_rest);
        adam_update(p.sh.as_flattened_mut(), grads.sh.as_flattened(), gsh, 3 * k, move |j| if j < 3 { dc } else { rest }, s);
        if let Some(mask) = p.mask_logits {
            adam_update(mask, &grads.mask_logits, gmask, 1, group(lr.mask_logits), s);
        }
    }

    fn retain(&mut self, keep: &[bool]) {
        assert_eq!(keep.len(), self.n, "retain mask length");
        let strides = self.strides();
        for (g, s) in self.groups.iter_mut().zip(strides) {
            g.retain(keep, s);
        }
        self.n = keep.iter().filter(|k| **k).count();
    }

    fn append(&mut self, count: usize) {
        let strides = self.strides();
        for (g, s) in self.groups.iter_mut().zip(strides) {
            g.append(count * s);
        }
        self.n += count;
    }

    fn len(&self) -> usize {
        self.n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Gaussian, MaskMode};

    #[test]
    fn adam_descends_a_quadratic_and_follows_prune() {
        let gs: Vec<_> = (0..3).map(|i| Gaussian::isotropic([i as f32, 1.0, 2.0], 0.1, 0.5, [0.5; 3])).collect();
        let mut cloud = GaussianCloud::from_gaussians(&gs, MaskMode::Masked).unwrap();
        let lr = LearningRates {
            means: 0.05,
            log_scales: 0.0,
            rotations: 0.0,
            opacity_logits: 0.0,
            sh_dc: 0.0,
            sh_rest: 0.0,
            mask_logits: 0.0,
        };
        let mut adam = GaussianAdam::new(&cloud, lr);
        let mut grads = GaussianGrads::zeros_like(&cloud);
        for _ in 0..300 {
            grads.reset_for(&cloud);
            for (g, m) in grads.means.iter_mut().zip(cloud.means()) {
                // L = |mean|^2
                *g = m.map(|x| 2.0 * x);
            }
            adam.step(&mut cloud, &grads);
        }
        for m in cloud.means() {
            assert!(m.iter().all(|x| x.abs() < 0.05), "{m:?}");
        }
        adam.retain(&[true, false, true]);
        cloud.retain(&[true, false, true]);
        adam.append(2);
        for _ in 0..2 {
            cloud.push(&gs[0]).unwrap();
        }
        assert_eq!(adam.len(), cloud.len());
        grads.reset_for(&cloud);
        adam.step(&mut cloud, &grads);
    }

    /// The chunked, parallel update against the textbook serial one, over several chunks and
    /// SH band 1 (12 numbers a Gaussian, of which the first 3 step at the band-0 rate), two
    /// steps so that the moments carry over.
    #[test]
    fn parallel_update_equals_the_serial_definition() {
        let n = 3000;
        let gs: Vec<_> = (0..n)
            .map(|i| {
                let mut g = Gaussian::isotropic([i as f32 * 1e-3, 1.0, 2.0], 0.1, 0.5, [0.5; 3]);
                g.sh = vec![[0.1, 0.2, 0.3]; 4];
                g
            })
            .collect();
        let mut cloud = GaussianCloud::from_gaussians(&gs, MaskMode::Masked).unwrap();
        assert_eq!(cloud.coeffs(), 4);
        let lr = LearningRates { means: 0.01, log_scales: 0.02, rotations: 0.03, opacity_logits: 0.04, sh_dc: 0.05, sh_rest: 0.005, mask_logits: 0.06 };
        let mut adam = GaussianAdam::new(&cloud, lr);
        let mut grads = GaussianGrads::zeros_like(&cloud);
        let wave = |k: usize, step: usize| ((k * 7919 + step * 104729) % 1000) as f32 / 500.0 - 1.0;
        // The serial reference: (parameter, moments m and v) per number, in the cloud's order.
        let (mut sh, mut m, mut v) = (cloud.sh().as_flattened().to_vec(), vec![0.0f32; 12 * n], vec![0.0f32; 12 * n]);
        let mut means = (cloud.means().as_flattened().to_vec(), vec![0.0f32; 3 * n], vec![0.0f32; 3 * n]);
        for step in 1..=2 {
            grads.reset_for(&cloud);
            for (k, g) in grads.sh.as_flattened_mut().iter_mut().enumerate() {
                *g = wave(k, step);
            }
            for (k, g) in grads.means.as_flattened_mut().iter_mut().enumerate() {
                *g = wave(k + 1, step);
            }
            adam.step(&mut cloud, &grads);
            let (bc1, bc2) = (1.0 - 0.9f32.powi(step as i32), 1.0 - 0.999f32.powi(step as i32));
            let serial = |p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], rate: &dyn Fn(usize) -> f32| {
                for k in 0..p.len() {
                    m[k] = 0.9 * m[k] + (1.0 - 0.9) * g[k];
                    v[k] = 0.999 * v[k] + (1.0 - 0.999) * g[k] * g[k];
                    p[k] -= rate(k) * (m[k] / bc1) / ((v[k] / bc2).sqrt() + 1e-15);
                }
            };
            serial(&mut sh, &mut m, &mut v, grads.sh.as_flattened(), &|k| if k % 12 < 3 { 0.05 } else { 0.005 });
            serial(&mut means.0, &mut means.1, &mut means.2, grads.means.as_flattened(), &|_| 0.01);
        }
        assert_eq!(cloud.sh().as_flattened(), sh.as_slice(), "SH after two steps");
        assert_eq!(cloud.means().as_flattened(), means.0.as_slice(), "means after two steps");
    }
}
