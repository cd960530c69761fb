//! A pose graph over keyframes, solved in SE(3) (RGB-D) or Sim(3) (monocular, where the scale
//! drifts too) by Levenberg-Marquardt on faer's sparse Cholesky (a supernodal `LL^T` with a
//! fill-reducing ordering, computed symbolically once per graph and numerically per iteration;
//! faer is the workspace's linear-algebra crate already, so no factor-graph crate is added for
//! one solver).
//!
//! Nodes are `world_from_camera` poses of a group `G` with `N` degrees of freedom
//! ([`GraphPose`]: [`Se3`] with the twist `(rho, theta)`, [`Sim3`] with `(rho, theta, sigma)`,
//! scale `e^sigma`). An edge `i -> j` measures `i_from_j = T_i^-1 T_j` with an `N x N`
//! information matrix in the tangent's order; its residual is `r = Log(measured^-1 T_i^-1 T_j)`.
//! Updates are left perturbations (`T <- Exp(d) T`, the workspace's convention), so with
//! `E = measured^-1 T_i^-1 T_j`: `dr/dd_j = Jr^-1(r) Ad(T_j^-1)` and `dr/dd_i = -dr/dd_j`, with
//! `Jr^-1(r) = I + ad(r) / 2` to second order in the residual (`ad` the group's small
//! adjoint, [`GraphPose::small_adjoint`]). Every edge's squared Mahalanobis error
//! `s = r' Omega r` goes through a Cauchy kernel `rho(s) = c^2 ln(1 + s / c^2)` (iteratively
//! reweighted), so a wrong loop edge, whose error stays large, gets a weight near zero instead
//! of bending the graph. Fixed nodes hold the gauge (at least one is needed; in Sim(3) it
//! fixes the scale too).

use crate::SlamError;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use glam::DVec3;
use motiongs_core::{Se3, Sim3, hat};
use std::collections::BTreeMap;

/// An `N x N` information matrix in the tangent's order (6: `(rho, theta)`; 7: `(rho, theta,
/// sigma)`).
pub type Information<const N: usize = 6> = [[f64; N]; N];

/// A node's pose: a matrix Lie group with `N` degrees of freedom, its tangent ordered as the
/// workspace's twists (translation part first).
pub trait GraphPose<const N: usize>: Copy + std::ops::Mul<Output = Self> {
    /// The exponential of a tangent vector.
    fn exp(tangent: [f64; N]) -> Self;
    /// The logarithm.
    fn log(&self) -> [f64; N];
    /// The inverse.
    fn inverse(&self) -> Self;
    /// The adjoint `Ad(T)` (row-major): `T Exp(x) T^-1 = Exp(Ad(T) x)`.
    fn adjoint(&self) -> [[f64; N]; N];
    /// The small adjoint `ad(x)` (row-major): the Lie bracket `[x, y] = ad(x) y`.
    fn small_adjoint(x: &[f64; N]) -> [[f64; N]; N];
    /// Whether every part is finite (and a scale positive).
    fn is_finite(&self) -> bool;
}

/// `ad((rho, theta)) = [[hat(theta), hat(rho)], [0, hat(theta)]]`.
impl GraphPose<6> for Se3 {
    fn exp(tangent: [f64; 6]) -> Self {
        Se3::exp(tangent)
    }
    fn log(&self) -> [f64; 6] {
        Se3::log(self)
    }
    fn inverse(&self) -> Self {
        Se3::inverse(self)
    }
    fn adjoint(&self) -> [[f64; 6]; 6] {
        Se3::adjoint(self)
    }
    fn small_adjoint(x: &[f64; 6]) -> [[f64; 6]; 6] {
        let (rho, theta) = (DVec3::new(x[0], x[1], x[2]), DVec3::new(x[3], x[4], x[5]));
        let mut ad = [[0.0; 6]; 6];
        put_block(&mut ad, 0, 0, hat(theta));
        put_block(&mut ad, 0, 3, hat(rho));
        put_block(&mut ad, 3, 3, hat(theta));
        ad
    }
    fn is_finite(&self) -> bool {
        Se3::is_finite(self)
    }
}

/// `ad((rho, theta, sigma)) = [[hat(theta) + sigma I, hat(rho), -rho], [0, hat(theta), 0],
/// [0, 0, 0]]` (the bracket of `[[hat(theta) + sigma I, rho], [0, 0]]` matrices).
impl GraphPose<7> for Sim3 {
    fn exp(tangent: [f64; 7]) -> Self {
        Sim3::exp(tangent)
    }
    fn log(&self) -> [f64; 7] {
        Sim3::log(self)
    }
    fn inverse(&self) -> Self {
        Sim3::inverse(self)
    }
    fn adjoint(&self) -> [[f64; 7]; 7] {
        Sim3::adjoint(self)
    }
    fn small_adjoint(x: &[f64; 7]) -> [[f64; 7]; 7] {
        let (rho, theta, sigma) = (DVec3::new(x[0], x[1], x[2]), DVec3::new(x[3], x[4], x[5]), x[6]);
        let mut ad = [[0.0; 7]; 7];
        put_block(&mut ad, 0, 0, hat(theta) + glam::DMat3::IDENTITY * sigma);
        put_block(&mut ad, 0, 3, hat(rho));
        put_block(&mut ad, 3, 3, hat(theta));
        for i in 0..3 {
            ad[i][6] = -rho[i];
        }
        ad
    }
    fn is_finite(&self) -> bool {
        Sim3::is_finite(self)
    }
}

/// Writes the 3x3 `m` (glam, column-major) into `out` at `(row, col)`.
fn put_block<const N: usize>(out: &mut [[f64; N]; N], row: usize, col: usize, m: glam::DMat3) {
    for i in 0..3 {
        for k in 0..3 {
            out[row + i][col + k] = m.col(k)[i];
        }
    }
}

/// Whether a node moves in the solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeKind {
    /// Held where it is (the gauge).
    Fixed,
    /// Optimised.
    Free,
}

/// Where an edge's measurement comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeKind {
    /// Consecutive keyframes, from tracking.
    Odometry,
    /// A verified revisit.
    Loop,
}

/// A relative-pose measurement between two nodes of a [`Graph`].
#[derive(Debug, Clone, PartialEq)]
pub struct GraphEdge<G, const N: usize> {
    /// The first node.
    pub from: usize,
    /// The second node.
    pub to: usize,
    /// `from_camera_from_to_camera`, i.e. `T_from^-1 T_to` as measured.
    pub measured: G,
    /// Its information (inverse covariance), symmetric positive definite.
    pub information: Information<N>,
    /// Where it comes from.
    pub kind: EdgeKind,
}

/// An SE(3) edge.
pub type Edge = GraphEdge<Se3, 6>;
/// A Sim(3) edge.
pub type Sim3Edge = GraphEdge<Sim3, 7>;

/// Options of [`Graph::optimise`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseGraphConfig {
    /// Most Levenberg-Marquardt iterations.
    pub iterations: usize,
    /// The Cauchy kernel's scale `c^2` on the squared Mahalanobis error (the default 16.8: the
    /// 99% quantile of chi-square with 6 degrees of freedom; [`PoseGraphConfig::sim3`] 18.5,
    /// with 7).
    pub robust_chi2: f64,
    /// Initial Levenberg damping (times the diagonal).
    pub initial_damping: f64,
    /// Stop when the cost falls by less than this fraction in an accepted step.
    pub convergence: f64,
}

/// The 99% quantile of chi-square with 6 degrees of freedom (an SE(3) edge's error).
pub const CHI2_99_6DOF: f64 = 16.8;
/// The 99% quantile of chi-square with 7 degrees of freedom (a Sim(3) edge's error).
pub const CHI2_99_7DOF: f64 = 18.5;

impl Default for PoseGraphConfig {
    fn default() -> Self {
        Self { iterations: 30, robust_chi2: CHI2_99_6DOF, initial_damping: 1e-4, convergence: 1e-10 }
    }
}

impl PoseGraphConfig {
    /// The defaults with the kernel's scale for Sim(3) edges ([`CHI2_99_7DOF`]).
    pub fn sim3() -> Self {
        Self { robust_chi2: CHI2_99_7DOF, ..Self::default() }
    }
}

/// What a solve did.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseGraphReport {
    /// Iterations run (accepted and rejected steps).
    pub iterations: usize,
    /// Robust cost before.
    pub initial_cost: f64,
    /// Robust cost after.
    pub final_cost: f64,
    /// Each edge's final kernel weight in `(0, 1]` (near 0: rejected as an outlier).
    pub weights: Vec<f64>,
}

/// Keyframe poses of the group `G` and the measurements between them.
#[derive(Debug, Clone)]
pub struct Graph<G, const N: usize> {
    poses: Vec<G>,
    kinds: Vec<NodeKind>,
    edges: Vec<GraphEdge<G, N>>,
}

/// The SE(3) pose graph (RGB-D).
pub type PoseGraph = Graph<Se3, 6>;
/// The Sim(3) pose graph (monocular: scale drift).
pub type Sim3PoseGraph = Graph<Sim3, 7>;

impl<G, const N: usize> Default for Graph<G, N> {
    fn default() -> Self {
        Self { poses: Vec::new(), kinds: Vec::new(), edges: Vec::new() }
    }
}

/// The normal equations' `N x N` blocks by `(row, col)` block index, lower triangle
/// (`row >= col`).
type Blocks<const N: usize> = BTreeMap<(usize, usize), [[f64; N]; N]>;

/// Largest damping before a solve gives up on improving.
const MAX_DAMPING: f64 = 1e12;
/// Smallest damping an accepted step lowers it to.
const MIN_DAMPING: f64 = 1e-12;
/// Added to every diagonal entry of the normal equations, so that a node constrained in only
/// some directions keeps them positive definite.
const DIAGONAL_FLOOR: f64 = 1e-12;

impl<G: GraphPose<N>, const N: usize> Graph<G, N> {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a node (`world_from_camera`) and returns its index.
    pub fn add_node(&mut self, world_from_camera: G, kind: NodeKind) -> usize {
        self.poses.push(world_from_camera);
        self.kinds.push(kind);
        self.poses.len() - 1
    }

    /// Adds an edge; its nodes must exist and differ, its pose and information be finite.
    pub fn add_edge(&mut self, edge: GraphEdge<G, N>) -> Result<(), SlamError> {
        let n = self.poses.len();
        if !(edge.from < n && edge.to < n && edge.from != edge.to) {
            return Err(SlamError::Input(format!("pose-graph edge {} -> {}: the graph has nodes 0..{n}", edge.from, edge.to)));
        }
        if !(edge.measured.is_finite() && edge.information.iter().flatten().all(|x| x.is_finite())) {
            return Err(SlamError::Input(format!("pose-graph edge {} -> {}: a non-finite measurement or information", edge.from, edge.to)));
        }
        self.edges.push(edge);
        Ok(())
    }

    /// The current poses.
    pub fn poses(&self) -> &[G] {
        &self.poses
    }

    /// The edges.
    pub fn edges(&self) -> &[GraphEdge<G, N>] {
        &self.edges
    }

    /// Robust cost of the current poses.
    pub fn cost(&self, cfg: &PoseGraphConfig) -> f64 {
        self.edges.iter().map(|e| cauchy(mahalanobis(&residual(&self.poses, e), &e.information), cfg.robust_chi2)).sum()
    }

    /// Levenberg-Marquardt with the Cauchy kernel reweighted at each linearisation. Without a
    /// free node or an edge nothing moves.
    pub fn optimise(&mut self, cfg: &PoseGraphConfig) -> Result<PoseGraphReport, SlamError> {
        if !self.kinds.contains(&NodeKind::Fixed) {
            return Err(SlamError::Input("pose graph without a fixed node: the gauge is free".into()));
        }
        let (var, free) = self.variables();
        let initial_cost = self.cost(cfg);
        let mut report = PoseGraphReport { iterations: 0, initial_cost, final_cost: initial_cost, weights: vec![1.0; self.edges.len()] };
        if free == 0 || self.edges.is_empty() {
            report.weights = self.weights(cfg);
            return Ok(report);
        }
        let mut lambda = cfg.initial_damping;
        let mut cost = initial_cost;
        let mut symbolic: Option<SymbolicLlt<usize>> = None;
        while report.iterations < cfg.iterations {
            report.iterations += 1;
            let (blocks, gradient) = self.normal_equations(&var, cfg);
            let step = solve_damped(&blocks, &gradient, N * free, lambda, &mut symbolic)?;
            let before = self.poses.clone();
            for (node, v) in var.iter().enumerate() {
                if let Some(v) = v {
                    let d: [f64; N] = std::array::from_fn(|k| step[N * v + k]);
                    self.poses[node] = G::exp(d) * self.poses[node];
                }
            }
            let new_cost = self.cost(cfg);
            if new_cost < cost {
                let converged = cost - new_cost <= cfg.convergence * cost;
                cost = new_cost;
                lambda = (lambda / 10.0).max(MIN_DAMPING);
                if converged {
                    break;
                }
            } else {
                self.poses = before;
                lambda *= 10.0;
                if !(lambda < MAX_DAMPING) {
                    break;
                }
            }
        }
        report.final_cost = cost;
        report.weights = self.weights(cfg);
        Ok(report)
    }

    /// Each node's variable index (`None` when fixed) and the number of free nodes.
    fn variables(&self) -> (Vec<Option<usize>>, usize) {
        let mut free = 0;
        let var = self
            .kinds
            .iter()
            .map(|k| match k {
                NodeKind::Fixed => None,
                NodeKind::Free => {
                    free += 1;
                    Some(free - 1)
                }
            })
            .collect();
        (var, free)
    }

    fn weights(&self, cfg: &PoseGraphConfig) -> Vec<f64> {
        self.edges.iter().map(|e| cauchy_weight(mahalanobis(&residual(&self.poses, e), &e.information), cfg.robust_chi2)).collect()
    }

    /// The Gauss-Newton blocks (lower triangle by block, `(row, col)` with `row >= col`) and
    /// the gradient, each edge weighted by its kernel.
    fn normal_equations(&self, var: &[Option<usize>], cfg: &PoseGraphConfig) -> (Blocks<N>, Vec<f64>) {
        let free = var.iter().flatten().count();
        let mut blocks = Blocks::<N>::new();
        let mut gradient = vec![0.0; N * free];
        for e in &self.edges {
            let r = residual(&self.poses, e);
            let w = cauchy_weight(mahalanobis(&r, &e.information), cfg.robust_chi2);
            let j = jacobian_to(&self.poses[e.to], &r);
            // A = w J' Omega J, g = w J' Omega r (for `to`; `from` has -J).
            let oj = mat_mul(&e.information, &j);
            let a = scaled(&mat_mul(&transpose(&j), &oj), w);
            let or = mat_vec(&e.information, &r);
            let g: [f64; N] = std::array::from_fn(|k| w * (0..N).map(|m| j[m][k] * or[m]).sum::<f64>());
            let (vi, vj) = (var[e.from], var[e.to]);
            let mut add = |key: (usize, usize), m: &[[f64; N]; N]| {
                let b = blocks.entry(key).or_insert([[0.0; N]; N]);
                for (br, mr) in b.iter_mut().zip(m) {
                    for (x, y) in br.iter_mut().zip(mr) {
                        *x += y;
                    }
                }
            };
            if let Some(vi) = vi {
                add((vi, vi), &a);
                for k in 0..N {
                    gradient[N * vi + k] -= g[k];
                }
            }
            if let Some(vj) = vj {
                add((vj, vj), &a);
                for k in 0..N {
                    gradient[N * vj + k] += g[k];
                }
            }
            if let (Some(vi), Some(vj)) = (vi, vj) {
                // H_ij = -A; stored below the diagonal.
                let (row, col) = if vi > vj { (vi, vj) } else { (vj, vi) };
                add((row, col), &scaled(&a, -1.0));
            }
        }
        (blocks, gradient)
    }
}

/// Solves `(H + lambda diag(H)) x = -g` by sparse Cholesky (the symbolic factorisation kept
/// across calls with the same pattern).
fn solve_damped<const N: usize>(
    blocks: &Blocks<N>,
    gradient: &[f64],
    n: usize,
    lambda: f64,
    symbolic: &mut Option<SymbolicLlt<usize>>,
) -> Result<Vec<f64>, SlamError> {
    let mut triplets = Vec::with_capacity(blocks.len() * N * N);
    for (&(br, bc), b) in blocks {
        for (r, row) in b.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                let (i, j) = (N * br + r, N * bc + c);
                if i < j {
                    continue;
                }
                let v = if i == j { v * (1.0 + lambda) + DIAGONAL_FLOOR } else { v };
                triplets.push(Triplet::new(i, j, v));
            }
        }
    }
    let h = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets)
        .map_err(|e| SlamError::Mapping(format!("pose graph: sparse matrix: {e:?}")))?;
    let sym = match symbolic {
        Some(s) => s.clone(),
        None => {
            let s = SymbolicLlt::try_new(h.symbolic(), Side::Lower).map_err(|e| SlamError::Mapping(format!("pose graph: ordering: {e:?}")))?;
            *symbolic = Some(s.clone());
            s
        }
    };
    let llt = Llt::try_new_with_symbolic(sym, h.as_ref(), Side::Lower)
        .map_err(|e| SlamError::Mapping(format!("pose graph: the normal equations are not positive definite ({e:?})")))?;
    let mut rhs = Mat::<f64>::from_fn(n, 1, |i, _| -gradient[i]);
    llt.solve_in_place(rhs.as_mut());
    Ok((0..n).map(|i| rhs[(i, 0)]).collect())
}

/// `Log(measured^-1 T_from^-1 T_to)`.
fn residual<G: GraphPose<N>, const N: usize>(poses: &[G], e: &GraphEdge<G, N>) -> [f64; N] {
    (e.measured.inverse() * poses[e.from].inverse() * poses[e.to]).log()
}

/// `dr/dd_to = (I + ad(r) / 2) Ad(T_to^-1)`.
fn jacobian_to<G: GraphPose<N>, const N: usize>(to: &G, r: &[f64; N]) -> [[f64; N]; N] {
    let mut jr_inv = scaled(&G::small_adjoint(r), 0.5);
    for (i, row) in jr_inv.iter_mut().enumerate() {
        row[i] += 1.0;
    }
    mat_mul(&jr_inv, &to.inverse().adjoint())
}

fn mahalanobis<const N: usize>(r: &[f64; N], info: &Information<N>) -> f64 {
    let or = mat_vec(info, r);
    r.iter().zip(&or).map(|(a, b)| a * b).sum()
}

/// `c^2 ln(1 + s / c^2)`.
fn cauchy(s: f64, c2: f64) -> f64 {
    c2 * (s / c2).ln_1p()
}

/// `rho'(s) = 1 / (1 + s / c^2)`.
fn cauchy_weight(s: f64, c2: f64) -> f64 {
    1.0 / (1.0 + s / c2)
}

fn mat_mul<const N: usize>(a: &[[f64; N]; N], b: &[[f64; N]; N]) -> [[f64; N]; N] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..N).map(|k| a[i][k] * b[k][j]).sum()))
}

fn mat_vec<const N: usize>(a: &[[f64; N]; N], v: &[f64; N]) -> [f64; N] {
    std::array::from_fn(|i| (0..N).map(|k| a[i][k] * v[k]).sum())
}

fn transpose<const N: usize>(a: &[[f64; N]; N]) -> [[f64; N]; N] {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn scaled<const N: usize>(a: &[[f64; N]; N], s: f64) -> [[f64; N]; N] {
    a.map(|row| row.map(|x| x * s))
}

/// A diagonal SE(3) information matrix: `1 / sigma^2` for translation (metres) and rotation
/// (radians).
pub fn diagonal_information(sigma_translation: f64, sigma_rotation: f64) -> Information {
    let mut info = [[0.0; 6]; 6];
    for k in 0..3 {
        info[k][k] = 1.0 / (sigma_translation * sigma_translation);
        info[k + 3][k + 3] = 1.0 / (sigma_rotation * sigma_rotation);
    }
    info
}

/// A diagonal Sim(3) information matrix: [`diagonal_information`]'s, and `1 / sigma^2` for the
/// log-scale `sigma` (a relative scale error: 0.01 is 1%).
pub fn diagonal_information_sim3(sigma_translation: f64, sigma_rotation: f64, sigma_log_scale: f64) -> Information<7> {
    let se3 = diagonal_information(sigma_translation, sigma_rotation);
    let mut info = [[0.0; 7]; 7];
    for k in 0..6 {
        info[k][k] = se3[k][k];
    }
    info[6][6] = 1.0 / (sigma_log_scale * sigma_log_scale);
    info
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use motiongs_core::So3;

    /// A square loop of `n` poses around a circle (radius 2 m, facing the centre).
    fn circle(n: usize) -> Vec<Se3> {
        (0..n)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / n as f64;
                Se3::new(So3::exp(DVec3::new(0.0, 0.0, a)), DVec3::new(2.0 * a.cos(), 2.0 * a.sin(), 0.1 * (3.0 * a).sin()))
            })
            .collect()
    }

    fn rel(a: &Se3, b: &Se3) -> Se3 {
        a.inverse() * *b
    }

    /// Odometry with a constant bias (drift), integrated from the first pose.
    fn drifted(truth: &[Se3], bias: [f64; 6]) -> Vec<Se3> {
        let mut est = vec![truth[0]];
        for w in truth.windows(2) {
            let next = *est.last().unwrap() * rel(&w[0], &w[1]) * Se3::exp(bias);
            est.push(next);
        }
        est
    }

    fn graph(est: &[Se3], loops: &[(usize, usize, Se3)]) -> PoseGraph {
        let mut g = PoseGraph::new();
        for (k, p) in est.iter().enumerate() {
            g.add_node(*p, if k == 0 { NodeKind::Fixed } else { NodeKind::Free });
        }
        let info = diagonal_information(0.01, 0.005);
        for k in 1..est.len() {
            // The odometry edges carry the drifted relative motion.
            g.add_edge(Edge { from: k - 1, to: k, measured: rel(&est[k - 1], &est[k]), information: info, kind: EdgeKind::Odometry }).unwrap();
        }
        for &(i, j, m) in loops {
            g.add_edge(Edge { from: i, to: j, measured: m, information: scaled(&info, 4.0), kind: EdgeKind::Loop }).unwrap();
        }
        g
    }

    fn max_error(a: &[Se3], b: &[Se3]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x.translation - y.translation).length()).fold(0.0, f64::max)
    }

    /// Central differences of an edge's residual on tangent-space perturbations of either node
    /// against [`jacobian_to`] (and its negative for `from`); `failures` collects the misses.
    fn check_jacobians<G: GraphPose<N>, const N: usize>(poses: [G; 2], off: [f64; N], failures: &mut Vec<String>) {
        // A measurement off the truth, so the residual is not zero.
        let measured = poses[0].inverse() * poses[1] * G::exp(off);
        let mut information = [[0.0; N]; N];
        for (k, row) in information.iter_mut().enumerate() {
            row[k] = 1.0;
        }
        let e = GraphEdge { from: 0, to: 1, measured, information, kind: EdgeKind::Loop };
        let r = residual(&poses, &e);
        let j = jacobian_to(&poses[1], &r);
        let h = 1e-6;
        for k in 0..N {
            let mut d = [0.0; N];
            d[k] = h;
            let plus = residual(&[poses[0], G::exp(d) * poses[1]], &e);
            let from_plus = residual(&[G::exp(d) * poses[0], poses[1]], &e);
            d[k] = -h;
            let minus = residual(&[poses[0], G::exp(d) * poses[1]], &e);
            let from_minus = residual(&[G::exp(d) * poses[0], poses[1]], &e);
            for m in 0..N {
                let fd = (plus[m] - minus[m]) / (2.0 * h);
                let fd_from = (from_plus[m] - from_minus[m]) / (2.0 * h);
                // Second order in the residual (|r| ~ 0.04): 1e-3 absolute.
                if (fd - j[m][k]).abs() > 1e-3 {
                    failures.push(format!("N={N} to d{m}/d{k}: fd {fd:.6} analytic {:.6}", j[m][k]));
                }
                if (fd_from + j[m][k]).abs() > 1e-3 {
                    failures.push(format!("N={N} from d{m}/d{k}: fd {fd_from:.6} analytic {:.6}", -j[m][k]));
                }
            }
        }
    }

    #[test]
    fn jacobians_match_central_differences() {
        let mut failures = Vec::new();
        let se3 = [Se3::exp([0.3, -0.2, 0.1, 0.2, -0.1, 0.3]), Se3::exp([1.0, 0.5, -0.3, -0.2, 0.4, 0.1])];
        check_jacobians(se3, [0.02, -0.01, 0.03, 0.01, 0.02, -0.015], &mut failures);
        // Scales away from 1 and a scale error in the measurement: the `sigma` row and column
        // of `ad` and `Ad` matter.
        let sim3 = [Sim3::exp([0.3, -0.2, 0.1, 0.2, -0.1, 0.3, 0.4]), Sim3::exp([1.0, 0.5, -0.3, -0.2, 0.4, 0.1, -0.3])];
        check_jacobians(sim3, [0.02, -0.01, 0.03, 0.01, 0.02, -0.015, 0.025], &mut failures);
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// Monocular odometry that drifts in scale too: each relative motion's translation grows
    /// by `e^sigma` a step (the map's scale creeping), integrated from the first pose; the
    /// odometry edges are those relative motions at scale 1 (a keyframe's own scale is unknown
    /// to tracking), so the drift sits in the poses.
    fn scale_drifted(truth: &[Se3], bias: [f64; 6], sigma: f64) -> Vec<Sim3> {
        let mut est = vec![Sim3::from(truth[0])];
        let mut scale = 1.0;
        for w in truth.windows(2) {
            scale *= sigma.exp();
            let step = rel(&w[0], &w[1]) * Se3::exp(bias);
            let scaled_step = Sim3::new(step.rotation, step.translation * scale, 1.0);
            let next = *est.last().unwrap() * scaled_step;
            est.push(next);
        }
        est
    }

    /// Whether a test's loop edge carries the scale between the two maps.
    #[derive(Clone, Copy)]
    enum LoopScale {
        Measured,
        Ignored,
    }

    fn max_error_sim3(a: &[Sim3], b: &[Se3]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x.translation - y.translation).length()).fold(0.0, f64::max)
    }

    #[test]
    fn a_sim3_loop_edge_removes_the_scale_drift() {
        let truth = circle(60);
        // 1% scale growth a keyframe (1.8x over the circle), and a small pose bias.
        let est = scale_drifted(&truth, [0.001, 0.0, 0.0, 0.0, 0.0, 0.0005], 0.01);
        let before = max_error_sim3(&est, &truth);
        assert!(before > 0.5, "the odometry drifts ({before} m)");
        // The odometry's scale uncertain at the drift's size (2% a keyframe).
        let odometry = diagonal_information_sim3(0.01, 0.005, 0.02);
        // Keyframe 59's map is `s59` times the first's (its last step's scale).
        let s59 = (0.01f64 * 59.0).exp();
        let build = |scale: LoopScale| {
            let mut g = Sim3PoseGraph::new();
            for (k, p) in est.iter().enumerate() {
                g.add_node(*p, if k == 0 { NodeKind::Fixed } else { NodeKind::Free });
            }
            for k in 1..est.len() {
                g.add_edge(Sim3Edge { from: k - 1, to: k, measured: est[k - 1].inverse() * est[k], information: odometry, kind: EdgeKind::Odometry })
                    .unwrap();
            }
            // The revisit: the first keyframe seen from the last, its translation in the last
            // keyframe's scale, and the scale between the two maps, as a Sim(3) alignment of
            // the last keyframe's map to the first's measures it (`W_59^-1 W_0` of the
            // corrected nodes, whose scales are `1 / s` of their maps').
            let t = rel(&truth[59], &truth[0]);
            let measured_scale = match scale {
                LoopScale::Measured => s59,
                LoopScale::Ignored => 1.0,
            };
            let measured = Sim3::new(t.rotation, t.translation * s59, measured_scale);
            g.add_edge(Sim3Edge { from: 59, to: 0, measured, information: scaled(&odometry, 4.0), kind: EdgeKind::Loop }).unwrap();
            g
        };
        let mut g = build(LoopScale::Measured);
        let report = g.optimise(&PoseGraphConfig::sim3()).unwrap();
        let after = max_error_sim3(g.poses(), &truth);
        assert!(report.final_cost < report.initial_cost);
        // 1.62 -> 0.05 m.
        assert!(after < before / 10.0, "max error {before} -> {after} m");
        // The scale correction is what does it: the same loop with the maps' scale taken as
        // equal (no scale in the measurement) leaves most of the drift.
        // A measurement without a positive scale is refused.
        let zero_scale = Sim3Edge { from: 0, to: 1, measured: Sim3::new(So3::IDENTITY, DVec3::ZERO, 0.0), information: odometry, kind: EdgeKind::Loop };
        let err = build(LoopScale::Measured).add_edge(zero_scale).unwrap_err();
        assert!(err.to_string().contains("non-finite"), "{err}");
        let mut no_scale = build(LoopScale::Ignored);
        no_scale.optimise(&PoseGraphConfig::sim3()).unwrap();
        let without = max_error_sim3(no_scale.poses(), &truth);
        assert!(without > 2.0 * after, "without the loop's scale {without} m, with it {after} m");
    }

    #[test]
    fn a_loop_edge_removes_the_drift() {
        let truth = circle(60);
        let est = drifted(&truth, [0.004, 0.0, 0.001, 0.0, 0.0, 0.002]);
        let before = max_error(&est, &truth);
        assert!(before > 0.1, "the odometry drifts ({before} m)");
        // The revisit: the last pose against the first, measured exactly.
        let mut g = graph(&est, &[(59, 0, rel(&truth[59], &truth[0]))]);
        let report = g.optimise(&PoseGraphConfig::default()).unwrap();
        let after = max_error(g.poses(), &truth);
        assert!(report.final_cost < report.initial_cost);
        assert!(after < before / 3.0, "max error {before} -> {after} m");
        assert!(report.weights.iter().all(|&w| w > 0.3), "{:?}", report.weights);
    }

    #[test]
    fn a_wrong_loop_is_down_weighted() {
        let truth = circle(60);
        let est = drifted(&truth, [0.0005, 0.0, 0.0, 0.0, 0.0, 0.0002]);
        let good = (59, 0, rel(&truth[59], &truth[0]));
        let mut reference = graph(&est, &[good]);
        reference.optimise(&PoseGraphConfig::default()).unwrap();
        // A false loop: pose 30 claimed to be where pose 10 is (across the circle).
        let wrong = (30, 10, Se3::exp([0.05, 0.0, 0.0, 0.0, 0.0, 0.1]));
        let mut g = graph(&est, &[good, wrong]);
        let report = g.optimise(&PoseGraphConfig::default()).unwrap();
        let shift = max_error(g.poses(), reference.poses());
        assert!(shift < 0.01, "the wrong loop moved the trajectory by {shift} m");
        let w = *report.weights.last().unwrap();
        assert!(w < 1e-3, "the wrong loop keeps weight {w}");
        // Without the kernel (an enormous scale) the wrong loop bends the graph.
        let mut plain = graph(&est, &[good, wrong]);
        plain.optimise(&PoseGraphConfig { robust_chi2: 1e12, ..Default::default() }).unwrap();
        assert!(max_error(plain.poses(), reference.poses()) > 0.1);
    }

    #[test]
    fn bad_graphs_are_refused() {
        let mut g = PoseGraph::new();
        g.add_node(Se3::default(), NodeKind::Free);
        let info = diagonal_information(0.01, 0.01);
        let err = g.add_edge(Edge { from: 0, to: 3, measured: Se3::default(), information: info, kind: EdgeKind::Odometry }).unwrap_err();
        assert!(err.to_string().contains("0 -> 3"), "{err}");
        g.add_node(Se3::default(), NodeKind::Free);
        g.add_edge(Edge { from: 0, to: 1, measured: Se3::default(), information: info, kind: EdgeKind::Odometry }).unwrap();
        let err = g.optimise(&PoseGraphConfig::default()).unwrap_err();
        assert!(err.to_string().contains("gauge"), "{err}");
    }
}
