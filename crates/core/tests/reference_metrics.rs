//! Metrics against the field's reference tools (evo, scikit-image); see fixtures/README.md.

use motiongs_core::metrics::{self, Alignment};
use motiongs_core::{RgbImage, Trajectory};
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn reference_json(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture(name)).unwrap()).unwrap()
}

fn reference() -> serde_json::Value {
    reference_json("reference.json")
}

#[test]
fn ate_matches_evo() {
    let r = reference();
    let mut failures = Vec::new();
    for pair in ["pair1", "pair2"] {
        let gt = Trajectory::read_tum(&fixture(&format!("{pair}_gt.txt"))).unwrap();
        let est = Trajectory::read_tum(&fixture(&format!("{pair}_est.txt"))).unwrap();
        for (key, align) in [("se3", Alignment::Se3), ("sim3", Alignment::Sim3)] {
            let expected = &r["ate"][format!("{pair}_{key}")];
            let ours = metrics::ate(&gt, &est, align, metrics::DEFAULT_MAX_TIME_DIFF).unwrap();
            let cli = expected["evo_ape_cli"].as_f64().unwrap();
            let api = expected["evo_api"].as_f64().unwrap();
            let matched = expected["matched"].as_u64().unwrap() as usize;
            // evo prints six decimals: agreement to 2e-6 m with the printout, and far tighter
            // with the full-precision value.
            if (ours.rmse - cli).abs() > 2e-6 || (ours.rmse - api).abs() > 1e-9 || ours.matched != matched {
                failures.push(format!("{pair} {key}: ours {} ({} matched), evo {cli} / {api} ({matched})", ours.rmse, ours.matched));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// `evo_rpe` on three pairs (the third with rotation noise and drift), SE(3) and Sim(3)
/// alignment, pose deltas 1 and 4 (evo's consecutive pairing).
#[test]
fn rpe_matches_evo() {
    let r = reference_json("rpe.json");
    let mut failures = Vec::new();
    let mut compared = 0;
    for pair in ["pair1", "pair2", "pair3"] {
        let gt = Trajectory::read_tum(&fixture(&format!("{pair}_gt.txt"))).unwrap();
        let est = Trajectory::read_tum(&fixture(&format!("{pair}_est.txt"))).unwrap();
        for (key, align) in [("se3", Alignment::Se3), ("sim3", Alignment::Sim3)] {
            for delta in [1, 4] {
                let name = format!("{pair}_{key}_delta{delta}");
                let expected = &r["rpe"][&name];
                let ours = metrics::rpe(&gt, &est, align, delta, metrics::DEFAULT_MAX_TIME_DIFF).unwrap();
                let pairs = expected["pairs"].as_u64().unwrap() as usize;
                if ours.pairs != pairs {
                    failures.push(format!("{name}: {} pairs, evo {pairs}", ours.pairs));
                }
                // evo prints six decimals (metres, degrees): 2e-6 against the printout; the
                // full-precision API value to 1e-9.
                for (field, value) in [("translation", ours.translation_rmse), ("rotation_deg", ours.rotation_rmse_deg)] {
                    let cli = expected[field]["evo_rpe_cli"].as_f64().unwrap();
                    let api = expected[field]["evo_api"].as_f64().unwrap();
                    compared += 1;
                    if !((value - cli).abs() <= 2e-6 && (value - api).abs() <= 1e-9) {
                        failures.push(format!("{name} {field}: ours {value}, evo {cli} / {api}"));
                    }
                }
            }
        }
    }
    assert_eq!(compared, 24);
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn psnr_and_ssim_match_scikit_image() {
    let r = reference();
    let a = RgbImage::read(&fixture("img_a.png")).unwrap();
    let b = RgbImage::read(&fixture("img_b.png")).unwrap();
    let p = metrics::psnr(&a, &b, None).unwrap();
    let expected_p = r["psnr"].as_f64().unwrap();
    assert!((p - expected_p).abs() < 1e-4, "PSNR {p} vs {expected_p}");
    let s = metrics::ssim(&a, &b).unwrap();
    let interior = s.interior_mean(a.width() as usize, a.height() as usize, metrics::SSIM_RADIUS);
    let expected_s = r["ssim_interior"].as_f64().unwrap();
    assert!((interior - expected_s).abs() < 1e-4, "SSIM interior {interior} vs {expected_s}");
    assert_eq!(s.map.len(), (a.width() * a.height()) as usize);
}
