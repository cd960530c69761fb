//! The evaluation protocols pick the frames their documentation says, and LPIPS is reported
//! only when a network was given.

use motiongs_core::{Dataset, SyntheticConfig};
use motiongs_features::Lpips;
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{EVAL_INTERVAL, EvalProtocol, Finished, PolicyRegistry, Session, SlamConfig, Threads};

const FRAMES: usize = 23;

fn finished() -> (motiongs_core::InMemoryDataset, Finished<CpuRasterizer>) {
    let seq = SyntheticConfig { width: 64, height: 48, frames: FRAMES, ..Default::default() }.generate().unwrap();
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    (cfg.tracking.iterations, cfg.mapping.iterations, cfg.mapping.final_iterations) = (5, 3, 3);
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let mut session = Session::new(seq.camera(), cfg.validated().unwrap(), || Ok::<_, std::convert::Infallible>(CpuRasterizer::new()), policy).unwrap();
    for i in 0..seq.len() {
        session.push(seq.frame(i).unwrap()).unwrap();
    }
    let f = session.finish().unwrap();
    (seq, f)
}

#[test]
fn each_protocol_renders_its_frames() {
    let (seq, mut f) = finished();
    let tracked: Vec<usize> = f.output.keyframes.stamps.iter().map(|t| seq.frames.iter().position(|fr| fr.timestamp == *t).unwrap()).collect();
    let mapped = f.output.information_keyframes.clone();
    assert!(!mapped.is_empty() && tracked.len() < FRAMES, "tracked {tracked:?}, mapped {mapped:?}");
    let untracked: Vec<usize> = (0..FRAMES).filter(|i| !tracked.contains(i)).collect();
    let expected = [
        (EvalProtocol::MotionGs, untracked.iter().step_by(EVAL_INTERVAL).count()),
        (EvalProtocol::MonoGs, (0..FRAMES - 1).step_by(EVAL_INTERVAL).filter(|i| !mapped.contains(i)).count()),
        (EvalProtocol::SplaTam, (0..FRAMES).filter(|i| *i == 0 || (i + 1) % EVAL_INTERVAL == 0).count()),
    ];
    let mut seen = Vec::new();
    for (protocol, frames) in expected {
        f.evaluate_with(&seq, protocol, None).unwrap();
        let m = &f.output.metrics;
        assert_eq!(m.eval_frames, frames, "{protocol:?}");
        // The per-frame figures are the frames rendered, and their means the headline's.
        assert_eq!(m.eval_per_frame.len(), frames, "{protocol:?}");
        let mean_psnr = m.eval_per_frame.iter().map(|e| e.psnr_db).sum::<f64>() / frames as f64;
        assert!((mean_psnr - m.psnr_db.unwrap()).abs() < 1e-9, "{protocol:?}: {mean_psnr} against {:?}", m.psnr_db);
        let mean_ssim = m.eval_per_frame.iter().map(|e| e.ssim).sum::<f64>() / frames as f64;
        assert!((mean_ssim - m.ssim.unwrap()).abs() < 1e-9, "{protocol:?}");
        for e in &m.eval_per_frame {
            assert_eq!(e.timestamp, seq.frames[e.frame].timestamp, "{protocol:?}: frame {} stamped as another", e.frame);
            assert!(e.psnr_db.is_finite() && e.lpips.is_none(), "{e:?}");
        }
        let spread = m.eval_per_frame.iter().map(|e| e.psnr_db).fold(f64::NAN, f64::max) - m.eval_per_frame.iter().map(|e| e.psnr_db).fold(f64::NAN, f64::min);
        assert!(frames < 2 || spread > 0.0, "{protocol:?}: every frame the same PSNR");
        assert_eq!(m.evaluation.protocol, protocol);
        assert!(m.psnr_db.is_some_and(f64::is_finite) && m.lpips.is_none() && m.lpips_source.contains("absent"), "{protocol:?}");
        // The information keyframes' ATE exists where there are enough of them to align.
        assert_eq!(m.ate_information_keyframes_m.is_some(), mapped.len() >= 3, "{mapped:?}");
        seen.push(m.evaluation.clone());
    }
    assert!(seen[0] != seen[1] && seen[1] != seen[2] && seen[0].headline_ate == "keyframes" && seen[2].headline_ate == "all frames");
    let json = serde_json::to_value(&f.output.metrics).unwrap();
    assert_eq!(json["evaluation"]["protocol"], "splatam");
}

#[test]
fn lpips_is_reported_when_a_network_is_given() {
    let (seq, mut f) = finished();
    let mut lpips = Lpips::seeded(5);
    f.evaluate_with(&seq, EvalProtocol::MotionGs, Some(&mut lpips)).unwrap();
    let m = &f.output.metrics;
    assert!(m.eval_frames > 0);
    assert!(m.lpips.is_some_and(|v| v > 0.0 && v.is_finite()), "{:?}", m.lpips);
    let mean = m.eval_per_frame.iter().map(|e| e.lpips.unwrap()).sum::<f64>() / m.eval_frames as f64;
    assert!((mean - m.lpips.unwrap()).abs() < 1e-9, "{mean} against {:?}", m.lpips);
    assert_eq!(m.lpips_source, "seeded(5)");
}

#[test]
fn a_bad_lpips_weights_file_fails_when_the_session_starts() {
    let seq = SyntheticConfig { width: 64, height: 48, frames: 2, ..Default::default() }.generate().unwrap();
    let mut cfg = SlamConfig::synthetic();
    cfg.eval.lpips_weights = Some("/nonexistent/lpips.safetensors".into());
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let err = Session::new(seq.camera(), cfg.validated().unwrap(), || Ok::<_, std::convert::Infallible>(CpuRasterizer::new()), policy).err().unwrap().to_string();
    assert!(err.contains("/nonexistent/lpips.safetensors"), "{err}");
}
