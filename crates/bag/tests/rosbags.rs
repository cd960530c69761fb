//! Bags written by an independent tool (the PyPI package `rosbags`, through
//! `tools/rosbag_fixture.py`) against the TUM folder of the same frames.
//!
//! The bags come from `tests/fixtures/rosbags` (committed; provenance in its README), or, where
//! `MOTIONGS_ROSBAGS_PYTHON` names a Python with `rosbags`, `numpy` and `pillow` (CI sets it),
//! are written anew from a synthetic sequence made here; `MOTIONGS_REQUIRE_ROSBAGS=1` makes a
//! missing or failing Python an error rather than a fall-back to the committed bags.

use motiongs_bag::{BagDataset, BagError, BagOptions};
use motiongs_core::{Dataset, DatasetOptions, SyntheticConfig, TumDataset};
use std::path::{Path, PathBuf};

/// The synthetic sequence of the committed fixtures (`motiongs synth --frames 10 --width 32
/// --height 24`).
fn synthetic() -> SyntheticConfig {
    SyntheticConfig { width: 32, height: 24, frames: 10, ..SyntheticConfig::default() }
}

const BAGS: [&str; 5] = ["mcap_raw", "mcap_compressed", "mcap_lagged", "db3", "ros1.bag"];

/// The folder holding `folder_mm/` and the bags (kept alive by the returned guard).
fn fixtures() -> (PathBuf, Option<tempfile::TempDir>) {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbags");
    let required = std::env::var("MOTIONGS_REQUIRE_ROSBAGS").is_ok_and(|v| v == "1");
    let Ok(python) = std::env::var("MOTIONGS_ROSBAGS_PYTHON") else {
        assert!(!required, "MOTIONGS_REQUIRE_ROSBAGS=1 but MOTIONGS_ROSBAGS_PYTHON is not set");
        return (committed, None);
    };
    let dir = tempfile::tempdir().unwrap();
    let tum = dir.path().join("synthetic");
    motiongs_core::write_tum_layout(&synthetic(), &tum).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/rosbag_fixture.py");
    let out = dir.path().join("bags");
    let status = std::process::Command::new(&python).arg(&script).arg(&tum).arg(&out).status();
    match status {
        Ok(s) if s.success() => (out, Some(dir)),
        other => {
            assert!(!required, "{python} {} failed: {other:?}", script.display());
            eprintln!("note: {python} could not write the bags ({other:?}); using the committed ones");
            (committed, None)
        }
    }
}

fn options(bag: &str) -> BagOptions {
    let gt_frames = (bag == "mcap_compressed").then(|| ("world".to_string(), "kinect".to_string()));
    BagOptions { with_depth: true, gt_frames, ..BagOptions::default() }
}

#[test]
fn every_bag_serves_the_frames_of_its_folder_bit_for_bit() {
    let (dir, _guard) = fixtures();
    let folder = TumDataset::open(&dir.join("folder_mm"), &DatasetOptions::default()).unwrap();
    let mut failures = Vec::new();
    for name in BAGS {
        let bag = match BagDataset::open(&dir.join(name), &options(name)) {
            Ok(b) => b,
            Err(e) => {
                failures.push(format!("{name}: {e}"));
                continue;
            }
        };
        if bag.len() != folder.len() || bag.camera() != folder.camera() {
            failures.push(format!("{name}: {} frames of camera {:?}, the folder {} of {:?}", bag.len(), bag.camera(), folder.len(), folder.camera()));
            continue;
        }
        let (gb, gf) = (bag.ground_truth().unwrap(), folder.ground_truth().unwrap());
        if gb.stamps != gf.stamps || gb.poses != gf.poses {
            failures.push(format!("{name}: ground truth differs ({} and {} poses)", gb.len(), gf.len()));
        }
        for i in 0..folder.len() {
            let (b, f) = (bag.frame(i).unwrap(), folder.frame(i).unwrap());
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            if b.timestamp.to_bits() != f.timestamp.to_bits() {
                failures.push(format!("{name} frame {i}: timestamp {} against {}", b.timestamp, f.timestamp));
            }
            if bits(b.rgb.data()) != bits(f.rgb.data()) {
                failures.push(format!("{name} frame {i}: colour differs"));
            }
            if b.depth.as_ref().map(|d| bits(d.data())) != f.depth.as_ref().map(|d| bits(d.data())) {
                failures.push(format!("{name} frame {i}: depth differs"));
            }
            if b.gt_world_from_camera != f.gt_world_from_camera {
                failures.push(format!("{name} frame {i}: ground-truth pose differs"));
            }
        }
        // The depth image after the last frame pairs with no colour image: reported.
        let skipped = bag.skipped_inputs();
        if !(skipped.len() == 1 && skipped[0].name.contains("depth")) {
            failures.push(format!("{name}: skipped inputs {skipped:?}, expected the one unpaired depth image"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn frames_asked_for_out_of_order_are_the_same_frames() {
    let (dir, _guard) = fixtures();
    let bag = BagDataset::open(&dir.join("mcap_raw"), &options("mcap_raw")).unwrap();
    let forward: Vec<Vec<f32>> = (0..bag.len()).map(|i| bag.frame(i).unwrap().rgb.data().to_vec()).collect();
    for i in (0..bag.len()).rev() {
        assert_eq!(bag.frame(i).unwrap().rgb.data(), &forward[i][..], "frame {i} read after a later one");
    }
}

#[test]
fn a_run_on_a_bag_is_the_run_on_its_folder() {
    let (dir, _guard) = fixtures();
    let folder = TumDataset::open(&dir.join("folder_mm"), &DatasetOptions::default()).unwrap();
    let bag = BagDataset::open(&dir.join("mcap_compressed"), &options("mcap_compressed")).unwrap();
    let mut cfg = motiongs_slam::SlamConfig::synthetic();
    cfg.threads = motiongs_slam::Threads::Single;
    cfg.mapping.final_iterations = 20;
    let run = |d: &dyn Dataset| {
        let policy = motiongs_slam::PolicyRegistry::default().build(&cfg.keyframes).unwrap();
        motiongs_slam::run(d, motiongs_raster_cpu::CpuRasterizer::new, policy, &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap()
    };
    let (a, b) = (run(&folder), run(&bag));
    assert_eq!(a.trajectory.stamps, b.trajectory.stamps);
    assert_eq!(a.trajectory.poses, b.trajectory.poses, "the trajectory differs");
    assert_eq!(a.map.means(), b.map.means(), "the map differs");
    assert_eq!(a.map.opacity_logits(), b.map.opacity_logits(), "the map differs");
    assert_eq!(a.metrics.ate_all_frames_m, b.metrics.ate_all_frames_m);
    assert!(a.metrics.ate_all_frames_m.is_some(), "the ground truth reached the evaluation");
}

#[test]
fn topics_are_chosen_by_type_and_name_or_the_error_says_which() {
    let (dir, _guard) = fixtures();
    // The db3 bag has an unrelated topic (/imu/temperature) and Odometry ground truth.
    let bag = BagDataset::open(&dir.join("db3"), &options("db3")).unwrap();
    assert_eq!(bag.chosen_topics(), [Some("/camera/rgb/image_color"), Some("/camera/depth/image"), Some("/camera/rgb/camera_info"), Some("/odom")]);
    let missing = BagOptions { rgb_topic: Some("/nope".into()), ..options("db3") };
    let err = BagDataset::open(&dir.join("db3"), &missing).unwrap_err().to_string();
    assert!(err.contains("/nope") && err.contains("/camera/rgb/image_color"), "{err}");
    let wrong = BagOptions { depth_topic: Some("/odom".into()), ..options("db3") };
    assert!(matches!(BagDataset::open(&dir.join("db3"), &wrong), Err(BagError::Topics(_))));
    // TF ground truth needs its frames named.
    let no_frames = BagOptions { gt_topic: Some("/tf".into()), ..BagOptions { with_depth: true, ..BagOptions::default() } };
    let err = BagDataset::open(&dir.join("mcap_compressed"), &no_frames).unwrap_err().to_string();
    assert!(err.contains("--gt-frames"), "{err}");
    // Monocular: colour alone, every colour image a frame.
    let mono = BagDataset::open(&dir.join("ros1.bag"), &BagOptions::default()).unwrap();
    assert!(!mono.has_depth() && mono.frame(0).unwrap().depth.is_none());
    assert_eq!(mono.len(), synthetic().frames);
    // Stride and frame limit as for a folder.
    let strided = BagOptions { dataset: DatasetOptions { stride: 2, max_frames: Some(2), ..DatasetOptions::default() }, ..options("mcap_raw") };
    let bag = BagDataset::open(&dir.join("mcap_raw"), &strided).unwrap();
    let folder = TumDataset::open(&dir.join("folder_mm"), &strided.dataset).unwrap();
    assert_eq!(bag.len(), 2);
    assert_eq!(bag.frame(1).unwrap().timestamp, folder.frame(1).unwrap().timestamp);
}

/// Copies of each bag's container file cut short or with bytes changed: opening and reading
/// every frame gives errors or frames, never a panic.
#[test]
fn truncated_and_corrupted_bags_are_errors_not_panics() {
    let (dir, _guard) = fixtures();
    let scratch = tempfile::tempdir().unwrap();
    let mut rng = motiongs_core::SplitMix64::new(11);
    let mut outcomes = [0usize; 2];
    for name in BAGS {
        let src = dir.join(name);
        let file = if src.is_dir() { std::fs::read_dir(&src).unwrap().map(|e| e.unwrap().path()).find(|p| p.extension().is_some_and(|e| e != "yaml")).unwrap() } else { src.clone() };
        let bytes = std::fs::read(&file).unwrap();
        for case in 0..24 {
            let mut b = bytes.clone();
            if case < 12 {
                b.truncate(rng.below(bytes.len()));
            } else {
                for _ in 0..1 + case % 4 {
                    let i = rng.below(b.len());
                    b[i] ^= 1 << rng.below(8);
                }
            }
            let target = scratch.path().join(file.file_name().unwrap());
            std::fs::write(&target, &b).unwrap();
            let opts = BagOptions { gt_topic: None, ..options(name) };
            let ok = match BagDataset::open(&target, &opts) {
                Ok(d) => (0..d.len()).all(|i| d.frame(i).is_ok()),
                Err(e) => {
                    assert!(!e.to_string().is_empty());
                    false
                }
            };
            outcomes[ok as usize] += 1;
        }
    }
    // Some cuts and flips must be caught (a reader that ignores its input would pass none).
    assert!(outcomes[0] > 0, "no corrupted bag was an error: {outcomes:?}");
}
