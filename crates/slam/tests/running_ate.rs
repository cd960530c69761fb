//! The running ATE each frame report gives equals the batch ATE of the session's trajectory at
//! that frame, RGB-D (SE(3)) and monocular (Sim(3)), while mapping refines past poses and the
//! monocular bootstrap discards a young map's frames: the running figure is updated pose by
//! pose, and this holds that no pose's move is missed.

use motiongs_core::metrics::{self, Alignment};
use motiongs_core::{Dataset, SyntheticConfig};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{EveryKConfig, KeyframePolicyConfig, Mode, PolicyRegistry, Session, SlamConfig, Threads};

fn check(mode: Mode, failures: &mut Vec<String>) {
    // A monocular bootstrap needs the larger view and the faster camera.
    let seq = match mode {
        Mode::Rgbd => SyntheticConfig { width: 80, height: 60, frames: 60, ..Default::default() },
        Mode::Mono => SyntheticConfig { width: 160, height: 120, frames: 45, speed: 1.0, ..Default::default() },
    }
    .generate()
    .unwrap();
    let gt = seq.ground_truth().unwrap();
    let mut cfg = SlamConfig::synthetic();
    (cfg.mode, cfg.threads) = (mode, Threads::Single);
    // Every other frame tracked and mapped: many reports, each map refining earlier poses.
    cfg.keyframes.policy = KeyframePolicyConfig::EveryK(EveryKConfig { k: 2 });
    (cfg.tracking.iterations, cfg.mapping.iterations, cfg.mapping.final_iterations) = (5, 3, 3);
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let mut session = Session::new(seq.camera(), cfg.validated().unwrap(), || Ok::<_, std::convert::Infallible>(CpuRasterizer::new()), policy).unwrap();
    session.set_ground_truth(gt.clone());
    let align = if mode == Mode::Rgbd { Alignment::Se3 } else { Alignment::Sim3 };
    let (mut compared, mut moved) = (0, 0);
    let mut previous: Vec<motiongs_core::Se3> = Vec::new();
    for i in 0..seq.len() {
        let report = session.push(seq.frame(i).unwrap()).unwrap();
        if !report.tracked {
            continue;
        }
        let batch = metrics::ate(&gt, &session.trajectory(), align, metrics::DEFAULT_MAX_TIME_DIFF).ok().map(|r| r.rmse);
        let agree = match (report.running_ate_m, batch) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-9 + 1e-6 * b,
            (None, None) => true,
            _ => false,
        };
        compared += batch.is_some() as usize;
        // Did mapping move a pose of the trajectory at the previous report?
        let now = session.trajectory().poses;
        moved += previous.iter().zip(&now).any(|(a, b)| a != b) as usize;
        previous = now;
        if !agree {
            failures.push(format!("{mode:?} frame {i}: running {:?}, batch {batch:?}", report.running_ate_m));
        }
    }
    if compared < 8 || moved < 3 {
        failures.push(format!("{mode:?}: {compared} frames had an ATE to compare, earlier poses moved at {moved} of them"));
    }
}

#[test]
fn the_running_ate_is_the_batch_ate_of_the_trajectory_so_far() {
    let mut failures = Vec::new();
    check(Mode::Rgbd, &mut failures);
    check(Mode::Mono, &mut failures);
    assert!(failures.is_empty(), "{failures:#?}");
}
