//! Normal equations of the 8-unknown pose problem (the twist, then the exposure's log-gain and
//! bias), their robust (Huber, IRLS) sums over pixels and their damped Cholesky solve.

/// Unknowns of the Gauss-Newton system: the twist, then log-gain and bias of the exposure.
pub(crate) const UNKNOWNS: usize = 8;

/// `J^T W J`, `J^T W r` and the robust cost, summed over some pixels.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NormalEquations {
    pub(super) h: [[f64; UNKNOWNS]; UNKNOWNS],
    pub(super) g: [f64; UNKNOWNS],
    pub(super) cost: f64,
    /// The robust cost of these residuals with the weights of the previous linearisation
    /// (its rendered opacity and depth-valid pixels): what a step is judged by, so that a step
    /// cannot lower the cost by turning the camera away from the map (where the opacity weight
    /// would vanish).
    pub(super) cost_at_previous_weights: f64,
}

/// `0.5 sum_k stiffness_k xi_k^2`.
pub(super) fn prior_cost(xi: &[f64; 6], stiffness: &[f64; 6]) -> f64 {
    (0..6).map(|k| 0.5 * stiffness[k] * xi[k] * xi[k]).sum()
}

/// Huber cost of residual `r` and its IRLS weight `huber'(r) / r`.
#[inline]
pub(crate) fn huber(r: f32, delta: f32) -> (f32, f32) {
    let a = r.abs();
    if a <= delta { (0.5 * r * r / delta, 1.0 / delta) } else { (a - 0.5 * delta, 1.0 / a) }
}

impl NormalEquations {
    pub(crate) const ZERO: Self = Self { h: [[0.0; UNKNOWNS]; UNKNOWNS], g: [0.0; UNKNOWNS], cost: 0.0, cost_at_previous_weights: 0.0 };

    /// Adds `scale` times `o` (its costs included).
    pub(crate) fn add_scaled(&mut self, o: &Self, scale: f64) {
        self.cost += scale * o.cost;
        self.cost_at_previous_weights += scale * o.cost_at_previous_weights;
        for p in 0..UNKNOWNS {
            self.g[p] += scale * o.g[p];
            for q in p..UNKNOWNS {
                self.h[p][q] += scale * o.h[p][q];
            }
        }
    }

    /// The robust cost.
    #[cfg(test)]
    pub(crate) fn cost(&self) -> f64 {
        self.cost
    }

    /// `J^T W r`: with IRLS weights, the gradient of the robust cost.
    #[cfg(test)]
    pub(crate) fn gradient(&self) -> [f64; UNKNOWNS] {
        self.g
    }

    /// The robust cost of these residuals under the previous linearisation's weights.
    pub(crate) fn cost_at_previous_weights(&self) -> f64 {
        self.cost_at_previous_weights
    }

    /// Sets the cost under the previous linearisation's weights (computed beside the sums).
    pub(crate) fn set_cost_at_previous_weights(&mut self, cost: f64) {
        self.cost_at_previous_weights = cost;
    }

    /// For a problem whose weights do not change between linearisations: the cost is what the
    /// next step is judged by.
    pub(crate) fn with_fixed_weights(mut self) -> Self {
        self.cost_at_previous_weights = self.cost;
        self
    }

    /// Adds the prior `0.5 sum_k stiffness_k (xi_k + delta_k)^2` over the twist, where `xi` is
    /// the twist from the prior's mean to the pose linearised at (`pose = Exp(xi) mean`, to
    /// first order in the step `delta`).
    pub(super) fn add_prior(&mut self, xi: &[f64; 6], stiffness: &[f64; 6]) {
        let cost = prior_cost(xi, stiffness);
        self.cost += cost;
        self.cost_at_previous_weights += cost;
        for k in 0..6 {
            self.h[k][k] += stiffness[k];
            self.g[k] += stiffness[k] * xi[k];
        }
    }

    pub(crate) fn add_assign(&mut self, o: &Self) {
        self.add_scaled(o, 1.0); // exact: the products by 1 change no bit
    }

    /// Solves `(H + lambda diag H) x = -g` over the first `n` unknowns (Cholesky; the damped
    /// matrix is positive definite unless `H` is degenerate, then `None`). Hand-written: an
    /// 8x8 solve per iteration needs no allocation and no linear-algebra crate.
    pub(super) fn solve(&self, n: usize, lambda: f64) -> Option<[f64; UNKNOWNS]> {
        let mut a = [[0.0f64; UNKNOWNS]; UNKNOWNS];
        for p in 0..n {
            for q in p..n {
                a[p][q] = self.h[p][q];
                a[q][p] = self.h[p][q];
            }
            a[p][p] += lambda * self.h[p][p] + 1e-12;
        }
        // In-place Cholesky: lower triangle L with A = L L^T.
        for j in 0..n {
            let mut d = a[j][j];
            for k in 0..j {
                d -= a[j][k] * a[j][k];
            }
            if !(d > 0.0 && d.is_finite()) {
                return None;
            }
            let d = d.sqrt();
            a[j][j] = d;
            for i in j + 1..n {
                let mut v = a[i][j];
                for k in 0..j {
                    v -= a[i][k] * a[j][k];
                }
                a[i][j] = v / d;
            }
        }
        let mut x = [0.0f64; UNKNOWNS];
        for i in 0..n {
            let mut v = -self.g[i];
            for k in 0..i {
                v -= a[i][k] * x[k];
            }
            x[i] = v / a[i][i];
        }
        for i in (0..n).rev() {
            let mut v = x[i];
            for k in i + 1..n {
                v -= a[k][i] * x[k];
            }
            x[i] = v / a[i][i];
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    }
}

/// Residuals a [`PixelSums`] buffers before it sums them into its `f64` sums.
const BLOCK: usize = 128;

/// Sums of the normal equations over some pixels. Residuals are buffered as Jacobian rows with
/// their IRLS weights; a full block is summed by a kernel compiled for the widest instruction set
/// the CPU has (pulp's runtime dispatch: AVX2 + FMA or AVX-512 on x86-64, NEON on aarch64, the
/// baseline otherwise; the binary itself targets baseline x86-64), in `f32` over the block
/// (one 8-wide row of `J^T W J` a vector FMA), then added to the `f64` sums: a block's
/// rounding is that of a hundred terms. Summed one by one in `f64` these sums were a third of
/// a Gauss-Newton evaluation's instructions.
pub(crate) struct PixelSums {
    total: NormalEquations,
    rows: [[f32; UNKNOWNS]; BLOCK],
    weights: [f32; BLOCK],
    residuals: [f32; BLOCK],
    pending: usize,
    arch: pulp::Arch,
}

impl PixelSums {
    pub(crate) fn new() -> Self {
        Self {
            total: NormalEquations::ZERO,
            rows: [[0.0; UNKNOWNS]; BLOCK],
            weights: [0.0; BLOCK],
            residuals: [0.0; BLOCK],
            pending: 0,
            arch: pulp::Arch::new(),
        }
    }

    /// Adds one residual `r` with Jacobian row `j`, loss weight `scale` and Huber threshold
    /// `delta`: cost `scale * huber(r)`, IRLS weight `scale * huber'(r) / r`.
    #[inline]
    pub(crate) fn add(&mut self, j: &[f32; UNKNOWNS], r: f32, scale: f32, delta: f32) {
        let (rho, w) = huber(r, delta);
        self.total.cost += (scale * rho) as f64;
        let k = self.pending;
        self.weights[k] = scale * w;
        self.rows[k] = *j;
        self.residuals[k] = r;
        self.pending += 1;
        if self.pending == BLOCK {
            self.fold();
        }
    }

    /// Adds a cost that no unknown moves (a residual that could not be formed).
    pub(crate) fn add_cost(&mut self, cost: f64) {
        self.total.cost += cost;
    }

    fn fold(&mut self) {
        struct Block<'a>(&'a [[f32; UNKNOWNS]], &'a [f32], &'a [f32]);
        impl pulp::WithSimd for Block<'_> {
            type Output = ([[f32; UNKNOWNS]; UNKNOWNS], [f32; UNKNOWNS]);
            #[inline(always)]
            fn with_simd<S: pulp::Simd>(self, _: S) -> Self::Output {
                let (mut h, mut g) = ([[0.0f32; UNKNOWNS]; UNKNOWNS], [0.0f32; UNKNOWNS]);
                for ((j, w), r) in self.0.iter().zip(self.1).zip(self.2) {
                    let wj = j.map(|x| w * x);
                    for p in 0..UNKNOWNS {
                        g[p] += wj[p] * r;
                        // The full row (the lower triangle is never read): one vector.
                        for q in 0..UNKNOWNS {
                            h[p][q] += wj[p] * j[q];
                        }
                    }
                }
                (h, g)
            }
        }
        let n = self.pending;
        let (h, g) = self.arch.dispatch(Block(&self.rows[..n], &self.weights[..n], &self.residuals[..n]));
        for p in 0..UNKNOWNS {
            self.total.g[p] += g[p] as f64;
            for q in p..UNKNOWNS {
                self.total.h[p][q] += h[p][q] as f64;
            }
        }
        self.pending = 0;
    }

    /// The sums.
    pub(crate) fn finish(mut self) -> NormalEquations {
        self.fold();
        self.total
    }
}
