//! Map growth: new Gaussians back-projected where the map does not explain an information
//! keyframe yet, from the sensor's depth (RGB-D) or the epipolar depth search (monocular).

use super::Mapper;
use crate::Mode;
use crate::SlamError;
use crate::stereo::{self, DepthEstimate, StereoConfig, StereoView};
use motiongs_core::GrayImage;
use glam::Vec3;
use motiongs_core::metrics::upper_median;
use motiongs_core::{DepthImage, Gaussian, GaussianCloud, MaskMode, Optimizer, Rasterizer, SH_C0, Se3, logit};
use std::collections::HashMap;

/// Monocular depth search: an earlier keyframe is a source when its baseline to the new
/// keyframe, relative to the scene's median depth, lies in this range (too short: no depth
/// resolution; too long: the views differ too much for a fronto-parallel patch).
const STEREO_BASELINE_RATIO: (f64, f64) = (0.01, 0.5);

/// Monocular: the depth search also runs on every this-many-th pixel of each row and column,
/// for the keyframe's depth term.
const DEPTH_TERM_STRIDE: usize = 4;

/// Monocular growth: relative jitter of the depth given to pixels the search rejected.
const FALLBACK_DEPTH_JITTER: f32 = 0.2;

/// Monocular growth: a rejected pixel takes the rendered depth where the map covers it at
/// least this much.
const FALLBACK_RENDERED_OPACITY: f32 = 0.1;

/// A point the map grows a Gaussian at.
struct GrowthPoint {
    position: Vec3,
    colour: [f32; 3],
    /// Its depth in the keyframe (m) and that depth's standard deviation (0: measured by the
    /// sensor; infinite: a fallback guess).
    depth: f32,
    depth_sigma: f32,
}

/// Pixels of a keyframe to world points.
struct BackProjection {
    world_from_camera: Se3,
    intrinsics: motiongs_core::Intrinsics,
    width: usize,
}

impl BackProjection {
    /// Pixel `i` (row-major) at depth `z` in the world.
    fn point(&self, i: usize, z: f32) -> Vec3 {
        let (u, v) = ((i % self.width) as f64, (i / self.width) as f64);
        self.world_from_camera.act(self.intrinsics.unproject(u, v, z as f64)).as_vec3()
    }
}

/// Pixel `i`'s colour in interleaved RGB `rgb`.
fn colour(rgb: &[f32], i: usize) -> [f32; 3] {
    [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]
}

impl<R: Rasterizer> Mapper<R> {
    pub(super) fn median_depth(&self, idx: usize) -> Option<f32> {
        let kf = &self.keyframes[idx];
        let mut d: Vec<f32> = kf.depth.as_ref()?.data().iter().copied().filter(|z| DepthImage::is_valid(*z)).collect();
        if d.is_empty() {
            return None;
        }
        upper_median(&mut d, f32::total_cmp)
    }

    /// Monocular: depths of keyframe `idx` at `pixels` by the epipolar search
    /// ([`crate::stereo`]) against its stereo partner and up to `mono_stereo_sources` earlier
    /// keyframes at a usable baseline, newest first. `scene_depth` centres the search range.
    pub(super) fn search_depths(&self, idx: usize, pixels: &[usize], scene_depth: f32) -> Vec<Option<DepthEstimate>> {
        let kf = &self.keyframes[idx];
        let centre = kf.camera_from_world.inverse().translation;
        let depth = scene_depth as f64;
        let mut images: Vec<(GrayImage, Se3)> = Vec::new();
        if let Some(p) = &kf.stereo_partner {
            images.push((GrayImage::from_rgb(&p.rgb), p.camera_from_world));
        }
        for other in self.keyframes[..idx].iter().rev() {
            if images.len() >= self.cfg.mono_stereo_sources + usize::from(kf.stereo_partner.is_some()) {
                break;
            }
            let ratio = (other.camera_from_world.inverse().translation - centre).length() / depth;
            if ratio >= STEREO_BASELINE_RATIO.0 && ratio <= STEREO_BASELINE_RATIO.1 {
                images.push((GrayImage::from_rgb(&other.rgb), other.camera_from_world));
            }
        }
        if images.is_empty() {
            return vec![None; pixels.len()];
        }
        let reference = GrayImage::from_rgb(&kf.rgb);
        let sources: Vec<StereoView<'_>> = images.iter().map(|(g, pose)| StereoView { gray: g, camera_from_world: *pose }).collect();
        stereo::sweep(StereoView { gray: &reference, camera_from_world: kf.camera_from_world }, &sources, &self.intrinsics, pixels, &StereoConfig { search_width: self.cfg.mono_search_width, ..StereoConfig::around(depth) })
    }

    /// Back-projects new Gaussians where the map does not explain keyframe `idx` yet.
    pub(super) fn grow(&mut self, idx: usize) -> Result<(), SlamError> {
        let view = self.view_of(&self.keyframes[idx]);
        self.raster.forward(&view, &self.cloud, &mut self.out).map_err(SlamError::raster)?;
        let kf = &self.keyframes[idx];
        let (w, h) = (self.intrinsics.width as usize, self.intrinsics.height as usize);
        let at = BackProjection { world_from_camera: kf.camera_from_world.inverse(), intrinsics: self.intrinsics, width: w };
        let points = match (kf.depth.is_some(), self.mode) {
            (true, Mode::Rgbd) => {
                // Lent out for the search (no copy), put back after.
                let depth = self.keyframes[idx].depth.take().expect("the keyframe has depth");
                let points = self.sensor_growth(idx, &depth, &at);
                self.keyframes[idx].depth = Some(depth);
                points
            }
            _ => {
                // Monocular: depth around the median rendered depth (or the configured prior).
                let mut rd: Vec<f32> = (0..w * h).filter(|&i| self.out.opacity[i] > 0.5).map(|i| self.out.depth[i] / self.out.opacity[i]).collect();
                let mono_depth = upper_median(&mut rd, f32::total_cmp).unwrap_or(self.cfg.mono_initial_depth);
                self.searched_growth(idx, mono_depth, &at)
            }
        };
        if points.is_empty() {
            return Ok(());
        }
        self.add_grown(&points)
    }

    /// RGB-D growth: the sampled pixels with valid sensor depth where the render is not opaque
    /// or its depth is off by more than `mapping.grow_depth_ratio` times the median error.
    fn sensor_growth(&mut self, idx: usize, depth: &DepthImage, at: &BackProjection) -> Vec<GrowthPoint> {
        let n = self.out.opacity.len();
        // Depth error statistics where both exist.
        let mut errs: Vec<f32> = Vec::new();
        for i in 0..n {
            let (o, z) = (self.out.opacity[i], depth.data()[i]);
            if o > 0.5 && DepthImage::is_valid(z) {
                errs.push((self.out.depth[i] / o - z).abs());
            }
        }
        let median_err = upper_median(&mut errs, f32::total_cmp).unwrap_or(f32::INFINITY);
        self.keyframes[idx].estimated_depth = None;
        let step = self.cfg.subsample.max(1);
        let rgb = self.keyframes[idx].rgb.data();
        let mut points = Vec::new();
        for i in 0..n {
            if self.rng.below(step) != 0 {
                continue;
            }
            let o = self.out.opacity[i];
            let z = depth.data()[i];
            if !DepthImage::is_valid(z) {
                continue;
            }
            let err = if o > 0.5 { (self.out.depth[i] / o - z).abs() } else { f32::INFINITY };
            if !(o < self.cfg.grow_opacity || err > self.cfg.grow_depth_ratio * median_err) {
                continue;
            }
            points.push(GrowthPoint { position: at.point(i, z), colour: colour(rgb, i), depth: z, depth_sigma: 0.0 });
        }
        points
    }

    /// Monocular growth: the depth search runs on the growth candidates (sampled pixels the
    /// render leaves transparent) and a regular grid (the keyframe's depth term, kept as its
    /// estimated depth); only candidates grow, at the found depth or, without one, at the
    /// rendered (or typical found) depth with jitter and an infinite uncertainty.
    fn searched_growth(&mut self, idx: usize, mono_depth: f32, at: &BackProjection) -> Vec<GrowthPoint> {
        let (w, h) = (self.intrinsics.width as usize, self.intrinsics.height as usize);
        let step = self.cfg.subsample.max(1);
        // `candidates` index into `searched`.
        let mut candidates = Vec::new();
        let mut searched = Vec::new();
        for i in 0..w * h {
            let grows = self.rng.below(step) == 0 && self.out.opacity[i] < self.cfg.grow_opacity;
            if grows {
                candidates.push(searched.len());
            }
            if grows || ((i % w) % DEPTH_TERM_STRIDE == 0 && (i / w) % DEPTH_TERM_STRIDE == 0) {
                searched.push(i);
            }
        }
        let all = self.search_depths(idx, &searched, mono_depth);
        let mut estimated = DepthImage::new(w as u32, h as u32);
        for (&i, e) in searched.iter().zip(&all) {
            if let Some(e) = e {
                estimated.data_mut()[i] = e.depth;
            }
        }
        let mut found: Vec<f32> = all.iter().flatten().map(|e| e.depth).collect();
        let typical = upper_median(&mut found, f32::total_cmp).unwrap_or(mono_depth);
        self.stats.depth_searched += searched.len();
        self.stats.depth_found += all.iter().filter(|e| e.is_some()).count();
        self.keyframes[idx].estimated_depth = (!found.is_empty()).then_some(estimated);
        let rgb = self.keyframes[idx].rgb.data();
        let mut points = Vec::new();
        for &k in &candidates {
            let i = searched[k];
            let o = self.out.opacity[i];
            let (z, sigma_z) = match all[k] {
                Some(e) => (e.depth, e.depth * e.depth * e.inv_depth_sigma),
                None => {
                    let base = if o > FALLBACK_RENDERED_OPACITY { self.out.depth[i] / o } else { typical };
                    (base * (1.0 + FALLBACK_DEPTH_JITTER * (self.rng.uniform() - 0.5)), f32::INFINITY)
                }
            };
            points.push(GrowthPoint { position: at.point(i, z), colour: colour(rgb, i), depth: z, depth_sigma: sigma_z });
        }
        points
    }

    /// Adds isotropic Gaussians at `points`, sized by the mean distance to their 3 nearest
    /// neighbours (capped at 4 pixel footprints; an uncertain depth starts larger).
    fn add_grown(&mut self, points: &[GrowthPoint]) -> Result<(), SlamError> {
        let step = self.cfg.subsample.max(1);
        let nn = knn_mean_distance(&points.iter().map(|p| p.position).collect::<Vec<_>>(), 3);
        let fallback = |z: f32| z / self.intrinsics.fx as f32 * (step as f32).sqrt();
        let mut added = GaussianCloud::new(0, if self.cloud.mask_logits().is_some() { MaskMode::Masked } else { MaskMode::Unmasked });
        for (p, d) in points.iter().zip(&nn) {
            let (c, z) = (&p.colour, &p.depth);
            let sigma = if d.is_finite() && *d > 0.0 { d.min(4.0 * fallback(*z)) } else { fallback(*z) };
            // An uncertain depth starts as a larger Gaussian (up to the same cap).
            let sigma = sigma.max(p.depth_sigma.min(4.0 * fallback(*z)));
            let mut g = Gaussian::isotropic(p.position.to_array(), sigma.max(1e-4), 0.5, *c);
            g.sh = vec![c.map(|x| (x - 0.5) / SH_C0)];
            g.mask_logit = logit(0.73);
            added.push(&g)?;
        }
        let n = added.len();
        self.cloud.append(&added)?;
        self.adam.append(n);
        self.grad_accum.resize(self.cloud.len(), 0.0);
        self.grad_count.resize(self.cloud.len(), 0);
        self.max_radius.resize(self.cloud.len(), 0.0);
        self.stats.grown += n;
        Ok(())
    }
}

/// Mean distance of each point to its `k` nearest neighbours (a voxel hash; `INFINITY` for a
/// point alone).
pub fn knn_mean_distance(points: &[Vec3], k: usize) -> Vec<f32> {
    if points.len() < 2 {
        return vec![f32::INFINITY; points.len()];
    }
    // Cell size from the bounding box and count: about 2 points a cell on a surface.
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for p in points {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    let ext = (hi - lo).max(Vec3::splat(1e-6));
    let area = ext.x * ext.y + ext.y * ext.z + ext.x * ext.z;
    let cell = (2.0 * area / points.len() as f32).sqrt().max(1e-5);
    let key = |p: Vec3| {
        let q = ((p - lo) / cell).floor();
        (q.x as i32, q.y as i32, q.z as i32)
    };
    let mut grid: HashMap<(i32, i32, i32), Vec<u32>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        grid.entry(key(*p)).or_default().push(i as u32);
    }
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let c = key(*p);
            let mut best = vec![f32::INFINITY; k];
            for ring in 1i32..4 {
                for dz in -ring..=ring {
                    for dy in -ring..=ring {
                        for dx in -ring..=ring {
                            // Only the shell: inner cells were searched by the smaller rings.
                            if dx.abs().max(dy.abs()).max(dz.abs()) != ring && ring > 1 {
                                continue;
                            }
                            if let Some(ids) = grid.get(&(c.0 + dx, c.1 + dy, c.2 + dz)) {
                                for &j in ids {
                                    if j as usize != i {
                                        let d = p.distance(points[j as usize]);
                                        if d < best[k - 1] && !best.contains(&d) {
                                            best[k - 1] = d;
                                            best.sort_by(f32::total_cmp);
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
                if best[k - 1] <= ring as f32 * cell {
                    break;
                }
            }
            let found: Vec<f32> = best.into_iter().filter(|d| d.is_finite()).collect();
            if found.is_empty() { f32::INFINITY } else { found.iter().sum::<f32>() / found.len() as f32 }
        })
        .collect()
}
