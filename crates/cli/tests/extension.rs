//! The extension points users were promised, exercised from outside `motiongs-slam`: a keyframe
//! policy of their own, registered and selected from a config file and from the command line,
//! and a wrapper rasterizer backend handed to a `Session`.

use clap::Parser;
use motiongs_cli::Cli;
use motiongs_core::{Dataset, GaussianCloud, GaussianGrads, OutputGrads, Rasterizer, RenderOutput, RgbImage, SyntheticConfig, View};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::{KeyframeInfo, KeyframePolicy, KeyframePolicyConfig, MotionVerdict, PolicyRegistry, Session, SlamConfig, SlamError, Threads, WindowDecision};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Tracks the first frame and then every frame whose index is a multiple of `modulus` (4
/// unless `[keyframes]` gives one) plus 1 (an odd pattern no built-in policy has), and keeps
/// the newest three in the window.
struct FourPlusOne {
    modulus: usize,
}

impl KeyframePolicy for FourPlusOne {
    fn name(&self) -> String {
        "four-plus-one".into()
    }
    fn motion_stage(&mut self, frame: usize, _rgb: &RgbImage) -> Result<MotionVerdict, SlamError> {
        Ok(MotionVerdict { track: frame % self.modulus == 1, motion: None })
    }
    fn window_stage(&mut self, _candidate: &KeyframeInfo, window: &[KeyframeInfo]) -> WindowDecision {
        let over = (window.len() + 1).saturating_sub(3);
        WindowDecision::Add { evict: window.iter().take(over).map(|m| m.frame).collect() }
    }
}

fn registry() -> PolicyRegistry {
    let mut r = PolicyRegistry::default();
    r.register("four-plus-one", |c| {
        let KeyframePolicyConfig::Custom { table, .. } = &c.policy else { return Err(SlamError::Config("not a custom policy".into())) };
        let modulus = match table.get("modulus") {
            Some(v) => v.as_integer().and_then(|m| usize::try_from(m).ok()).filter(|&m| m > 1).ok_or_else(|| SlamError::Config(format!("keyframes.modulus = {v}: an integer above 1")))?,
            None => 4,
        };
        Ok(Box::new(FourPlusOne { modulus }))
    });
    r
}

fn metrics(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap()
}

#[test]
fn a_users_policy_is_selected_from_the_command_line_and_from_a_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    motiongs_core::write_tum_layout(&SyntheticConfig { width: 48, height: 36, frames: 12, ..Default::default() }, &seq).unwrap();
    let fast = "[tracking]\niterations = 3\n[mapping]\niterations = 2\nfinal_iterations = 2\n";
    let cfg = dir.path().join("fast.toml");
    std::fs::write(&cfg, fast).unwrap();
    let with_policy = dir.path().join("policy.toml");
    std::fs::write(&with_policy, format!("{fast}[keyframes]\npolicy = \"four-plus-one\"\n")).unwrap();
    let run = |config: &std::path::Path, out: &str, extra: &[&str]| {
        let out = dir.path().join(out);
        let mut args = vec!["motiongs", "--quiet", "run", seq.to_str().unwrap(), "--config", config.to_str().unwrap()];
        args.extend(["--out", out.to_str().unwrap(), "--threads", "single"]);
        args.extend(extra);
        motiongs_cli::execute(Cli::try_parse_from(args).unwrap(), &registry()).unwrap();
        metrics(&out)
    };
    for m in [run(&cfg, "cli", &["--policy", "four-plus-one"]), run(&with_policy, "file", &[])] {
        assert_eq!(m["policy"], "four-plus-one", "{m}");
        // Frame 0 (the first is always tracked), 1, 5, 9, and 11 (the last, which the policy
        // let pass, is tracked when the input ends).
        assert_eq!(m["tracked_frames"], 5, "{m}");
    }
    // Its own field, from the file: frames 0, 1, 4, 7, 10 and 11.
    let with_field = dir.path().join("field.toml");
    std::fs::write(&with_field, format!("{fast}[keyframes]\npolicy = \"four-plus-one\"\nmodulus = 3\n")).unwrap();
    assert_eq!(run(&with_field, "field", &[])["tracked_frames"], 6);
    // The built-in binary does not know it, and says which it knows.
    let args = ["motiongs", "--quiet", "run", seq.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--policy", "four-plus-one"];
    let e = motiongs_cli::execute(Cli::try_parse_from(args).unwrap(), &PolicyRegistry::default()).unwrap_err();
    assert!(format!("{e:#}").contains("unknown keyframe policy 'four-plus-one' (known: dual, every-k)"), "{e:#}");
}

/// A backend that counts the calls it forwards to the CPU rasterizer.
struct Counting {
    inner: CpuRasterizer,
    forwards: Arc<AtomicUsize>,
    backwards: Arc<AtomicUsize>,
}

impl Rasterizer for Counting {
    type Error = <CpuRasterizer as Rasterizer>::Error;
    fn name(&self) -> String {
        format!("counting({})", self.inner.name())
    }
    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), Self::Error> {
        self.forwards.fetch_add(1, Ordering::Relaxed);
        self.inner.forward(view, cloud, out)
    }
    fn backward(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, grads: &mut GaussianGrads) -> Result<[f64; 6], Self::Error> {
        self.backwards.fetch_add(1, Ordering::Relaxed);
        self.inner.backward(view, cloud, d_out, grads)
    }
    // A wrapper forwards the optional methods too; left to the defaults, it would hide the
    // inner backend's pose Jacobians and tracking would fall back to Adam.
    fn capabilities(&self) -> motiongs_core::Capabilities {
        self.inner.capabilities()
    }
    fn forward_with_pose_jacobians(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        out: &mut RenderOutput,
        jacobians: &mut motiongs_core::PoseJacobians,
    ) -> Option<Result<(), Self::Error>> {
        self.forwards.fetch_add(1, Ordering::Relaxed);
        self.inner.forward_with_pose_jacobians(view, cloud, out, jacobians)
    }
}

#[test]
fn a_wrapper_backend_handed_to_a_session_sees_every_call_and_changes_nothing() {
    let seq = SyntheticConfig { width: 48, height: 36, frames: 8, ..Default::default() }.generate().unwrap();
    let mut cfg = SlamConfig::synthetic();
    cfg.threads = Threads::Single;
    (cfg.tracking.iterations, cfg.mapping.iterations, cfg.mapping.final_iterations) = (4, 3, 3);
    let (forwards, backwards) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let make = || {
        Ok::<_, std::convert::Infallible>(Counting { inner: CpuRasterizer::new(), forwards: forwards.clone(), backwards: backwards.clone() })
    };
    let policy = PolicyRegistry::default().build(&cfg.keyframes).unwrap();
    let mut session = Session::new(seq.camera(), cfg.clone().validated().unwrap(), make, policy).unwrap();
    for i in 0..seq.len() {
        session.push(seq.frame(i).unwrap()).unwrap();
    }
    let mut counted = session.finish().unwrap();
    counted.evaluate(&seq).unwrap();
    let counted = counted.into_output();
    assert_eq!(counted.metrics.backend, format!("counting(cpu-{})", motiongs_raster_cpu::SimdPath::best()));
    let (f, b) = (forwards.load(Ordering::Relaxed), backwards.load(Ordering::Relaxed));
    // Every backward follows a forward; evaluation renders add forwards without backwards.
    assert!(b > 0 && f > b, "forward {f}, backward {b}");
    // The same run on the bare backend gives the same trajectory.
    let plain = motiongs_slam::run(&seq, CpuRasterizer::new, PolicyRegistry::default().build(&cfg.keyframes).unwrap(), &cfg.clone().validated().unwrap(), &mut |_| {}).unwrap();
    assert_eq!(plain.trajectory, counted.trajectory);
}
