//! A pose graph over keyframes, solved in SE(3) by Levenberg-Marquardt on faer's sparse
//! Cholesky (a supernodal `LL^T` with a fill-reducing ordering, computed symbolically once per
//! graph and numerically per iteration; faer is the workspace's linear-algebra crate already,
//! so no factor-graph crate is added for one solver).
//!
//! Nodes are `world_from_camera` poses. An edge `i -> j` measures `i_from_j = T_i^-1 T_j`
//! with a 6x6 information matrix in the twist order `(rho, theta)`; its residual is
//! `r = Log(measured^-1 T_i^-1 T_j)`. Updates are left perturbations (`T <- Exp(d) T`, the
//! workspace's convention), so with `E = measured^-1 T_i^-1 T_j`:
//! `dr/dd_j = Jr^-1(r) Ad(T_j^-1)` and `dr/dd_i = -dr/dd_j`, with `Jr^-1(r) = I + ad(r) / 2`
//! to second order in the residual. Every edge's squared Mahalanobis error `s = r' Omega r` goes
//! through a Cauchy kernel `rho(s) = c^2 ln(1 + s / c^2)` (iteratively reweighted), so a wrong
//! loop edge, whose error stays large, gets a weight near zero instead of bending the graph.
//! Fixed nodes hold the gauge (at least one is needed).

use crate::SlamError;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use motiongs_core::{Se3, hat};
use std::collections::BTreeMap;

/// A 6x6 information matrix, twist order `(rho, theta)`.
pub type Information = [[f64; 6]; 6];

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

/// A relative-pose measurement between two nodes.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    /// The first node.
    pub from: usize,
    /// The second node.
    pub to: usize,
    /// `from_camera_from_to_camera`, i.e. `T_from^-1 T_to` as measured.
    pub measured: Se3,
    /// Its information (inverse covariance), symmetric positive definite.
    pub information: Information,
    /// Where it comes from.
    pub kind: EdgeKind,
}

/// Options of [`PoseGraph::optimise`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseGraphConfig {
    /// Most Levenberg-Marquardt iterations.
    pub iterations: usize,
    /// The Cauchy kernel's scale `c^2` on the squared Mahalanobis error (16.8: the 99%
    /// quantile of chi-square with 6 degrees of freedom).
    pub robust_chi2: f64,
    /// Initial Levenberg damping (times the diagonal).
    pub initial_damping: f64,
    /// Stop when the cost falls by less than this fraction in an accepted step.
    pub convergence: f64,
}

impl Default for PoseGraphConfig {
    fn default() -> Self {
        Self { iterations: 30, robust_chi2: 16.8, initial_damping: 1e-4, convergence: 1e-10 }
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

/// Keyframe poses and the measurements between them.
#[derive(Debug, Clone, Default)]
pub struct PoseGraph {
    poses: Vec<Se3>,
    kinds: Vec<NodeKind>,
    edges: Vec<Edge>,
}

/// The normal equations' 6x6 blocks by `(row, col)` block index, lower triangle (`row >= col`).
type Blocks = BTreeMap<(usize, usize), [[f64; 6]; 6]>;

/// Largest damping before a solve gives up on improving.
const MAX_DAMPING: f64 = 1e12;
/// Smallest damping an accepted step lowers it to.
const MIN_DAMPING: f64 = 1e-12;
/// Added to every diagonal entry of the normal equations, so that a node constrained in only
/// some directions keeps them positive definite.
const DIAGONAL_FLOOR: f64 = 1e-12;

impl PoseGraph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a node (`world_from_camera`) and returns its index.
    pub fn add_node(&mut self, world_from_camera: Se3, kind: NodeKind) -> usize {
        self.poses.push(world_from_camera);
        self.kinds.push(kind);
        self.poses.len() - 1
    }

    /// Adds an edge; its nodes must exist and differ, its pose and information be finite.
    pub fn add_edge(&mut self, edge: Edge) -> Result<(), SlamError> {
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
    pub fn poses(&self) -> &[Se3] {
        &self.poses
    }

    /// The edges.
    pub fn edges(&self) -> &[Edge] {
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
            let step = solve_damped(&blocks, &gradient, 6 * free, lambda, &mut symbolic)?;
            let before = self.poses.clone();
            for (node, v) in var.iter().enumerate() {
                if let Some(v) = v {
                    let d: [f64; 6] = std::array::from_fn(|k| step[6 * v + k]);
                    self.poses[node] = Se3::exp(d) * self.poses[node];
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
    fn normal_equations(&self, var: &[Option<usize>], cfg: &PoseGraphConfig) -> (Blocks, Vec<f64>) {
        let free = var.iter().flatten().count();
        let mut blocks = Blocks::new();
        let mut gradient = vec![0.0; 6 * free];
        for e in &self.edges {
            let r = residual(&self.poses, e);
            let w = cauchy_weight(mahalanobis(&r, &e.information), cfg.robust_chi2);
            let j = jacobian_to(&self.poses[e.to], &r);
            // A = w J' Omega J, g = w J' Omega r (for `to`; `from` has -J).
            let oj = mat_mul(&e.information, &j);
            let a = scaled(&mat_mul(&transpose(&j), &oj), w);
            let or = mat_vec(&e.information, &r);
            let g: [f64; 6] = std::array::from_fn(|k| w * (0..6).map(|m| j[m][k] * or[m]).sum::<f64>());
            let (vi, vj) = (var[e.from], var[e.to]);
            let mut add = |key: (usize, usize), m: &[[f64; 6]; 6]| {
                let b = blocks.entry(key).or_insert([[0.0; 6]; 6]);
                for (br, mr) in b.iter_mut().zip(m) {
                    for (x, y) in br.iter_mut().zip(mr) {
                        *x += y;
                    }
                }
            };
            if let Some(vi) = vi {
                add((vi, vi), &a);
                for k in 0..6 {
                    gradient[6 * vi + k] -= g[k];
                }
            }
            if let Some(vj) = vj {
                add((vj, vj), &a);
                for k in 0..6 {
                    gradient[6 * vj + k] += g[k];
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
fn solve_damped(
    blocks: &Blocks,
    gradient: &[f64],
    n: usize,
    lambda: f64,
    symbolic: &mut Option<SymbolicLlt<usize>>,
) -> Result<Vec<f64>, SlamError> {
    let mut triplets = Vec::with_capacity(blocks.len() * 36);
    for (&(br, bc), b) in blocks {
        for (r, row) in b.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                let (i, j) = (6 * br + r, 6 * bc + c);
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
fn residual(poses: &[Se3], e: &Edge) -> [f64; 6] {
    (e.measured.inverse() * poses[e.from].inverse() * poses[e.to]).log()
}

/// `dr/dd_to = (I + ad(r) / 2) Ad(T_to^-1)`.
fn jacobian_to(to: &Se3, r: &[f64; 6]) -> [[f64; 6]; 6] {
    let (rho, theta) = (glam::DVec3::new(r[0], r[1], r[2]), glam::DVec3::new(r[3], r[4], r[5]));
    let (ht, hr) = (hat(theta), hat(rho));
    let mut jr_inv = [[0.0; 6]; 6];
    for i in 0..3 {
        for k in 0..3 {
            // ad(r) = [[hat(theta), hat(rho)], [0, hat(theta)]]; glam is column-major.
            jr_inv[i][k] = 0.5 * ht.col(k)[i];
            jr_inv[i][k + 3] = 0.5 * hr.col(k)[i];
            jr_inv[i + 3][k + 3] = 0.5 * ht.col(k)[i];
        }
    }
    for (i, row) in jr_inv.iter_mut().enumerate() {
        row[i] += 1.0;
    }
    mat_mul(&jr_inv, &to.inverse().adjoint())
}

fn mahalanobis(r: &[f64; 6], info: &Information) -> f64 {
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

fn mat_mul(a: &[[f64; 6]; 6], b: &[[f64; 6]; 6]) -> [[f64; 6]; 6] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..6).map(|k| a[i][k] * b[k][j]).sum()))
}

fn mat_vec(a: &[[f64; 6]; 6], v: &[f64; 6]) -> [f64; 6] {
    std::array::from_fn(|i| (0..6).map(|k| a[i][k] * v[k]).sum())
}

fn transpose(a: &[[f64; 6]; 6]) -> [[f64; 6]; 6] {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn scaled(a: &[[f64; 6]; 6], s: f64) -> [[f64; 6]; 6] {
    a.map(|row| row.map(|x| x * s))
}

/// A diagonal information matrix: `1 / sigma^2` for translation (metres) and rotation
/// (radians).
pub fn diagonal_information(sigma_translation: f64, sigma_rotation: f64) -> Information {
    let mut info = [[0.0; 6]; 6];
    for k in 0..3 {
        info[k][k] = 1.0 / (sigma_translation * sigma_translation);
        info[k + 3][k + 3] = 1.0 / (sigma_rotation * sigma_rotation);
    }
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

    #[test]
    fn jacobians_match_central_differences() {
        let poses = [Se3::exp([0.3, -0.2, 0.1, 0.2, -0.1, 0.3]), Se3::exp([1.0, 0.5, -0.3, -0.2, 0.4, 0.1])];
        // A measurement off the truth, so the residual is not zero.
        let measured = rel(&poses[0], &poses[1]) * Se3::exp([0.02, -0.01, 0.03, 0.01, 0.02, -0.015]);
        let e = Edge { from: 0, to: 1, measured, information: diagonal_information(1.0, 1.0), kind: EdgeKind::Loop };
        let r = residual(&poses, &e);
        let j = jacobian_to(&poses[1], &r);
        let h = 1e-6;
        let mut failures = Vec::new();
        for k in 0..6 {
            let mut d = [0.0; 6];
            d[k] = h;
            let plus = residual(&[poses[0], Se3::exp(d) * poses[1]], &e);
            d[k] = -h;
            let minus = residual(&[poses[0], Se3::exp(d) * poses[1]], &e);
            // And the `from` node: -J (to the same order).
            let from_plus = residual(&[Se3::exp(d.map(|x| -x)) * poses[0], poses[1]], &e);
            let from_minus = residual(&[Se3::exp(d) * poses[0], poses[1]], &e);
            for m in 0..6 {
                let fd = (plus[m] - minus[m]) / (2.0 * h);
                let fd_from = (from_plus[m] - from_minus[m]) / (2.0 * h);
                // Second order in the residual (|r| ~ 0.04): 1e-3 absolute.
                if (fd - j[m][k]).abs() > 1e-3 {
                    failures.push(format!("to d{m}/d{k}: fd {fd:.6} analytic {:.6}", j[m][k]));
                }
                if (fd_from + j[m][k]).abs() > 1e-3 {
                    failures.push(format!("from d{m}/d{k}: fd {fd_from:.6} analytic {:.6}", -j[m][k]));
                }
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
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
