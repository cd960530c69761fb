//! The weight-free motion estimate and the motion filter on synthetic sequences with exact
//! ground truth (true optical flow from depth and poses).

use motiongs_core::{Dataset, Frame, Intrinsics, SyntheticConfig};
use motiongs_features::{FeatureMap, FeatureNet, GradientFeatures, LocalCorr, MotionFilter, MotionFilterConfig, estimate_flow, mean_motion};

/// True mean flow norm (cells) from frame `a` to frame `b` over cell centres that stay in view.
fn true_motion(a: &Frame, b: &Frame, k: &Intrinsics) -> f64 {
    let (ta, tb) = (a.gt_world_from_camera.unwrap(), b.gt_world_from_camera.unwrap());
    let b_from_a = tb.inverse() * ta;
    let depth = a.depth.as_ref().unwrap();
    let (cw, ch) = (k.width / 8, k.height / 8);
    let (mut s, mut n) = (0.0, 0);
    for j in 0..ch {
        for i in 0..cw {
            let (u, v) = (8.0 * i as f64 + 3.5, 8.0 * j as f64 + 3.5);
            let z = depth.get(u.round() as u32, v.round() as u32) as f64;
            let p = b_from_a.act(k.unproject(u, v, z));
            let uv = k.project(p);
            if p.z > 0.0 && uv.x >= 0.0 && uv.y >= 0.0 && uv.x < k.width as f64 && uv.y < k.height as f64 {
                s += ((uv.x - u).powi(2) + (uv.y - v).powi(2)).sqrt() / 8.0;
                n += 1;
            }
        }
    }
    s / n as f64
}

fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    for (rank, &i) in idx.iter().enumerate() {
        r[i] = rank as f64;
    }
    r
}

fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let d2: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - y).powi(2)).sum();
    1.0 - 6.0 * d2 / (n * (n * n - 1.0))
}

#[test]
fn weight_free_motion_tracks_the_true_flow() {
    let cfg = SyntheticConfig { width: 320, height: 240, frames: 61, speed: 2.0, ..Default::default() };
    let seq = cfg.generate().unwrap();
    let k = seq.camera();
    let mut net = GradientFeatures::default();
    let feats: Vec<FeatureMap> = seq
        .frames
        .iter()
        .map(|f| {
            let mut m = FeatureMap::default();
            net.extract(&f.rgb, &mut m).unwrap();
            m
        })
        .collect();
    let (mut est, mut truth) = (Vec::new(), Vec::new());
    let mut flow = Vec::new();
    for a in (0..50).step_by(5) {
        for gap in [1usize, 2, 4, 6] {
            let b = a + gap;
            let corr = LocalCorr::new(&feats[a], &feats[b]).unwrap();
            let min_conf = MotionFilterConfig::default().min_confidence;
            estimate_flow(&corr, min_conf, &mut flow);
            est.push(mean_motion(&flow, feats[a].width, feats[a].height, min_conf) as f64);
            truth.push(true_motion(&seq.frames[a], &seq.frames[b], &k));
        }
    }
    let rel: f64 = est.iter().zip(&truth).map(|(e, t)| (e - t).abs() / t).sum::<f64>() / est.len() as f64;
    let rho = spearman(&est, &truth);
    println!("pairs {}, true motion {:.2}..{:.2} cells, mean relative error {rel:.3}, Spearman {rho:.3}", est.len(),
        truth.iter().copied().fold(f64::INFINITY, f64::min), truth.iter().copied().fold(0.0, f64::max));
    assert!(rel < 0.25, "mean relative error {rel}");
    assert!(rho > 0.8, "rank correlation {rho}");
}

fn keyframes(cfg: &SyntheticConfig, filter_cfg: MotionFilterConfig) -> (usize, Vec<motiongs_features::KeyframeReason>) {
    let seq = cfg.generate().unwrap();
    let mut filter = MotionFilter::new(GradientFeatures::default(), filter_cfg);
    let mut reasons = Vec::new();
    for f in &seq.frames {
        let d = filter.process(&f.rgb).unwrap();
        if d.is_keyframe {
            reasons.push(d.reason);
        }
    }
    (reasons.len(), reasons)
}

#[test]
fn twice_the_speed_gives_about_twice_the_keyframes() {
    let filter_cfg = MotionFilterConfig { threshold: 1.0, max_interval: 1000, ..Default::default() };
    let slow = SyntheticConfig { width: 160, height: 120, frames: 200, speed: 1.0, ..Default::default() };
    let fast = SyntheticConfig { speed: 2.0, ..slow.clone() };
    let (n_slow, _) = keyframes(&slow, filter_cfg);
    let (n_fast, _) = keyframes(&fast, filter_cfg);
    println!("motion keyframes: speed 1 -> {n_slow}, speed 2 -> {n_fast}");
    let ratio = (n_fast - 1) as f64 / (n_slow - 1) as f64;
    assert!(n_slow >= 4, "{n_slow}");
    assert!((1.6..=2.4).contains(&ratio), "ratio {ratio} ({n_slow} vs {n_fast})");
}

#[test]
fn static_camera_gives_only_max_interval_keyframes() {
    let cfg = SyntheticConfig { width: 160, height: 120, frames: 35, speed: 0.0, ..Default::default() };
    let (n, reasons) = keyframes(&cfg, MotionFilterConfig { max_interval: 10, ..Default::default() });
    use motiongs_features::KeyframeReason::*;
    assert_eq!(reasons, vec![First, MaxInterval, MaxInterval, MaxInterval], "{n}");
}

#[test]
fn mismatched_frame_sizes_are_an_error() {
    let mut filter = MotionFilter::new(GradientFeatures::default(), MotionFilterConfig::default());
    filter.process(&motiongs_core::RgbImage::new(64, 48)).unwrap();
    assert!(filter.process(&motiongs_core::RgbImage::new(48, 48)).is_err());
}

