//! A keyframe's measured depth as a point-to-plane term of the pose solve
//! (`tracking.keyframe_depth_weight`): projective ICP against the newest information keyframe
//! (KinectFusion's frame-to-model term, Newcombe et al. 2011, here frame-to-keyframe as in DVO
//! and Open3D's hybrid odometry).
//!
//! Why: the map's rendered depth, which the depth residual of the rasterizer's solve and of the
//! warm start compare with, is short of the surface on a young map (isotropic Gaussians a
//! seeding step apart, blended front to back: fr1_rpy's one-keyframe map renders a median 29
//! mm short at its own keyframe's pose, BENCHMARKS.md, "The real pairs against Open3D"), and
//! the depth term alone tracked the real pairs 2.6 times worse than Open3D's. The keyframe's
//! sensor depth has Kinect noise but no such bias.
//!
//! The term: each live pixel with valid depth is the point `p = z K^-1 u` of the live camera;
//! at the estimate `T_cw` it is `q = T_kw T_cw^-1 p` in the keyframe's camera, which projects
//! to the keyframe pixel nearest `pi(q)` (projective association, made anew at every
//! linearisation); where that pixel has a point `v` and a normal `n` (central differences of
//! the keyframe's back-projected depth, none across a depth step of more than
//! [`MAX_NORMAL_RELATIVE_STEP`]) the residual is `n . (q - v)` (m), Huber-weighted with
//! `tracking.huber_depth`. With the left twist `T_cw <- Exp(tau) T_cw`, `tau = (rho, theta)`,
//! its Jacobian is `-(m, p x m)` with `m = R_kl^T n` the normal in the live camera (the
//! association held fixed). A live point that has no partner (outside the keyframe, no normal
//! there, or further than [`GATE_IN_HUBER_THRESHOLDS`] thresholds from the plane: an
//! occlusion or another surface) costs its threshold's Huber value and moves nothing, as the
//! warm start's misses do, so no step wins by moving points out of the keyframe. The term's
//! residuals are scaled by `keyframe_depth_weight / n` over the `n` live points of the level,
//! so its weight compares with the colour term's `a` and the depth term's `1 - a`.

use super::pyramid::FramePyramid;
use crate::solve::{NormalEquations, PixelSums, PoseProblem, UNKNOWNS};
use crate::SlamError;
use glam::{Mat3, Vec3};
use motiongs_core::{DepthImage, Se3};
use rayon::prelude::*;

/// A keyframe pixel has no normal where a neighbour's depth differs from its own by more than
/// this fraction (a depth edge: the difference spans two surfaces).
pub const MAX_NORMAL_RELATIVE_STEP: f32 = 0.05;

/// A live point further than this many Huber thresholds from its partner's plane has no
/// partner (projective ICP's distance gate).
pub const GATE_IN_HUBER_THRESHOLDS: f32 = 10.0;

/// Points closer to a camera than this (m) do not project.
const MIN_POINT_DEPTH: f32 = 1e-3;

/// Live points each parallel task sums.
const POINTS_PER_TASK: usize = 2048;

/// One pyramid level of a keyframe's surface: points and normals in the keyframe's camera,
/// row-major, NaN where the pixel has none.
struct SurfaceLevel {
    width: usize,
    height: usize,
    /// `(fx, fy, cx, cy)`.
    camera: [f32; 4],
    points: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
}

/// The measured depth of one keyframe, per pyramid level, as the point-to-plane target of the
/// pose solve (see the module docs).
pub struct KeyframeSurface {
    frame: usize,
    levels: Vec<SurfaceLevel>,
}

impl KeyframeSurface {
    /// The surface of keyframe `frame` from its tracking pyramid; `None` when the pyramid has no
    /// depth.
    pub fn new(frame: usize, pyramid: &FramePyramid) -> Option<Self> {
        let mut levels = Vec::with_capacity(pyramid.levels.len());
        for l in &pyramid.levels {
            let depth = l.depth.as_ref()?;
            let k = l.intrinsics;
            levels.push(surface_level(depth, [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32]));
        }
        Some(Self { frame, levels })
    }

    /// The keyframe's frame index.
    pub fn frame(&self) -> usize {
        self.frame
    }

    /// Pixels of level `level` with a point and a normal.
    pub fn surface_pixels(&self, level: usize) -> usize {
        self.levels.get(level).map_or(0, |l| l.points.iter().filter(|p| p[0].is_finite()).count())
    }
}

fn surface_level(depth: &DepthImage, camera: [f32; 4]) -> SurfaceLevel {
    let (w, h) = (depth.width() as usize, depth.height() as usize);
    let [fx, fy, cx, cy] = camera;
    let d = depth.data();
    let point = |u: usize, v: usize| {
        let z = d[v * w + u];
        DepthImage::is_valid(z).then(|| Vec3::new((u as f32 - cx) / fx * z, (v as f32 - cy) / fy * z, z))
    };
    let nan = [f32::NAN; 3];
    let (mut points, mut normals) = (vec![nan; w * h], vec![nan; w * h]);
    for v in 1..h.saturating_sub(1) {
        for u in 1..w.saturating_sub(1) {
            let Some(p) = point(u, v) else { continue };
            let near = |q: Option<Vec3>| q.filter(|q| (q.z - p.z).abs() <= MAX_NORMAL_RELATIVE_STEP * p.z);
            let (Some(l), Some(r), Some(t), Some(b)) = (near(point(u - 1, v)), near(point(u + 1, v)), near(point(u, v - 1)), near(point(u, v + 1))) else {
                continue;
            };
            let n = (r - l).cross(b - t);
            let len = n.length();
            if !(len > 0.0 && len.is_finite()) {
                continue;
            }
            // Towards the camera.
            let n = if n.dot(p) > 0.0 { -n / len } else { n / len };
            points[v * w + u] = p.to_array();
            normals[v * w + u] = n.to_array();
        }
    }
    SurfaceLevel { width: w, height: h, camera, points, normals }
}

/// Buffers of the term, reused from frame to frame (allocation-free once sized): the live
/// frame's points per level, and the per-task sums.
#[derive(Default)]
pub struct SurfaceScratch {
    live: Vec<Vec<[f32; 3]>>,
    partial: Vec<(NormalEquations, usize)>,
}

impl SurfaceScratch {
    /// The live points of every level of `frame` (none on a level without depth).
    pub(crate) fn prepare(&mut self, frame: &FramePyramid) {
        self.live.resize_with(frame.levels.len(), Vec::new);
        for (points, l) in self.live.iter_mut().zip(&frame.levels) {
            points.clear();
            let Some(depth) = &l.depth else { continue };
            let k = l.intrinsics;
            let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
            let w = depth.width() as usize;
            points.extend(depth.data().iter().enumerate().filter(|(_, z)| DepthImage::is_valid(**z)).map(|(i, &z)| {
                let (u, v) = ((i % w) as f32, (i / w) as f32);
                [(u - cx) / fx * z, (v - cy) / fy * z, z]
            }));
        }
    }
}

/// The keyframe surface a solve is pulled towards, and where that keyframe is.
#[derive(Clone, Copy)]
pub struct SurfaceTarget<'a> {
    /// The keyframe's surface.
    pub surface: &'a KeyframeSurface,
    /// The keyframe's pose `T_kw`.
    pub keyframe_from_world: Se3,
}

/// The term on one level, for a solve at one pyramid level.
pub(crate) struct SurfaceTerm<'a> {
    level: &'a SurfaceLevel,
    live: &'a [[f32; 3]],
    partial: &'a mut Vec<(NormalEquations, usize)>,
    keyframe_from_world: Se3,
    /// `keyframe_depth_weight / n_live`.
    scale: f32,
    delta: f32,
}

impl<'a> SurfaceTerm<'a> {
    /// The term of `target` on pyramid level `level` with `weight` and Huber threshold
    /// `delta` (m); `None` when the level has no live points or the keyframe has no such level
    /// of the live frame's size, or the weight is not positive.
    pub(crate) fn new(target: &SurfaceTarget<'a>, scratch: &'a mut SurfaceScratch, level: usize, size: (u32, u32), weight: f32, delta: f32) -> Option<Self> {
        let sl = target.surface.levels.get(level).filter(|sl| (sl.width, sl.height) == (size.0 as usize, size.1 as usize))?;
        let SurfaceScratch { live, partial } = scratch;
        let live = live.get(level).filter(|p| !p.is_empty())?;
        (weight > 0.0).then(|| Self { level: sl, live, partial, keyframe_from_world: target.keyframe_from_world, scale: weight / live.len() as f32, delta })
    }

    /// The term's normal equations at `camera_from_world` (its cost is the one a step is judged
    /// by: the weights are the Huber weights of the candidate's own residuals), and how many
    /// live points found a partner.
    pub(crate) fn equations(&mut self, camera_from_world: Se3) -> (NormalEquations, usize) {
        let rel = self.keyframe_from_world * camera_from_world.inverse();
        let ctx = Context {
            rot: rel.rotation.matrix().as_mat3(),
            t: rel.translation.as_vec3(),
            level: self.level,
            scale: self.scale,
            delta: self.delta,
            gate: GATE_IN_HUBER_THRESHOLDS * self.delta,
            miss: 0.5 * self.delta as f64 * self.scale as f64,
        };
        let tasks = self.live.len().div_ceil(POINTS_PER_TASK);
        self.partial.clear();
        self.partial.resize(tasks, (NormalEquations::ZERO, 0));
        self.partial.par_iter_mut().zip(self.live.par_chunks(POINTS_PER_TASK)).for_each(|(p, chunk)| *p = ctx.sums(chunk));
        let (mut total, mut matched) = (NormalEquations::ZERO, 0);
        for (ne, n) in self.partial.iter() {
            total.add_assign(ne);
            matched += n;
        }
        (total.with_fixed_weights(), matched)
    }
}

struct Context<'a> {
    rot: Mat3,
    t: Vec3,
    level: &'a SurfaceLevel,
    scale: f32,
    delta: f32,
    gate: f32,
    miss: f64,
}

impl Context<'_> {
    #[inline]
    fn sums(&self, chunk: &[[f32; 3]]) -> (NormalEquations, usize) {
        let sl = self.level;
        let [fx, fy, cx, cy] = sl.camera;
        let (u_max, v_max) = (sl.width as f32 - 0.5, sl.height as f32 - 0.5);
        let mut sums = PixelSums::new();
        let mut matched = 0;
        for p in chunk {
            let p = Vec3::from_array(*p);
            let q = self.rot * p + self.t;
            let partner = (q.z > MIN_POINT_DEPTH)
                .then(|| (fx * q.x / q.z + cx, fy * q.y / q.z + cy))
                .filter(|&(u, v)| u >= -0.5 && u < u_max && v >= -0.5 && v < v_max)
                .map(|(u, v)| (v + 0.5) as usize * sl.width + (u + 0.5) as usize)
                .map(|i| (Vec3::from_array(sl.points[i]), Vec3::from_array(sl.normals[i])))
                .map(|(v, n)| (n, n.dot(q - v)))
                .filter(|(_, r)| r.abs() <= self.gate);
            let Some((n, r)) = partner else {
                sums.add_cost(self.miss);
                continue;
            };
            matched += 1;
            let m = self.rot.transpose() * n;
            let pm = p.cross(m);
            let row: [f32; UNKNOWNS] = std::array::from_fn(|j| match j {
                0..3 => -m[j],
                3..6 => -pm[j - 3],
                _ => 0.0,
            });
            sums.add(&row, r, self.scale, self.delta);
        }
        (sums.finish(), matched)
    }
}

/// A pose problem with a [`SurfaceTerm`] added to its normal equations and costs.
pub(crate) struct WithSurface<'a, P> {
    pub(crate) inner: P,
    pub(crate) term: SurfaceTerm<'a>,
}

impl<P: PoseProblem> PoseProblem for WithSurface<'_, P> {
    fn linearise(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
        let Some(mut ne) = self.inner.linearise(pose, exposure)? else { return Ok(None) };
        ne.add_assign(&self.term.equations(pose).0);
        Ok(Some(ne))
    }

    fn accept(&mut self) {
        self.inner.accept();
    }

    fn candidate_cost(&mut self, pose: Se3, exposure: [f32; 2]) -> Result<f64, SlamError> {
        Ok(self.inner.candidate_cost(pose, exposure)? + self.term.equations(pose).0.cost_at_previous_weights())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TrackingConfig;
    use crate::solve::levenberg_marquardt_with;
    use motiongs_core::{Intrinsics, RgbImage};

    const K: Intrinsics = Intrinsics { fx: 80.0, fy: 80.0, cx: 39.5, cy: 29.5, width: 80, height: 60 };

    /// The depth a camera at `camera_from_world` sees of `scene` (the world depth along each
    /// pixel's ray, as a ray caster: `scene` gives the ray parameter of the first hit).
    fn depth_of(camera_from_world: Se3, scene: &dyn Fn(glam::DVec3, glam::DVec3) -> Option<f64>) -> DepthImage {
        let world_from_camera = camera_from_world.inverse();
        let mut d = DepthImage::new(K.width, K.height);
        for v in 0..K.height {
            for u in 0..K.width {
                let ray = K.unproject(u as f64, v as f64, 1.0); // z = 1
                let origin = world_from_camera.translation;
                let dir = world_from_camera.rotation.act(ray);
                if let Some(s) = scene(origin, dir) {
                    d.set(u, v, s as f32); // the ray's z is 1, so its parameter is the depth
                }
            }
        }
        d
    }

    /// A box corner: the planes z = 2, x = 0.6 and y = 0.45 (the nearest hit along a ray).
    fn corner(o: glam::DVec3, d: glam::DVec3) -> Option<f64> {
        let hits = [(2.0 - o.z) / d.z, (0.6 - o.x) / d.x, (0.45 - o.y) / d.y];
        hits.into_iter().filter(|s| *s > 0.0 && s.is_finite()).min_by(|a, b| a.total_cmp(b))
    }

    /// A tilted plane `n . x = 2`.
    fn plane(o: glam::DVec3, d: glam::DVec3) -> Option<f64> {
        let n = glam::DVec3::new(0.2, -0.1, 1.0).normalize();
        let s = (2.0 - n.dot(o)) / n.dot(d);
        (s > 0.0).then_some(s)
    }

    fn pyramid(depth: &DepthImage) -> FramePyramid {
        FramePyramid::new(&RgbImage::new(K.width, K.height), Some(depth), K, 1)
    }

    /// A problem with no residuals (the term alone).
    struct Nothing;
    impl PoseProblem for Nothing {
        fn linearise(&mut self, _: Se3, _: [f32; 2]) -> Result<Option<NormalEquations>, SlamError> {
            Ok(Some(NormalEquations::ZERO))
        }
        fn accept(&mut self) {}
    }

    /// On a plane the point-to-plane residual does not depend on which of the plane's pixels a
    /// point is associated with, so the cost is smooth in the pose: its gradient `J^T W r` must
    /// match central differences of the cost along each twist coordinate (left perturbations,
    /// inside the Huber threshold). Fails with a Jacobian column's sign flipped or the `p x m`
    /// part dropped.
    #[test]
    fn the_gradient_matches_central_differences_on_a_plane() {
        // The live camera 0.3 m nearer the plane: its view lies inside the keyframe's, so no
        // point crosses the keyframe's border between the differences' two sides.
        let keyframe = Se3::IDENTITY;
        let live = Se3::exp([0.01, -0.01, -0.3, 0.01, -0.015, 0.02]);
        let surface = KeyframeSurface::new(3, &pyramid(&depth_of(keyframe, &plane))).unwrap();
        let mut scratch = SurfaceScratch::default();
        scratch.prepare(&pyramid(&depth_of(live, &plane)));
        let target = SurfaceTarget { surface: &surface, keyframe_from_world: keyframe };
        // An estimate off the truth by a few millimetres: residuals inside the 5 cm threshold.
        let at = Se3::exp([0.004, 0.003, -0.005, 0.002, -0.001, 0.0015]) * live;
        let mut term = SurfaceTerm::new(&target, &mut scratch, 0, (K.width, K.height), 1.0, 0.05).unwrap();
        let (ne, matched) = term.equations(at);
        assert!(matched > 3000, "{matched} points matched");
        let g = ne.gradient();
        let h = 1e-5;
        let mut failures = Vec::new();
        for j in 0..6 {
            let mut e = [0.0; 6];
            e[j] = h;
            let plus = term.equations(Se3::exp(e) * at).0.cost();
            e[j] = -h;
            let minus = term.equations(Se3::exp(e) * at).0.cost();
            let fd = (plus - minus) / (2.0 * h);
            if !((fd - g[j]).abs() <= 0.02 * g[j].abs().max(1e-3)) {
                failures.push(format!("tau[{j}]: analytic {:.5e}, central difference {fd:.5e}", g[j]));
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
    }

    /// Against a box corner (three planes: every twist direction constrained) the term alone
    /// brings a pose 3 cm and 2 deg off back to the truth within 2 mm and 0.1 deg; the
    /// live points that fall on no surface of the keyframe cost their miss and do not stop it.
    #[test]
    fn the_term_alone_aligns_a_box_corner() {
        let keyframe = Se3::exp([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let live = Se3::exp([0.05, 0.02, -0.04, 0.02, -0.03, 0.01]);
        let surface = KeyframeSurface::new(0, &pyramid(&depth_of(keyframe, &corner))).unwrap();
        let mut scratch = SurfaceScratch::default();
        scratch.prepare(&pyramid(&depth_of(live, &corner)));
        let target = SurfaceTarget { surface: &surface, keyframe_from_world: keyframe };
        let init = Se3::exp([0.02, -0.015, 0.015, 0.02, -0.025, 0.01]) * live;
        let mut cfg = TrackingConfig { exposure: false, ..TrackingConfig::default() };
        cfg.max_step_translation = 0.05;
        cfg.max_step_rotation = 0.05;
        let term = SurfaceTerm::new(&target, &mut scratch, 0, (K.width, K.height), 1.0, 0.01).unwrap();
        let (pose, _, _) = levenberg_marquardt_with(WithSurface { inner: Nothing, term }, None, (init, [0.0; 2]), &cfg, 1e-7, 60).unwrap().unwrap();
        let err = (pose * live.inverse()).log();
        let (t, r) = ((err[0] * err[0] + err[1] * err[1] + err[2] * err[2]).sqrt(), (err[3] * err[3] + err[4] * err[4] + err[5] * err[5]).sqrt());
        let before = (init * live.inverse()).log();
        assert!(t < 0.002 && r < 0.1f64.to_radians(), "off by {:.2} mm and {:.3} deg after the solve (from {:?})", t * 1e3, r.to_degrees(), before);
    }

    /// No normals across a depth step, none at the border; the rest of a plane has them, facing
    /// the camera.
    #[test]
    fn normals_face_the_camera_and_stop_at_depth_edges() {
        let mut d = depth_of(Se3::IDENTITY, &plane);
        for v in 0..K.height {
            for u in 40..K.width {
                d.set(u, v, d.get(u, v) + 0.5);
            }
        }
        let s = KeyframeSurface::new(0, &pyramid(&d)).unwrap();
        let l = &s.levels[0];
        let at = |u: usize, v: usize| (l.points[v * l.width + u], l.normals[v * l.width + u]);
        assert!(at(39, 30).0[0].is_nan() && at(40, 30).0[0].is_nan(), "a normal across the step");
        assert!(at(0, 30).0[0].is_nan() && at(20, 0).0[0].is_nan(), "a normal at the border");
        let (p, n) = at(20, 30);
        assert!(p[2] > 0.0 && Vec3::from_array(n).dot(Vec3::from_array(p)) < 0.0, "{p:?} {n:?}");
        let expected = glam::DVec3::new(0.2, -0.1, 1.0).normalize().as_vec3();
        assert!((Vec3::from_array(n) + expected).length() < 1e-3, "normal {n:?}, plane's {expected:?}");
        assert_eq!(s.surface_pixels(0), (K.width as usize - 4) * (K.height as usize - 2));
    }
}
