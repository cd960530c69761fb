//! Two threads change how long a run takes, never what it gives: a `Threads::Dual` session
//! gives bit for bit what `Threads::Single` gives, whether tracking or mapping is the slower
//! thread. Each run makes one thread slow by a rasterizer that sleeps at every render (the
//! first rasterizer a session makes is tracking's, the second mapping's): with a slow tracker,
//! mapping publishes each keyframe's map long before the next keyframe, so a session that took
//! maps as they arrived would track against fresher maps than the single-thread one; with a
//! slow mapper it would wait for them. RGB-D and monocular (whose bootstrap, initial-phase
//! checks and depth search read the map too).

use motiongs_core::{
    Capabilities, GaussianCloud, GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, SyntheticConfig,
    InMemoryDataset, View, ply,
};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{Mode, PolicyRegistry, SlamConfig, SlamOutput, Solver, Threads, run};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

/// The CPU backend, sleeping `pause` before every forward and backward.
struct Sleepy {
    inner: CpuRasterizer,
    pause: Duration,
}

impl Sleepy {
    fn nap(&self) {
        if !self.pause.is_zero() {
            std::thread::sleep(self.pause);
        }
    }
}

impl Rasterizer for Sleepy {
    type Error = motiongs_raster_cpu::RasterError;
    fn name(&self) -> String {
        "sleepy-cpu".into()
    }
    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), Self::Error> {
        self.nap();
        self.inner.forward(view, cloud, out)
    }
    fn backward(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, grads: &mut GaussianGrads) -> Result<[f64; 6], Self::Error> {
        self.nap();
        self.inner.backward(view, cloud, d_out, grads)
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn forward_with_pose_jacobians(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput, jacobians: &mut PoseJacobians) -> Option<Result<(), Self::Error>> {
        self.nap();
        self.inner.forward_with_pose_jacobians(view, cloud, out, jacobians)
    }
}

/// Which thread sleeps.
#[derive(Clone, Copy)]
enum Slow {
    Neither,
    Tracking,
    Mapping,
}

fn slam(seq: &InMemoryDataset, cfg: &SlamConfig, slow: Slow) -> SlamOutput {
    let made = AtomicUsize::new(0);
    let make = || {
        let tracker = made.fetch_add(1, Ordering::SeqCst) == 0;
        // Long enough that each thread in turn is the much slower one (a monocular keyframe's
        // depth search does not render, so a slow tracker needs the longer nap).
        let pause = match (slow, tracker) {
            (Slow::Tracking, true) => Duration::from_millis(40),
            (Slow::Mapping, false) => Duration::from_millis(15),
            _ => Duration::ZERO,
        };
        Sleepy { inner: CpuRasterizer::new(), pause }
    };
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    run(seq, make, policy, &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap()
}

/// What must agree to the bit: both trajectories and the map.
fn fingerprint(out: &SlamOutput) -> (String, String, Vec<u8>) {
    (out.trajectory.to_tum(), out.keyframes.to_tum(), ply::encode_ply(&out.map))
}

fn small_config(mode: Mode) -> SlamConfig {
    let mut cfg = SlamConfig::synthetic();
    cfg.mode = mode;
    cfg.tracking.solver = Solver::GaussNewton;
    cfg.mapping.iterations = 6;
    cfg.mapping.final_iterations = 6;
    // Mapping a keyframe overlaps tracking the frames after it: where timing could matter.
    cfg.mapping.max_keyframes_ahead = 1;
    // A short monocular initial phase (which takes every keyframe's map at once), so that
    // most keyframes take the lagged one.
    cfg.mapping.mono_init_keyframes = 2;
    cfg
}

fn check(mode: Mode, frames: usize) {
    let seq = SyntheticConfig { width: 160, height: 120, frames, speed: 1.0, ..Default::default() }.generate().unwrap();
    let single = SlamConfig { threads: Threads::Single, ..small_config(mode) };
    let dual = SlamConfig { threads: Threads::Dual, ..single.clone() };
    let reference = slam(&seq, &single, Slow::Neither);
    assert!(reference.information_keyframes.len() >= 4, "too few keyframes to tell the schedules apart: {:?}", reference.information_keyframes);
    // The lag is in force: tracking every frame against the newest keyframe's map gives
    // another output (else the comparison below would not see a session that ignores it).
    let fresh = slam(&seq, &SlamConfig { mapping: motiongs_slam::MappingConfig { max_keyframes_ahead: 0, ..single.mapping.clone() }, ..single.clone() }, Slow::Neither);
    assert!(fingerprint(&fresh) != fingerprint(&reference), "{mode:?}: lag 1 and lag 0 gave the same output");
    let mut differ = Vec::new();
    for (slow, name) in [(Slow::Neither, "neither slow"), (Slow::Tracking, "slow tracking"), (Slow::Mapping, "slow mapping")] {
        let out = slam(&seq, &dual, slow);
        if fingerprint(&out) != fingerprint(&reference) {
            differ.push(name);
        }
    }
    assert!(differ.is_empty(), "{mode:?}: two threads gave another output than one ({differ:?})");
}

#[test]
fn two_threads_give_the_single_thread_output_rgbd() {
    check(Mode::Rgbd, 60);
}

#[test]
fn two_threads_give_the_single_thread_output_monocular() {
    check(Mode::Mono, 70);
}
