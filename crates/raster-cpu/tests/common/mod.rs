//! Helpers shared by the rasterizer tests: random scenes, linear functionals of the outputs
//! and finite differences.
#![allow(dead_code)]

use motiongs_core::{
    Cutoff, Gaussian, GaussianCloud, GaussianGrads, Intrinsics, MaskMode, OutputGrads, Rasterizer, RenderOutput,
    Se3, So3, SplitMix64, View,
};
use motiongs_raster_cpu::CpuRasterizer;
use glam::DVec3;

/// The project's seeded generator with the helpers the scenes use.
pub struct Rng(SplitMix64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(SplitMix64::new(seed))
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0.range(lo, hi)
    }
    pub fn f(&mut self, lo: f32, hi: f32) -> f32 {
        self.0.range(lo as f64, hi as f64) as f32
    }
}

/// A random scene: Gaussians at distinct depths in front of a random camera.
pub struct Scene {
    pub cloud: GaussianCloud,
    pub view: View,
}

pub fn random_scene(rng: &mut Rng, n: usize, sh_degree: u32, mask: MaskMode, cutoff: Cutoff) -> Scene {
    let width = 20 + (rng.next_u64() % 21) as u32;
    let height = 18 + (rng.next_u64() % 19) as u32;
    let f = rng.uniform(22.0, 40.0);
    let k = Intrinsics {
        width,
        height,
        fx: f,
        fy: f * rng.uniform(0.9, 1.1),
        cx: width as f64 / 2.0 + rng.uniform(-2.0, 2.0),
        cy: height as f64 / 2.0 + rng.uniform(-2.0, 2.0),
    };
    let camera_from_world = Se3::new(
        So3::exp(DVec3::new(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3.0, 3.0))),
        DVec3::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)),
    );
    let world_from_camera = camera_from_world.inverse();
    let coeffs = motiongs_core::sh_coeffs_for_degree(sh_degree);
    let mut gs = Vec::new();
    for i in 0..n {
        // Distinct depths (0.25 m apart) so that no perturbation reorders them.
        let z = 1.5 + 0.25 * i as f64 + rng.uniform(-0.05, 0.05);
        let px = rng.uniform(0.15, 0.85) * width as f64;
        let py = rng.uniform(0.15, 0.85) * height as f64;
        let pc = DVec3::new((px - k.cx) / k.fx * z, (py - k.cy) / k.fy * z, z);
        let pw = world_from_camera.act(pc);
        let mut g = Gaussian::isotropic([pw.x as f32, pw.y as f32, pw.z as f32], 0.1, 0.5, [0.5; 3]);
        g.log_scale = [rng.f(-2.6, -1.6), rng.f(-2.6, -1.6), rng.f(-2.6, -1.6)];
        g.rotation = [rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0)];
        let norm = g.rotation.iter().map(|x| x * x).sum::<f32>().sqrt();
        if norm < 0.3 {
            g.rotation = [1.0, 0.1, 0.2, 0.3];
        }
        g.opacity_logit = rng.f(-1.0, 2.0);
        g.sh = (0..coeffs)
            .map(|k| if k == 0 { [rng.f(-0.5, 0.9), rng.f(-0.5, 0.9), rng.f(-0.5, 0.9)] } else { [rng.f(-0.25, 0.25), rng.f(-0.25, 0.25), rng.f(-0.25, 0.25)] })
            .collect();
        g.mask_logit = rng.f(-1.0, 3.0);
        gs.push(g);
    }
    let cloud = GaussianCloud::from_gaussians(&gs, mask).unwrap();
    let mut view = View::new(camera_from_world, k);
    view.options.cutoff = cutoff;
    view.background = [rng.f(0.0, 1.0), rng.f(0.0, 1.0), rng.f(0.0, 1.0)];
    Scene { cloud, view }
}

/// Random weights of a linear functional `L = wc . colour + wd . depth + wo . opacity`.
pub struct Functional {
    pub wc: Vec<f32>,
    pub wd: Vec<f32>,
    pub wo: Vec<f32>,
}

impl Functional {
    pub fn random(rng: &mut Rng, pixels: usize) -> Self {
        Self {
            wc: (0..3 * pixels).map(|_| rng.f(-1.0, 1.0)).collect(),
            wd: (0..pixels).map(|_| rng.f(-1.0, 1.0)).collect(),
            wo: (0..pixels).map(|_| rng.f(-1.0, 1.0)).collect(),
        }
    }
    pub fn eval(&self, out: &RenderOutput) -> f64 {
        let dot = |w: &[f32], x: &[f32]| w.iter().zip(x).map(|(a, b)| *a as f64 * *b as f64).sum::<f64>();
        dot(&self.wc, &out.color) + dot(&self.wd, &out.depth) + dot(&self.wo, &out.opacity)
    }
    pub fn grads(&self) -> OutputGrads<'_> {
        OutputGrads { color: &self.wc, depth: Some(&self.wd), opacity: Some(&self.wo) }
    }
}

pub fn loss(r: &mut CpuRasterizer, view: &View, cloud: &GaussianCloud, f: &Functional) -> f64 {
    let mut out = RenderOutput::default();
    r.forward(view, cloud, &mut out).unwrap();
    f.eval(&out)
}

pub fn analytic(r: &mut CpuRasterizer, scene: &Scene, f: &Functional) -> (GaussianGrads, [f64; 6]) {
    let mut out = RenderOutput::default();
    r.forward(&scene.view, &scene.cloud, &mut out).unwrap();
    let mut g = GaussianGrads::default();
    let twist = r.backward(&scene.view, &scene.cloud, &f.grads(), &mut g).unwrap();
    (g, twist)
}
