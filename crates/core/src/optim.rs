//! Optimizers of the Gaussian parameters.
//!
//! The [`Optimizer`] trait lets the mapping code stay independent of the update rule; its
//! state is per Gaussian and must follow the cloud when Gaussians are pruned or added.
//! [`GaussianAdam`] is Adam (Kingma & Ba) with one learning rate per parameter group, the
//! optimizer of 3DGS.

use crate::{GaussianCloud, GaussianGrads};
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
        for buf in [&mut self.m, &mut self.v] {
            let mut w = 0;
            for (i, &k) in keep.iter().enumerate() {
                if k {
                    buf.copy_within(i * stride..(i + 1) * stride, w * stride);
                    w += 1;
                }
            }
            buf.truncate(w * stride);
        }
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

fn adam_update(p: &mut [f32], g: &[f32], mo: &mut Moments, lr: f32, b1: f32, b2: f32, eps: f32, bc1: f32, bc2: f32) {
    for i in 0..p.len() {
        let gi = g[i];
        let m = b1 * mo.m[i] + (1.0 - b1) * gi;
        let v = b2 * mo.v[i] + (1.0 - b2) * gi * gi;
        mo.m[i] = m;
        mo.v[i] = v;
        let mhat = m / bc1;
        let vhat = v / bc2;
        p[i] -= lr * mhat / (vhat.sqrt() + eps);
    }
}

impl Optimizer for GaussianAdam {
    fn step(&mut self, cloud: &mut GaussianCloud, grads: &GaussianGrads) {
        assert_eq!(cloud.len(), self.n, "optimizer state does not follow the cloud");
        assert_eq!(grads.len(), self.n, "gradients do not match the cloud");
        self.steps += 1;
        let bc1 = 1.0 - self.beta1.powi(self.steps as i32);
        let bc2 = 1.0 - self.beta2.powi(self.steps as i32);
        let (b1, b2, eps, lr, k) = (self.beta1, self.beta2, self.eps, self.lr, self.coeffs);
        let p = cloud.params_mut();
        let [gm, gs, gr, go, gsh, gmask] = &mut self.groups;
        adam_update(p.means.as_flattened_mut(), grads.means.as_flattened(), gm, lr.means, b1, b2, eps, bc1, bc2);
        adam_update(p.log_scales.as_flattened_mut(), grads.log_scales.as_flattened(), gs, lr.log_scales, b1, b2, eps, bc1, bc2);
        adam_update(p.rotations.as_flattened_mut(), grads.rotations.as_flattened(), gr, lr.rotations, b1, b2, eps, bc1, bc2);
        adam_update(p.opacity_logits, &grads.opacity_logits, go, lr.opacity_logits, b1, b2, eps, bc1, bc2);
        // SH: band 0 and the rest have different rates; update per Gaussian slice.
        let sh = p.sh.as_flattened_mut();
        let gsh_flat = grads.sh.as_flattened();
        let per = 3 * k;
        for i in 0..self.n {
            for j in 0..per {
                let idx = i * per + j;
                let g = gsh_flat[idx];
                let m = b1 * gsh.m[idx] + (1.0 - b1) * g;
                let v = b2 * gsh.v[idx] + (1.0 - b2) * g * g;
                gsh.m[idx] = m;
                gsh.v[idx] = v;
                let rate = if j < 3 { lr.sh_dc } else { lr.sh_rest };
                sh[idx] -= rate * (m / bc1) / ((v / bc2).sqrt() + eps);
            }
        }
        if let Some(mask) = p.mask_logits {
            adam_update(mask, &grads.mask_logits, gmask, lr.mask_logits, b1, b2, eps, bc1, bc2);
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
}
