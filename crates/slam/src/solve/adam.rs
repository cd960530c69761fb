//! Adam over a small fixed vector in `f64` (pose twists, exposure): the optimiser of tracking's
//! Adam solver and of mapping's window poses. The Gaussians' Adam (`motiongs_core::optim`) is
//! another: `f32` over the cloud's parameter arrays, with densification's row operations.

/// Adam over a small fixed vector (pose twists, exposure).
pub(crate) struct Adam<const N: usize> {
    m: [f64; N],
    v: [f64; N],
    t: i32,
}

impl<const N: usize> Adam<N> {
    pub(crate) fn new() -> Self {
        Self { m: [0.0; N], v: [0.0; N], t: 0 }
    }
    /// The update (to add) for gradient `g` and per-component rates `lr`.
    pub(crate) fn step(&mut self, g: &[f64; N], lr: &[f64; N]) -> [f64; N] {
        let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-8);
        self.t += 1;
        let (c1, c2) = (1.0 - b1.powi(self.t), 1.0 - b2.powi(self.t));
        std::array::from_fn(|k| {
            self.m[k] = b1 * self.m[k] + (1.0 - b1) * g[k];
            self.v[k] = b2 * self.v[k] + (1.0 - b2) * g[k] * g[k];
            -lr[k] * (self.m[k] / c1) / ((self.v[k] / c2).sqrt() + eps)
        })
    }
}

