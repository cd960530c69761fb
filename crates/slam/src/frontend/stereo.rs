//! Depth without a depth sensor: a photometric search along epipolar lines (a plane sweep in
//! inverse depth) between a reference keyframe and one or more source keyframes whose poses
//! tracking (or the monocular bootstrap) found.
//!
//! ## Method
//! For every requested reference pixel, inverse depths `rho` are sampled uniformly between
//! `1 / max_depth` and `1 / min_depth`, finely enough that a step moves the match by at most
//! [`StereoConfig::max_step_px`] pixels along the longest epipolar line. A hypothesis is scored
//! by the zero-mean normalised cross-correlation (ZNCC) of a `(2r + 1)^2` patch of the
//! reference with the same patch translated to the projection in each source (a fronto-parallel
//! patch under small rotation: no scaling or rotation of the patch), averaged over the sources
//! that see the point. The best sample is refined by a parabola through its neighbours.
//!
//! ## Uncertainty and acceptance
//! The cost `c = 1 - ZNCC` near its minimum is `c0 + a (rho - rho*)^2`; with cost noise at the
//! level `max(COST_NOISE_FRACTION c0, COST_NOISE_FLOOR)` the inverse-depth standard deviation is
//! `sigma_rho = sqrt(noise / a)`. A pixel gets a depth only if its patch has texture
//! (`min_texture`, the patch's standard deviation of luminance), the best ZNCC reaches
//! `min_zncc`, no other minimum farther than `UNIQUENESS_SAMPLES` samples comes within
//! `min_margin` of it (repeated texture), the minimum is not at the range's end, and
//! `sigma_rho / rho <= max_relative_sigma`.
//!
//! Conventions: `camera_from_world` poses (`T_cw`), OpenCV camera frame, pixel centres at
//! integer coordinates, luminance in `[0, 1]`.

use glam::DVec3;
use motiongs_core::{GrayImage, Intrinsics, Se3};
use rayon::prelude::*;

/// The cost noise in the uncertainty is this fraction of the best cost (most of a good match's
/// cost is the patch's perspective distortion, which does not move the minimum; the fraction
/// makes the stated sigma about twice the error on the textured-plane test), but at least
/// the floor (a perfect match has zero cost, not zero noise).
const COST_NOISE_FRACTION: f64 = 0.1;
const COST_NOISE_FLOOR: f64 = 0.005;
/// A second minimum must lie more than this many samples from the best one to count as a
/// rival match.
const UNIQUENESS_SAMPLES: usize = 3;
/// Fewest and most inverse-depth samples per pixel.
const MIN_HYPOTHESES: usize = 24;
const MAX_HYPOTHESES: usize = 384;

/// One image of the sweep and its pose.
#[derive(Debug, Clone, Copy)]
pub struct StereoView<'a> {
    /// Luminance.
    pub gray: &'a GrayImage,
    /// `T_cw`.
    pub camera_from_world: Se3,
}

/// Parameters of the sweep (see the module docs for what each decides).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoConfig {
    /// Nearest depth searched (map units).
    pub min_depth: f64,
    /// Farthest depth searched.
    pub max_depth: f64,
    /// Patch radius `r` (the patch is `(2r + 1)^2` pixels).
    pub patch_radius: usize,
    /// Largest move of the match, in source pixels, between neighbouring samples.
    pub max_step_px: f64,
    /// Smallest patch standard deviation of luminance.
    pub min_texture: f32,
    /// Smallest ZNCC of the best match.
    pub min_zncc: f64,
    /// Smallest cost gap to the best rival minimum.
    pub min_margin: f64,
    /// Largest `sigma_rho / rho` accepted.
    pub max_relative_sigma: f64,
    /// The search runs on images halved until at most this wide (patches then cover the same
    /// part of the view at every camera resolution).
    pub search_width: u32,
}

impl StereoConfig {
    /// The defaults around a scene whose median depth is `depth`: depths from `depth / 8` to
    /// `8 depth`.
    pub fn around(depth: f64) -> Self {
        Self {
            min_depth: depth / 8.0,
            max_depth: depth * 8.0,
            patch_radius: 3,
            max_step_px: 0.75,
            min_texture: 0.005,
            min_zncc: 0.6,
            min_margin: 0.02,
            max_relative_sigma: 0.3,
            search_width: 320,
        }
    }
}

/// A depth the sweep accepted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthEstimate {
    /// Depth along the reference camera's optical axis.
    pub depth: f32,
    /// Standard deviation of the inverse depth.
    pub inv_depth_sigma: f32,
}

/// Writes the reference patch at `(x, y)`, centred and normalised, into `patch`; `false`
/// (nothing usable) without enough texture or too near the border.
fn reference_patch(gray: &GrayImage, x: usize, y: usize, r: usize, min_texture: f32, patch: &mut Vec<f32>) -> bool {
    if x < r || y < r || x + r >= gray.width() as usize || y + r >= gray.height() as usize {
        return false;
    }
    patch.clear();
    for dy in 0..=2 * r {
        for dx in 0..=2 * r {
            patch.push(gray.at(x + dx - r, y + dy - r));
        }
    }
    let n = patch.len() as f32;
    let mean = patch.iter().sum::<f32>() / n;
    let var = patch.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let std = var.sqrt();
    if !(std >= min_texture) {
        return false;
    }
    let inv = 1.0 / (std * n.sqrt());
    patch.iter_mut().for_each(|v| *v = (*v - mean) * inv);
    true
}

/// Widest patch side (radius 7) that [`zncc`] samples through its per-row tables; wider
/// patches take [`zncc_per_sample`].
const MAX_TABLE_SIDE: usize = 15;
/// Rows a table may span: the patch's rows and the next (bilinear), and a spare for a floor
/// that rounding moves by one.
const MAX_TABLE_ROWS: usize = MAX_TABLE_SIDE + 2;

/// Whether the patch of radius `ri` centred at `(u, v)` lies within the pixel centres (`false`
/// for non-finite centres).
fn patch_inside(gray: &GrayImage, u: f32, v: f32, ri: f32) -> bool {
    u - ri >= 0.0 && v - ri >= 0.0 && u + ri <= (gray.width() as usize - 1) as f32 && v + ri <= (gray.height() as usize - 1) as f32
}

/// ZNCC of the normalised reference `patch` with the source patch centred at `(u, v)`.
///
/// The source patch is the reference patch translated, so its samples share their columns'
/// and rows' bilinear coordinates: they are computed once per column and row (as
/// [`GrayImage::sample`] computes them), and each source row the patch reads is interpolated
/// horizontally once. Every sample is then the same arithmetic as `sample`'s, in the same
/// order: the result is [`zncc_per_sample`]'s to the bit (a test checks it), at a fraction of
/// the cost (the depth search was about 15% of a monocular run).
fn zncc(gray: &GrayImage, u: f32, v: f32, r: usize, patch: &[f32]) -> Option<f64> {
    let side = 2 * r + 1;
    if side > MAX_TABLE_SIDE {
        return zncc_per_sample(gray, u, v, r, patch);
    }
    let ri = r as f32;
    if !patch_inside(gray, u, v, ri) {
        return None;
    }
    // (first index, second index, weight of the second), per column and per row; `None` where
    // `sample` would find the coordinate outside the image.
    let axis = |c: f32, d: usize, len: usize| {
        let x = c + d as f32 - ri;
        if !(x >= 0.0 && x <= (len - 1) as f32) {
            return None;
        }
        let x0 = x as usize;
        Some((x0, (x0 + 1).min(len - 1), x - x0 as f32))
    };
    let (mut cols, mut rows) = ([(0usize, 0usize, 0.0f32); MAX_TABLE_SIDE], [(0usize, 0usize, 0.0f32); MAX_TABLE_SIDE]);
    for d in 0..side {
        cols[d] = axis(u, d, gray.width() as usize)?;
        rows[d] = axis(v, d, gray.height() as usize)?;
    }
    let (cols, rows) = (&cols[..side], &rows[..side]);
    // Horizontal interpolation of the source rows `first_row..`, once each.
    let first_row = rows[0].0;
    let last_row = rows[side - 1].1;
    if last_row + 1 - first_row > MAX_TABLE_ROWS {
        return zncc_per_sample(gray, u, v, r, patch);
    }
    let mut table = [[0.0f32; MAX_TABLE_SIDE]; MAX_TABLE_ROWS];
    for (y, out) in (first_row..=last_row).zip(table.iter_mut()) {
        let row = &gray.data()[y * gray.width() as usize..(y + 1) * gray.width() as usize];
        for (o, &(x0, x1, fx)) in out.iter_mut().zip(cols) {
            *o = row[x0] * (1.0 - fx) + row[x1] * fx;
        }
    }
    let (mut s, mut ss, mut sp) = (0.0f32, 0.0f32, 0.0f32);
    for (&(y0, y1, fy), p) in rows.iter().zip(patch.chunks_exact(side)) {
        let (top, bottom) = (&table[y0 - first_row][..side], &table[y1 - first_row][..side]);
        for ((t, b), pv) in top.iter().zip(bottom).zip(p) {
            let q = t * (1.0 - fy) + b * fy;
            s += q;
            ss += q * q;
            sp += q * pv;
        }
    }
    zncc_from_sums(s, ss, sp, side)
}

/// [`zncc`] one bilinear [`GrayImage::sample`] at a time: the reference it must equal, and
/// the path of patches wider than its tables.
fn zncc_per_sample(gray: &GrayImage, u: f32, v: f32, r: usize, patch: &[f32]) -> Option<f64> {
    let ri = r as f32;
    if !patch_inside(gray, u, v, ri) {
        return None;
    }
    let (mut s, mut ss, mut sp) = (0.0f32, 0.0f32, 0.0f32);
    let side = 2 * r + 1;
    for dy in 0..side {
        for dx in 0..side {
            let q = gray.sample(u + dx as f32 - ri, v + dy as f32 - ri)?;
            s += q;
            ss += q * q;
            sp += q * patch[dy * side + dx];
        }
    }
    zncc_from_sums(s, ss, sp, side)
}

/// The ZNCC from the source patch's sum, sum of squares and product sum with the reference.
fn zncc_from_sums(s: f32, ss: f32, sp: f32, side: usize) -> Option<f64> {
    let n = (side * side) as f32;
    let var = ss - s * s / n;
    // `patch` has zero mean and unit norm, so sum(p q) is the covariance.
    if !(var > 1e-12) {
        return Some(0.0);
    }
    Some((sp / var.sqrt()) as f64)
}

/// Sweeps `pixels` (row-major indices into the reference image) and returns an estimate for
/// each, `None` where the checks of the module docs reject it. Images wider than
/// [`StereoConfig::search_width`] are halved (2x2 means, [`Intrinsics::downsampled`]) until
/// they are not, and each pixel takes the estimate of the coarse pixel that holds it. Parallel
/// over pixels; the result does not depend on the thread count.
pub fn sweep(reference: StereoView<'_>, sources: &[StereoView<'_>], intrinsics: &Intrinsics, pixels: &[usize], cfg: &StereoConfig) -> Vec<Option<DepthEstimate>> {
    let mut factor = 1usize;
    while reference.gray.width() as usize / factor > cfg.search_width as usize && reference.gray.width() as usize / (2 * factor) >= 2 * cfg.patch_radius + 2 && reference.gray.height() as usize / (2 * factor) >= 2 * cfg.patch_radius + 2 {
        factor *= 2;
    }
    if factor == 1 {
        return sweep_full(reference, sources, intrinsics, pixels, cfg);
    }
    let coarse_reference = reference.gray.downsampled_by_halving(factor as u32);
    let coarse_sources: Vec<GrayImage> = sources.iter().map(|s| s.gray.downsampled_by_halving(factor as u32)).collect();
    let views: Vec<StereoView<'_>> = coarse_sources.iter().zip(sources).map(|(g, s)| StereoView { gray: g, camera_from_world: s.camera_from_world }).collect();
    let k = intrinsics.downsampled(factor as u32);
    let (w, cw, ch) = (reference.gray.width() as usize, coarse_reference.width() as usize, coarse_reference.height() as usize);
    let coarse_of = |p: usize| ((p / w) / factor).min(ch - 1) * cw + ((p % w) / factor).min(cw - 1);
    let mut coarse: Vec<usize> = pixels.iter().map(|&p| coarse_of(p)).collect();
    coarse.sort_unstable();
    coarse.dedup();
    let found = sweep_full(StereoView { gray: &coarse_reference, camera_from_world: reference.camera_from_world }, &views, &k, &coarse, cfg);
    pixels.iter().map(|&p| found[coarse.binary_search(&coarse_of(p)).expect("every coarse pixel was searched")]).collect()
}

/// [`sweep`] at the images' own resolution.
fn sweep_full(reference: StereoView<'_>, sources: &[StereoView<'_>], intrinsics: &Intrinsics, pixels: &[usize], cfg: &StereoConfig) -> Vec<Option<DepthEstimate>> {
    assert!(cfg.min_depth > 0.0 && cfg.max_depth > cfg.min_depth, "stereo depth range");
    let (rho_lo, rho_hi) = (1.0 / cfg.max_depth, 1.0 / cfg.min_depth);
    let world_from_reference = reference.camera_from_world.inverse();
    let source_from_reference: Vec<Se3> = sources.iter().map(|s| s.camera_from_world * world_from_reference).collect();
    // Longest epipolar segment over the sources: f * |t| * (rho_hi - rho_lo) pixels at most.
    let f = intrinsics.fx.max(intrinsics.fy);
    let longest = source_from_reference.iter().map(|t| t.translation.length()).fold(0.0, f64::max) * f * (rho_hi - rho_lo);
    let n = ((longest / cfg.max_step_px).ceil() as usize).clamp(MIN_HYPOTHESES, MAX_HYPOTHESES);
    let step = (rho_hi - rho_lo) / (n - 1) as f64;
    let width = reference.gray.width() as usize;
    let r = cfg.patch_radius;
    pixels
        .par_iter()
        .map_init(
            || (Vec::new(), vec![0.0f64; n]),
            |(patch, costs), &p| {
                let (x, y) = (p % width, p / width);
                if !reference_patch(reference.gray, x, y, r, cfg.min_texture, patch) {
                    return None;
                }
                let ray = intrinsics.unproject(x as f64, y as f64, 1.0);
                for (j, c) in costs.iter_mut().enumerate() {
                    let rho = rho_lo + step * j as f64;
                    let point = ray / rho;
                    let (mut sum, mut seen) = (0.0, 0usize);
                    for (src, t) in sources.iter().zip(&source_from_reference) {
                        let q: DVec3 = t.act(point);
                        if !(q.z > 0.0) {
                            continue;
                        }
                        let uv = intrinsics.project(q);
                        if let Some(z) = zncc(src.gray, uv.x as f32, uv.y as f32, r, patch) {
                            sum += z;
                            seen += 1;
                        }
                    }
                    *c = if seen > 0 { 1.0 - sum / seen as f64 } else { f64::INFINITY };
                }
                best_of(costs, rho_lo, step, cfg)
            },
        )
        .collect()
}

/// The accepted minimum of one pixel's cost curve.
fn best_of(costs: &[f64], rho_lo: f64, step: f64, cfg: &StereoConfig) -> Option<DepthEstimate> {
    let (j, c0) = costs.iter().copied().enumerate().min_by(|a, b| a.1.total_cmp(&b.1))?;
    if !(1.0 - c0 >= cfg.min_zncc) || j == 0 || j + 1 == costs.len() {
        return None;
    }
    // A rival: the best local minimum away from the winner.
    let rival = (1..costs.len() - 1)
        .filter(|&k| k.abs_diff(j) > UNIQUENESS_SAMPLES && costs[k] <= costs[k - 1] && costs[k] <= costs[k + 1])
        .map(|k| costs[k])
        .fold(f64::INFINITY, f64::min);
    if !(rival - c0 >= cfg.min_margin) {
        return None;
    }
    let (cm, cp) = (costs[j - 1], costs[j + 1]);
    let curvature = cm + cp - 2.0 * c0;
    if !(curvature > 0.0) {
        return None;
    }
    let offset = (0.5 * (cm - cp) / curvature).clamp(-0.5, 0.5);
    let rho = rho_lo + step * (j as f64 + offset);
    // c ~ c0 + a (rho - rho*)^2 with a = curvature / (2 step^2).
    let a = curvature / (2.0 * step * step);
    let sigma = ((COST_NOISE_FRACTION * c0).max(COST_NOISE_FLOOR) / a).sqrt();
    if !(rho > 0.0 && sigma / rho <= cfg.max_relative_sigma) {
        return None;
    }
    Some(DepthEstimate { depth: (1.0 / rho) as f32, inv_depth_sigma: sigma as f32 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use motiongs_core::So3;

    /// A textured plane at depth `z` seen by a camera at the origin, rendered analytically into
    /// the camera `camera_from_world`.
    fn plane_image(k: &Intrinsics, camera_from_world: Se3, z: f64) -> GrayImage {
        let world_from_camera = camera_from_world.inverse();
        let (w, h) = (k.width as usize, k.height as usize);
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                // Intersect the pixel's ray with the plane Z = z of the world.
                let o = world_from_camera.translation;
                let d = world_from_camera.rotation.act(k.unproject(x as f64, y as f64, 1.0));
                let s = (z - o.z) / d.z;
                let p = o + d * s;
                let v = 0.3 + 0.4 * value_noise(30.0 * p.x, 30.0 * p.y) + 0.2 * value_noise(70.0 * p.x + 5.0, 70.0 * p.y);
                data.push(v as f32);
            }
        }
        GrayImage::from_vec(w as u32, h as u32, data).expect("sized")
    }

    /// Lattice noise in [0, 1]: hashed values at integer points, bilinearly interpolated.
    fn value_noise(x: f64, y: f64) -> f64 {
        let hash = |i: i64, j: i64| {
            let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
            h ^= h >> 31;
            h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
            (h >> 11) as f64 / (1u64 << 53) as f64
        };
        let (i, j) = (x.floor() as i64, y.floor() as i64);
        let (fx, fy) = (x - x.floor(), y - y.floor());
        let top = hash(i, j) * (1.0 - fx) + hash(i + 1, j) * fx;
        let bottom = hash(i, j + 1) * (1.0 - fx) + hash(i + 1, j + 1) * fx;
        top * (1.0 - fy) + bottom * fy
    }

    fn intrinsics() -> Intrinsics {
        Intrinsics { width: 96, height: 72, fx: 80.0, fy: 80.0, cx: 47.5, cy: 35.5 }
    }

    #[test]
    fn the_sweep_recovers_the_depth_of_a_textured_plane() {
        let k = intrinsics();
        let z = 2.0;
        let reference_pose = Se3::IDENTITY;
        // The source camera 12 cm to the right, turned slightly.
        let source_pose = Se3::new(So3::exp(DVec3::new(0.01, -0.02, 0.005)), DVec3::new(-0.12, 0.01, 0.02));
        let (a, b) = (plane_image(&k, reference_pose, z), plane_image(&k, source_pose, z));
        let pixels: Vec<usize> = (0..96 * 72).step_by(7).collect();
        let cfg = StereoConfig::around(1.5);
        let out = sweep(
            StereoView { gray: &a, camera_from_world: reference_pose },
            &[StereoView { gray: &b, camera_from_world: source_pose }],
            &k,
            &pixels,
            &cfg,
        );
        let found: Vec<(usize, DepthEstimate)> = pixels.iter().zip(&out).filter_map(|(p, e)| e.map(|e| (*p, e))).collect();
        assert!(found.len() * 2 > pixels.len(), "only {} of {} pixels accepted", found.len(), pixels.len());
        let mut errors: Vec<f64> = found.iter().map(|(_, e)| (e.depth as f64 - z).abs() / z).collect();
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        let p95 = errors[errors.len() * 95 / 100];
        assert!(median < 0.025 && p95 < 0.06, "relative depth errors: median {median}, 95th percentile {p95}");
        // The stated uncertainty is of the size of the error, not far below it.
        let sigma_median = {
            let mut s: Vec<f64> = found.iter().map(|(_, e)| e.inv_depth_sigma as f64 * z).collect();
            s.sort_by(f64::total_cmp);
            s[s.len() / 2]
        };
        assert!(sigma_median > 0.2 * median && sigma_median < 0.1, "relative sigma {sigma_median} against error {median}");
    }

    /// The tabled ZNCC is the per-sample one to the bit, at sub-pixel centres (with positions
    /// where `u + d - r` rounds across a power of two), at the borders and outside them.
    #[test]
    fn the_tabled_zncc_is_the_per_sample_one() {
        let (w, h) = (150usize, 140usize);
        let data: Vec<f32> = (0..w * h).map(|i| value_noise(0.37 * (i % w) as f64, 0.41 * (i / w) as f64) as f32).collect();
        let gray = GrayImage::from_vec(w as u32, h as u32, data).expect("sized");
        let mut rng = motiongs_core::SplitMix64::new(9);
        let (mut compared, mut inside, mut mismatches) = (0, 0, Vec::new());
        for r in [1usize, 3, 5] {
            let mut patch = Vec::new();
            assert!(reference_patch(&gray, 70, 60, r, 0.0, &mut patch));
            let mut centres: Vec<(f32, f32)> = (0..4000).map(|_| (rng.range(-2.0, w as f64 + 1.0) as f32, rng.range(-2.0, h as f64 + 1.0) as f32)).collect();
            // Just below 128 and 64, so that some samples of the patch round across them.
            centres.extend([(128.0 - r as f32 - 1e-5, 64.0 - 3e-6), (64.0 - r as f32 + 1e-5, 128.0 - r as f32 - 7e-6)]);
            // The exact borders.
            centres.extend([(r as f32, r as f32), ((w - 1 - r) as f32, (h - 1 - r) as f32), ((w - 1 - r) as f32 + 1e-4, 50.0)]);
            for (u, v) in centres {
                let (a, b) = (zncc(&gray, u, v, r, &patch), zncc_per_sample(&gray, u, v, r, &patch));
                compared += 1;
                inside += a.is_some() as usize;
                if a.map(f64::to_bits) != b.map(f64::to_bits) {
                    mismatches.push(format!("r {r} at ({u}, {v}): {a:?} vs {b:?}"));
                }
            }
        }
        assert!(mismatches.is_empty(), "{} of {compared} differ:\n{}", mismatches.len(), mismatches.join("\n"));
        assert!(inside * 2 > compared, "only {inside} of {compared} centres were inside the image");
    }

    #[test]
    fn a_flat_image_and_a_wrong_pose_give_no_depth() {
        let k = intrinsics();
        let flat = GrayImage::from_vec(96, 72, vec![0.5; 96 * 72]).expect("sized");
        let pixels: Vec<usize> = (0..96 * 72).step_by(5).collect();
        let cfg = StereoConfig::around(2.0);
        let pose = Se3::new(So3::IDENTITY, DVec3::new(-0.1, 0.0, 0.0));
        let out = sweep(StereoView { gray: &flat, camera_from_world: Se3::IDENTITY }, &[StereoView { gray: &flat, camera_from_world: pose }], &k, &pixels, &cfg);
        assert!(out.iter().all(Option::is_none), "untextured pixels must not get a depth");
        // Textured images, but the source's pose is off by a vertical shift (6 px at this
        // depth) the epipolar search cannot absorb: almost nothing matches.
        let a = plane_image(&k, Se3::IDENTITY, 2.0);
        let b = plane_image(&k, pose, 2.0);
        let wrong = Se3::new(So3::IDENTITY, DVec3::new(-0.1, 0.15, 0.0));
        let out = sweep(StereoView { gray: &a, camera_from_world: Se3::IDENTITY }, &[StereoView { gray: &b, camera_from_world: wrong }], &k, &pixels, &cfg);
        let accepted = out.iter().filter(|e| e.is_some()).count();
        assert!(accepted * 10 < pixels.len(), "{accepted} of {} accepted with a wrong pose", pixels.len());
    }
}

#[cfg(test)]
mod room_tests {
    use super::*;
    use motiongs_core::{Dataset, SyntheticConfig};

    /// On the synthetic room with its true poses (frames 0 and 8, about 8 cm apart) most
    /// pixels get a depth, and most of those are right; the rest are occlusion edges and
    /// smooth walls.
    #[test]
    fn the_sweep_on_the_room_with_true_poses() {
        let seq = SyntheticConfig { width: 320, height: 240, frames: 9, ..Default::default() }.generate().unwrap();
        let k = seq.camera();
        let (f0, f8) = (seq.frame(0).unwrap(), seq.frame(8).unwrap());
        let (p0, p8) = (f0.gt_world_from_camera.unwrap().inverse(), f8.gt_world_from_camera.unwrap().inverse());
        let (g0, g8) = (GrayImage::from_rgb(&f0.rgb), GrayImage::from_rgb(&f8.rgb));
        let pixels: Vec<usize> = (0..320 * 240).step_by(8).collect();
        let out = sweep(StereoView { gray: &g0, camera_from_world: p0 }, &[StereoView { gray: &g8, camera_from_world: p8 }], &k, &pixels, &StereoConfig::around(2.0));
        let d = f0.depth.as_ref().unwrap().data();
        let mut errs: Vec<f64> = pixels.iter().zip(&out).filter_map(|(&p, e)| e.map(|e| ((e.depth - d[p]) / d[p]).abs() as f64)).collect();
        errs.sort_by(f64::total_cmp);
        let n = errs.len();
        let (median, wrong) = (errs[n / 2], errs.iter().filter(|&&e| e > 0.1).count() as f64 / n as f64);
        assert!(n * 2 > pixels.len() && median < 0.03 && wrong < 0.2, "accepted {n} of {}, median relative error {median}, {wrong} off by over 10%", pixels.len());
    }
}
