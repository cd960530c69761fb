//! The monocular bootstrap: the first keyframe's geometry from two views before any map
//! exists.
//!
//! Corners (Shi-Tomasi) of the first frame are followed frame to frame by pyramidal
//! Lucas-Kanade with a forward-backward check. Once the tracks hold enough parallax, the
//! relative pose of the reference and the current frame comes from the essential matrix
//! (normalised eight-point inside RANSAC on the Sampson distance, then the decomposition whose
//! triangulated points lie in front of both cameras). Its translation is scaled so that the
//! median triangulated depth is `mapping.mono_initial_depth`: that fixes the map's scale once;
//! later geometry is placed by [`crate::stereo`] against tracked poses, so it inherits it.
//!
//! Conventions: normalised image coordinates `K^-1 (u, v, 1)`; the relative pose is
//! `current_from_reference` (`x_cur = R x_ref + t`), and `E = [t]x R`.

use super::lk::{FORWARD_BACKWARD_PX, Pyramid, corners, lk_track};
use motiongs_core::GrayImage;
use faer::Mat;
use glam::{DMat3, DVec2, DVec3};
use motiongs_core::metrics::upper_median;
use motiongs_core::{Intrinsics, Se3, So3, SplitMix64};

/// RANSAC iterations and the Sampson threshold in pixels.
const RANSAC_ITERATIONS: usize = 400;
const RANSAC_THRESHOLD_PX: f64 = 1.0;
/// Fewest inliers an initialisation accepts, and their smallest fraction of the live tracks.
pub(crate) const MIN_INLIERS: usize = 40;
const MIN_INLIER_FRACTION: f64 = 0.6;
/// Fraction of the inliers that must triangulate in front of both cameras.
const MIN_CHEIRALITY_FRACTION: f64 = 0.9;
/// Levenberg-Marquardt iterations of the two-view refinement.
const REFINE_ITERATIONS: usize = 20;

/// What the bootstrap found: the current frame's pose relative to the reference, scaled.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TwoViewPose {
    /// `T_{cur, ref}`, translation scaled to the configured median depth.
    pub current_from_reference: Se3,
    /// Median parallax of the inliers (degrees).
    pub parallax_deg: f64,
    /// RANSAC inliers.
    pub inliers: usize,
}

/// Feature tracks from the reference frame to the newest frame.
pub(crate) struct Bootstrap {
    intrinsics: Intrinsics,
    reference: Vec<DVec2>,
    current: Vec<DVec2>,
    first: Pyramid,
    rng: SplitMix64,
}

impl Bootstrap {
    /// Starts tracks at the corners of the reference frame.
    pub fn new(reference: GrayImage, intrinsics: Intrinsics, seed: u64) -> Self {
        let points = corners(&reference);
        Self { intrinsics, current: points.clone(), reference: points, first: Pyramid::new(reference), rng: SplitMix64::new(seed) }
    }

    /// Tracks alive.
    pub fn tracks(&self) -> usize {
        self.reference.len()
    }

    /// Follows the tracks into the next frame and tries the two-view initialisation, which
    /// succeeds when the inliers' median parallax reaches `min_parallax_deg`.
    pub fn push(&mut self, gray: GrayImage, min_parallax_deg: f64, median_depth: f64) -> Option<TwoViewPose> {
        let next = Pyramid::new(gray);
        let mut kept = 0;
        for i in 0..self.reference.len() {
            // Against the reference frame itself (no drift accumulates along a chain), from
            // the position in the previous frame.
            let p = self.reference[i];
            let Some(q) = lk_track(&self.first, &next, p, self.current[i]) else { continue };
            let Some(back) = lk_track(&next, &self.first, q, p) else { continue };
            if !((back - p).length() <= FORWARD_BACKWARD_PX as f64) {
                continue;
            }
            self.reference[kept] = self.reference[i];
            self.current[kept] = q;
            kept += 1;
        }
        self.reference.truncate(kept);
        self.current.truncate(kept);
        let k = &self.intrinsics;
        let bearing = |p: DVec2| DVec3::new((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy, 1.0);
        let x0: Vec<DVec3> = self.reference.iter().map(|&p| bearing(p)).collect();
        let x1: Vec<DVec3> = self.current.iter().map(|&p| bearing(p)).collect();
        let threshold = RANSAC_THRESHOLD_PX / k.fx.max(k.fy);
        two_view(&x0, &x1, threshold, min_parallax_deg, median_depth, &mut self.rng)
    }
}

/// The essential matrix of the correspondences `idx` (at least eight), rank two with equal
/// singular values.
fn essential(x0: &[DVec3], x1: &[DVec3], idx: &[usize]) -> Option<DMat3> {
    let mut a = Mat::<f64>::zeros(idx.len().max(9), 9);
    for (r, &i) in idx.iter().enumerate() {
        let (p, q) = (x0[i], x1[i]);
        let row = [q.x * p.x, q.x * p.y, q.x, q.y * p.x, q.y * p.y, q.y, p.x, p.y, 1.0];
        for (c, v) in row.into_iter().enumerate() {
            a[(r, c)] = v;
        }
    }
    let svd = a.svd().ok()?;
    let v = svd.V();
    let e = DMat3::from_cols(DVec3::new(v[(0, 8)], v[(3, 8)], v[(6, 8)]), DVec3::new(v[(1, 8)], v[(4, 8)], v[(7, 8)]), DVec3::new(v[(2, 8)], v[(5, 8)], v[(8, 8)]));
    let (u, _, vt) = svd3(e)?;
    let e = u * DMat3::from_diagonal(DVec3::new(1.0, 1.0, 0.0)) * vt;
    e.is_finite().then_some(e)
}

/// `m = U diag(s) V^T`, singular values in decreasing order; returns `(U, s, V^T)`.
fn svd3(m: DMat3) -> Option<(DMat3, DVec3, DMat3)> {
    let mut a = Mat::<f64>::zeros(3, 3);
    for r in 0..3 {
        for c in 0..3 {
            a[(r, c)] = m.col(c)[r];
        }
    }
    let svd = a.svd().ok()?;
    let (u, v, s) = (svd.U(), svd.V(), svd.S().column_vector());
    let to = |x: faer::MatRef<'_, f64>| DMat3::from_cols(DVec3::new(x[(0, 0)], x[(1, 0)], x[(2, 0)]), DVec3::new(x[(0, 1)], x[(1, 1)], x[(2, 1)]), DVec3::new(x[(0, 2)], x[(1, 2)], x[(2, 2)]));
    Some((to(u), DVec3::new(s[0], s[1], s[2]), to(v).transpose()))
}

/// Squared Sampson distance of `x1^T E x0 = 0`.
fn sampson(e: &DMat3, p: DVec3, q: DVec3) -> f64 {
    let ep = *e * p;
    let etq = e.transpose() * q;
    let r = q.dot(ep);
    r * r / (ep.x * ep.x + ep.y * ep.y + etq.x * etq.x + etq.y * etq.y)
}

/// Depths `(z0, z1)` of the point seen along `p` (reference) and `q` (current) under
/// `x1 = R x0 + t`, by the midpoint of the two rays.
fn triangulate(r: &DMat3, t: DVec3, p: DVec3, q: DVec3) -> Option<(f64, f64)> {
    // l0 R p - l1 q = -t in least squares.
    let a = *r * p;
    let (aa, ab, bb) = (a.dot(a), a.dot(q), q.dot(q));
    let det = aa * bb - ab * ab;
    if !(det > 1e-12) {
        return None;
    }
    let (at, bt) = (a.dot(-t), q.dot(-t));
    let l0 = (bb * at - ab * bt) / det;
    let l1 = (ab * at - aa * bt) / det;
    Some((l0 * p.z, l1 * q.z))
}

/// Levenberg-Marquardt on the inliers' Sampson distances over the rotation (left
/// perturbation) and the translation's direction (two tangent directions), from the linear
/// estimate. Derivatives by central differences: five parameters, a few hundred residuals.
fn refine(x0: &[DVec3], x1: &[DVec3], inliers: &[usize], r: DMat3, t: DVec3) -> (DMat3, DVec3) {
    let residuals = |r: &DMat3, t: DVec3, out: &mut Vec<f64>| {
        let e = motiongs_core::hat(t) * *r;
        out.clear();
        out.extend(inliers.iter().map(|&i| sampson(&e, x0[i], x1[i]).sqrt()));
    };
    let apply = |r: &DMat3, t: DVec3, d: &[f64; 5]| -> (DMat3, DVec3) {
        let (a, b) = t.any_orthonormal_pair();
        let t = (t + a * d[3] + b * d[4]).normalize();
        (So3::exp(DVec3::new(d[0], d[1], d[2])).matrix() * *r, t)
    };
    let (mut r, mut t) = (r, t.normalize());
    let (mut res, mut trial, mut plus) = (Vec::new(), Vec::new(), Vec::new());
    residuals(&r, t, &mut res);
    let mut cost: f64 = res.iter().map(|v| v * v).sum();
    let mut lambda = 1e-3;
    let h = 1e-6;
    let mut jac = vec![[0.0f64; 5]; inliers.len()];
    for _ in 0..REFINE_ITERATIONS {
        for k in 0..5 {
            let mut d = [0.0; 5];
            d[k] = h;
            let (rp, tp) = apply(&r, t, &d);
            residuals(&rp, tp, &mut plus);
            d[k] = -h;
            let (rm, tm) = apply(&r, t, &d);
            residuals(&rm, tm, &mut trial);
            for (row, (p, m)) in jac.iter_mut().zip(plus.iter().zip(&trial)) {
                row[k] = (p - m) / (2.0 * h);
            }
        }
        let mut a = [[0.0f64; 5]; 5];
        let mut g = [0.0f64; 5];
        for (row, e) in jac.iter().zip(&res) {
            for p in 0..5 {
                g[p] += row[p] * e;
                for q in 0..5 {
                    a[p][q] += row[p] * row[q];
                }
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut m = a;
            for (p, row) in m.iter_mut().enumerate() {
                row[p] += lambda * (a[p][p] + 1e-12);
            }
            let Some(step) = solve_dense(m, g) else { break };
            let d = step.map(|v| -v);
            let (rn, tn) = apply(&r, t, &d);
            residuals(&rn, tn, &mut trial);
            let c: f64 = trial.iter().map(|v| v * v).sum();
            if c < cost {
                (r, t, cost) = (rn, tn, c);
                std::mem::swap(&mut res, &mut trial);
                lambda *= 0.3;
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (r, t)
}

/// Solves the `N`x`N` system `m x = b` by Gaussian elimination with partial pivoting.
fn solve_dense<const N: usize>(mut m: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for c in 0..N {
        let p = (c..N).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if !(m[p][c].abs() > 1e-300) {
            return None;
        }
        m.swap(c, p);
        b.swap(c, p);
        for r in c + 1..N {
            let f = m[r][c] / m[c][c];
            for k in c..N {
                m[r][k] -= f * m[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; N];
    for c in (0..N).rev() {
        let s: f64 = (c + 1..N).map(|k| m[c][k] * x[k]).sum();
        x[c] = (b[c] - s) / m[c][c];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// RANSAC on the essential matrix, decomposition, and the acceptance checks.
fn two_view(x0: &[DVec3], x1: &[DVec3], threshold: f64, min_parallax_deg: f64, median_depth: f64, rng: &mut SplitMix64) -> Option<TwoViewPose> {
    let n = x0.len();
    if n < MIN_INLIERS {
        return None;
    }
    let t2 = threshold * threshold;
    let mut best: Vec<usize> = Vec::new();
    let mut best_e = None;
    let mut sample = [0usize; 8];
    for _ in 0..RANSAC_ITERATIONS {
        for s in 0..8 {
            sample[s] = loop {
                let c = rng.below(n);
                if !sample[..s].contains(&c) {
                    break c;
                }
            };
        }
        let Some(e) = essential(x0, x1, &sample) else { continue };
        let inliers: Vec<usize> = (0..n).filter(|&i| sampson(&e, x0[i], x1[i]) < t2).collect();
        if inliers.len() > best.len() {
            best = inliers;
            best_e = Some(e);
        }
    }
    // The least-squares refit on all inliers, kept only where it explains more of them.
    let mut e = best_e?;
    if let Some(refit) = essential(x0, x1, &best) {
        let more: Vec<usize> = (0..n).filter(|&i| sampson(&refit, x0[i], x1[i]) < t2).collect();
        if more.len() > best.len() {
            (e, best) = (refit, more);
        }
    }
    let inliers = best;
    if inliers.len() < MIN_INLIERS || (inliers.len() as f64) < MIN_INLIER_FRACTION * n as f64 {
        return None;
    }
    let (u, _, vt) = svd3(e)?;
    let w = DMat3::from_cols(DVec3::new(0.0, 1.0, 0.0), DVec3::new(-1.0, 0.0, 0.0), DVec3::Z);
    let fix = |m: DMat3| if m.determinant() < 0.0 { -m } else { m };
    let t = u.col(2);
    let mut candidates = Vec::new();
    for r in [fix(u * w * vt), fix(u * w.transpose() * vt)] {
        for t in [t, -t] {
            let depths: Vec<(f64, f64)> = inliers.iter().filter_map(|&i| triangulate(&r, t, x0[i], x1[i])).filter(|&(a, b)| a > 0.0 && b > 0.0).collect();
            candidates.push((depths.len(), r, t));
        }
    }
    let (front, r, t) = candidates.into_iter().max_by_key(|c| c.0)?;
    if (front as f64) < MIN_CHEIRALITY_FRACTION * inliers.len() as f64 {
        return None;
    }
    let (r, t) = refine(x0, x1, &inliers, r, t);
    let mut parallax: Vec<f64> = inliers.iter().map(|&i| (r * x0[i]).angle_between(x1[i]).to_degrees()).collect();
    let median_parallax = upper_median(&mut parallax, f64::total_cmp)?;
    if !(median_parallax >= min_parallax_deg) {
        return None;
    }
    let mut depths: Vec<f64> = inliers.iter().filter_map(|&i| triangulate(&r, t, x0[i], x1[i])).map(|d| d.0).filter(|&z| z > 0.0).collect();
    let z = upper_median(&mut depths, f64::total_cmp)?;
    let scaled = t * (median_depth / z);
    let pose = Se3::new(So3::from_matrix(r), scaled);
    pose.is_finite().then_some(TwoViewPose { current_from_reference: pose, parallax_deg: median_parallax, inliers: inliers.len() })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Random points in front of two cameras, their normalised projections.
    fn scene(truth: Se3, n: usize, seed: u64) -> (Vec<DVec3>, Vec<DVec3>, Vec<f64>) {
        let mut rng = SplitMix64::new(seed);
        let (mut a, mut b, mut z) = (Vec::new(), Vec::new(), Vec::new());
        while a.len() < n {
            let p = DVec3::new(rng.range(-1.5, 1.5), rng.range(-1.0, 1.0), rng.range(1.0, 4.0));
            let q = truth.act(p);
            if q.z > 0.1 {
                a.push(p / p.z);
                b.push(q / q.z);
                z.push(p.z);
            }
        }
        (a, b, z)
    }

    #[test]
    fn the_two_view_pose_is_recovered_up_to_the_scale_the_depths_fix() {
        let truth = Se3::new(So3::exp(DVec3::new(0.02, -0.05, 0.01)), DVec3::new(-0.2, 0.03, 0.05));
        let (mut x0, mut x1, z) = scene(truth, 200, 3);
        // A fifth of the correspondences are wrong.
        let mut rng = SplitMix64::new(9);
        for i in (0..x1.len()).step_by(5) {
            x1[i] = DVec3::new(rng.range(-0.5, 0.5), rng.range(-0.4, 0.4), 1.0);
        }
        // Half a pixel of noise at f = 300.
        for p in x0.iter_mut() {
            p.x += rng.range(-0.5, 0.5) / 300.0;
        }
        let mut sorted = z.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let found = two_view(&x0, &x1, 1.5 / 300.0, 1.0, median, &mut SplitMix64::new(1)).expect("initialised");
        let r_err = (found.current_from_reference.rotation * truth.rotation.inverse()).log().length().to_degrees();
        let t = found.current_from_reference.translation;
        let t_err = t.angle_between(truth.translation).to_degrees();
        let scale = t.length() / truth.translation.length();
        assert!(r_err < 0.3 && t_err < 3.0, "rotation error {r_err} deg, translation direction error {t_err} deg");
        assert!((scale - 1.0).abs() < 0.1, "scale {scale}: the median depth fixes it");
        assert!(found.inliers >= 150 && found.inliers <= 165, "{} inliers of 160 true", found.inliers);
        // Without parallax (a pure rotation) nothing is accepted.
        let rotation = Se3::new(So3::exp(DVec3::new(0.02, -0.05, 0.01)), DVec3::ZERO);
        let (x0, x1, _) = scene(rotation, 200, 4);
        assert!(two_view(&x0, &x1, 1.5 / 300.0, 1.0, 2.0, &mut SplitMix64::new(1)).is_none());
    }
}

#[cfg(test)]
mod room_tests {
    use super::*;
    use motiongs_core::{Dataset, SyntheticConfig};

    /// On the synthetic room (aliased renders, occlusion edges) the bootstrap finds the
    /// relative pose of the first frame and the frame where the parallax reaches 2 degrees.
    #[test]
    fn the_bootstrap_finds_the_rooms_two_view_pose() {
        let seq = SyntheticConfig { width: 320, height: 240, frames: 30, ..Default::default() }.generate().unwrap();
        let k = seq.camera();
        let f0 = seq.frame(0).unwrap();
        let world_from_first = f0.gt_world_from_camera.unwrap();
        let mut b = Bootstrap::new(GrayImage::from_rgb(&f0.rgb), k, 0);
        assert!(b.tracks() >= 150, "{} corners", b.tracks());
        let (frame, found) = (1..30)
            .find_map(|i| {
                let f = seq.frame(i).unwrap();
                b.push(GrayImage::from_rgb(&f.rgb), 2.0, 2.0).map(|p| (f, p))
            })
            .expect("initialised within 30 frames");
        let truth = frame.gt_world_from_camera.unwrap().inverse() * world_from_first;
        let pose = found.current_from_reference;
        let r_err = (pose.rotation * truth.rotation.inverse()).log().length().to_degrees();
        let t_err = pose.translation.angle_between(truth.translation).to_degrees();
        assert!(r_err < 0.5 && t_err < 4.0, "frame {}: rotation error {r_err} deg, translation direction error {t_err} deg", frame.index);
        assert!(found.parallax_deg >= 2.0 && found.inliers >= MIN_INLIERS);
        // The room's median depth is about 2 m, so the configured 2 m keeps the scale near 1.
        let scale = pose.translation.length() / truth.translation.length();
        assert!((0.6..1.6).contains(&scale), "scale {scale}");
    }
}
