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
fn synth_detailed_texture_and_wall_image() {
    let dir = tempfile::tempdir().unwrap();
    let (smooth, detailed) = (dir.path().join("smooth"), dir.path().join("detailed"));
    let size = ["--frames", "1", "--width", "32", "--height", "24"];
    let run = |out: &std::path::Path, extra: &[&str]| {
        let mut args = vec!["synth", "--out", out.to_str().unwrap()];
        args.extend_from_slice(&size);
        args.extend_from_slice(extra);
        motiongs(&args)
    };
    for (out, extra) in [(&smooth, &[][..]), (&detailed, &["--texture", "detailed", "--supersample", "2"][..])] {
        let o = run(out, extra);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let frame = |d: &std::path::Path| std::fs::read(d.join("rgb/1.000000.png")).unwrap();
    assert_ne!(frame(&smooth), frame(&detailed), "the texture changes the colour");
    let o = run(&dir.path().join("bad"), &["--texture", "glossy"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("smooth, detailed"), "{}", stderr(&o));
    let o = run(&dir.path().join("missing"), &["--wall-image", "/nonexistent/wall.png"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("wall.png"), "{}", stderr(&o));

    // A photo folder: its floor image shows on the floor (a solid green photograph).
    let photos = dir.path().join("photos");
    std::fs::create_dir(&photos).unwrap();
    let mut green = motiongs_core::RgbImage::new(4, 4);
    for v in 0..4 {
        for u in 0..4 {
            green.set(u, v, [0.0, 1.0, 0.0]);
        }
    }
    green.write(&photos.join("floor.png")).unwrap();
    let with_photos = dir.path().join("with-photos");
    let o = run(&with_photos, &["--photos", photos.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rgb = motiongs_core::RgbImage::read(&with_photos.join("rgb/1.000000.png")).unwrap();
    let green_pixels = rgb.data().chunks_exact(3).filter(|c| c[1] > 0.3 && c[0] < 0.01 && c[2] < 0.01).count();
    assert!(green_pixels > 32 * 24 / 10, "{green_pixels} pixels show the floor photo");
    let o = run(&dir.path().join("no-photos"), &["--photos", dir.path().join("smooth").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("floor*"), "{}", stderr(&o));
}

#[test]
fn synth_loop_trajectory_comes_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("loop");
    // Frames 0 and 300 of the loop: one lap apart (10 s at 30 fps).
    let o = motiongs(&["synth", "--out", out.to_str().unwrap(), "--frames", "301", "--width", "16", "--height", "12", "--trajectory", "loop"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let gt = motiongs_core::Trajectory::read_tum(&out.join("groundtruth.txt")).unwrap();
    let (first, lap) = (gt.poses[0].translation, gt.poses[300].translation);
    assert!((first - lap).length() < 0.25, "{first} vs {lap}");
    assert!((first - gt.poses[150].translation).length() > 1.5);
    let o = motiongs(&["synth", "--out", dir.path().join("bad").to_str().unwrap(), "--trajectory", "spiral"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("orbit, loop"), "{}", stderr(&o));
}

#[test]
fn synth_rejects_bad_options() {
    let dir = tempfile::tempdir().unwrap();
    let o = motiongs(&["synth", "--out", dir.path().to_str().unwrap(), "--width", "2"]);
    assert_eq!(o.status.code(), Some(1));
    // The field is named, not the whole configuration printed.
    assert!(stderr(&o).contains("width = 2: must be 8..=16384") && !stderr(&o).contains("SyntheticConfig"), "{}", stderr(&o));
    let o = motiongs(&["synth", "--out", dir.path().to_str().unwrap(), "--depth-holes", "1.5"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("depth_holes = 1.5: must be in [0, 1)"), "{}", stderr(&o));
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
    // The RPE of a pair with rotation drift: evo_rpe -as --delta 4 --delta_unit f printed
    // 0.048838 m and 0.449536 deg over 20 pairs (fixtures/rpe.json).
    let (gt, est) = (core_fixture("pair3_gt.txt"), core_fixture("pair3_est.txt"));
    let o = motiongs(&["eval", "--gt", &gt, "--est", &est, "--align", "sim3", "--rpe-delta", "4"]);
    assert!(stdout(&o).contains("RPE RMSE 0.048838 m, 0.449536 deg over 20 pose pairs 4 apart"), "{}", stdout(&o));
    let o = motiongs(&["eval", "--gt", &gt, "--est", &est, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!((v["rpe_translation_m"].as_f64().unwrap() - 0.044067).abs() < 2e-6 && (v["rpe_rotation_deg"].as_f64().unwrap() - 0.412665).abs() < 2e-6, "{v}");
    assert_eq!(v["rpe_pairs"], 82);
    assert_eq!(motiongs(&["eval", "--gt", &gt, "--est", &est, "--rpe-delta", "0"]).status.code(), Some(2));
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
    assert_eq!(*cfg, motiongs_slam::SlamConfig::replica());
}

#[test]
fn run_writes_the_results_folder() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let o = motiongs(&["synth", "--out", seq.to_str().unwrap(), "--frames", "14", "--width", "64", "--height", "48"]);
    assert!(o.status.success());
    // A tiny, fast configuration. Mapping gets 20 iterations: on the map of 3 (PSNR 23 dB at
    // 64x48) the loss's minimum lies centimetres from the true pose, and the Gauss-Newton
    // tracker (which reaches it, where 5 Adam steps barely leave the motion model) misses the
    // ATE bound below.
    let mut cfg = motiongs_slam::SlamConfig::synthetic();
    cfg.tracking.iterations = 5;
    cfg.mapping.iterations = 20;
    cfg.mapping.final_iterations = 3;
    let cfg_path = dir.path().join("fast.toml");
    std::fs::write(&cfg_path, cfg.to_toml()).unwrap();
    let out = dir.path().join("out");
    let o = motiongs(&["run", seq.to_str().unwrap(), "--config", cfg_path.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "single"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("ATE keyframes"), "{}", stdout(&o));
    // stderr is a pipe here, as a log file would be: the progress comes as lines (the last
    // frame's always), not as a hidden bar.
    let progress = stderr(&o);
    assert!(progress.lines().any(|l| l.starts_with("frame 14/14 | ") && l.contains("fps") && l.contains("ATE")), "{progress}");
    for f in ["trajectory.txt", "keyframes.txt", "map.ply", "metrics.json", "config.toml", "views.png", "trajectory.png"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let traj = motiongs_core::Trajectory::read_tum(&out.join("trajectory.txt")).unwrap();
    assert_eq!(traj.len(), 14);
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert!(m["ate_keyframes_m"].as_f64().unwrap() < 0.05, "{m}");
    assert!(motiongs_core::ply::read_ply(&out.join("map.ply")).unwrap().len() > 10);
    // The protocol is named, and LPIPS is absent (no weights given), saying so.
    assert_eq!(m["evaluation"]["protocol"], "motiongs", "{m}");
    assert!(m["lpips"].is_null() && m["lpips_source"].as_str().unwrap().contains("absent"), "{m}");
    // eval on what run wrote agrees with metrics.json.
    let o = motiongs(&["eval", "--gt", seq.join("groundtruth.txt").to_str().unwrap(), "--est", out.join("trajectory.txt").to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!((v["ate_rmse_m"].as_f64().unwrap() - m["ate_all_frames_m"].as_f64().unwrap()).abs() < 1e-9);
    // ... and so does its RPE between the keyframes.
    let o = motiongs(&["eval", "--gt", seq.join("groundtruth.txt").to_str().unwrap(), "--est", out.join("keyframes.txt").to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    for (eval_key, run_key) in [("rpe_translation_m", "rpe_keyframes_translation_m"), ("rpe_rotation_deg", "rpe_keyframes_rotation_deg")] {
        assert!((v[eval_key].as_f64().unwrap() - m[run_key].as_f64().unwrap()).abs() < 1e-9, "{eval_key}: {v} / {m}");
    }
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
fn demo_writes_a_compressed_map_on_request() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = motiongs(&["demo", "--frames", "6", "--width", "64", "--out", out.to_str().unwrap(), "--threads", "single", "--map-format", "compressed"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!out.join("map.ply").exists());
    let map = motiongs_core::ply::read_ply(&out.join("map.compressed.ply")).unwrap();
    let metrics: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(map.len() as u64, metrics["gaussians"].as_u64().unwrap());
    // The plain map again: the compressed one is a stale file of the previous result, removed.
    let o = motiongs(&["demo", "--frames", "6", "--width", "64", "--out", out.to_str().unwrap(), "--threads", "single", "--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("map.ply").exists() && !out.join("map.compressed.ply").exists());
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
fn the_cpu_kernels_instruction_set_is_chosen_by_option_or_environment_and_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let demo = |extra: &[&str], env: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_motiongs"));
        c.args(["demo", "--frames", "3", "--width", "32", "--out", out.to_str().unwrap(), "--threads", "single"]).args(extra);
        match env {
            Some(v) => c.env("MOTIONGS_CPU_SIMD", v),
            None => c.env_remove("MOTIONGS_CPU_SIMD"),
        };
        c.output().expect("runs")
    };
    let o = demo(&["--cpu-simd", "portable"], None);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("backend cpu-portable"), "{}", stdout(&o));
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["backend"], "cpu-portable", "{m}");
    let o = demo(&[], Some("portable"));
    assert!(o.status.success() && stdout(&o).contains("backend cpu-portable"), "{}{}", stdout(&o), stderr(&o));
    // The option wins over the environment; `auto` picks the preferred path.
    let o = demo(&["--cpu-simd", "auto"], Some("portable"));
    let best = format!("backend cpu-{}", motiongs_raster_cpu::SimdPath::best());
    assert!(o.status.success() && stdout(&o).contains(&best), "{}", stdout(&o));
    let o = demo(&[], Some("avx9"));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("avx9"), "{}", stderr(&o));
    for path in motiongs_raster_cpu::SimdPath::ALL.into_iter().filter(|p| !p.is_available()) {
        let o = demo(&["--cpu-simd", path.name()], None);
        assert_eq!(o.status.code(), Some(1), "{path}: {}", stderr(&o));
        assert!(stderr(&o).contains("cannot run"), "{}", stderr(&o));
    }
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

// ---------------------------------------------------------------------------------------------
// Reliability: results written atomically, nothing of the user's overwritten, clear errors.

/// A synthetic sequence and a fast configuration for runs of a few seconds.
fn small_run_inputs(dir: &std::path::Path) -> (PathBuf, PathBuf) {
    let seq = dir.join("seq");
    let o = motiongs(&["synth", "--out", seq.to_str().unwrap(), "--frames", "10", "--width", "48", "--height", "36"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = dir.join("fast.toml");
    std::fs::write(&cfg, "[tracking]\niterations = 4\n[mapping]\niterations = 2\nfinal_iterations = 2\n").unwrap();
    (seq, cfg)
}

fn run_args<'a>(seq: &'a std::path::Path, cfg: &'a std::path::Path, out: &'a std::path::Path) -> Vec<&'a str> {
    vec!["run", seq.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "single", "--quiet"]
}

/// 64-bit FNV-1a, written here independently of the program's, as the test's oracle.
fn fnv(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf29ce484222325;
    for &b in bytes {
        h = (h ^ b as u64).wrapping_mul(0x100000001b3);
    }
    format!("{h:016x}")
}

/// The folder's manifest, after checking that every file it lists is there, whole.
fn verified_manifest(out: &std::path::Path) -> serde_json::Value {
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("motiongs-results.json")).unwrap()).unwrap();
    for f in m["files"].as_array().unwrap() {
        let bytes = std::fs::read(out.join(f["name"].as_str().unwrap())).unwrap();
        assert_eq!(bytes.len() as u64, f["bytes"].as_u64().unwrap(), "{f}");
        assert_eq!(fnv(&bytes), f["fnv1a64"].as_str().unwrap(), "{f}");
    }
    m
}

/// Runs `args` with the pause hook, kills the child (SIGKILL) when stderr announces `marker`.
fn kill_at(args: &[&str], marker: &str) {
    use std::io::BufRead;
    let mut child = Command::new(env!("CARGO_BIN_EXE_motiongs"))
        .args(args)
        .env("MOTIONGS_TEST_PAUSE_MS", "3000")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut seen = Vec::new();
    for line in err.lines() {
        let line = line.unwrap();
        let hit = line.contains(marker);
        seen.push(line);
        if hit {
            child.kill().unwrap();
            child.wait().unwrap();
            return;
        }
    }
    panic!("the child ended without reaching '{marker}': {seen:?} {:?}", child.wait());
}

#[test]
fn a_killed_run_leaves_the_previous_complete_result() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, cfg) = small_run_inputs(dir.path());
    let out = dir.path().join("out");
    let o = motiongs(&run_args(&seq, &cfg, &out));
    assert!(o.status.success(), "{}", stderr(&o));
    let first = verified_manifest(&out);
    let map_before = std::fs::read(out.join("map.ply")).unwrap();

    // Killed while the new files are being staged: the old result stands, complete.
    kill_at(&run_args(&seq, &cfg, &out), "paused after staging map.ply");
    assert_eq!(verified_manifest(&out), first);
    assert_eq!(std::fs::read(out.join("map.ply")).unwrap(), map_before);

    // Killed while the files are renamed into place: no manifest claims a mixed folder, and
    // the journal marks it as this program's own.
    kill_at(&run_args(&seq, &cfg, &out), "paused after placing keyframes.txt");
    assert!(!out.join("motiongs-results.json").exists());
    assert!(out.join(".motiongs-writing.json").exists());

    // The next run recognises the folder (no --force needed) and leaves a complete result with
    // none of the leftovers.
    let o = motiongs(&run_args(&seq, &cfg, &out));
    assert!(o.status.success(), "{}", stderr(&o));
    let last = verified_manifest(&out);
    let names: Vec<String> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
    assert_eq!(names.len(), last["files"].as_array().unwrap().len() + 1, "{names:?}");
}

#[test]
fn a_folder_of_the_users_is_refused_unless_forced_and_its_files_survive() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, cfg) = small_run_inputs(dir.path());
    let out = dir.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("config.toml"), "my own notes").unwrap();
    std::fs::write(out.join("paper.tex"), "keep").unwrap();
    let o = motiongs(&run_args(&seq, &cfg, &out));
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("did not write") && stderr(&o).contains("--force"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(out.join("config.toml")).unwrap(), "my own notes");
    // It fails at once, before any frame is processed.
    assert!(!out.join("map.ply").exists());
    let mut forced = run_args(&seq, &cfg, &out);
    forced.push("--force");
    let o = motiongs(&forced);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(out.join("paper.tex")).unwrap(), "keep");
    verified_manifest(&out);
    // The results' config.toml says which preset filled the fields fast.toml left out.
    let written = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(written.contains("fast.toml leaves out came from the 'synthetic' preset"), "{written}");
    let back = motiongs_slam::SlamConfig::from_toml(&written).unwrap();
    assert_eq!(back.keyframes, motiongs_slam::SlamConfig::synthetic().keyframes, "fields from the dataset's preset, not TUM's");
    assert_eq!(back.tracking.iterations, 4);
}

#[test]
fn an_unwritable_results_folder_fails_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, cfg) = small_run_inputs(dir.path());
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let start = std::time::Instant::now();
    let o = motiongs(&run_args(&seq, &cfg, &file.join("out")));
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("a-file"), "{}", stderr(&o));
    assert!(start.elapsed().as_secs() < 10);
}

/// `synth` interrupted at any moment leaves no staging folder behind.
#[cfg(unix)]
#[test]
fn an_interrupted_synth_leaves_no_folder_behind() {
    let dir = tempfile::tempdir().unwrap();
    for (attempt, delay_ms) in [30u64, 120, 250, 400, 700].into_iter().enumerate() {
        let out = dir.path().join(format!("S{attempt}"));
        let child = Command::new(env!("CARGO_BIN_EXE_motiongs"))
            .args(["synth", "--out", out.to_str().unwrap(), "--frames", "400", "--width", "96", "--height", "72"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let kill = Command::new("sh").args(["-c", &format!("kill -INT {}", child.id())]).status().unwrap();
        assert!(kill.success());
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(!err.contains("could not remove"), "{err}");
        let left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(".motiongs"))
            .collect();
        assert!(left.is_empty(), "after {delay_ms} ms ({:?}): {left:?} {err}", o.status);
    }
}

#[test]
fn synth_does_not_overwrite_an_existing_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let args = ["synth", "--out", seq.to_str().unwrap(), "--frames", "3", "--width", "16", "--height", "12"];
    assert!(motiongs(&args).status.success());
    std::fs::write(seq.join("rgb.txt"), "edited by the user").unwrap();
    let o = motiongs(&args);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("not empty") && stderr(&o).contains("--force"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(seq.join("rgb.txt")).unwrap(), "edited by the user");
    let mut forced = args.to_vec();
    forced.push("--force");
    assert!(motiongs(&forced).status.success());
    assert!(std::fs::read_to_string(seq.join("rgb.txt")).unwrap().contains("rgb/"));
    // Nothing was left beside it, and it is an ordinary folder, not a private temporary one.
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("seq")]);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&seq).unwrap().permissions().mode() & 0o777, 0o755);
        assert_eq!(std::fs::metadata(seq.join("rgb.txt")).unwrap().permissions().mode() & 0o777, 0o644);
    }
}

#[test]
fn ctrl_c_during_a_run_writes_complete_results_and_removes_the_demo_folder() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let mut child = Command::new(env!("CARGO_BIN_EXE_motiongs"))
        .args(["demo", "--frames", "400", "--width", "64", "--out", out.to_str().unwrap(), "--threads", "single"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    err.read_line(&mut line).unwrap();
    let tmp = PathBuf::from(line.trim().rsplit(" to ").next().unwrap());
    assert!(tmp.file_name().unwrap().to_string_lossy().starts_with("motiongs-demo-"), "{line}");
    // Wait until the run is under way, let it track a few frames, then interrupt it.
    line.clear();
    err.read_line(&mut line).unwrap();
    assert!(line.starts_with("running on 400 frames"), "{line}");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // The shell's builtin kill: no procps needed on the machine.
    let kill = Command::new("sh").args(["-c", &format!("kill -INT {}", child.id())]).status().unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status:?}");
    assert!(!tmp.exists(), "{} left behind", tmp.display());
    // The frames processed before the interrupt have complete, consistent results.
    verified_manifest(&out);
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let frames = m["frames"].as_u64().unwrap();
    assert!(frames > 0 && frames < 400, "{m}");
    // And say that they are a part: at which frame, of how many.
    assert_eq!(m["completion"]["state"], "interrupted", "{m}");
    assert_eq!(m["completion"]["frames_processed"].as_u64(), Some(frames), "{m}");
    assert_eq!(m["completion"]["frames_in_input"], 400, "{m}");
    let traj = motiongs_core::Trajectory::read_tum(&out.join("trajectory.txt")).unwrap();
    assert_eq!(traj.len() as u64, frames);
}

#[test]
fn nonsense_options_and_files_are_refused_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, cfg) = small_run_inputs(dir.path());
    let out = dir.path().join("out");
    // --stride 0 and --max-frames 0 are usage errors.
    for bad in [["--stride", "0"], ["--max-frames", "0"]] {
        let mut a = run_args(&seq, &cfg, &out);
        a.extend(bad);
        assert_eq!(motiongs(&a).status.code(), Some(2), "{bad:?}");
    }
    // A NaN learning rate is named.
    let nan = dir.path().join("nan.toml");
    std::fs::write(&nan, "[mapping]\nlr_color = nan\n").unwrap();
    let o = motiongs(&run_args(&seq, &nan, &out));
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("mapping.lr_color = NaN") && stderr(&o).contains("nan.toml"), "{}", stderr(&o));
    // An absurd camera is refused before anything is allocated for it.
    let cam = dir.path().join("calibration.json");
    std::fs::write(&cam, r#"{"width": 200000, "height": 200000, "fx": 500, "fy": 500, "cx": 100, "cy": 100}"#).unwrap();
    let map = dir.path().join("m.ply");
    motiongs_core::ply::write_ply(&motiongs_core::GaussianCloud::new(0, motiongs_core::MaskMode::Unmasked), &map).unwrap();
    let view = dir.path().join("v.png");
    let o = motiongs(&["render", "--map", map.to_str().unwrap(), "--pose", "0 0 0 0 0 0 1", "--camera", cam.to_str().unwrap(), "--out", view.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("calibration.json") && stderr(&o).contains("200000x200000"), "{}", stderr(&o));
    assert!(!view.exists(), "no empty output file");
    // A PLY that claims more vertices than it holds.
    let mut bytes = std::fs::read(&map).unwrap();
    let text = String::from_utf8_lossy(&bytes).replacen("element vertex 0", "element vertex 90000000", 1);
    bytes = text.into_bytes();
    std::fs::write(&map, &bytes).unwrap();
    std::fs::write(&cam, r#"{"width": 8, "height": 8, "fx": 10, "fy": 10, "cx": 3.5, "cy": 3.5}"#).unwrap();
    let o = motiongs(&["render", "--map", map.to_str().unwrap(), "--pose", "0 0 0 0 0 0 1", "--camera", cam.to_str().unwrap(), "--out", view.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("m.ply") && stderr(&o).contains("fewer than the 90000000"), "{}", stderr(&o));
    assert!(!view.exists());
    // A missing file's OS error is printed once.
    let o = motiongs(&["eval", "--gt", "/nonexistent/gt.txt", "--est", "/nonexistent/est.txt"]);
    assert_eq!(stderr(&o).matches("No such file").count(), 1, "{}", stderr(&o));
    // Sim(3) against a ground truth that never moves is an error, not a perfect score.
    let still = dir.path().join("still.txt");
    std::fs::write(&still, (0..10).map(|i| format!("{i}.0 0 0 0 0 0 0 1\n")).collect::<String>()).unwrap();
    let moving = dir.path().join("moving.txt");
    std::fs::write(&moving, (0..10).map(|i| format!("{i}.0 {} 0 {} 0 0 0 1\n", i as f64 * 0.1, (i * i) as f64 * 0.01)).collect::<String>()).unwrap();
    let o = motiongs(&["eval", "--gt", still.to_str().unwrap(), "--est", moving.to_str().unwrap(), "--align", "sim3"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("trajectory to move"), "{}", stderr(&o));
}

/// Every file the program reads is refused by name when it is a device (an unbounded read)
/// or the wrong kind of file, and a timeout too large for a `Duration` is a usage error, not a
/// panic.
#[cfg(unix)]
#[test]
fn devices_and_out_of_range_values_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, cfg) = small_run_inputs(dir.path());
    let out = dir.path().join("out");
    let zero = "/dev/zero";
    let expect_refused = |o: &Output, what: &str| {
        assert_eq!(o.status.code(), Some(1), "{what}: {}", stderr(o));
        assert!(stderr(o).contains(zero) && stderr(o).contains("not a regular file"), "{what}: {}", stderr(o));
    };
    let mut a = run_args(&seq, &cfg, &out);
    a[3] = zero;
    expect_refused(&motiongs(&a), "--config");
    let mut a = run_args(&seq, &cfg, &out);
    a.extend(["--lpips-weights", zero]);
    expect_refused(&motiongs(&a), "--lpips-weights");
    let lpips = dir.path().join("lpips.toml");
    std::fs::write(&lpips, format!("[eval]\nlpips_weights = \"{zero}\"\n")).unwrap();
    expect_refused(&motiongs(&run_args(&seq, &lpips, &out)), "eval.lpips_weights");
    let gt = seq.join("groundtruth.txt");
    expect_refused(&motiongs(&["eval", "--gt", zero, "--est", gt.to_str().unwrap()]), "eval --gt");
    let map = dir.path().join("m.ply");
    motiongs_core::ply::write_ply(&motiongs_core::GaussianCloud::new(0, motiongs_core::MaskMode::Unmasked), &map).unwrap();
    let view = dir.path().join("v.png");
    let o = motiongs(&["render", "--map", map.to_str().unwrap(), "--pose", "0 0 0 0 0 0 1", "--camera", zero, "--out", view.to_str().unwrap()]);
    expect_refused(&o, "render --camera");
    // A calibration.json that links to a device is named as such, not reported missing.
    let cam = dir.path().join("cam");
    std::fs::create_dir_all(cam.join("rgb")).unwrap();
    std::os::unix::fs::symlink(zero, cam.join("calibration.json")).unwrap();
    let o = motiongs(&["run", cam.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("calibration.json") && stderr(&o).contains("character device"), "{}", stderr(&o));
    // Out of the range a Duration holds: a usage error naming the value.
    let live = dir.path().join("live");
    write_folder_frames(&live, &synthetic(2), 0..2);
    let o = motiongs(&["run", live.to_str().unwrap(), "--follow", "--follow-timeout", "1e300", "--out", out.to_str().unwrap(), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("1e300"), "{}", stderr(&o));
    // A trajectory whose numbers are finite but whose errors would not be: the line is named.
    let far = dir.path().join("far.txt");
    std::fs::write(&far, "1.0 0 0 0 0 0 0 1\n2.0 1e308 0 0 0 0 0 1\n").unwrap();
    let o = motiongs(&["eval", "--gt", gt.to_str().unwrap(), "--est", far.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("far.txt:2"), "{}", stderr(&o));
}

/// The largest camera the limits accept renders inside a 2 GB address space; the camera that
/// aborted `render` under that limit before is refused up front.
#[cfg(target_os = "linux")]
#[test]
fn the_largest_accepted_camera_renders_under_a_2_gb_address_space_limit() {
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("m.ply");
    let mut cloud = motiongs_core::GaussianCloud::new(0, motiongs_core::MaskMode::Unmasked);
    cloud.push(&motiongs_core::Gaussian::isotropic([0.0, 0.0, 2.0], 0.3, 0.8, [0.9, 0.2, 0.1])).unwrap();
    motiongs_core::ply::write_ply(&cloud, &map).unwrap();
    let render = |w: u32, h: u32| {
        let cam = dir.path().join(format!("cam{w}.json"));
        std::fs::write(&cam, format!(r#"{{"width": {w}, "height": {h}, "fx": 2000, "fy": 2000, "cx": {}, "cy": {}}}"#, w / 2, h / 2)).unwrap();
        let view = dir.path().join(format!("v{w}.png"));
        let cmd = format!(
            "ulimit -v 2097152 && exec '{}' render --map '{}' --pose '0 0 0 0 0 0 1' --camera '{}' --out '{}'",
            env!("CARGO_BIN_EXE_motiongs"),
            map.display(),
            cam.display(),
            view.display()
        );
        (Command::new("sh").args(["-c", &cmd]).output().unwrap(), view)
    };
    let (o, view) = render(4096, 4096);
    assert!(o.status.success(), "{:?}: {}", o.status, stderr(&o));
    assert_eq!(motiongs_core::RgbImage::read(&view).unwrap().width(), 4096);
    let (o, view) = render(16384, 2441);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("16384x2441") && !view.exists(), "{}", stderr(&o));
}

#[test]
fn auto_detection_prefers_no_guess_when_a_folder_holds_two_layouts() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, cfg) = small_run_inputs(dir.path());
    // A TUM folder with a stray traj.txt is still TUM (Replica needs results/ too).
    std::fs::write(seq.join("traj.txt"), "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n").unwrap();
    let out = dir.path().join("out");
    let o = motiongs(&run_args(&seq, &cfg, &out));
    assert!(o.status.success(), "{}", stderr(&o));
    // Both layouts complete: ambiguous, say which.
    std::fs::create_dir(seq.join("results")).unwrap();
    let o = motiongs(&run_args(&seq, &cfg, &out));
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--dataset"), "{}", stderr(&o));
}

// ---------------------------------------------------------------------------------------------
// The user's own camera folders: the plain layout, and following a folder being written.

/// Writes frames `range` of a synthetic sequence in the plain folder layout (`rgb/NNNNNN.png`,
/// `depth/NNNNNN.png`, `calibration.json`), no ground truth.
fn write_folder_frames(dir: &std::path::Path, seq: &motiongs_core::InMemoryDataset, range: std::ops::Range<usize>) {
    use motiongs_core::Dataset;
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let calib = dir.join("calibration.json");
    if !calib.exists() {
        motiongs_core::Calibration::from_intrinsics(&seq.camera(), 5000.0).write(&calib).unwrap();
    }
    for i in range {
        let f = seq.frame(i).unwrap();
        // Depth first: the frame counts once its colour image is there too.
        f.depth.unwrap().write_png16(&dir.join(format!("depth/{i:06}.png")), 5000.0).unwrap();
        f.rgb.write(&dir.join(format!("rgb/{i:06}.png"))).unwrap();
    }
}

fn synthetic(frames: usize) -> motiongs_core::InMemoryDataset {
    motiongs_core::SyntheticConfig { width: 48, height: 36, frames, ..Default::default() }.generate().unwrap()
}

#[test]
fn a_plain_folder_without_ground_truth_runs_and_says_there_is_none() {
    let dir = tempfile::tempdir().unwrap();
    let (_, cfg) = small_run_inputs(dir.path());
    let cam = dir.path().join("camera");
    write_folder_frames(&cam, &synthetic(10), 0..10);
    let out = dir.path().join("out");
    let o = motiongs(&["run", cam.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "single", "--fps", "30"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("no ground truth"), "{}", stdout(&o));
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["has_ground_truth"], false, "{m}");
    assert_eq!(m["completion"]["state"], "complete", "{m}");
    assert_eq!(m["skipped_inputs"].as_array().map(Vec::len), Some(0), "{m}");
    assert!(m["ate_keyframes_m"].is_null() && m["psnr_db"].as_f64().is_some(), "{m}");
    let traj = motiongs_core::Trajectory::read_tum(&out.join("trajectory.txt")).unwrap();
    assert_eq!(traj.len(), 10);
    assert!((traj.stamps[3] - 0.1).abs() < 1e-9, "timestamps from the frame rate: {:?}", traj.stamps);
    verified_manifest(&out);
}

/// Every file of a plain folder is a frame of the run or listed with its reason, in
/// `metrics.json` and the summary; `--stride` and `--max-frames` select frames as for TUM.
#[test]
fn a_plain_folder_accounts_for_every_file_and_takes_stride_and_max_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (_, cfg) = small_run_inputs(dir.path());
    let cam = dir.path().join("camera");
    write_folder_frames(&cam, &synthetic(10), 0..10);
    std::fs::remove_file(cam.join("depth/000009.png")).unwrap();
    std::fs::write(cam.join("rgb/000010.png"), b"").unwrap();
    let out = dir.path().join("out");
    let mut a = vec!["run", cam.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "single"];
    a.extend(["--stride", "2", "--max-frames", "3", "--fps", "10"]);
    let o = motiongs(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["frames"], 3, "{m}");
    let traj = motiongs_core::Trajectory::read_tum(&out.join("trajectory.txt")).unwrap();
    assert!((traj.stamps[1] - 0.2).abs() < 1e-9 && (traj.stamps[2] - 0.4).abs() < 1e-9, "{:?}", traj.stamps);
    let skipped: Vec<(String, String)> = m["skipped_inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["name"].as_str().unwrap().to_string(), s["reason"].as_str().unwrap().to_string()))
        .collect();
    assert!(skipped.iter().any(|(n, r)| n == "rgb/000009.png" && r.contains("no depth/000009.png")), "{skipped:?}");
    assert!(skipped.iter().any(|(n, r)| n == "rgb/000010.png" && r.contains("no depth")), "{skipped:?}");
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    assert!(stdout(&o).contains("2 input files are not frames") && stdout(&o).contains("rgb/000009.png"), "{}", stdout(&o));
    // TUM frames carry their timestamps: --fps there is a mistake, said so.
    let (seq, _) = small_run_inputs(&dir.path().join("t"));
    let o = motiongs(&["run", seq.to_str().unwrap(), "--fps", "10", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--fps") && stderr(&o).contains("timestamps"), "{}", stderr(&o));
}

/// Unclear cases of a plain folder get messages that say what is wrong.
#[cfg(unix)]
#[test]
fn follow_on_an_empty_folder_a_dangling_out_and_unmatched_ground_truth_say_why() {
    let dir = tempfile::tempdir().unwrap();
    let (_, cfg) = small_run_inputs(dir.path());
    let cam = dir.path().join("camera");
    write_folder_frames(&cam, &synthetic(6), 0..0);
    std::fs::write(cam.join("rgb/only.png"), b"").unwrap();
    let out = dir.path().join("out");
    let o = motiongs(&["run", cam.to_str().unwrap(), "--follow", "--follow-timeout", "0.3", "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("no complete frame arrived") && e.contains("rgb/only.png (no depth/only.png"), "{e}");
    // A dangling symbolic link as --out.
    let link = dir.path().join("link");
    std::os::unix::fs::symlink(dir.path().join("nowhere"), &link).unwrap();
    write_folder_frames(&cam, &synthetic(6), 0..6);
    std::fs::remove_file(cam.join("rgb/only.png")).unwrap();
    let o = motiongs(&["run", cam.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--out", link.to_str().unwrap(), "--quiet"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("symbolic link") && stderr(&o).contains("nowhere"), "{}", stderr(&o));
    // A ground truth whose timestamps match none of the frames' (timed by --fps): said why.
    std::fs::write(cam.join("groundtruth.txt"), (0..6).map(|i| format!("{}.5 0 0 0 0 0 0 1\n", 1000 + i)).collect::<String>()).unwrap();
    let o = motiongs(&["run", cam.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "single"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("fewer than 3 frames have a ground-truth pose"), "{}", stdout(&o));
}

/// Two runs on one results folder: the second fails at once naming the first's pid, and the
/// first's result is complete and whole.
#[test]
fn a_second_run_on_the_same_results_folder_is_refused_while_the_first_writes() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let (seq, cfg) = small_run_inputs(dir.path());
    let out = dir.path().join("out");
    let mut first = Command::new(env!("CARGO_BIN_EXE_motiongs"))
        .args(run_args(&seq, &cfg, &out))
        .env("MOTIONGS_TEST_PAUSE_MS", "1500")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(first.stderr.take().unwrap());
    let mut line = String::new();
    while !line.contains("paused after staging") {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "the first run ended before staging");
    }
    let second = motiongs(&run_args(&seq, &cfg, &out));
    assert_eq!(second.status.code(), Some(1), "{}", stderr(&second));
    assert!(stderr(&second).contains(&format!("pid {}", first.id())), "{}", stderr(&second));
    let rest: Vec<String> = err.lines().map(Result::unwrap).collect();
    assert!(first.wait().unwrap().success(), "{rest:?}");
    verified_manifest(&out);
    let names: Vec<String> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

#[test]
fn follow_processes_frames_as_a_writer_thread_adds_them() {
    let dir = tempfile::tempdir().unwrap();
    let (_, cfg) = small_run_inputs(dir.path());
    let cam = dir.path().join("live");
    let seq = synthetic(12);
    write_folder_frames(&cam, &seq, 0..2);
    let out = dir.path().join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_motiongs"))
        .args(["run", cam.to_str().unwrap(), "--follow", "--follow-timeout", "30", "--config", cfg.to_str().unwrap()])
        .args(["--out", out.to_str().unwrap(), "--threads", "single", "--quiet"])
        .spawn()
        .unwrap();
    let writer = {
        let cam = cam.clone();
        std::thread::spawn(move || {
            for i in 2..12 {
                std::thread::sleep(std::time::Duration::from_millis(150));
                write_folder_frames(&cam, &seq, i..i + 1);
            }
            std::thread::sleep(std::time::Duration::from_millis(500));
            std::fs::write(cam.join("STOP"), "").unwrap();
        })
    };
    writer.join().unwrap();
    let t = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed().as_secs() < 120, "the follower did not stop on the stop file");
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(status.success(), "{status:?}");
    let traj = motiongs_core::Trajectory::read_tum(&out.join("trajectory.txt")).unwrap();
    assert_eq!(traj.len(), 12, "every frame written while following was processed");
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["frames"], 12, "{m}");
    verified_manifest(&out);
}

// ---------------------------------------------------------------------------------------------
// Rerun recordings.

/// A small run asked to record `run.rrd`: `(output, results folder, recording path)`.
fn run_recording(dir: &std::path::Path) -> (std::process::Output, PathBuf, PathBuf) {
    let (seq, cfg) = small_run_inputs(dir);
    let out = dir.join("out");
    let rrd = dir.join("run.rrd");
    let mut args = run_args(&seq, &cfg, &out);
    args.extend(["--rerun", rrd.to_str().unwrap()]);
    (motiongs(&args), out, rrd)
}

/// Built without the `rerun` feature, asking for a recording is refused before the run starts,
/// with the way to get a build that records.
#[cfg(not(feature = "rerun"))]
#[test]
fn rerun_flags_without_the_feature_are_refused_with_the_way_to_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let (o, out, rrd) = run_recording(dir.path());
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("--rerun") && e.contains("--features rerun"), "{e}");
    assert!(!rrd.exists() && !out.join("metrics.json").exists(), "nothing is written");
}

/// A recording read back with rerun's own decoder: rows per entity path of the recording
/// store, and whether a blueprint came with it.
#[cfg(feature = "rerun")]
fn recording_rows(rrd: &std::path::Path) -> (std::collections::BTreeMap<String, usize>, bool) {
    use rerun::log::{Chunk, LogMsg};
    let reader = std::io::BufReader::new(std::fs::File::open(rrd).unwrap());
    let mut rows: std::collections::BTreeMap<String, usize> = Default::default();
    let mut blueprint = false;
    for msg in rerun::external::re_log_encoding::Decoder::<LogMsg>::decode_eager(reader).unwrap() {
        let msg = msg.unwrap();
        let recording = msg.store_id().is_recording();
        blueprint |= !recording;
        if let LogMsg::ArrowMsg(_, arrow) = &msg
            && recording
        {
            let chunk = Chunk::from_arrow_msg(arrow).unwrap();
            *rows.entry(chunk.entity_path().to_string()).or_default() += chunk.num_rows();
        }
    }
    (rows, blueprint)
}

/// Run with `cargo test -p motiongs-cli --release --features rerun`.
#[cfg(feature = "rerun")]
#[test]
fn rerun_recording_holds_poses_images_and_map_updates() {
    let dir = tempfile::tempdir().unwrap();
    let (o, out, rrd) = run_recording(dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();

    let (rows, blueprint) = recording_rows(&rrd);
    let n = |path: &str| rows.get(path).copied().unwrap_or(0) as u64;
    let (frames, tracked, keyframes) =
        (m["frames"].as_u64().unwrap(), m["tracked_frames"].as_u64().unwrap(), m["information_keyframes"].as_u64().unwrap());
    assert!(tracked >= 2 && keyframes >= 1, "{m}");
    assert_eq!(n("/world/camera"), tracked, "one pose per tracked frame: {rows:?}");
    assert_eq!(n("/world/trajectory"), tracked, "{rows:?}");
    assert_eq!(n("/world/camera/image/rgb"), frames, "one input image per frame: {rows:?}");
    assert_eq!(n("/world/camera/image"), 1, "the pinhole, once: {rows:?}");
    for path in ["/world/map", "/rendered/rgb", "/rendered/depth"] {
        assert_eq!(n(path), keyframes, "{path} at each information keyframe: {rows:?}");
    }
    assert!(blueprint, "the recording carries a blueprint");
}

/// With the loop-closure stage on, every candidate's event is a text entry under `/loops`
/// (each in `metrics.json`'s `loop_closure.events`). Run with `cargo test -p motiongs-cli
/// --release --features rerun`.
#[cfg(feature = "rerun")]
#[test]
fn rerun_recording_holds_the_loop_events() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let o = motiongs(&["synth", "--out", seq.to_str().unwrap(), "--frames", "30", "--width", "64", "--height", "48"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = dir.path().join("loop.toml");
    // Every keyframe five frames older a candidate: events whatever verification makes of them.
    let toml = "[tracking]\niterations = 4\n[mapping]\niterations = 2\nfinal_iterations = 2\n[loop]\nenabled = \"on\"\nmin_frame_gap = 5\nmin_similarity = -1.0\nmax_candidates = 2\n";
    std::fs::write(&cfg, toml).unwrap();
    let (out, rrd) = (dir.path().join("out"), dir.path().join("run.rrd"));
    let mut args = run_args(&seq, &cfg, &out);
    args.extend(["--rerun", rrd.to_str().unwrap()]);
    let o = motiongs(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let events = m["loop_closure"]["events"].as_array().unwrap().len();
    assert!(events > 0, "no candidate: the test tests nothing: {}", m["loop_closure"]);
    let (rows, _) = recording_rows(&rrd);
    assert_eq!(rows.get("/loops").copied().unwrap_or(0), events, "one text entry per loop event: {rows:?}");
}

fn lpips_fixture(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../features/tests/fixtures/lpips").join(name).to_string_lossy().into_owned()
}

#[test]
fn eval_measures_an_image_pair() {
    let (mild, reference) = (lpips_fixture("mild.png"), lpips_fixture("reference.png"));
    let o = motiongs(&["eval", "--image", &mild, "--reference", &reference, "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let (a, b) = (motiongs_core::RgbImage::read(mild.as_ref()).unwrap(), motiongs_core::RgbImage::read(reference.as_ref()).unwrap());
    assert!((v["psnr_db"].as_f64().unwrap() - motiongs_core::metrics::psnr(&a, &b, None).unwrap()).abs() < 1e-9, "{v}");
    assert!((v["ssim"].as_f64().unwrap() - motiongs_core::metrics::ssim(&a, &b).unwrap().mean).abs() < 1e-9, "{v}");
    assert!(v["lpips"].is_null() && v["lpips_source"].as_str().unwrap().contains("absent"), "{v}");
    // With the weights (CI makes them; see crates/features/tests/lpips.rs): the package's value.
    if let Some(w) = std::env::var_os("MOTIONGS_LPIPS_WEIGHTS") {
        let o = motiongs(&["eval", "--image", &mild, "--reference", &reference, "--json", "--lpips-weights", w.to_str().unwrap()]);
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(lpips_fixture("lpips_reference.json")).unwrap()).unwrap();
        assert!((v["lpips"].as_f64().unwrap() - record["distances"]["mild"].as_f64().unwrap()).abs() < 1e-4, "{v}");
    }
    // Images of different sizes, a missing image, or only one of the pair: clear errors.
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small.png");
    motiongs_core::RgbImage::new(40, 40).write(&small).unwrap();
    let o = motiongs(&["eval", "--image", small.to_str().unwrap(), "--reference", &reference]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("same size"), "{}", stderr(&o));
    let o = motiongs(&["eval", "--image", "/nonexistent/a.png", "--reference", &reference]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("/nonexistent/a.png"), "{}", stderr(&o));
    assert_eq!(motiongs(&["eval", "--image", &mild]).status.code(), Some(2));
}

fn bag_fixture(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../bag/tests/fixtures/rosbags").join(name).to_string_lossy().into_owned()
}

#[test]
fn run_on_a_ros_bag_writes_the_results_of_its_folder() {
    let dir = tempfile::tempdir().unwrap();
    let out = |n: &str| dir.path().join(n).to_string_lossy().into_owned();
    let common = ["--family", "synthetic", "--threads", "single", "--force"];
    let run = |input: &str, extra: &[&str], o: &str| {
        let mut args = vec!["run", input, "--out", o];
        args.extend_from_slice(&common);
        args.extend_from_slice(extra);
        motiongs(&args)
    };
    let folder = run(&bag_fixture("folder_mm"), &[], &out("folder"));
    assert!(folder.status.success(), "{}", stderr(&folder));
    // `auto` recognises a bag folder (metadata.yaml) and a bag file; TF ground truth by frames.
    let mcap = format!("{}/mcap_compressed.mcap", bag_fixture("mcap_compressed"));
    for (input, extra) in [(bag_fixture("ros1.bag"), vec![]), (bag_fixture("db3"), vec![]), (mcap, vec!["--gt-frames", "world,kinect"])] {
        let o = run(&input, &extra, &out("bag"));
        assert!(o.status.success(), "{input}: {}", stderr(&o));
        assert!(stderr(&o).contains("bag topics: colour /camera/rgb/image_color"), "{}", stderr(&o));
        for f in ["trajectory.txt", "keyframes.txt", "map.ply"] {
            let (a, b) = (std::fs::read(dir.path().join("folder").join(f)).unwrap(), std::fs::read(dir.path().join("bag").join(f)).unwrap());
            assert!(a == b, "{input}: {f} differs from the folder's");
        }
        let metrics = std::fs::read_to_string(dir.path().join("bag/metrics.json")).unwrap();
        assert!(metrics.contains("\"has_ground_truth\": true"), "{metrics}");
        assert!(metrics.contains("no colour image within 0.02 s"), "the unpaired depth image is reported: {metrics}");
    }
    // Topic flags are for bags; a topic the bag lacks is named with the bag's topics.
    let o = run(&bag_fixture("folder_mm"), &["--rgb-topic", "/x"], &out("x"));
    assert!(!o.status.success() && stderr(&o).contains("for ROS bags"), "{}", stderr(&o));
    let o = run(&bag_fixture("db3"), &["--depth-topic", "/camera/depth/none"], &out("x"));
    assert!(!o.status.success() && stderr(&o).contains("/camera/depth/none") && stderr(&o).contains("/imu/temperature"), "{}", stderr(&o));
    let o = run(&bag_fixture("mcap_raw"), &["--gt-frames", "world"], &out("x"));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}
