//! The weight-free default feature network: normalised multi-scale intensity and gradient
//! descriptors, deterministic, no file needed.

use crate::{FeatureError, FeatureMap, FeatureNet, cells_of};
use motiongs_core::RgbImage;
use rayon::prelude::*;

/// Descriptor of each 1/8 cell, sampled around its centre from a smoothed grey image:
/// - fine scale (Gaussian blur sigma 2 px): intensity, x gradient and y gradient on a 4x4 grid
///   spaced 4 px (48 values);
/// - coarse scale (sigma 4 px): intensity on a 4x4 grid spaced 8 px (16 values).
///
/// Intensity groups are made zero-mean (brightness invariance) and the whole 64-vector has unit
/// norm, so that `<f1, f2>` is a cosine similarity. Smooth in the sub-cell shift, which is what
/// the soft-argmax of [`crate::estimate_flow`] needs.
#[derive(Debug, Default, Clone)]
pub struct GradientFeatures {
    gray: Vec<f32>,
    fine: Vec<f32>,
    coarse: Vec<f32>,
    tmp: Vec<f32>,
}

/// Channels of [`GradientFeatures`].
pub const GRADIENT_FEATURE_DIM: usize = 64;

fn gaussian_taps(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as i32;
    let mut w: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let s: f32 = w.iter().sum();
    w.iter_mut().for_each(|x| *x /= s);
    w
}

/// Separable blur with clamped borders.
fn blur(src: &[f32], w: usize, h: usize, sigma: f32, tmp: &mut Vec<f32>, dst: &mut Vec<f32>) {
    let taps = gaussian_taps(sigma);
    let r = (taps.len() / 2) as isize;
    tmp.resize(w * h, 0.0);
    dst.resize(w * h, 0.0);
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let s = &src[y * w..(y + 1) * w];
        for x in 0..w {
            let mut acc = 0.0;
            for (k, t) in taps.iter().enumerate() {
                let xx = (x as isize + k as isize - r).clamp(0, w as isize - 1) as usize;
                acc += t * s[xx];
            }
            row[x] = acc;
        }
    });
    let tmp = &*tmp;
    dst.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let mut acc = 0.0;
            for (k, t) in taps.iter().enumerate() {
                let yy = (y as isize + k as isize - r).clamp(0, h as isize - 1) as usize;
                acc += t * tmp[yy * w + x];
            }
            row[x] = acc;
        }
    });
}

fn sample(img: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let a = img[y0 * w + x0] * (1.0 - fx) + img[y0 * w + x1] * fx;
    let b = img[y1 * w + x0] * (1.0 - fx) + img[y1 * w + x1] * fx;
    a * (1.0 - fy) + b * fy
}

impl FeatureNet for GradientFeatures {
    fn name(&self) -> &str {
        "gradient (weight-free)"
    }

    fn dim(&self) -> usize {
        GRADIENT_FEATURE_DIM
    }

    fn extract(&mut self, image: &RgbImage, out: &mut FeatureMap) -> Result<(), FeatureError> {
        let (cw, ch) = cells_of(image.width(), image.height())?;
        let (w, h) = (image.width() as usize, image.height() as usize);
        self.gray.clear();
        self.gray.extend(image.data().chunks_exact(3).map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]));
        blur(&self.gray, w, h, 2.0, &mut self.tmp, &mut self.fine);
        blur(&self.gray, w, h, 4.0, &mut self.tmp, &mut self.coarse);
        out.reset(cw, ch, GRADIENT_FEATURE_DIM);
        let (fine, coarse) = (&self.fine, &self.coarse);
        const OFF: [f32; 4] = [-1.5, -0.5, 0.5, 1.5];
        out.data.par_chunks_mut(GRADIENT_FEATURE_DIM).enumerate().for_each(|(c, f)| {
            let (cx, cy) = ((c % cw) as f32 * 8.0 + 3.5, (c / cw) as f32 * 8.0 + 3.5);
            for (j, oy) in OFF.iter().enumerate() {
                for (i, ox) in OFF.iter().enumerate() {
                    let k = j * 4 + i;
                    let (x, y) = (cx + 4.0 * ox, cy + 4.0 * oy);
                    f[k] = sample(fine, w, h, x, y);
                    f[16 + k] = 0.5 * (sample(fine, w, h, x + 1.0, y) - sample(fine, w, h, x - 1.0, y)) * 4.0;
                    f[32 + k] = 0.5 * (sample(fine, w, h, x, y + 1.0) - sample(fine, w, h, x, y - 1.0)) * 4.0;
                    f[48 + k] = sample(coarse, w, h, cx + 8.0 * ox, cy + 8.0 * oy);
                }
            }
            for group in [0usize, 48] {
                let m = f[group..group + 16].iter().sum::<f32>() / 16.0;
                f[group..group + 16].iter_mut().for_each(|x| *x -= m);
            }
            let n = f.iter().map(|x| x * x).sum::<f32>().sqrt();
            let inv = 1.0 / (n + 1e-4);
            f.iter_mut().for_each(|x| *x *= inv);
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_cropping_and_unit_norm() {
        let mut img = RgbImage::new(37, 20);
        for (i, x) in img.data_mut().iter_mut().enumerate() {
            *x = ((i * 7919) % 97) as f32 / 97.0;
        }
        let mut net = GradientFeatures::default();
        let mut f = FeatureMap::default();
        net.extract(&img, &mut f).unwrap();
        assert_eq!(f.shape(), (4, 2, 64)); // 37 -> 4 cells (5 columns cropped), 20 -> 2
        for y in 0..2 {
            for x in 0..4 {
                let n: f32 = f.cell(x, y).iter().map(|v| v * v).sum();
                assert!((n - 1.0).abs() < 1e-3, "{n}");
            }
        }
        assert!(matches!(net.extract(&RgbImage::new(7, 20), &mut f), Err(FeatureError::ImageTooSmall { .. })));
    }

    #[test]
    fn brightness_change_barely_moves_features() {
        let mut img = RgbImage::new(32, 32);
        for (i, x) in img.data_mut().iter_mut().enumerate() {
            let p = i / 3;
            *x = 0.5 + 0.3 * ((p % 32) as f32 * 0.4).sin() * ((p / 32) as f32 * 0.3).cos();
        }
        let mut bright = img.clone();
        bright.data_mut().iter_mut().for_each(|x| *x += 0.1);
        let mut net = GradientFeatures::default();
        let (mut a, mut b) = (FeatureMap::default(), FeatureMap::default());
        net.extract(&img, &mut a).unwrap();
        net.extract(&bright, &mut b).unwrap();
        let dot: f32 = a.cell(1, 1).iter().zip(b.cell(1, 1)).map(|(x, y)| x * y).sum();
        assert!(dot > 0.999, "{dot}");
    }
}
