//! Monocular: a windowed photometric bundle adjustment of keyframe poses and point inverse
//! depths on the keyframes' own images (the windowed optimisation of DSO, Engel et al. 2018,
//! without its affine brightness terms and marginalisation).
//!
//! Why. A monocular map and the poses tracked against it share a near-null mode: an offset `b`
//! of the map's inverse depth and a rotation of every pose by about `b` times its translation
//! explain lateral image motion equally well (BENCHMARKS.md, "Monocular drift"). Tracking
//! against the fitted Gaussians cannot leave that valley (the Gaussians prefer the poses they
//! were fitted at), and the depth search inherits the poses it is given. Here the residuals are
//! raw image differences, the inverse depths are re-fitted together with the poses by a
//! second-order (Levenberg-Marquardt) solve, and the perspective terms of a wide view (which
//! the mode does not fit) decide where along the valley the solve ends. Not exactly at the
//! truth: on the synthetic room a solve started at the true poses and depths moves about 0.1
//! degree along the mode over a 30-frame window (occlusion edges and the fronto-parallel
//! pattern bias the cost), against the 10% over-rotation of tracking alone.
//!
//! ## Method
//! A point is a pixel `q` of a host keyframe with an inverse depth `rho`. Its residual in
//! another keyframe `t` at pattern offset `o` is
//! `r = I_t(pi(T_th (K^-1 (q + o) / rho))) - I_h(q + o)`, one inverse depth for the whole
//! pattern, Huber-weighted. The normal equations are reduced to the poses by the Schur
//! complement of the (diagonal) inverse-depth block, solved by Cholesky, and the inverse
//! depths back-substituted. One frame is held fixed (the gauge); the remaining scale freedom is
//! a null direction the damped solve does not move along.
//!
//! Conventions: `camera_from_world` poses (`T_cw`), left perturbations `T <- Exp(tau) T`, twist
//! `(translation, rotation)`, OpenCV camera frame, pixel centres at integer coordinates,
//! luminance in `[0, 1]`.

use motiongs_core::GrayImage;
use glam::DVec3;
use motiongs_core::{Intrinsics, Se3, hat};
use rayon::prelude::*;

/// The residual pattern around a point (DSO's eight-pixel pattern).
const PATTERN: [(i32, i32); 8] = [(0, -2), (-1, -1), (1, -1), (-2, 0), (0, 0), (2, 0), (-1, 1), (0, 2)];
/// Pixels a projected pattern keeps from the image border (bilinear sampling of the gradient).
const BORDER: f64 = 3.0;
/// The damping of the first iteration, relative to the diagonal.
const INITIAL_DAMPING: f64 = 1e-4;
/// An inverse depth stays above this fraction of its start.
const MIN_INV_DEPTH_FRACTION: f64 = 0.2;
/// Points per parallel task.
const POINT_CHUNK: usize = 64;
/// Most frames one solve takes (a point's observations are a 64-bit set of frames).
pub const MAX_FRAMES: usize = u64::BITS as usize;

/// Whether the solve may move a frame's pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseFreedom {
    /// Held (the gauge).
    Fixed,
    /// Optimised.
    Free,
}

/// A keyframe of the adjustment.
#[derive(Debug, Clone)]
pub struct BaFrame {
    /// Luminance and its central-difference gradients.
    gray: GrayImage,
    grad_x: Vec<f32>,
    grad_y: Vec<f32>,
    /// `T_cw`.
    pub camera_from_world: Se3,
    /// Whether it moves.
    pub freedom: PoseFreedom,
}

impl BaFrame {
    /// A frame from its luminance (at the intrinsics' resolution) and pose.
    pub fn new(gray: GrayImage, camera_from_world: Se3, freedom: PoseFreedom) -> Self {
        let (w, h) = (gray.width() as usize, gray.height() as usize);
        let (mut gx, mut gy) = (vec![0.0; w * h], vec![0.0; w * h]);
        for y in 1..h.saturating_sub(1) {
            for x in 1..w.saturating_sub(1) {
                gx[y * w + x] = 0.5 * (gray.at(x + 1, y) - gray.at(x - 1, y));
                gy[y * w + x] = 0.5 * (gray.at(x, y + 1) - gray.at(x, y - 1));
            }
        }
        Self { gray, grad_x: gx, grad_y: gy, camera_from_world, freedom }
    }

    /// The luminance.
    pub fn gray(&self) -> &GrayImage {
        &self.gray
    }

    /// Squared gradient magnitude at integer `(x, y)`.
    pub fn gradient_sq(&self, x: usize, y: usize) -> f32 {
        let i = y * self.gray.width() as usize + x;
        self.grad_x[i] * self.grad_x[i] + self.grad_y[i] * self.grad_y[i]
    }

    /// Bilinear intensity and gradient at `(x, y)` (inside the border).
    fn sample(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let w = self.gray.width() as usize;
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let i = y0 * w + x0;
        let lerp = |d: &[f32]| {
            let top = d[i] as f64 * (1.0 - fx) + d[i + 1] as f64 * fx;
            let bottom = d[i + w] as f64 * (1.0 - fx) + d[i + w + 1] as f64 * fx;
            top * (1.0 - fy) + bottom * fy
        };
        (lerp(self.gray.data()), lerp(&self.grad_x), lerp(&self.grad_y))
    }

    fn inside(&self, x: f64, y: f64) -> bool {
        x >= BORDER && y >= BORDER && x <= self.gray.width() as f64 - 1.0 - BORDER && y <= self.gray.height() as f64 - 1.0 - BORDER
    }
}

/// A point: a host frame's pixel and its inverse depth.
#[derive(Debug, Clone, Copy)]
pub struct BaPoint {
    /// Index of the host frame.
    pub host: usize,
    /// Pixel (integer coordinates of the host image).
    pub pixel: (usize, usize),
    /// Inverse depth in the host camera (1/m in the map's scale).
    pub inv_depth: f64,
}

/// Settings of [`adjust`].
#[derive(Debug, Clone, Copy)]
pub struct BaConfig {
    /// Levenberg-Marquardt iterations (accepted or not).
    pub iterations: usize,
    /// Huber threshold of a residual (luminance units).
    pub huber: f64,
    /// After the first half of the iterations, an observation (a point in one frame) whose
    /// pattern's RMS residual exceeds this is dropped for the rest (occlusion edges, where the
    /// pattern spans two surfaces, would otherwise bend the solution).
    pub outlier_rms: f64,
}

impl Default for BaConfig {
    fn default() -> Self {
        Self { iterations: 10, huber: 9.0 / 255.0, outlier_rms: 6.0 / 255.0 }
    }
}

/// What [`adjust`] did.
#[derive(Debug, Clone, Copy, Default)]
pub struct BaReport {
    /// Robust cost before the first step.
    pub initial_cost: f64,
    /// Robust cost after the last accepted step.
    pub final_cost: f64,
    /// Residuals of the last evaluation.
    pub residuals: usize,
    /// Accepted steps.
    pub accepted: usize,
}

/// Per-point normal-equation blocks: `H_dd`, `b_d`, and the pose-depth column per free slot.
struct PointBlock {
    hdd: f64,
    bd: f64,
    /// Its `(slot, H_pd column)` pairs, one per free frame it touches: a range of
    /// [`Linearised::columns`].
    hpd: std::ops::Range<usize>,
}

/// One linearisation: the reduced system's pieces and the robust cost.
struct Linearised {
    hpp: Vec<f64>,
    bp: Vec<f64>,
    points: Vec<PointBlock>,
    /// The points' pose-depth columns.
    columns: Vec<(usize, [f64; 6])>,
    cost: f64,
    residuals: usize,
    /// Per point, the frames whose observation's RMS residual is within `outlier_rms`.
    inliers: Vec<u64>,
}

fn huber_weight(r: f64, k: f64) -> f64 {
    if r.abs() <= k { 1.0 } else { k / r.abs() }
}

fn huber_cost(r: f64, k: f64) -> f64 {
    let a = r.abs();
    if a <= k { 0.5 * r * r } else { k * (a - 0.5 * k) }
}

/// Adds `w J_a^T J_b` into the 6x6 block `(a, b)` of the row-major `n x n` matrix `h`.
fn add_block(h: &mut [f64], n: usize, a: usize, b: usize, ja: &[f64; 6], jb: &[f64; 6], w: f64) {
    for i in 0..6 {
        for j in 0..6 {
            h[(6 * a + i) * n + 6 * b + j] += w * ja[i] * jb[j];
        }
    }
}

/// What stays fixed over an adjustment: the points (their inverse depths move, passed apart),
/// the camera, each frame's slot among the free poses, the settings.
struct Problem<'a> {
    points: &'a [BaPoint],
    k: &'a Intrinsics,
    slots: &'a [Option<usize>],
    cfg: &'a BaConfig,
}

/// What [`evaluate`] computes beside the cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Derivatives {
    /// The cost and residual count only (the gradient test's differences).
    #[cfg(test)]
    CostOnly,
    /// The reduced system's blocks and the inliers too.
    Linearise,
}

/// Evaluates (and, with [`Derivatives::Linearise`], linearises) every residual of `problem`
/// at the frames' poses and `inv_depths`. `active`, per point, are the frames whose
/// observations count (all when `None`).
fn evaluate(problem: &Problem, frames: &[BaFrame], inv_depths: &[f64], active: Option<&[u64]>, derivatives: Derivatives) -> Linearised {
    let Problem { points, k, slots, cfg } = *problem;
    let jacobians = derivatives == Derivatives::Linearise;
    assert!(frames.len() <= MAX_FRAMES, "at most {MAX_FRAMES} frames");
    let n = 6 * slots.iter().flatten().count();
    let chunks: Vec<Linearised> = points
        .par_chunks(POINT_CHUNK)
        .zip(inv_depths.par_chunks(POINT_CHUNK))
        .enumerate()
        .map(|(c, (pts, rhos))| {
            let mut out = Linearised { hpp: if jacobians { vec![0.0; n * n] } else { Vec::new() }, bp: vec![0.0; n], points: Vec::new(), columns: Vec::new(), cost: 0.0, residuals: 0, inliers: Vec::new() };
            for (pi, (p, &rho)) in pts.iter().zip(rhos).enumerate() {
                let mask = active.map_or(u64::MAX, |a| a[c * POINT_CHUNK + pi]);
                let mut inliers = 0u64;
                let host = &frames[p.host];
                let world_from_host = host.camera_from_world.inverse();
                let first = out.columns.len();
                let mut block = PointBlock { hdd: 0.0, bd: 0.0, hpd: first..first };
                for (t, target) in frames.iter().enumerate() {
                    if t == p.host || mask & (1 << t) == 0 {
                        continue;
                    }
                    let target_from_host = target.camera_from_world * world_from_host;
                    let r_th = target_from_host.rotation.matrix();
                    // Whole pattern in view, or the target is skipped for this point.
                    let Some(obs) = observe(p, rho, host, target, &target_from_host, k) else { continue };
                    let (hs, ts) = (slots[p.host], slots[t]);
                    let (mut jh_sum, mut jt_sum) = ([0.0f64; 6], [0.0f64; 6]);
                    let mut sq = 0.0;
                    for &(ray, pt, reference) in &obs {
                        let uv = k.project(pt);
                        let (value, gx, gy) = target.sample(uv.x, uv.y);
                        let r = value - reference;
                        sq += r * r;
                        out.cost += huber_cost(r, cfg.huber);
                        out.residuals += 1;
                        if !jacobians {
                            continue;
                        }
                        let w = huber_weight(r, cfg.huber);
                        let (jt, jh, jd) = residual_jacobians(k, pt, ray, rho, r_th, (gx, gy));
                        block.hdd += w * jd * jd;
                        block.bd += w * jd * r;
                        out.add_pose_terms(n, ResidualRows { target: (ts, &jt), host: (hs, &jh), jd, w, r }, &mut jt_sum, &mut jh_sum);
                    }
                    if sq <= cfg.outlier_rms * cfg.outlier_rms * PATTERN.len() as f64 {
                        inliers |= 1 << t;
                    }
                    if jacobians {
                        for (slot, col) in [(ts, jt_sum), (hs, jh_sum)] {
                            if let Some(s) = slot {
                                match out.columns[first..].iter_mut().find(|(q, _)| *q == s) {
                                    Some((_, c)) => (0..6).for_each(|i| c[i] += col[i]),
                                    None => out.columns.push((s, col)),
                                }
                            }
                        }
                    }
                }
                if jacobians {
                    block.hpd = first..out.columns.len();
                    out.points.push(block);
                }
                out.inliers.push(inliers);
            }
            out
        })
        .collect();
    let mut total = Linearised { hpp: if jacobians { vec![0.0; n * n] } else { Vec::new() }, bp: vec![0.0; n], points: Vec::with_capacity(points.len()), columns: Vec::new(), cost: 0.0, residuals: 0, inliers: Vec::with_capacity(points.len()) };
    for c in chunks {
        total.absorb(c);
    }
    total
}

/// One residual's rows: the target's and the host's slot in the pose blocks (`None`: a fixed
/// pose) with their Jacobians, the inverse depth's Jacobian, the IRLS weight, the residual.
struct ResidualRows<'a> {
    target: (Option<usize>, &'a [f64; 6]),
    host: (Option<usize>, &'a [f64; 6]),
    jd: f64,
    w: f64,
    r: f64,
}

impl Linearised {
    /// Adds a chunk's sums and appends its points (in chunk order: the same sums for any
    /// thread count).
    fn absorb(&mut self, c: Linearised) {
        self.hpp.iter_mut().zip(&c.hpp).for_each(|(a, b)| *a += b);
        self.bp.iter_mut().zip(&c.bp).for_each(|(a, b)| *a += b);
        let offset = self.columns.len();
        self.points.extend(c.points.into_iter().map(|b| PointBlock { hpd: b.hpd.start + offset..b.hpd.end + offset, ..b }));
        self.columns.extend(c.columns);
        self.inliers.extend(c.inliers);
        self.cost += c.cost;
        self.residuals += c.residuals;
    }

    /// Adds the residual's terms to the pose blocks (`n` unknowns, row-major `hpp`, `bp`), and
    /// its pose-depth terms to the point's columns `jt_sum` (target) and `jh_sum` (host).
    fn add_pose_terms(&mut self, n: usize, rows: ResidualRows, jt_sum: &mut [f64; 6], jh_sum: &mut [f64; 6]) {
        let ResidualRows { target: (ts, jt), host: (hs, jh), jd, w, r } = rows;
        for (slot, j) in [(ts, jt), (hs, jh)] {
            if let Some(s) = slot {
                for i in 0..6 {
                    self.bp[6 * s + i] += w * j[i] * r;
                }
            }
        }
        if let Some(s) = ts {
            add_block(&mut self.hpp, n, s, s, jt, jt, w);
            for i in 0..6 {
                jt_sum[i] += w * jt[i] * jd;
            }
        }
        if let Some(s) = hs {
            add_block(&mut self.hpp, n, s, s, jh, jh, w);
            for i in 0..6 {
                jh_sum[i] += w * jh[i] * jd;
            }
            if let Some(st) = ts {
                add_block(&mut self.hpp, n, s, st, jh, jt, w);
                add_block(&mut self.hpp, n, st, s, jt, jh, w);
            }
        }
    }
}

/// Point `p`'s pattern at inverse depth `rho` seen from `target`: per pattern pixel its ray in
/// the host, its point in the target and its host intensity; `None` unless the whole pattern
/// lies in both images and in front of the target.
fn observe(p: &BaPoint, rho: f64, host: &BaFrame, target: &BaFrame, target_from_host: &Se3, k: &Intrinsics) -> Option<[(DVec3, DVec3, f64); PATTERN.len()]> {
    let mut obs = [(DVec3::ZERO, DVec3::ZERO, 0.0f64); PATTERN.len()];
    for (o, &(dx, dy)) in obs.iter_mut().zip(&PATTERN) {
        let (u, v) = (p.pixel.0 as f64 + dx as f64, p.pixel.1 as f64 + dy as f64);
        let ray = k.unproject(u, v, 1.0);
        let point_in_target = target_from_host.act(ray / rho);
        if !(point_in_target.z > 1e-6) {
            return None;
        }
        let uv = k.project(point_in_target);
        if !(target.inside(uv.x, uv.y) && u >= 0.0 && v >= 0.0 && u < host.gray.width() as f64 && v < host.gray.height() as f64) {
            return None;
        }
        *o = (ray, point_in_target, host.gray.at(u as usize, v as usize) as f64);
    }
    Some(obs)
}

/// A residual's Jacobians: on the target's twist, the host's twist and the inverse depth, for
/// the point `pt` in the target (of host ray `ray` at inverse depth `rho`, `r_th` the target-from-
/// host rotation) and the target image's gradient `(gx, gy)` there.
fn residual_jacobians(k: &Intrinsics, pt: DVec3, ray: DVec3, rho: f64, r_th: glam::DMat3, (gx, gy): (f64, f64)) -> ([f64; 6], [f64; 6], f64) {
    let z = pt.z;
    // d r / d point_in_target.
    let dr = DVec3::new(gx * k.fx / z, gy * k.fy / z, -(gx * k.fx * pt.x + gy * k.fy * pt.y) / (z * z));
    // Target: d pt / d tau_t = [I | -[pt]x].
    let rot_t = hat(pt) * dr; // (-[pt]x)^T dr
    let jt = [dr.x, dr.y, dr.z, rot_t.x, rot_t.y, rot_t.z];
    // Host: d pt / d tau_h = -R_th [I | -[X_h]x].
    let x_h = ray / rho;
    let dr_h = -(r_th.transpose() * dr);
    let rot_h = hat(x_h) * dr_h;
    let jh = [dr_h.x, dr_h.y, dr_h.z, rot_h.x, rot_h.y, rot_h.z];
    // Inverse depth: d pt / d rho = -R_th ray / rho^2.
    let jd = dr.dot(r_th * (-ray / (rho * rho)));
    (jt, jh, jd)
}

/// Solves the symmetric positive definite `a x = b` in place by Cholesky; `false` when `a` is
/// not positive definite.
fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0) {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k * n + i] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    true
}

/// Adjusts the free frames' poses and every point's inverse depth to minimise the robust
/// photometric cost. Points whose inverse depth is not positive are dropped beforehand.
pub fn adjust(frames: &mut [BaFrame], points: &mut [BaPoint], k: &Intrinsics, cfg: &BaConfig) -> BaReport {
    let mut free = 0usize;
    let slots: Vec<Option<usize>> = frames
        .iter()
        .map(|f| {
            (f.freedom == PoseFreedom::Free).then(|| {
                free += 1;
                free - 1
            })
        })
        .collect();
    let n = 6 * free;
    let mut rho: Vec<f64> = points.iter().map(|p| p.inv_depth).collect();
    let floor: Vec<f64> = rho.iter().map(|r| r * MIN_INV_DEPTH_FRACTION).collect();
    let mut active: Option<Vec<u64>> = None;
    let problem = Problem { points, k, slots: &slots, cfg };
    let mut lin = evaluate(&problem, frames, &rho, None, Derivatives::Linearise);
    let mut report = BaReport { initial_cost: lin.cost, final_cost: lin.cost, residuals: lin.residuals, accepted: 0 };
    if n == 0 || lin.residuals == 0 {
        return report;
    }
    let mut lambda = INITIAL_DAMPING;
    for it in 0..cfg.iterations {
        if it == cfg.iterations / 2 && cfg.outlier_rms.is_finite() {
            active = Some(lin.inliers.clone());
            lin = evaluate(&problem, frames, &rho, active.as_deref(), Derivatives::Linearise);
            lambda = INITIAL_DAMPING;
        }
        // Reduced system S dp = -g.
        let (mut s, g, hdd) = reduced_system(&lin, n, lambda);
        let mut dp: Vec<f64> = g.iter().map(|x| -x).collect();
        if !cholesky_solve(&mut s, &mut dp, n) {
            lambda *= 10.0;
            continue;
        }
        // Back-substitution and the candidate state.
        let new_rho = back_substitute(&lin, &hdd, &dp, &rho, &floor);
        let old_poses: Vec<Se3> = frames.iter().map(|f| f.camera_from_world).collect();
        for (f, slot) in frames.iter_mut().zip(&slots) {
            if let Some(sl) = slot {
                let tau: [f64; 6] = std::array::from_fn(|i| dp[6 * sl + i]);
                f.camera_from_world = Se3::exp(tau) * f.camera_from_world;
            }
        }
        // Linearised at once: most steps are accepted.
        let trial = evaluate(&problem, frames, &new_rho, active.as_deref(), Derivatives::Linearise);
        // Compare mean costs: a step that moves patterns out of view changes the count.
        let mean = |c: f64, m: usize| c / m.max(1) as f64;
        if trial.residuals * 2 >= lin.residuals && mean(trial.cost, trial.residuals) < mean(lin.cost, lin.residuals) {
            rho = new_rho;
            lin = trial;
            report.accepted += 1;
            lambda = (lambda * 0.3).max(1e-7);
        } else {
            for (f, p) in frames.iter_mut().zip(old_poses) {
                f.camera_from_world = p;
            }
            lambda *= 10.0;
        }
    }
    for (p, r) in points.iter_mut().zip(&rho) {
        p.inv_depth = *r;
    }
    report.final_cost = lin.cost;
    report.residuals = lin.residuals;
    report
}

/// The Schur complement of the damped system on the poses: `(S, g, hdd)`, the reduced matrix
/// and right-hand side and each point's damped inverse-depth curvature.
fn reduced_system(lin: &Linearised, n: usize, lambda: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut s = lin.hpp.clone();
    let mut g = lin.bp.clone();
    for i in 0..n {
        s[i * n + i] += lambda * s[i * n + i] + 1e-12;
    }
    let hdd: Vec<f64> = lin.points.iter().map(|b| b.hdd * (1.0 + lambda) + 1e-12).collect();
    for (b, &d) in lin.points.iter().zip(&hdd) {
        let cols = &lin.columns[b.hpd.clone()];
        for (sa, ca) in cols {
            for i in 0..6 {
                g[6 * sa + i] -= ca[i] * b.bd / d;
            }
            for (sb, cb) in cols {
                for i in 0..6 {
                    for j in 0..6 {
                        s[(6 * sa + i) * n + 6 * sb + j] -= ca[i] * cb[j] / d;
                    }
                }
            }
        }
    }
    (s, g, hdd)
}

/// The inverse depths after the pose step `dp` (each kept above its `floor`).
fn back_substitute(lin: &Linearised, hdd: &[f64], dp: &[f64], rho: &[f64], floor: &[f64]) -> Vec<f64> {
    lin.points
        .iter()
        .zip(hdd)
        .zip(rho.iter().zip(floor))
        .map(|((b, &d), (&r, &lo))| {
            let coupling: f64 = lin.columns[b.hpd.clone()].iter().map(|(sl, c)| (0..6).map(|i| c[i] * dp[6 * sl + i]).sum::<f64>()).sum();
            (r - (b.bd + coupling) / d).max(lo)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use motiongs_core::{Dataset, SyntheticConfig};

    fn rotation_error_deg(a: &Se3, b: &Se3) -> f64 {
        (a.rotation.inverse() * b.rotation).log().length().to_degrees()
    }

    /// On the synthetic room, poses perturbed by up to a degree and two centimetres and inverse
    /// depths by 10% come back near the truth: every free frame's rotation within 0.3 deg (and
    /// their mean error under a third of the start's) and centre within 1 cm, the scale being
    /// free. Not closer: the photometric cost's own minimum lies 0.1 deg off on this scene (a
    /// solve started at the truth moves there: occlusion edges and the fronto-parallel pattern).
    /// A dropped term or a flipped sign leaves the poses near their start.
    #[test]
    fn the_adjustment_recovers_perturbed_poses_and_depths_on_the_room() {
        let seq = SyntheticConfig { width: 320, height: 240, frames: 31, ..Default::default() }.generate().unwrap();
        let k = seq.camera();
        let ids = [0usize, 6, 12, 18, 24, 30];
        let mut rng = motiongs_core::SplitMix64::new(7);
        let mut truth = Vec::new();
        let mut frames = Vec::new();
        let mut points = Vec::new();
        for (n, &i) in ids.iter().enumerate() {
            let f = seq.frame(i).unwrap();
            let pose = f.gt_world_from_camera.unwrap().inverse();
            truth.push(pose);
            let (freedom, start) = if n == 0 {
                (PoseFreedom::Fixed, pose)
            } else {
                let tau: [f64; 6] = std::array::from_fn(|j| (rng.uniform() as f64 - 0.5) * if j < 3 { 0.04 } else { 0.02 });
                (PoseFreedom::Free, Se3::exp(tau) * pose)
            };
            let frame = BaFrame::new(GrayImage::from_rgb(&f.rgb), start, freedom);
            let depth = f.depth.as_ref().unwrap();
            if n < ids.len() - 1 {
                for y in (8..232).step_by(8) {
                    for x in (8..312).step_by(8) {
                        let z = depth.data()[y * 320 + x] as f64;
                        if z > 0.0 && frame.gradient_sq(x, y) > 1e-4 {
                            points.push(BaPoint { host: n, pixel: (x, y), inv_depth: (1.0 + 0.2 * (rng.uniform() as f64 - 0.5)) / z });
                        }
                    }
                }
            }
            frames.push(frame);
        }
        assert!(points.len() > 300, "{} points", points.len());
        let start_rotation: Vec<f64> = frames.iter().zip(&truth).skip(1).map(|(f, t)| rotation_error_deg(&f.camera_from_world, t)).collect();
        let report = adjust(&mut frames, &mut points, &k, &BaConfig { iterations: 40, ..Default::default() });
        let mut failures = Vec::new();
        for (n, (f, t)) in frames.iter().zip(&truth).enumerate() {
            let rot = rotation_error_deg(&f.camera_from_world, t);
            let centre = (f.camera_from_world.inverse().translation - t.inverse().translation).length();
            if !(rot < 0.3 && centre < 0.01) {
                failures.push(format!("frame {n}: rotation {rot:.4} deg, centre {:.2} cm", centre * 100.0));
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let end_rotation: Vec<f64> = frames.iter().zip(&truth).skip(1).map(|(f, t)| rotation_error_deg(&f.camera_from_world, t)).collect();
        if !(mean(&end_rotation) * 3.0 < mean(&start_rotation)) {
            failures.push(format!("mean rotation error {:.3} deg from {:.3}", mean(&end_rotation), mean(&start_rotation)));
        }
        assert!(report.final_cost < report.initial_cost && failures.is_empty(), "{report:?}: {failures:?}");
    }
}

#[cfg(test)]
mod gradient_tests {
    use super::*;
    use motiongs_core::{Dataset, SyntheticConfig};

    /// `passes` 3x3 box filters (borders clamped).
    fn blurred(g: &GrayImage, passes: usize) -> GrayImage {
        let (w, h) = (g.width() as usize, g.height() as usize);
        let mut data = g.data().to_vec();
        for _ in 0..passes {
            let src = data.clone();
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0.0;
                    for dy in -1i32..=1 {
                        for dx in -1i32..=1 {
                            let (xx, yy) = ((x as i32 + dx).clamp(0, w as i32 - 1) as usize, (y as i32 + dy).clamp(0, h as i32 - 1) as usize);
                            s += src[yy * w + xx];
                        }
                    }
                    data[y * w + x] = s / 9.0;
                }
            }
        }
        GrayImage::from_vec(w as u32, h as u32, data).expect("the blur keeps the size")
    }

    /// The linearised gradient `b` (poses and inverse depths) against central differences of
    /// the robust cost, on the room with slightly perturbed poses.
    #[test]
    fn the_gradient_matches_central_differences() {
        let seq = SyntheticConfig { width: 320, height: 240, frames: 13, ..Default::default() }.generate().unwrap();
        let k = seq.camera();
        let mut frames = Vec::new();
        let mut points = Vec::new();
        for (n, &i) in [0usize, 6, 12].iter().enumerate() {
            let f = seq.frame(i).unwrap();
            let pose = f.gt_world_from_camera.unwrap().inverse();
            let pose = if n == 0 { pose } else { Se3::exp([0.003, -0.002, 0.001, 0.001, 0.002, -0.001]) * pose };
            // Smoothed, so that central differences are the image's derivative.
            let frame = BaFrame::new(blurred(&GrayImage::from_rgb(&f.rgb), 3), pose, if n == 0 { PoseFreedom::Fixed } else { PoseFreedom::Free });
            if n == 0 {
                let depth = f.depth.as_ref().unwrap();
                for y in (10..230).step_by(10) {
                    for x in (10..310).step_by(10) {
                        let z = depth.data()[y * 320 + x] as f64;
                        if z > 0.0 && frame.gradient_sq(x, y) > 1e-4 {
                            points.push(BaPoint { host: 0, pixel: (x, y), inv_depth: 1.05 / z });
                        }
                    }
                }
            }
            frames.push(frame);
        }
        let slots = [None, Some(0), Some(1)];
        let cfg = BaConfig::default();
        let rho: Vec<f64> = points.iter().map(|p| p.inv_depth).collect();
        let problem = Problem { points: &points, k: &k, slots: &slots, cfg: &cfg };
        let lin = evaluate(&problem, &frames, &rho, None, Derivatives::Linearise);
        let cost = |frames: &[BaFrame], rho: &[f64]| evaluate(&problem, frames, rho, None, Derivatives::CostOnly).cost;
        let mut failures = Vec::new();
        for f in 1..3 {
            for j in 0..6 {
                // Steps of about a third of a pixel average over the bilinear kinks.
                let h = 1e-3;
                let mut plus = frames.clone();
                let mut minus = frames.clone();
                let mut tau = [0.0; 6];
                tau[j] = h;
                plus[f].camera_from_world = Se3::exp(tau) * frames[f].camera_from_world;
                tau[j] = -h;
                minus[f].camera_from_world = Se3::exp(tau) * frames[f].camera_from_world;
                let numeric = (cost(&plus, &rho) - cost(&minus, &rho)) / (2.0 * h);
                let analytic = lin.bp[6 * (f - 1) + j];
                // Central-difference image gradients differ from the bilinear slope by a few
                // percent even on the smoothed images.
                if !((numeric - analytic).abs() <= 0.08 * analytic.abs().max(numeric.abs()) + 1e-3) {
                    failures.push(format!("frame {f} twist {j}: analytic {analytic}, numeric {numeric}"));
                }
            }
        }
        for p in (0..points.len()).step_by(37) {
            let h = 5e-3 * rho[p];
            let (mut plus, mut minus) = (rho.clone(), rho.clone());
            plus[p] += h;
            minus[p] -= h;
            let numeric = (cost(&frames, &plus) - cost(&frames, &minus)) / (2.0 * h);
            let analytic = lin.points[p].bd;
            if !((numeric - analytic).abs() <= 0.1 * analytic.abs().max(numeric.abs()) + 1e-4) {
                failures.push(format!("point {p}: analytic {analytic}, numeric {numeric}"));
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
    }
}
