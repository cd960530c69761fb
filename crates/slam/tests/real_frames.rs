//! Real Kinect frames with a fast rotation: eight frames of TUM RGB-D fr1_rpy (every second
//! frame of 22..36, where the camera turns 2-4 degrees a frame: 4-7 degrees between the frames
//! here, about 35 degrees in all), reduced to 160x120 by `tools/real_fixture.py` (the fixture's
//! README-like header in its `rgb.txt` names the source; TUM RGB-D is CC BY 4.0). The
//! `tum` preset is held to a bound on them, and the same run with the keyframe settings the
//! preset had before it was chosen on real data (no coverage trigger, the motion threshold
//! of 1.5 cells, 75 mapping iterations) misses it.

use motiongs_core::{Dataset, DatasetOptions, TumDataset};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{PolicyRegistry, SlamConfig, SlamOutput, Threads, run};
use std::path::Path;

fn fixture() -> TumDataset {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fr1_rpy_fast");
    TumDataset::open(&dir, &DatasetOptions::default()).expect("the committed fixture opens")
}

/// The `tum` preset at the fixture's size: it is already 160x120 (no further downscale), one
/// thread, a short final refinement (its poses are not what is measured).
fn config() -> SlamConfig {
    let mut cfg = SlamConfig::tum();
    cfg.input.downscale = 1;
    cfg.threads = Threads::Single;
    cfg.mapping.final_iterations = 10;
    cfg
}

fn slam(ds: &dyn Dataset, cfg: &SlamConfig) -> SlamOutput {
    run(ds, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap()
}

/// Keyframe ATE bound (m): the preset measured 0.54 cm here (dev-2c-epyc, AVX2; every frame
/// tracked, 7 of 8 information keyframes; 0.50 cm with `mapping.optimised_poses = 3`, the
/// preset before 2026-12-25), the settings before 13.46 cm (7 of 8 frames tracked, 2
/// information keyframes; with 3 optimised poses 7.89 cm, and 3.11 cm in 2026-12-23's code);
/// the bound leaves room for other SIMD paths.
const ATE_BOUND_M: f64 = 0.01;

#[test]
fn a_fast_real_rotation_is_tracked() {
    let ds = fixture();
    assert_eq!((ds.len(), ds.camera().width, ds.camera().height), (8, 160, 120));
    let cfg = config();
    let out = slam(&ds, &cfg);
    let m = &out.metrics;
    let ate = m.ate_keyframes_m.expect("the fixture has ground truth");
    println!("tum preset: keyframe ATE {:.2} cm, {} tracked, {} information keyframes, lost {:?}", 100.0 * ate, m.tracked_frames, m.information_keyframes, m.lost_spans);
    let mut failures = Vec::new();
    if !(ate <= ATE_BOUND_M) {
        failures.push(format!("keyframe ATE {:.2} cm above {:.2} cm", 100.0 * ate, 100.0 * ATE_BOUND_M));
    }
    if !m.lost_spans.is_empty() {
        failures.push(format!("lost spans {:?}", m.lost_spans));
    }
    // The settings before: the map stays one keyframe wide while the view turns away, and
    // frames are skipped.
    let mut before = config();
    let dual = before.keyframes.dual_mut().expect("the tum preset's policy is dual");
    dual.min_coverage = 0.0;
    dual.motion_threshold = 1.5;
    before.mapping.iterations = 75;
    let old = slam(&ds, &before).metrics;
    let old_ate = old.ate_keyframes_m.expect("ground truth");
    println!("the settings before: keyframe ATE {:.2} cm, {} tracked, {} information keyframes", 100.0 * old_ate, old.tracked_frames, old.information_keyframes);
    if !(old_ate > ATE_BOUND_M) {
        failures.push(format!("with the settings before the ATE {:.2} cm is within the bound: the fixture does not test them", 100.0 * old_ate));
    }
    if m.information_keyframes <= old.information_keyframes {
        failures.push(format!("{} information keyframes with the trigger, {} without", m.information_keyframes, old.information_keyframes));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The keyframe surface term (`tracking.keyframe_depth_weight`, off in the presets) through
/// the session: the newest information keyframe's measured depth at its tracked pose becomes
/// a target of every solve. With it the fast rotation is still tracked within the bound, and
/// the run is not the run without it (a session that never builds the surface fails here:
/// the same bits). Measured on dev-2c-epyc-avx512: 0.569 cm against 0.583 cm. Not caught: a
/// wrong keyframe pose (the inverse gave 0.553 cm), which the term's distance gate turns into
/// misses that move nothing rather than into a wrong pull.
#[test]
fn the_keyframe_surface_term_reaches_the_tracker_and_keeps_the_bound() {
    let ds = fixture();
    let without = slam(&ds, &config()).metrics;
    let mut cfg = config();
    cfg.tracking.keyframe_depth_weight = 1.0;
    let with = slam(&ds, &cfg).metrics;
    let (ate, ate_without) = (with.ate_keyframes_m.expect("ground truth"), without.ate_keyframes_m.expect("ground truth"));
    println!("keyframe surface term: keyframe ATE {:.3} cm against {:.3} cm without, {} tracked, lost {:?}", 100.0 * ate, 100.0 * ate_without, with.tracked_frames, with.lost_spans);
    let mut failures = Vec::new();
    if !(ate <= ATE_BOUND_M) {
        failures.push(format!("keyframe ATE {:.2} cm above {:.2} cm", 100.0 * ate, 100.0 * ATE_BOUND_M));
    }
    if !with.lost_spans.is_empty() {
        failures.push(format!("lost spans {:?}", with.lost_spans));
    }
    if ate.to_bits() == ate_without.to_bits() {
        failures.push("the same keyframe ATE to the bit with and without the term: it never reached the tracker".into());
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
