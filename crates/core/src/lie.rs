//! Lie groups SO(3), SE(3) and Sim(3) in f64.
//!
//! Conventions (hold in the whole workspace):
//! - Tangent vectors of SE(3) are `tau = (rho, theta)`: **translation first**, then rotation.
//!   Sim(3) appends the log-scale: `(rho, theta, sigma)`.
//! - Updates are **left** perturbations: `T <- Exp(tau) * T`. With `p' = Exp(tau) * p`,
//!   `d p' / d tau |_{tau=0} = [ I | -[p]x ]`.
//! - Adjoint of SE(3) in this order: `Ad(T) = [[R, [t]x R], [0, R]]`, so that
//!   `T * Exp(tau) = Exp(Ad(T) tau) * T`.

use glam::{DMat3, DMat4, DQuat, DVec3, DVec4};
use serde::{Deserialize, Serialize};

/// Below this rotation angle (radians) exp/log use Taylor expansions.
pub const SMALL_ANGLE_EPS: f64 = 1e-8;
/// Below this |log-scale| Sim(3) uses the scale-free limits of its series.
pub const SMALL_SCALE_EPS: f64 = 1e-8;

/// Skew-symmetric matrix `[v]x` such that `[v]x w = v x w`.
pub fn hat(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

/// A rotation, stored as a unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct So3 {
    quat: DQuat,
}

impl Default for So3 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl So3 {
    /// The identity rotation.
    pub const IDENTITY: Self = Self { quat: DQuat::IDENTITY };

    /// From a quaternion; normalised here. A zero or non-finite quaternion gives `None`.
    pub fn from_quat(q: DQuat) -> Option<Self> {
        let n = q.length();
        if n.is_finite() && n > 1e-12 {
            Some(Self { quat: q / n })
        } else {
            None
        }
    }

    /// From a rotation matrix (assumed orthonormal).
    pub fn from_matrix(m: DMat3) -> Self {
        Self { quat: DQuat::from_mat3(&m).normalize() }
    }

    /// The unit quaternion.
    pub fn quat(&self) -> DQuat {
        self.quat
    }

    /// The rotation matrix.
    pub fn matrix(&self) -> DMat3 {
        DMat3::from_quat(self.quat)
    }

    /// Exponential map of a rotation vector.
    pub fn exp(omega: DVec3) -> Self {
        let theta2 = omega.length_squared();
        let theta = theta2.sqrt();
        let (imag_factor, real) = if theta < SMALL_ANGLE_EPS {
            // sin(t/2)/t ~ 1/2 - t^2/48, cos(t/2) ~ 1 - t^2/8
            (0.5 - theta2 / 48.0, 1.0 - theta2 / 8.0)
        } else {
            let half = 0.5 * theta;
            (half.sin() / theta, half.cos())
        };
        let q = DQuat::from_xyzw(omega.x * imag_factor, omega.y * imag_factor, omega.z * imag_factor, real);
        Self { quat: q.normalize() }
    }

    /// Logarithm: the rotation vector, of norm in `[0, pi]`.
    pub fn log(&self) -> DVec3 {
        let mut q = self.quat;
        if q.w < 0.0 {
            q = -q;
        }
        let v = DVec3::new(q.x, q.y, q.z);
        let n = v.length();
        if n < SMALL_ANGLE_EPS {
            // theta ~ 2 n / w, so omega ~ 2 v / w (1 - n^2 / (3 w^2))
            let w = q.w;
            v * (2.0 / w - 2.0 * n * n / (3.0 * w * w * w))
        } else {
            let theta = 2.0 * n.atan2(q.w);
            v * (theta / n)
        }
    }

    /// The inverse rotation.
    pub fn inverse(&self) -> Self {
        Self { quat: self.quat.conjugate() }
    }

    /// Rotates a point.
    pub fn act(&self, p: DVec3) -> DVec3 {
        self.quat * p
    }

    /// Adjoint (the rotation matrix).
    pub fn adjoint(&self) -> DMat3 {
        self.matrix()
    }

    /// Left Jacobian `J_l(omega)` of SO(3): `Exp(omega + d) ~ Exp(J_l d) Exp(omega)`.
    pub fn left_jacobian(omega: DVec3) -> DMat3 {
        let theta2 = omega.length_squared();
        let theta = theta2.sqrt();
        let w = hat(omega);
        let (a, b) = if theta < SMALL_ANGLE_EPS.sqrt() {
            (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
        } else {
            ((1.0 - theta.cos()) / theta2, (theta - theta.sin()) / (theta2 * theta))
        };
        DMat3::IDENTITY + w * a + w * w * b
    }
}

impl std::ops::Mul for So3 {
    type Output = So3;
    fn mul(self, rhs: So3) -> So3 {
        So3 { quat: (self.quat * rhs.quat).normalize() }
    }
}

/// A rigid transform `p -> R p + t`. Named by what it maps: `camera_from_world` maps world
/// points into the camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Se3 {
    /// Rotation part.
    pub rotation: So3,
    /// Translation part.
    pub translation: DVec3,
}

impl Se3 {
    /// The identity transform.
    pub const IDENTITY: Self = Self { rotation: So3::IDENTITY, translation: DVec3::ZERO };

    /// From rotation and translation.
    pub fn new(rotation: So3, translation: DVec3) -> Self {
        Self { rotation, translation }
    }

    /// From a 4x4 homogeneous matrix (rotation block assumed orthonormal).
    pub fn from_matrix(m: DMat4) -> Self {
        let r = DMat3::from_mat4(m);
        Self { rotation: So3::from_matrix(r), translation: m.w_axis.truncate() }
    }

    /// The 4x4 homogeneous matrix.
    pub fn matrix(&self) -> DMat4 {
        let r = self.rotation.matrix();
        DMat4::from_cols(
            r.x_axis.extend(0.0),
            r.y_axis.extend(0.0),
            r.z_axis.extend(0.0),
            DVec4::new(self.translation.x, self.translation.y, self.translation.z, 1.0),
        )
    }

    /// Exponential map of `tau = (rho, theta)`, translation first.
    pub fn exp(tau: [f64; 6]) -> Self {
        let rho = DVec3::new(tau[0], tau[1], tau[2]);
        let omega = DVec3::new(tau[3], tau[4], tau[5]);
        let v = So3::left_jacobian(omega);
        Self { rotation: So3::exp(omega), translation: v * rho }
    }

    /// Logarithm, `(rho, theta)`.
    pub fn log(&self) -> [f64; 6] {
        let omega = self.rotation.log();
        let v = So3::left_jacobian(omega);
        let rho = v.inverse() * self.translation;
        [rho.x, rho.y, rho.z, omega.x, omega.y, omega.z]
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self { rotation: r_inv, translation: -(r_inv.act(self.translation)) }
    }

    /// Applies the transform to a point.
    pub fn act(&self, p: DVec3) -> DVec3 {
        self.rotation.act(p) + self.translation
    }

    /// Adjoint `[[R, [t]x R], [0, R]]` (row-major 6x6) for the `(rho, theta)` order.
    pub fn adjoint(&self) -> [[f64; 6]; 6] {
        let r = self.rotation.matrix();
        let tr = hat(self.translation) * r;
        let mut out = [[0.0; 6]; 6];
        for i in 0..3 {
            for j in 0..3 {
                out[i][j] = r.col(j)[i];
                out[i][j + 3] = tr.col(j)[i];
                out[i + 3][j + 3] = r.col(j)[i];
            }
        }
        out
    }

    /// Left perturbation `Exp(tau) * self`.
    pub fn perturbed(&self, tau: [f64; 6]) -> Self {
        Se3::exp(tau) * *self
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.translation.is_finite() && self.rotation.quat().is_finite()
    }
}

impl std::ops::Mul for Se3 {
    type Output = Se3;
    fn mul(self, rhs: Se3) -> Se3 {
        Se3 {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation.act(rhs.translation) + self.translation,
        }
    }
}

/// A similarity transform `p -> s R p + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sim3 {
    /// Rotation part.
    pub rotation: So3,
    /// Translation part.
    pub translation: DVec3,
    /// Scale, strictly positive.
    pub scale: f64,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Coefficients `(a, b, c)` of `W = a [w]x + b [w]x^2 + c I` in the Sim(3) exponential.
fn sim3_w_coeffs(theta: f64, sigma: f64) -> (f64, f64, f64) {
    let theta2 = theta * theta;
    if sigma.abs() < SMALL_SCALE_EPS {
        let c = 1.0;
        if theta < SMALL_ANGLE_EPS.sqrt() {
            (0.5, 1.0 / 6.0, c)
        } else {
            ((1.0 - theta.cos()) / theta2, (theta - theta.sin()) / (theta2 * theta), c)
        }
    } else {
        let es = sigma.exp();
        let c = (es - 1.0) / sigma;
        if theta < SMALL_ANGLE_EPS.sqrt() {
            let s2 = sigma * sigma;
            let a = ((sigma - 1.0) * es + 1.0) / s2;
            let b = (es * 0.5 * s2 - es * sigma + es - 1.0) / (s2 * sigma);
            (a, b, c)
        } else {
            let sa = es * theta.sin();
            let sb = es * theta.cos();
            let denom = theta2 + sigma * sigma;
            let a = (sa * sigma + (1.0 - sb) * theta) / (theta * denom);
            let b = (c - ((sb - 1.0) * sigma + sa * theta) / denom) / theta2;
            (a, b, c)
        }
    }
}

impl Sim3 {
    /// The identity.
    pub const IDENTITY: Self = Self { rotation: So3::IDENTITY, translation: DVec3::ZERO, scale: 1.0 };

    /// From parts.
    pub fn new(rotation: So3, translation: DVec3, scale: f64) -> Self {
        Self { rotation, translation, scale }
    }

    /// Exponential of `(rho, theta, sigma)`, scale `e^sigma`.
    pub fn exp(tau: [f64; 7]) -> Self {
        let rho = DVec3::new(tau[0], tau[1], tau[2]);
        let omega = DVec3::new(tau[3], tau[4], tau[5]);
        let sigma = tau[6];
        let (a, b, c) = sim3_w_coeffs(omega.length(), sigma);
        let w = hat(omega);
        let wm = w * a + w * w * b + DMat3::IDENTITY * c;
        Self { rotation: So3::exp(omega), translation: wm * rho, scale: sigma.exp() }
    }

    /// Logarithm `(rho, theta, sigma)`.
    pub fn log(&self) -> [f64; 7] {
        let omega = self.rotation.log();
        let sigma = self.scale.ln();
        let (a, b, c) = sim3_w_coeffs(omega.length(), sigma);
        let w = hat(omega);
        let wm = w * a + w * w * b + DMat3::IDENTITY * c;
        let rho = wm.inverse() * self.translation;
        [rho.x, rho.y, rho.z, omega.x, omega.y, omega.z, sigma]
    }

    /// The inverse.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        let s_inv = 1.0 / self.scale;
        Self { rotation: r_inv, translation: -(r_inv.act(self.translation) * s_inv), scale: s_inv }
    }

    /// Applies the transform to a point.
    pub fn act(&self, p: DVec3) -> DVec3 {
        self.rotation.act(p) * self.scale + self.translation
    }

    /// Whether every component is finite and the scale positive.
    pub fn is_finite(&self) -> bool {
        self.translation.is_finite() && self.rotation.quat().is_finite() && self.scale.is_finite() && self.scale > 0.0
    }

    /// Adjoint (row-major 7x7) for `(rho, theta, sigma)`:
    /// `[[sR, [t]x R, -t], [0, R, 0], [0, 0, 1]]`.
    pub fn adjoint(&self) -> [[f64; 7]; 7] {
        let r = self.rotation.matrix();
        let tr = hat(self.translation) * r;
        let mut out = [[0.0; 7]; 7];
        for i in 0..3 {
            for j in 0..3 {
                out[i][j] = self.scale * r.col(j)[i];
                out[i][j + 3] = tr.col(j)[i];
                out[i + 3][j + 3] = r.col(j)[i];
            }
            out[i][6] = -self.translation[i];
        }
        out[6][6] = 1.0;
        out
    }

    /// The 4x4 matrix `[[sR, t], [0, 1]]`.
    pub fn matrix(&self) -> DMat4 {
        let r = self.rotation.matrix() * self.scale;
        DMat4::from_cols(
            r.x_axis.extend(0.0),
            r.y_axis.extend(0.0),
            r.z_axis.extend(0.0),
            self.translation.extend(1.0),
        )
    }
}

impl std::ops::Mul for Sim3 {
    type Output = Sim3;
    fn mul(self, rhs: Sim3) -> Sim3 {
        Sim3 {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation.act(rhs.translation) * self.scale + self.translation,
            scale: self.scale * rhs.scale,
        }
    }
}

impl From<Se3> for Sim3 {
    fn from(t: Se3) -> Self {
        Sim3 { rotation: t.rotation, translation: t.translation, scale: 1.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn vec3(r: f64) -> impl Strategy<Value = DVec3> {
        (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| DVec3::new(x, y, z))
    }

    /// Rotation vectors strictly inside the injectivity radius (norm < pi).
    fn rotvec() -> impl Strategy<Value = DVec3> {
        (vec3(1.0), 0.0..3.0f64).prop_map(|(d, n)| {
            let l = d.length();
            if l < 1e-9 { DVec3::ZERO } else { d / l * n }
        })
    }

    fn se3() -> impl Strategy<Value = Se3> {
        (rotvec(), vec3(5.0)).prop_map(|(w, t)| Se3::new(So3::exp(w), t))
    }

    fn mat_close(a: DMat4, b: DMat4, tol: f64) -> bool {
        a.to_cols_array().iter().zip(b.to_cols_array().iter()).all(|(x, y)| (x - y).abs() <= tol)
    }

    /// Matrix exponential by its Taylor series (reference for the closed forms).
    fn expm(a: DMat4) -> DMat4 {
        let mut term = DMat4::IDENTITY;
        let mut sum = DMat4::IDENTITY;
        for k in 1..60 {
            term = term * a * (1.0 / k as f64);
            sum += term;
        }
        sum
    }

    fn sim3_generator(tau: [f64; 7]) -> DMat4 {
        let w = hat(DVec3::new(tau[3], tau[4], tau[5])) + DMat3::IDENTITY * tau[6];
        DMat4::from_cols(
            w.x_axis.extend(0.0),
            w.y_axis.extend(0.0),
            w.z_axis.extend(0.0),
            DVec4::new(tau[0], tau[1], tau[2], 0.0),
        )
    }

    proptest! {
        #[test]
        fn so3_exp_log_roundtrip(w in rotvec()) {
            let back = So3::exp(w).log();
            prop_assert!((back - w).length() < 1e-9, "{w:?} -> {back:?}");
        }

        #[test]
        fn se3_exp_of_log_is_identity_map(t in se3()) {
            let back = Se3::exp(t.log());
            prop_assert!(mat_close(back.matrix(), t.matrix(), 1e-9));
        }

        #[test]
        fn se3_log_of_exp(rho in vec3(3.0), w in rotvec()) {
            let tau = [rho.x, rho.y, rho.z, w.x, w.y, w.z];
            let back = Se3::exp(tau).log();
            for i in 0..6 {
                prop_assert!((back[i] - tau[i]).abs() < 1e-8, "{tau:?} -> {back:?}");
            }
        }

        #[test]
        fn se3_exp_matches_matrix_exponential(rho in vec3(2.0), w in rotvec()) {
            let tau = [rho.x, rho.y, rho.z, w.x, w.y, w.z, 0.0];
            let reference = expm(sim3_generator(tau));
            let ours = Se3::exp([tau[0], tau[1], tau[2], tau[3], tau[4], tau[5]]).matrix();
            prop_assert!(mat_close(ours, reference, 1e-9));
        }

        #[test]
        fn sim3_exp_matches_matrix_exponential(rho in vec3(2.0), w in rotvec(), s in -1.5..1.5f64) {
            let tau = [rho.x, rho.y, rho.z, w.x, w.y, w.z, s];
            let reference = expm(sim3_generator(tau));
            prop_assert!(mat_close(Sim3::exp(tau).matrix(), reference, 1e-8));
        }

        #[test]
        fn sim3_log_of_exp(rho in vec3(2.0), w in rotvec(), s in -1.5..1.5f64) {
            let tau = [rho.x, rho.y, rho.z, w.x, w.y, w.z, s];
            let back = Sim3::exp(tau).log();
            for i in 0..7 {
                prop_assert!((back[i] - tau[i]).abs() < 1e-8, "{tau:?} -> {back:?}");
            }
        }

        #[test]
        fn se3_inverse_and_compose(a in se3(), b in se3(), p in vec3(3.0)) {
            let ab = a * b;
            prop_assert!((ab.act(p) - a.act(b.act(p))).length() < 1e-9);
            prop_assert!((a.inverse().act(a.act(p)) - p).length() < 1e-9);
        }

        #[test]
        fn se3_adjoint_moves_perturbation(t in se3(), rho in vec3(0.5), w in vec3(0.5)) {
            let tau = [rho.x, rho.y, rho.z, w.x, w.y, w.z];
            let ad = t.adjoint();
            let mut tau2 = [0.0; 6];
            for i in 0..6 { for j in 0..6 { tau2[i] += ad[i][j] * tau[j]; } }
            let lhs = t * Se3::exp(tau);
            let rhs = Se3::exp(tau2) * t;
            prop_assert!(mat_close(lhs.matrix(), rhs.matrix(), 1e-9));
        }

        #[test]
        fn sim3_adjoint_moves_perturbation(r in rotvec(), t in vec3(2.0), s in -1.0..1.0f64,
                                           rho in vec3(0.5), w in vec3(0.5), sg in -0.5..0.5f64) {
            let x = Sim3::new(So3::exp(r), t, s.exp());
            let tau = [rho.x, rho.y, rho.z, w.x, w.y, w.z, sg];
            let ad = x.adjoint();
            let mut tau2 = [0.0; 7];
            for i in 0..7 { for j in 0..7 { tau2[i] += ad[i][j] * tau[j]; } }
            let lhs = x * Sim3::exp(tau);
            let rhs = Sim3::exp(tau2) * x;
            prop_assert!(mat_close(lhs.matrix(), rhs.matrix(), 1e-9));
        }

        /// d(Exp(tau) p)/d tau at tau = 0 equals [I | -[p]x] (central differences).
        #[test]
        fn point_derivative_of_left_perturbation(p in vec3(5.0)) {
            let h = 1e-6;
            let expected = {
                let m = -hat(p);
                let mut j = [[0.0; 6]; 3];
                for i in 0..3 {
                    j[i][i] = 1.0;
                    for k in 0..3 { j[i][3 + k] = m.col(k)[i]; }
                }
                j
            };
            for k in 0..6 {
                let mut tp = [0.0; 6];
                let mut tm = [0.0; 6];
                tp[k] = h;
                tm[k] = -h;
                let d = (Se3::exp(tp).act(p) - Se3::exp(tm).act(p)) / (2.0 * h);
                for i in 0..3 {
                    prop_assert!((d[i] - expected[i][k]).abs() < 1e-6, "col {k} row {i}: {} vs {}", d[i], expected[i][k]);
                }
            }
        }
    }

    #[test]
    fn small_angle_branches_are_continuous() {
        for &eps in &[1e-12, 1e-9, 1e-7, 1e-5] {
            let w = DVec3::new(eps, -0.5 * eps, 0.25 * eps);
            assert!((So3::exp(w).log() - w).length() < 1e-15 + 1e-9 * eps);
            let tau = [0.1, 0.2, 0.3, w.x, w.y, w.z, eps];
            let back = Sim3::exp(tau).log();
            for i in 0..7 {
                assert!((back[i] - tau[i]).abs() < 1e-9, "{eps}: {back:?}");
            }
        }
    }
}
