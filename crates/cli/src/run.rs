//! `motiongs run` and `motiongs demo`: the full SLAM and its results folder.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use motiongs_core::{Dataset, DatasetOptions, ReplicaDataset, RgbImage, SyntheticConfig, Trajectory, TumDataset, metrics, ply};
use motiongs_core::Rasterizer;
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_raster_gpu::GpuRasterizer;
use motiongs_slam::{Mode, PolicyRegistry, SlamConfig, SlamOutput, Threads};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum DatasetKind {
    /// TUM RGB-D layout (rgb.txt, depth.txt, groundtruth.txt).
    Tum,
    /// Replica in the NICE-SLAM layout (results/, traj.txt).
    Replica,
    /// Guess from the folder's contents.
    Auto,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum ModeArg {
    Rgbd,
    Mono,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum BackendArg {
    /// The CPU rasterizer (rayon).
    Cpu,
    /// The wgpu rasterizer.
    Wgpu,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum ThreadsArg {
    Single,
    Dual,
}

/// Options shared by `run` and `demo`.
#[derive(Args, Debug)]
pub struct CommonArgs {
    /// rgbd or mono.
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Rasterizer backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Cpu)]
    pub backend: BackendArg,
    /// Configuration file (TOML; `motiongs config` prints every field).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Results folder.
    #[arg(long, default_value = "motiongs-out")]
    pub out: PathBuf,
    /// Single- or two-thread system.
    #[arg(long, value_enum)]
    pub threads: Option<ThreadsArg>,
    /// DROID-SLAM network weights (safetensors) for the motion filter, instead of the
    /// weight-free features (overrides `keyframes.droid_weights`).
    #[arg(long)]
    pub droid_weights: Option<PathBuf>,
}

/// `motiongs run` arguments.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// Sequence folder.
    pub path: PathBuf,
    /// Dataset layout.
    #[arg(long, value_enum, default_value_t = DatasetKind::Auto)]
    pub dataset: DatasetKind,
    /// Stop after this many frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Take every k-th frame.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `motiongs demo` arguments.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Frames of the synthetic sequence.
    #[arg(long, default_value_t = 120)]
    pub frames: usize,
    /// Width (height is 3/4 of it).
    #[arg(long, default_value_t = 160)]
    pub width: u32,
    #[command(flatten)]
    pub common: CommonArgs,
}

fn load_config(common: &CommonArgs, defaults: SlamConfig) -> Result<SlamConfig> {
    let mut cfg = match &common.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            SlamConfig::from_toml(&text).with_context(|| format!("{}", p.display()))?
        }
        None => defaults,
    };
    if let Some(m) = common.mode {
        cfg.mode = if m == ModeArg::Rgbd { Mode::Rgbd } else { Mode::Mono };
    }
    if let Some(t) = common.threads {
        cfg.threads = if t == ThreadsArg::Single { Threads::Single } else { Threads::Dual };
    }
    if let Some(w) = &common.droid_weights {
        cfg.keyframes.droid_weights = Some(w.clone());
    }
    Ok(cfg)
}

pub fn run(args: &RunArgs, quiet: bool) -> Result<()> {
    if !args.path.is_dir() {
        bail!("{}: not a folder", args.path.display());
    }
    let kind = match args.dataset {
        DatasetKind::Auto if args.path.join("traj.txt").exists() => DatasetKind::Replica,
        DatasetKind::Auto if args.path.join("rgb.txt").exists() => DatasetKind::Tum,
        DatasetKind::Auto => bail!("{}: neither rgb.txt (TUM) nor traj.txt (Replica) found", args.path.display()),
        k => k,
    };
    let opts = DatasetOptions { stride: args.stride.max(1), max_frames: args.max_frames, ..Default::default() };
    let (dataset, defaults): (Box<dyn Dataset>, SlamConfig) = match kind {
        DatasetKind::Replica => (Box::new(ReplicaDataset::open(&args.path, &opts)?), SlamConfig::replica()),
        _ => {
            let synthetic = args.path.join("calibration.json").exists();
            let d = TumDataset::open(&args.path, &opts)?;
            (Box::new(d), if synthetic { SlamConfig::synthetic() } else { SlamConfig::tum() })
        }
    };
    let cfg = load_config(&args.common, defaults)?;
    execute(dataset.as_ref(), &cfg, &args.common, quiet)
}

pub fn demo(args: &DemoArgs, quiet: bool) -> Result<()> {
    let dir = tempfile_dir()?;
    let w = args.width.max(32) / 8 * 8;
    let synth = SyntheticConfig { width: w, height: w * 3 / 4, frames: args.frames, ..Default::default() };
    if !quiet {
        eprintln!("writing the synthetic room ({} frames, {}x{}) to {}", synth.frames, synth.width, synth.height, dir.display());
    }
    motiongs_core::write_tum_layout(&synth, &dir)?;
    let dataset = TumDataset::open(&dir, &DatasetOptions::default())?;
    let cfg = load_config(&args.common, SlamConfig::synthetic())?;
    let r = execute(&dataset, &cfg, &args.common, quiet);
    let _ = std::fs::remove_dir_all(&dir);
    r
}

fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("motiongs-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}

fn execute(dataset: &dyn Dataset, cfg: &SlamConfig, common: &CommonArgs, quiet: bool) -> Result<()> {
    match common.backend {
        BackendArg::Cpu => execute_with(dataset, cfg, common, quiet, || Ok(CpuRasterizer::new())),
        BackendArg::Wgpu => execute_with(dataset, cfg, common, quiet, GpuRasterizer::new),
    }
}

fn execute_with<R, F>(dataset: &dyn Dataset, cfg: &SlamConfig, common: &CommonArgs, quiet: bool, make_raster: F) -> Result<()>
where
    R: Rasterizer + Send,
    F: Fn() -> Result<R, R::Error>,
{
    std::fs::create_dir_all(&common.out).with_context(|| format!("cannot create {}", common.out.display()))?;
    let policy = PolicyRegistry::default().build(&cfg.keyframes)?;
    let bar = if quiet { indicatif::ProgressBar::hidden() } else { indicatif::ProgressBar::new(dataset.len() as u64) };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} frames {per_sec} {msg}").expect("valid template"),
    );
    // Running ATE against the ground truth, when the dataset has it.
    let gt = dataset.ground_truth()?;
    let align = if cfg.mode == Mode::Rgbd { metrics::Alignment::Se3 } else { metrics::Alignment::Sim3 };
    let mut so_far = Trajectory::default();
    let mut ate_text = String::new();
    let out = motiongs_slam::try_run(dataset, make_raster, policy, cfg, &mut |p| {
        bar.set_position(p.frame as u64);
        if let Some((t, pose)) = p.tracked_pose {
            so_far.push(t, pose);
            if let Ok(r) = metrics::ate(&gt, &so_far, align, metrics::DEFAULT_MAX_TIME_DIFF) {
                ate_text = format!(" ATE {:.2} cm", r.rmse * 100.0);
            }
        }
        bar.set_message(format!("tracked {} keyframes {}{ate_text}", p.tracked, p.information));
    })?;
    bar.finish_and_clear();
    write_results(&out, cfg, &common.out, dataset)?;
    if !quiet {
        let m = &out.metrics;
        let cm = |x: Option<f64>| x.map_or("n/a".into(), |v| format!("{:.2} cm", v * 100.0));
        println!("{}: {} frames, {} tracked, {} keyframes, backend {}", m.dataset, m.frames, m.tracked_frames, m.information_keyframes, m.backend);
        println!("ATE keyframes {} | all frames {} ({:?} aligned)", cm(m.ate_keyframes_m), cm(m.ate_all_frames_m), m.ate_alignment);
        println!(
            "PSNR {} | SSIM {} over {} held-out frames",
            m.psnr_db.map_or("n/a".into(), |v| format!("{v:.2} dB")),
            m.ssim.map_or("n/a".into(), |v| format!("{v:.3}")),
            m.eval_frames
        );
        println!("map {} Gaussians, {:.2} MB | {:.2} fps ({:.1} s)", m.gaussians, m.map_bytes as f64 / 1e6, m.fps, m.seconds.total);
        println!("results in {}", common.out.display());
    }
    Ok(())
}

fn write_results(out: &SlamOutput, cfg: &SlamConfig, dir: &Path, dataset: &dyn Dataset) -> Result<()> {
    out.trajectory.write_tum(&dir.join("trajectory.txt"))?;
    out.keyframes.write_tum(&dir.join("keyframes.txt"))?;
    ply::write_ply(&out.map, &dir.join("map.ply"))?;
    std::fs::write(dir.join("metrics.json"), serde_json::to_string_pretty(&out.metrics)?)?;
    std::fs::write(dir.join("config.toml"), cfg.to_toml())?;
    if let Some((_, first, _)) = out.views.first() {
        // Rendered (top) above ground truth (bottom), one column per view.
        let (w, h) = (first.width(), first.height());
        let mut sheet = RgbImage::new(w * out.views.len() as u32, 2 * h);
        for (c, (_, rendered, truth)) in out.views.iter().enumerate() {
            for y in 0..h {
                for x in 0..w {
                    sheet.set(c as u32 * w + x, y, rendered.get(x, y));
                    sheet.set(c as u32 * w + x, h + y, truth.get(x, y));
                }
            }
        }
        sheet.write(&dir.join("views.png"))?;
    }
    let gt = dataset.ground_truth()?;
    plot_trajectories(&gt, &out.trajectory, cfg.mode, &dir.join("trajectory.png"))?;
    Ok(())
}

/// Top-down (x, y) plot of the estimate (red, aligned to the ground truth) and the ground truth
/// (black).
fn plot_trajectories(gt: &Trajectory, est: &Trajectory, mode: Mode, path: &Path) -> Result<()> {
    use plotters::prelude::*;
    let align = if mode == Mode::Rgbd { metrics::Alignment::Se3 } else { metrics::Alignment::Sim3 };
    let aligned = match metrics::ate(gt, est, align, metrics::DEFAULT_MAX_TIME_DIFF) {
        Ok(r) => metrics::apply_alignment(est, &r.alignment),
        Err(_) => est.clone(),
    };
    let pts = |t: &Trajectory| t.poses.iter().map(|p| (p.translation.x, p.translation.y)).collect::<Vec<_>>();
    let (g, e) = (pts(gt), pts(&aligned));
    let all: Vec<&(f64, f64)> = g.iter().chain(e.iter()).collect();
    if all.is_empty() {
        return Ok(());
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in &all {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1e-3);
    let root = BitMapBackend::new(path, (640, 640)).into_drawing_area();
    root.fill(&WHITE).context("plot")?;
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .build_cartesian_2d((x0 - pad)..(x1 + pad), (y0 - pad)..(y1 + pad))
        .context("plot")?;
    chart.draw_series(LineSeries::new(g, BLACK.stroke_width(2))).context("plot")?;
    chart.draw_series(LineSeries::new(e, RED.stroke_width(2))).context("plot")?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
