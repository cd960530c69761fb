//! End-to-end tests of the `motiongs` binary.

use std::path::PathBuf;
use std::process::{Command, Output};

fn motiongs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_motiongs")).args(args).output().expect("runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn core_fixture(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../core/tests/fixtures").join(name).to_string_lossy().into_owned()
}

#[test]
fn help_lists_subcommands() {
    let o = motiongs(&["--help"]);
    assert!(o.status.success());
    for sub in ["synth", "eval", "render", "run", "demo", "config"] {
        assert!(stdout(&o).contains(sub), "{}", stdout(&o));
    }
}

#[test]
fn usage_errors_exit_2() {
    assert_eq!(motiongs(&["no-such-command"]).status.code(), Some(2));
    assert_eq!(motiongs(&["synth", "--frames", "many", "--out", "x"]).status.code(), Some(2));
    assert_eq!(motiongs(&["eval", "--gt", "a.txt"]).status.code(), Some(2));
}

#[test]
fn synth_writes_a_tum_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("seq");
    let o = motiongs(&["synth", "--out", out.to_str().unwrap(), "--frames", "5", "--width", "32", "--height", "24"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("wrote 5 frames of 32x24"), "{}", stdout(&o));
    for f in ["rgb.txt", "depth.txt", "groundtruth.txt", "calibration.json"] {
        assert!(out.join(f).exists(), "{f}");
    }
    assert_eq!(std::fs::read_dir(out.join("rgb")).unwrap().count(), 5);
}

#[test]
fn synth_rejects_bad_options() {
    let dir = tempfile::tempdir().unwrap();
    let o = motiongs(&["synth", "--out", dir.path().to_str().unwrap(), "--width", "2"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("synthetic config"), "{}", stderr(&o));
}

#[test]
fn eval_matches_evo_and_prints_json() {
    let (gt, est) = (core_fixture("pair2_gt.txt"), core_fixture("pair2_est.txt"));
    let o = motiongs(&["eval", "--gt", &gt, "--est", &est, "--align", "sim3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // evo_ape -as printed 0.047711 over 72 poses (fixtures/reference.json).
    assert!(stdout(&o).contains("ATE RMSE 0.047711 m over 72 matched poses"), "{}", stdout(&o));
    let o = motiongs(&["eval", "--gt", &gt, "--est", &est, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!((v["ate_rmse_m"].as_f64().unwrap() - 0.816847).abs() < 2e-6, "{v}");
    assert_eq!(v["matched"], 72);
}

#[test]
fn eval_bad_input_names_the_file() {
    let o = motiongs(&["eval", "--gt", "/nonexistent/gt.txt", "--est", "/nonexistent/est.txt"]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(err.contains("/nonexistent/gt.txt") && err.lines().count() == 1, "{err}");
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.txt");
    std::fs::write(&bad, "1.0 0 0 0 0 0 0 1\n2.0 x 0 0 0 0 0 1\n").unwrap();
    let o = motiongs(&["eval", "--gt", bad.to_str().unwrap(), "--est", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("bad.txt:2"), "{}", stderr(&o));
}

#[test]
fn render_draws_a_ply_map() {
    use motiongs_core::{Calibration, Gaussian, GaussianCloud, Intrinsics, MaskMode, RgbImage, DepthImage, ply};
    let dir = tempfile::tempdir().unwrap();
    // A red Gaussian 2 m in front of a camera at the world origin looking along +z.
    let cloud = GaussianCloud::from_gaussians(&[Gaussian::isotropic([0.0, 0.0, 2.0], 0.3, 0.99, [1.0, 0.0, 0.0])], MaskMode::Unmasked).unwrap();
    let map = dir.path().join("map.ply");
    ply::write_ply(&cloud, &map).unwrap();
    let k = Intrinsics { width: 40, height: 30, fx: 30.0, fy: 30.0, cx: 19.5, cy: 14.5 };
    let cam = dir.path().join("calibration.json");
    Calibration::from_intrinsics(&k, 5000.0).write(&cam).unwrap();
    let (out, depth) = (dir.path().join("view.png"), dir.path().join("depth.png"));
    let o = motiongs(&[
        "render", "--map", map.to_str().unwrap(), "--pose", "0 0 0 0 0 0 1", "--camera", cam.to_str().unwrap(),
        "--out", out.to_str().unwrap(), "--depth-out", depth.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = RgbImage::read(&out).unwrap();
    let c = img.get(20, 15);
    assert!(c[0] > 0.9 && c[1] < 0.05, "{c:?}");
    assert!(img.get(0, 0)[0] < 0.05);
    let d = DepthImage::read_png16(&depth, 5000.0).unwrap();
    assert!((d.get(20, 15) - 2.0).abs() < 1e-3);
    // Camera moved 3 m forward past the Gaussian: nothing to see.
    let o = motiongs(&[
        "render", "--map", map.to_str().unwrap(), "--pose", "0 0 3 0 0 0 1", "--camera", cam.to_str().unwrap(),
        "--out", out.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert!(RgbImage::read(&out).unwrap().get(20, 15)[0] < 0.01);
}

#[test]
fn render_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v.png");
    let o = motiongs(&["render", "--map", "/nonexistent/map.ply", "--pose", "0 0 0 0 0 0 1", "--camera", "c.json", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("/nonexistent/map.ply"), "{}", stderr(&o));
    let map = dir.path().join("m.ply");
    motiongs_core::ply::write_ply(&motiongs_core::GaussianCloud::new(0, motiongs_core::MaskMode::Unmasked), &map).unwrap();
    let cam = dir.path().join("calibration.json");
    std::fs::write(&cam, r#"{"width": 8, "height": 8, "fx": 10, "fy": 10, "cx": 3.5, "cy": 3.5}"#).unwrap();
    let o = motiongs(&["render", "--map", map.to_str().unwrap(), "--pose", "0 0 0 1", "--camera", cam.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--pose"), "{}", stderr(&o));
}

#[test]
fn config_prints_toml_that_loads_back() {
    let o = motiongs(&["config", "--family", "replica"]);
    assert!(o.status.success());
    let text = stdout(&o);
    assert!(text.contains("window_size = 10"), "{text}");
    let cfg = motiongs_slam::SlamConfig::from_toml(&text).unwrap();
    assert_eq!(cfg, motiongs_slam::SlamConfig::replica());
}

#[test]
fn run_writes_the_results_folder() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let o = motiongs(&["synth", "--out", seq.to_str().unwrap(), "--frames", "14", "--width", "64", "--height", "48"]);
    assert!(o.status.success());
    // A tiny, fast configuration.
    let mut cfg = motiongs_slam::SlamConfig::synthetic();
    cfg.tracking.iterations = 5;
    cfg.mapping.iterations = 3;
    cfg.mapping.final_iterations = 3;
    let cfg_path = dir.path().join("fast.toml");
    std::fs::write(&cfg_path, cfg.to_toml()).unwrap();
    let out = dir.path().join("out");
    let o = motiongs(&["run", seq.to_str().unwrap(), "--config", cfg_path.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "single"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("ATE keyframes"), "{}", stdout(&o));
    for f in ["trajectory.txt", "keyframes.txt", "map.ply", "metrics.json", "config.toml", "views.png", "trajectory.png"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let traj = motiongs_core::Trajectory::read_tum(&out.join("trajectory.txt")).unwrap();
    assert_eq!(traj.len(), 14);
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert!(m["ate_keyframes_m"].as_f64().unwrap() < 0.05, "{m}");
    assert!(motiongs_core::ply::read_ply(&out.join("map.ply")).unwrap().len() > 10);
    // eval on what run wrote agrees with metrics.json.
    let o = motiongs(&["eval", "--gt", seq.join("groundtruth.txt").to_str().unwrap(), "--est", out.join("trajectory.txt").to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!((v["ate_rmse_m"].as_f64().unwrap() - m["ate_all_frames_m"].as_f64().unwrap()).abs() < 1e-9);
}

#[test]
fn run_bad_input() {
    let o = motiongs(&["run", "/nonexistent/seq"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("/nonexistent/seq") && stderr(&o).lines().count() == 1, "{}", stderr(&o));
    let dir = tempfile::tempdir().unwrap();
    let o = motiongs(&["run", dir.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("rgb.txt"), "{}", stderr(&o));
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[tracking]\nnot_a_field = 1\n").unwrap();
    std::fs::write(dir.path().join("rgb.txt"), "").unwrap();
    let o = motiongs(&["demo", "--frames", "4", "--width", "32", "--config", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("bad.toml"), "{}", stderr(&o));
    assert_eq!(motiongs(&["run", "x", "--backend", "metal"]).status.code(), Some(2));
}

#[test]
fn demo_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = motiongs(&["demo", "--frames", "10", "--width", "64", "--out", out.to_str().unwrap(), "--threads", "single"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = stdout(&o);
    assert!(s.contains("ATE keyframes") && s.contains("PSNR") && s.contains("fps"), "{s}");
    assert!(out.join("metrics.json").exists());
}

#[test]
fn demo_takes_droid_weights_and_names_a_bad_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let weights = dir.path().join("droid.safetensors");
    let args = |w: &str| vec!["demo", "--frames", "6", "--width", "64", "--out", out.to_str().unwrap(), "--threads", "single", "--droid-weights", w].into_iter().map(String::from).collect::<Vec<_>>();
    let o = motiongs(&args(weights.to_str().unwrap()).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!o.status.success());
    assert!(stderr(&o).contains("droid.safetensors"), "{}", stderr(&o));
    std::fs::write(&weights, motiongs_features::DroidWeights::seeded(1).to_safetensors()).unwrap();
    let o = motiongs(&args(weights.to_str().unwrap()).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("metrics.json").exists());
}

#[test]
fn demo_runs_on_the_wgpu_backend_or_says_why_not() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = motiongs(&["demo", "--frames", "3", "--width", "32", "--out", out.to_str().unwrap(), "--threads", "single", "--backend", "wgpu"]);
    if o.status.success() {
        assert!(stdout(&o).contains("backend wgpu:"), "{}", stdout(&o));
        assert!(out.join("metrics.json").exists());
    } else {
        assert!(stderr(&o).contains("no GPU adapter"), "{}", stderr(&o));
        assert!(std::env::var("MOTIONGS_REQUIRE_GPU").as_deref() != Ok("1"), "MOTIONGS_REQUIRE_GPU=1: {}", stderr(&o));
    }
}
