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

use crate::stereo::GrayImage;
use faer::Mat;
use glam::{DMat3, DVec2, DVec3};
use motiongs_core::metrics::upper_median;
use motiongs_core::{Intrinsics, Se3, So3, SplitMix64};

/// Pyramid levels of the Lucas-Kanade tracker.
const LK_LEVELS: usize = 3;
/// Half-size of its window (pixels of each level).
const LK_RADIUS: i32 = 5;
const LK_SIDE: usize = 2 * LK_RADIUS as usize + 1;
/// Gauss-Newton iterations per level, and the step (pixels) that ends them.
const LK_ITERATIONS: usize = 12;
const LK_MIN_STEP: f32 = 0.01;
/// A track survives when the backward track returns within this many pixels.
const FORWARD_BACKWARD_PX: f32 = 0.5;
/// Corner grid: about this many cells along the longer image side.
const CORNER_CELLS: usize = 40;
/// A corner's score must reach this fraction of the image's best.
const CORNER_QUALITY: f32 = 0.01;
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

/// A luminance pyramid of 2x2 means (Lucas-Kanade takes its gradients per window).
struct Pyramid {
    levels: Vec<GrayImage>,
}

impl Pyramid {
    fn new(gray: GrayImage) -> Self {
        let mut levels = vec![gray];
        while levels.len() < LK_LEVELS && levels.last().is_some_and(|l| l.width() >= 32 && l.height() >= 32) {
            let next = levels.last().expect("non-empty").half();
            levels.push(next);
        }
        Self { levels }
    }
}

/// Tracks `p` (level-0 pixels) from `from` to `to`, starting at `guess`.
fn lk_track(from: &Pyramid, to: &Pyramid, p: DVec2, guess: DVec2) -> Option<DVec2> {
    let top = from.levels.len().min(to.levels.len());
    let mut d = (guess - p).as_vec2() / (1 << (top - 1)) as f32;
    let side = LK_SIDE;
    let mut template = [0.0f32; LK_SIDE * LK_SIDE];
    let mut gx = [0.0f32; LK_SIDE * LK_SIDE];
    let mut gy = [0.0f32; LK_SIDE * LK_SIDE];
    for level in (0..top).rev() {
        let (a, b) = (&from.levels[level], &to.levels[level]);
        // The coarse levels sample at u / 2^level, not at the 2x2-mean pyramid's pixel centres
        // (u + 0.5) / 2^level - 0.5: the displacement found is the same in principle (template
        // and target shift alike), and the centred form measured worse on all three monocular
        // sequences it was tried on (BENCHMARKS.md, "Monocular").
        let scale = (1 << level) as f32;
        let c = p.as_vec2() / scale;
        // Template and its gradient (inverse compositional: the Hessian is fixed).
        let (mut h00, mut h01, mut h11) = (0.0f32, 0.0f32, 0.0f32);
        for dy in -LK_RADIUS..=LK_RADIUS {
            for dx in -LK_RADIUS..=LK_RADIUS {
                let (x, y) = (c.x + dx as f32, c.y + dy as f32);
                let k = ((dy + LK_RADIUS) as usize) * side + (dx + LK_RADIUS) as usize;
                let (v, l, r, u, dn) = (a.sample(x, y)?, a.sample(x - 1.0, y)?, a.sample(x + 1.0, y)?, a.sample(x, y - 1.0)?, a.sample(x, y + 1.0)?);
                template[k] = v;
                gx[k] = 0.5 * (r - l);
                gy[k] = 0.5 * (dn - u);
                h00 += gx[k] * gx[k];
                h01 += gx[k] * gy[k];
                h11 += gy[k] * gy[k];
            }
        }
        let det = h00 * h11 - h01 * h01;
        if !(det > 1e-9) {
            return None;
        }
        for _ in 0..LK_ITERATIONS {
            let (mut b0, mut b1) = (0.0f32, 0.0f32);
            for dy in -LK_RADIUS..=LK_RADIUS {
                for dx in -LK_RADIUS..=LK_RADIUS {
                    let k = ((dy + LK_RADIUS) as usize) * side + (dx + LK_RADIUS) as usize;
                    let e = b.sample(c.x + d.x + dx as f32, c.y + d.y + dy as f32)? - template[k];
                    b0 += gx[k] * e;
                    b1 += gy[k] * e;
                }
            }
            let step = glam::Vec2::new(h11 * b0 - h01 * b1, h00 * b1 - h01 * b0) / det;
            d -= step;
            if !(step.length() >= LK_MIN_STEP) {
                break;
            }
        }
        if level > 0 {
            d *= 2.0;
        }
    }
    let q = p + d.as_dvec2();
    q.is_finite().then_some(q)
}

/// Shi-Tomasi corners, the best one per grid cell.
fn corners(gray: &GrayImage) -> Vec<DVec2> {
    let (w, h) = (gray.width(), gray.height());
    let border = (LK_RADIUS as usize + 2) << (LK_LEVELS - 1);
    if w <= 2 * border || h <= 2 * border {
        return Vec::new();
    }
    let cell = (w.max(h) / CORNER_CELLS).max(4);
    let score = |x: usize, y: usize| -> f32 {
        let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
        for yy in y - 2..=y + 2 {
            for xx in x - 2..=x + 2 {
                let ix = 0.5 * (gray.at(xx + 1, yy) - gray.at(xx - 1, yy));
                let iy = 0.5 * (gray.at(xx, yy + 1) - gray.at(xx, yy - 1));
                a += ix * ix;
                b += ix * iy;
                c += iy * iy;
            }
        }
        // Smaller eigenvalue of [[a, b], [b, c]].
        0.5 * (a + c - ((a - c) * (a - c) + 4.0 * b * b).sqrt())
    };
    let mut best: Vec<(f32, DVec2)> = Vec::new();
    let mut y0 = border;
    while y0 < h - border {
        let mut x0 = border;
        while x0 < w - border {
            let mut top = (0.0f32, DVec2::ZERO);
            for y in y0..(y0 + cell).min(h - border) {
                for x in x0..(x0 + cell).min(w - border) {
                    let s = score(x, y);
                    if s > top.0 {
                        top = (s, DVec2::new(x as f64, y as f64));
                    }
                }
            }
            if top.0 > 0.0 {
                best.push(top);
            }
            x0 += cell;
        }
        y0 += cell;
    }
    let max = best.iter().map(|b| b.0).fold(0.0f32, f32::max);
    best.into_iter().filter(|b| b.0 >= CORNER_QUALITY * max).map(|b| b.1).collect()
}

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

/// Corner tracks from the previous tracked frame: the check of a young monocular map's poses.
/// Such a map can lose the camera (a cut, fast motion, a map that has not converged) without
/// its photometric loss standing out; the image motion of corners says where the camera went
/// independently of the map's appearance. After a tracked frame its corners get the map's
/// rendered depth ([`FrameTracks::anchor`]); the next frame follows them by Lucas-Kanade
/// (forward-backward checked, [`FrameTracks::follow`]), and [`FrameTracks::check`] compares
/// the 2D-3D correspondences with the pose tracking found.
///
/// (A pose guess from the same correspondences, Huber-weighted Gauss-Newton, as the start of
/// every monocular pose solve collapsed the room's scale: 38.5 cm against 2.98 cm, BENCHMARKS.md;
/// corners sit on depth edges, where the rendered depth blends two surfaces.)
pub(crate) struct FrameTracks {
    anchors: Option<Anchors>,
    /// The newest frame's pyramid, from `follow` to `anchor` (its level 0 is the frame).
    current: Option<Pyramid>,
    /// `(anchor, where it was followed to)` in the newest frame.
    followed: Vec<(usize, DVec2)>,
}

/// The previous tracked frame: its pyramid, its corners and their world points (where the
/// map's depth covers them).
struct Anchors {
    pyramid: Pyramid,
    corners: Vec<(DVec2, Option<DVec3>)>,
}

/// What [`FrameTracks::check`] measured for a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CheckCounts {
    /// Corners of the previous tracked frame.
    pub corners: usize,
    /// Of them, followed into this frame.
    pub followed: usize,
    /// Of those, with a world point (the map covered them).
    pub compared: usize,
    /// Of those, projected by the tracked pose within [`CHECK_REPROJECTION_FRACTION`] of the
    /// image width of where they were followed to.
    pub consistent: usize,
}

/// A followed corner agrees with a pose when its projection lies within this fraction of the
/// image width (6.4 px at 320x240: a young map's depth is coarse, a lost pose is off by far
/// more).
const CHECK_REPROJECTION_FRACTION: f64 = 0.02;
/// The camera is lost when fewer than this fraction of the corners are followed...
const CHECK_MIN_FOLLOWED_FRACTION: f64 = 0.3;
/// ... or fewer than this fraction of the compared ones agree with the tracked pose.
const CHECK_MIN_CONSISTENT_FRACTION: f64 = 0.5;
/// Fewest compared corners for the consistency verdict.
const CHECK_MIN_COMPARED: usize = 20;

impl CheckCounts {
    /// Whether the counts say the camera is lost.
    pub fn lost(&self) -> bool {
        let followed_enough = self.followed as f64 >= CHECK_MIN_FOLLOWED_FRACTION * self.corners as f64;
        let consistent_enough = self.compared < CHECK_MIN_COMPARED || self.consistent as f64 >= CHECK_MIN_CONSISTENT_FRACTION * self.compared as f64;
        self.corners > 0 && !(followed_enough && consistent_enough)
    }
}

impl FrameTracks {
    pub fn new() -> Self {
        Self { anchors: None, current: None, followed: Vec::new() }
    }

    /// Follows the previous tracked frame's corners into the frame `gray`.
    pub fn follow(&mut self, gray: GrayImage) {
        let next = Pyramid::new(gray);
        self.followed.clear();
        if let Some(Anchors { pyramid: previous, corners }) = &self.anchors {
            for (a, &(p, _)) in corners.iter().enumerate() {
                let Some(q) = lk_track(previous, &next, p, p) else { continue };
                let Some(back) = lk_track(&next, previous, q, p) else { continue };
                if (back - p).length() <= FORWARD_BACKWARD_PX as f64 {
                    self.followed.push((a, q));
                }
            }
        }
        self.current = Some(next);
    }

    /// The followed corners with world points: `(point_in_world, pixel)`.
    fn correspondences(&self) -> impl Iterator<Item = (DVec3, DVec2)> + '_ {
        let corners = self.anchors.as_ref().map_or(&[][..], |a| a.corners.as_slice());
        self.followed.iter().filter_map(move |&(a, q)| corners[a].1.map(|x| (x, q)))
    }

    /// How the followed corners agree with the newest frame's pose `camera_from_world`.
    pub fn check(&self, camera_from_world: Se3, intrinsics: &Intrinsics) -> CheckCounts {
        let corners = self.anchors.as_ref().map_or(0, |a| a.corners.len());
        let threshold = CHECK_REPROJECTION_FRACTION * intrinsics.width as f64;
        let mut c = CheckCounts { corners, followed: self.followed.len(), compared: 0, consistent: 0 };
        for (x, q) in self.correspondences() {
            c.compared += 1;
            let p = camera_from_world.act(x);
            if p.z > 0.0 && (intrinsics.project(p) - q).length() <= threshold {
                c.consistent += 1;
            }
        }
        c
    }

    /// Makes the frame last given to [`FrameTracks::follow`] (tracked at `camera_from_world`)
    /// the one the next frame follows: its corners, with world points where `depth_at(u, v)`
    /// gives the map's depth.
    pub fn anchor(&mut self, camera_from_world: Se3, intrinsics: &Intrinsics, depth_at: impl Fn(usize, usize) -> Option<f64>) {
        let pyramid = self.current.take().expect("anchor follows follow");
        let world_from_camera = camera_from_world.inverse();
        let corners = corners(&pyramid.levels[0])
            .into_iter()
            .map(|p| (p, depth_at(p.x as usize, p.y as usize).map(|z| world_from_camera.act(intrinsics.unproject(p.x, p.y, z)))))
            .collect();
        self.anchors = Some(Anchors { pyramid, corners });
        self.followed.clear();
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

    /// Corner tracks of a known motion: world points, where the true pose `camera_from_world`
    /// puts them (with a fifth of them moved far off as outliers).
    fn followed_scene(camera_from_world: Se3, k: &Intrinsics) -> FrameTracks {
        let mut rng = SplitMix64::new(3);
        let mut corners = Vec::new();
        let mut followed = Vec::new();
        for a in 0..200 {
            let mut u = || rng.uniform() as f64;
            let x = DVec3::new(u() * 2.0 - 1.0, u() * 1.5 - 0.75, 1.5 + u() * 2.0);
            let mut q = k.project(camera_from_world.act(x));
            if a % 5 == 0 {
                q += DVec2::new(25.0, -18.0);
            }
            corners.push((DVec2::ZERO, Some(x)));
            followed.push((a, q));
        }
        let pyramid = Pyramid::new(GrayImage::from_vec(64, 64, vec![0.0; 64 * 64]));
        FrameTracks { anchors: Some(Anchors { pyramid, corners }), current: None, followed }
    }

    #[test]
    fn the_tracking_check_accepts_the_true_pose_and_rejects_a_wrong_one() {
        let k = Intrinsics { width: 320, height: 240, fx: 260.0, fy: 260.0, cx: 160.0, cy: 120.0 };
        let truth = Se3::exp([0.04, -0.02, 0.03, 0.01, -0.02, 0.015]);
        let tracks = followed_scene(truth, &k);
        let at_truth = tracks.check(truth, &k);
        assert_eq!((at_truth.corners, at_truth.followed, at_truth.compared, at_truth.consistent), (200, 200, 200, 160), "{at_truth:?}");
        assert!(!at_truth.lost());
        // A lost camera: 15 cm and 3 degrees away (a few centimetres stay within the tolerance
        // a young map's depth needs).
        let off = tracks.check(Se3::exp([0.15, 0.0, 0.0, 0.0, 0.05, 0.0]) * truth, &k);
        assert!(off.lost(), "the wrong pose contradicts the tracks: {off:?}");
    }

    #[test]
    fn the_tracking_check_judges_followed_and_consistent_fractions() {
        let counts = |followed, compared, consistent| CheckCounts { corners: 200, followed, compared, consistent };
        assert!(!counts(150, 140, 120).lost());
        assert!(counts(50, 50, 50).lost(), "too few corners followed (a cut)");
        assert!(counts(150, 140, 60).lost(), "the image motion contradicts the poses");
        assert!(!counts(150, 10, 0).lost(), "too few corners with map depth to judge the poses");
        assert!(!CheckCounts { corners: 0, followed: 0, compared: 0, consistent: 0 }.lost(), "nothing to judge");
    }

    #[test]
    fn lucas_kanade_follows_a_shifted_image() {
        let (w, h) = (120usize, 90usize);
        let image = |shift: f64| {
            let data = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f64 - shift, (i / w) as f64 + 0.5 * shift);
                    (0.5 + 0.2 * (0.21 * x).sin() * (0.17 * y).cos() + 0.15 * (0.37 * x + 0.11 * y).sin()) as f32
                })
                .collect();
            GrayImage::from_vec(w, h, data)
        };
        let (a, b) = (Pyramid::new(image(0.0)), Pyramid::new(image(6.3)));
        let points = corners(&a.levels[0]);
        assert!(points.len() >= 10, "{} corners", points.len());
        let mut tracked = 0;
        for &p in &points {
            // Near the border a coarse level's window can leave the image: those are lost.
            let Some(q) = lk_track(&a, &b, p, p) else { continue };
            tracked += 1;
            let err = (q - p - DVec2::new(6.3, -3.15)).length();
            assert!(err < 0.2, "track of {p} off by {err} px");
        }
        assert!(tracked * 5 >= points.len() * 4, "{tracked} of {} tracked", points.len());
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
