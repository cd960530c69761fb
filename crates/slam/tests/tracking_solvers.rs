//! Both pose solvers on one synthetic frame: the map mapping makes of frame 0 (160x120, exact
//! depth), the frame tracked again from its pose moved by 1.3 cm and 0.5 degrees. Gauss-Newton
//! must reach at most Adam's loss in under a third of its evaluations, and with its warm start
//! in fewer renders than without; a backend without pose
//! Jacobians must fall back to Adam and still converge.

use motiongs_core::{Capabilities, Dataset, GaussianCloud, GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, Se3, SyntheticConfig, View};
use motiongs_slam::mapping::{Keyframe, Mapper};
use motiongs_slam::Mode;
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::tracking::{FramePyramid, KeyframeSurface, PoseTarget, SurfaceTarget, TrackScratch, track};
use motiongs_slam::{SlamConfig, Solver, WarmStart};

/// A rasterizer without the optional pose Jacobians (the trait's defaults).
struct FirstOrderOnly(CpuRasterizer);

impl Rasterizer for FirstOrderOnly {
    type Error = motiongs_raster_cpu::RasterError;
    fn name(&self) -> String {
        "first-order-only".into()
    }
    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), Self::Error> {
        self.0.forward(view, cloud, out)
    }
    fn backward(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, grads: &mut GaussianGrads) -> Result<[f64; 6], Self::Error> {
        self.0.backward(view, cloud, d_out, grads)
    }
}

/// The CPU backend, counting its plain and its Jacobian forwards.
struct Counting {
    inner: CpuRasterizer,
    plain: usize,
    jacobian: usize,
}

impl Rasterizer for Counting {
    type Error = motiongs_raster_cpu::RasterError;
    fn name(&self) -> String {
        "counting".into()
    }
    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), Self::Error> {
        self.plain += 1;
        self.inner.forward(view, cloud, out)
    }
    fn backward(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, grads: &mut GaussianGrads) -> Result<[f64; 6], Self::Error> {
        self.inner.backward(view, cloud, d_out, grads)
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn forward_with_pose_jacobians(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput, jacobians: &mut PoseJacobians) -> Option<Result<(), Self::Error>> {
        self.jacobian += 1;
        self.inner.forward_with_pose_jacobians(view, cloud, out, jacobians)
    }
}

struct Setup {
    cloud: GaussianCloud,
    pyramid: FramePyramid,
    truth: Se3,
    init: Se3,
    view: View,
}

fn setup() -> Setup {
    let seq = SyntheticConfig { width: 160, height: 120, frames: 1, ..Default::default() }.generate().unwrap();
    let k = seq.camera();
    let mut cfg = SlamConfig::synthetic();
    cfg.mapping.iterations = 150;
    // The map: what mapping makes of frame 0.
    let view = View::new(Se3::IDENTITY, k);
    let mut mapper = Mapper::new(CpuRasterizer::new(), cfg.mapping.clone(), Mode::Rgbd, k, view, (0.001, 0.003), 0);
    let first = seq.frame(0).unwrap();
    let first_pose = first.gt_world_from_camera.unwrap().inverse();
    let kf = Keyframe { frame: 0, timestamp: first.timestamp, camera_from_world: first_pose, rgb: first.rgb, depth: first.depth, exposure: [0.0; 2], stereo_partner: None, estimated_depth: None };
    mapper.add_keyframe(kf, &[0]).unwrap();
    // Frame 0 tracked from its pose moved by 1.3 cm and about 0.5 degrees.
    let frame = seq.frame(0).unwrap();
    let truth = first_pose;
    let init = Se3::exp([0.008, -0.006, 0.008, 0.006, -0.005, 0.004]) * first_pose;
    let pyramid = FramePyramid::new(&frame.rgb, frame.depth.as_ref(), k, 2);
    Setup { cloud: mapper.cloud.clone(), pyramid, truth, init, view }
}

/// Translation (m) and rotation (degrees) error of `pose` against `truth`.
fn error(pose: Se3, truth: Se3) -> (f64, f64) {
    let d = (pose * truth.inverse()).log();
    let t = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let r = (d[3] * d[3] + d[4] * d[4] + d[5] * d[5]).sqrt().to_degrees();
    (t, r)
}

fn run<R: Rasterizer>(raster: &mut R, s: &Setup, solver: Solver) -> (f64, f64, usize, f64) {
    run_with(raster, s, solver, WarmStart::default())
}

fn run_with<R: Rasterizer>(raster: &mut R, s: &Setup, solver: Solver, warm_start: WarmStart) -> (f64, f64, usize, f64) {
    let mut cfg = SlamConfig::synthetic().tracking;
    cfg.solver = solver;
    cfg.warm_start = warm_start;
    let mut scratch = TrackScratch::default();
    let r = track(raster, &PoseTarget { cloud: &s.cloud, frame: &s.pyramid, cfg: &cfg, base_view: &s.view, surface: None }, s.init, None, [0.0; 2], &mut scratch).unwrap();
    let (t, deg) = error(r.camera_from_world, s.truth);
    (t, deg, r.iterations, r.loss)
}

#[test]
fn gauss_newton_reaches_adams_loss_in_fewer_evaluations() {
    let s = setup();
    let (t0, r0) = error(s.init, s.truth);
    let (t_gn, r_gn, it_gn, loss_gn) = run(&mut CpuRasterizer::new(), &s, Solver::GaussNewton);
    let (t_cold, r_cold, it_cold, loss_cold) = run_with(&mut CpuRasterizer::new(), &s, Solver::GaussNewton, WarmStart::None);
    let (t_adam, r_adam, it_adam, loss_adam) = run(&mut CpuRasterizer::new(), &s, Solver::Adam);
    let report = format!(
        "start {:.2} mm {r0:.3} deg; gauss-newton {:.3} mm {r_gn:.4} deg, loss {loss_gn:.6} in {it_gn} renders; without the warm start {:.3} mm {r_cold:.4} deg, loss {loss_cold:.6} in {it_cold}; adam {:.3} mm {r_adam:.4} deg, loss {loss_adam:.6} in {it_adam}",
        t0 * 1e3,
        t_gn * 1e3,
        t_cold * 1e3,
        t_adam * 1e3
    );
    // The loss's minimum on this one-keyframe map lies a few millimetres from the true pose
    // (both solvers end there): judge the optimiser by the loss it reaches and the pose by a
    // bound well inside the starting error. The loss reported is the L1 tracking loss, which
    // Adam minimises; Gauss-Newton minimises its Huber-weighted least squares, whose minimum
    // is a slightly different pose, so its L1 loss may end a little higher: measured 1.0005x
    // and, after the map changed by rounding alone (the SIMD projection), 1.0033x Adam's (more
    // evaluations do not lower it: it has converged). Hence 0.5%.
    assert!(loss_gn <= loss_adam * 1.005 && loss_cold <= loss_adam * 1.005, "{report}");
    assert!(t_gn < 0.5 * t0 && r_gn < 0.1 && t_cold < 0.5 * t0 && r_cold < 0.1, "{report}");
    assert!(3 * it_cold < it_adam, "{report}");
    // The warm start replaces the coarse levels' renders by image alignment.
    assert!(it_gn < it_cold, "{report}");
}

#[test]
fn a_backend_without_pose_jacobians_falls_back_to_adam() {
    let s = setup();
    let mut raster = FirstOrderOnly(CpuRasterizer::new());
    assert!(!raster.capabilities().pose_jacobians);
    let fallback = run(&mut raster, &s, Solver::GaussNewton);
    let adam = run(&mut CpuRasterizer::new(), &s, Solver::Adam);
    assert_eq!(fallback, adam, "the fallback is Adam itself");
    let (t0, _) = error(s.init, s.truth);
    assert!(fallback.0 < 0.5 * t0, "Adam still tracks: {} m from {t0} m", fallback.0);
}

/// `auto` is Gauss-Newton, step for step, on a frame with depth and on one without
/// (monocular).
#[test]
fn auto_is_gauss_newton_with_and_without_depth() {
    let mut s = setup();
    let with_depth = run(&mut CpuRasterizer::new(), &s, Solver::Auto);
    assert_eq!(with_depth, run(&mut CpuRasterizer::new(), &s, Solver::GaussNewton));
    let seq = SyntheticConfig { width: 160, height: 120, frames: 1, ..Default::default() }.generate().unwrap();
    let frame = seq.frame(0).unwrap();
    s.pyramid = FramePyramid::new(&frame.rgb, None, seq.camera(), 2);
    let without = run(&mut CpuRasterizer::new(), &s, Solver::Auto);
    assert_eq!(without, run(&mut CpuRasterizer::new(), &s, Solver::GaussNewton));
    assert_ne!(without, run(&mut CpuRasterizer::new(), &s, Solver::Adam));
    assert_ne!(without, with_depth);
}

/// Renders of one tracked frame with the warm start: the warm start's render, Jacobian renders
/// for every linearisation the solve uses, and a plain render for the level's last candidate
/// (its Jacobians would go unused), whose render also gives the final loss when the candidate
/// is kept. The loss reported is the one a fresh render at the result gives, bit for bit. A
/// tracker that linearised its last candidate, or rendered the result again, fails the counts.
#[test]
fn the_last_candidate_is_judged_from_a_plain_render_and_gives_the_final_loss() {
    let s = setup();
    let mut cfg = SlamConfig::synthetic().tracking;
    cfg.solver = Solver::GaussNewton;
    // Three evaluations (the default has 2): a linearisation at the aligned pose, one at the
    // first candidate, and the last candidate's plain render.
    cfg.rasterizer_evaluations = 3;
    cfg.convergence = 0.0;
    let mut raster = Counting { inner: CpuRasterizer::new(), plain: 0, jacobian: 0 };
    let mut scratch = TrackScratch::default();
    let r = track(&mut raster, &PoseTarget { cloud: &s.cloud, frame: &s.pyramid, cfg: &cfg, base_view: &s.view, surface: None }, s.init, None, [0.0; 2], &mut scratch).unwrap();
    let report = format!("{} plain and {} Jacobian renders, {} reported", raster.plain, raster.jacobian, r.iterations);
    assert_eq!(raster.jacobian, cfg.rasterizer_evaluations - 1, "{report}");
    assert_eq!(r.iterations, 1 + cfg.rasterizer_evaluations, "{report}");
    // The warm start's render and the last candidate's; a third only if that candidate lost.
    assert!(raster.plain == 2 || raster.plain == 3, "{report}");
    // The loss at the result from a fresh render: tracking with no solve renders it anew.
    let mut fresh_cfg = cfg.clone();
    fresh_cfg.gauss_newton_iterations = 0;
    let fresh = track(&mut CpuRasterizer::new(), &PoseTarget { cloud: &s.cloud, frame: &s.pyramid, cfg: &fresh_cfg, base_view: &s.view, surface: None }, r.camera_from_world, None, r.exposure, &mut TrackScratch::default()).unwrap();
    assert_eq!(fresh.camera_from_world, r.camera_from_world);
    assert_eq!(fresh.loss.to_bits(), r.loss.to_bits(), "final loss {} against a fresh render's {}", r.loss, fresh.loss);
    assert_eq!(fresh.visible, r.visible);
}

/// The keyframe surface term (`tracking.keyframe_depth_weight`) through `track`: a map whose
/// every Gaussian lies 1.5 cm nearer the camera than the surface (a young map's depth bias,
/// exaggerated) holds the rasterizer's solve at a pose 1.5 cm off; the keyframe's measured
/// depth, at the keyframe's true pose, pulls it back. A term left out of the Gauss-Newton
/// solve fails the bound (measured: 18.4 mm off; the warm start's term alone does not pull it
/// back).
#[test]
fn the_keyframe_surface_pulls_a_biased_map_back_to_the_measured_depth() {
    let mut s = setup();
    const SHIFT: f64 = 0.015;
    let towards_camera = s.truth.inverse().act(glam::DVec3::ZERO) - s.truth.inverse().act(glam::DVec3::Z);
    let d = (towards_camera * SHIFT).as_vec3();
    for m in s.cloud.params_mut().means.iter_mut() {
        *m = (glam::Vec3::from_array(*m) + d).to_array();
    }
    let surface = KeyframeSurface::new(0, &s.pyramid).expect("the frame has depth");
    let mut results = Vec::new();
    for weight in [0.0f32, 10.0] {
        let mut cfg = SlamConfig::synthetic().tracking;
        cfg.solver = Solver::GaussNewton;
        cfg.keyframe_depth_weight = weight;
        let surface = (weight > 0.0).then_some(SurfaceTarget { surface: &surface, keyframe_from_world: s.truth });
        let target = PoseTarget { cloud: &s.cloud, frame: &s.pyramid, cfg: &cfg, base_view: &s.view, surface };
        let r = track(&mut CpuRasterizer::new(), &target, s.init, None, [0.0; 2], &mut TrackScratch::default()).unwrap();
        results.push(error(r.camera_from_world, s.truth));
    }
    let [(t_map, r_map), (t_surface, r_surface)] = results[..] else { unreachable!() };
    let report = format!("map alone {:.2} mm {r_map:.3} deg; with the surface {:.2} mm {r_surface:.3} deg", t_map * 1e3, t_surface * 1e3);
    // Without the term the solve follows the shifted map.
    assert!(t_map > 0.7 * SHIFT, "{report}");
    assert!(t_surface < 0.3 * SHIFT && r_surface < 0.2, "{report}");
}
