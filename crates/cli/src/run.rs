//! `motiongs run` and `motiongs demo`: the full SLAM and its results folder.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use crate::results::{Overwrite, ResultsDir};
use motiongs_core::{
    Dataset, DatasetOptions, FolderDataset, FolderFollower, FolderOptions, FollowOptions, Listing, ReplicaDataset, RgbImage,
    Sim3, SkippedInput, SyntheticConfig, Trajectory, TumDataset, metrics, ply,
};
use motiongs_core::Rasterizer;
use motiongs_core::metrics::Alignment;
use motiongs_raster_cpu::{CpuRasterizer, RasterError, SimdPath};
use motiongs_raster_gpu::GpuRasterizer;
use motiongs_slam::{Mode, PolicyRegistry, Preset, SlamConfig, SlamOutput, Threads};
use std::path::{Path, PathBuf};

/// Dataset family, for the default configuration.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum Family {
    Tum,
    Replica,
    Synthetic,
    /// The TUM defaults in monocular mode.
    TumMono,
    /// The Replica defaults in monocular mode.
    ReplicaMono,
    /// The synthetic room's defaults in monocular mode.
    SyntheticMono,
}

impl From<Family> for Preset {
    fn from(f: Family) -> Self {
        match f {
            Family::Tum => Preset::Tum,
            Family::Replica => Preset::Replica,
            Family::Synthetic => Preset::Synthetic,
            Family::TumMono => Preset::TumMono,
            Family::ReplicaMono => Preset::ReplicaMono,
            Family::SyntheticMono => Preset::SyntheticMono,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum DatasetKind {
    /// TUM RGB-D layout (rgb.txt, depth.txt, groundtruth.txt).
    Tum,
    /// Replica in the NICE-SLAM layout (results/, traj.txt).
    Replica,
    /// A plain folder: rgb/, optional depth/, calibration.json; no ground truth needed.
    Folder,
    /// A ROS bag: ROS 2 MCAP (.mcap) or SQLite (.db3), a ROS 2 bag folder (metadata.yaml), or
    /// a ROS 1 .bag.
    Rosbag,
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

/// How the map is written.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum MapFormatArg {
    /// `map.ply`: the standard 3DGS PLY (float properties; every splat viewer reads it).
    Ply,
    /// `map.compressed.ply`: PlayCanvas's compressed PLY (chunked quantisation, about 16 bytes
    /// a Gaussian at SH degree 0; SuperSplat and the PlayCanvas engine read it). Lossy; mask
    /// logits are not stored.
    Compressed,
}

/// Instruction set of the CPU rasterizer's kernels.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub enum CpuSimdArg {
    /// AVX2 + FMA where the CPU has it, else AVX-512, else portable (AVX-512 measured no
    /// faster; BENCHMARKS.md).
    Auto,
    /// `wide::f32x8` for the build target (SSE2 on x86-64, NEON on aarch64).
    Portable,
    /// AVX2 + FMA.
    Avx2,
    /// AVX-512F.
    Avx512,
}

/// The CPU rasterizer on the chosen instruction set; an error naming the available ones where
/// this CPU lacks it.
pub fn cpu_rasterizer(simd: CpuSimdArg) -> Result<CpuRasterizer, RasterError> {
    let path = match simd {
        CpuSimdArg::Auto => return Ok(CpuRasterizer::new()),
        CpuSimdArg::Portable => SimdPath::Portable,
        CpuSimdArg::Avx2 => SimdPath::Avx2,
        CpuSimdArg::Avx512 => SimdPath::Avx512,
    };
    CpuRasterizer::with_simd(path)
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
    /// Instruction set of the CPU backend's kernels (every choice gives the same results to
    /// about 1e-6; `auto` picks AVX2 + FMA where the CPU has it).
    #[arg(long, value_enum, env = "MOTIONGS_CPU_SIMD", default_value_t = CpuSimdArg::Auto)]
    pub cpu_simd: CpuSimdArg,
    /// Configuration file (TOML; `motiongs config` prints every field).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Results folder. A folder holding files this program did not write is refused unless
    /// `--force`; a previous result there is replaced.
    #[arg(long, default_value = "motiongs-out")]
    pub out: PathBuf,
    /// Write the results into a folder that holds other files (they stay untouched; files of
    /// the same names as the results are replaced).
    #[arg(long)]
    pub force: bool,
    /// How the map is written.
    #[arg(long, value_enum, default_value_t = MapFormatArg::Ply)]
    pub map_format: MapFormatArg,
    /// Preset that fills the fields the `--config` file leaves out (default: the dataset's
    /// family).
    #[arg(long, value_enum)]
    pub family: Option<Family>,
    /// Single- or two-thread system.
    #[arg(long, value_enum)]
    pub threads: Option<ThreadsArg>,
    /// DROID-SLAM network weights (safetensors) for the motion filter, instead of the
    /// weight-free features (overrides `keyframes.droid_weights`).
    #[arg(long)]
    pub droid_weights: Option<PathBuf>,
    /// LPIPS-AlexNet weights (safetensors; `tools/lpips_weights.py` makes them) for the
    /// evaluation's LPIPS figure (overrides `eval.lpips_weights`; without: no LPIPS).
    #[arg(long)]
    pub lpips_weights: Option<PathBuf>,
    /// Evaluation protocol of the figures: motiongs (default), monogs or splatam (overrides
    /// `eval.protocol`; `metrics.json`'s `evaluation` says what each measures).
    #[arg(long)]
    pub eval_protocol: Option<motiongs_slam::EvalProtocol>,
    /// Record the run for the Rerun viewer into this `.rrd` file (camera poses, input and
    /// rendered images, trajectory, map).
    #[arg(long)]
    pub rerun: Option<PathBuf>,
    /// Stream the recording to a running Rerun viewer (its gRPC address; default: the viewer's
    /// default address on this machine).
    #[arg(long, num_args = 0..=1, value_name = "ADDR")]
    pub rerun_connect: Option<Option<String>>,
    /// Keyframe policy by its registered name (overrides `keyframes.policy`; built in: dual,
    /// every-k).
    #[arg(long)]
    pub policy: Option<String>,
}

/// `motiongs run` arguments.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// Sequence folder, or a ROS bag (file or ROS 2 bag folder).
    pub path: PathBuf,
    /// Dataset layout.
    #[arg(long, value_enum, default_value_t = DatasetKind::Auto)]
    pub dataset: DatasetKind,
    /// Stop after this many frames.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_frames: Option<u32>,
    /// Take every k-th frame.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub stride: u32,
    /// Frame rate of frames without timestamps: a plain folder whose file names are not
    /// timestamps (default 30) and Replica (default 1: seconds are frame numbers). TUM frames
    /// carry their timestamps: refused there.
    #[arg(long, value_parser = parse_fps)]
    pub fps: Option<f64>,
    /// Process the frames of a plain folder as another program writes them; stop on the stop
    /// file, after --follow-timeout seconds without a new frame, or on Ctrl-C.
    #[arg(long)]
    pub follow: bool,
    /// With --follow: seconds without a new frame before the run ends (0 < s <= 1e9).
    #[arg(long, default_value = "10", value_parser = parse_timeout)]
    pub follow_timeout: std::time::Duration,
    /// With --follow: the run ends when this file appears (default: DIR/STOP).
    #[arg(long)]
    pub stop_file: Option<PathBuf>,
    #[command(flatten)]
    pub bag: BagArgs,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// Topics of a ROS bag (`--dataset rosbag`); each is chosen automatically when the bag holds
/// one candidate.
#[derive(Args, Debug, Default)]
pub struct BagArgs {
    /// Colour images (sensor_msgs/Image or CompressedImage). Default: the one image topic whose
    /// name does not say "depth".
    #[arg(long)]
    pub rgb_topic: Option<String>,
    /// Depth images (16UC1 millimetres, 32FC1 metres, compressedDepth png). Default: the one
    /// image topic whose name says "depth".
    #[arg(long)]
    pub depth_topic: Option<String>,
    /// sensor_msgs/CameraInfo. Default: the only one, or the one beside the colour topic.
    #[arg(long)]
    pub camera_info_topic: Option<String>,
    /// Ground truth: geometry_msgs/PoseStamped, nav_msgs/Odometry, or a TF topic with
    /// --gt-frames. Default: the only PoseStamped or Odometry topic; none without one.
    #[arg(long)]
    pub gt_topic: Option<String>,
    /// The TF transform that is the camera's pose in the world, as PARENT,CHILD (on /tf unless
    /// --gt-topic names another TF topic).
    #[arg(long, value_parser = parse_frame_pair)]
    pub gt_frames: Option<(String, String)>,
}

impl BagArgs {
    fn any(&self) -> bool {
        self.rgb_topic.is_some() || self.depth_topic.is_some() || self.camera_info_topic.is_some() || self.gt_topic.is_some() || self.gt_frames.is_some()
    }
}

/// `PARENT,CHILD`: two non-empty TF frame names.
fn parse_frame_pair(text: &str) -> Result<(String, String), String> {
    match text.split_once(',') {
        Some((a, b)) if !a.trim().is_empty() && !b.trim().is_empty() && !b.contains(',') => Ok((a.trim().to_string(), b.trim().to_string())),
        _ => Err(format!("'{text}': expected PARENT,CHILD (two TF frame names)")),
    }
}

/// `motiongs demo` arguments.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Frames of the synthetic sequence.
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub frames: u32,
    /// Width (height is 3/4 of it).
    #[arg(long, default_value_t = 160, value_parser = clap::value_parser!(u32).range(32..=4096))]
    pub width: u32,
    /// Surface materials of the room (smooth or detailed), rendered with the texture's
    /// default supersampling.
    #[arg(long, default_value_t = motiongs_core::Texture::Smooth)]
    pub texture: motiongs_core::Texture,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// A configuration and where its values came from.
pub struct LoadedConfig {
    config: motiongs_slam::ValidConfig,
    preset: Preset,
    file: Option<PathBuf>,
}

impl LoadedConfig {
    /// The configuration as TOML, headed by a comment that says which preset filled the fields
    /// the file left out.
    fn to_toml(&self) -> String {
        let source = match &self.file {
            Some(f) => format!("# Fields {} leaves out came from the '{}' preset.\n", f.display(), self.preset.name()),
            None => format!("# The '{}' preset (no --config file).\n", self.preset.name()),
        };
        format!("# motiongs {} configuration of this run.\n{source}{}", env!("CARGO_PKG_VERSION"), self.config.to_toml())
    }
}

fn load_config(common: &CommonArgs, dataset_preset: Preset) -> Result<LoadedConfig> {
    // The family's preset in the run's mode: `--mode`, else the file's `mode`, else the family's.
    let cli_mode = common.mode.map(|m| if m == ModeArg::Rgbd { Mode::Rgbd } else { Mode::Mono });
    let family = common.family.map_or(dataset_preset, Preset::from);
    let family = cli_mode.map_or(family, |m| family.with_mode(m));
    // The file's values are checked as it is parsed (its errors name the file); the options
    // below are checked once more with them at the end.
    let (mut cfg, preset) = match &common.config {
        Some(path) => {
            let text = motiongs_core::io::read_text(path, motiongs_core::io::FileKind::Config).context("--config")?;
            let parsed = match cli_mode {
                Some(_) => SlamConfig::from_toml_over(&text, &family.config()).map(|c| (c, family)),
                None => SlamConfig::from_toml_in_family(&text, family),
            };
            let (cfg, preset) = parsed.with_context(|| path.display().to_string())?;
            (cfg.into_inner(), preset)
        }
        None => (family.config(), family),
    };
    if let Some(m) = cli_mode {
        cfg.mode = m;
    }
    if let Some(t) = common.threads {
        cfg.threads = if t == ThreadsArg::Single { Threads::Single } else { Threads::Dual };
    }
    if let Some(p) = &common.policy {
        // Another policy than the configuration's starts from that policy's defaults.
        if p != cfg.keyframes.policy.name() {
            cfg.keyframes.policy = motiongs_slam::KeyframePolicyConfig::named(p);
        }
    }
    if let Some(w) = &common.droid_weights {
        let policy = cfg.keyframes.policy.name().to_string();
        let Some(dual) = cfg.keyframes.dual_mut() else {
            bail!("--droid-weights sets the dual keyframe policy's network, and this run's policy is '{policy}'");
        };
        dual.droid_weights = Some(w.clone());
    }
    if let Some(w) = &common.lpips_weights {
        cfg.eval.lpips_weights = Some(w.clone());
    }
    if let Some(p) = common.eval_protocol {
        cfg.eval.protocol = p;
    }
    let config = cfg.validated().context("the command line's options")?;
    Ok(LoadedConfig { config, preset, file: common.config.clone() })
}

/// The layout of a sequence folder, from what it holds: TUM has `rgb.txt`; Replica has
/// `traj.txt` and `results/`; the plain folder has `calibration.json` and `rgb/` without TUM
/// lists. A folder with both TUM and Replica layouts is ambiguous and needs `--dataset`.
fn detect_layout(path: &Path) -> Result<DatasetKind> {
    if motiongs_bag::recognise(path) {
        return Ok(DatasetKind::Rosbag);
    }
    let tum = path.join("rgb.txt").is_file();
    let replica = path.join("traj.txt").is_file() && path.join("results").is_dir();
    match (tum, replica) {
        (true, false) => Ok(DatasetKind::Tum),
        (false, true) => Ok(DatasetKind::Replica),
        (true, true) => bail!("{}: holds both a TUM (rgb.txt) and a Replica (traj.txt, results/) sequence; say which with --dataset", path.display()),
        (false, false) if FolderDataset::recognise(path) => Ok(DatasetKind::Folder),
        (false, false) => bail!(
            "{}: no known layout: neither rgb.txt (TUM), traj.txt with results/ (Replica), calibration.json with rgb/ (folder), nor a ROS bag (.mcap, .db3, .bag, metadata.yaml)",
            path.display()
        ),
    }
}

pub fn run(args: &RunArgs, policies: &PolicyRegistry, quiet: bool) -> Result<()> {
    let bag_file = args.path.is_file() && matches!(args.dataset, DatasetKind::Auto | DatasetKind::Rosbag);
    if !args.path.is_dir() && !bag_file {
        bail!("{}: not a folder (nor a ROS bag file: .mcap, .db3, .bag)", args.path.display());
    }
    let kind = match args.dataset {
        DatasetKind::Auto => detect_layout(&args.path)?,
        k => k,
    };
    if args.bag.any() && kind != DatasetKind::Rosbag {
        bail!("--rgb-topic, --depth-topic, --camera-info-topic, --gt-topic and --gt-frames are for ROS bags; {} is {kind:?}", args.path.display());
    }
    if args.follow && kind != DatasetKind::Folder {
        bail!("--follow works on the plain folder layout (rgb/, depth/, calibration.json), not on {kind:?}");
    }
    if args.fps.is_some() && matches!(kind, DatasetKind::Tum | DatasetKind::Rosbag) {
        bail!("--fps: TUM and ROS bag frames carry their timestamps; --fps times a plain folder without timestamp names and Replica");
    }
    let opts = DatasetOptions {
        stride: args.stride as usize,
        max_frames: args.max_frames.map(|m| m as usize),
        fps: args.fps,
        ..Default::default()
    };
    let preset = match kind {
        DatasetKind::Replica => Preset::Replica,
        DatasetKind::Tum if args.path.join("calibration.json").exists() => Preset::Synthetic,
        _ => Preset::Tum,
    };
    let cfg = load_config(&args.common, preset)?;
    match kind {
        DatasetKind::Replica => execute(Input::Dataset(&ReplicaDataset::open(&args.path, &opts)?), &cfg, &args.common, policies, quiet),
        DatasetKind::Rosbag => {
            let b = &args.bag;
            let options = motiongs_bag::BagOptions {
                rgb_topic: b.rgb_topic.clone(),
                depth_topic: b.depth_topic.clone(),
                camera_info_topic: b.camera_info_topic.clone(),
                gt_topic: b.gt_topic.clone(),
                gt_frames: b.gt_frames.clone(),
                with_depth: cfg.config.mode == Mode::Rgbd,
                dataset: opts,
            };
            let bag = motiongs_bag::BagDataset::open(&args.path, &options).with_context(|| format!("{}: cannot read the bag", args.path.display()))?;
            if !quiet {
                let [rgb, depth, info, gt] = bag.chosen_topics();
                let name = |t: Option<&str>| t.unwrap_or("none").to_string();
                eprintln!("bag topics: colour {}, depth {}, camera info {}, ground truth {}", name(rgb), name(depth), name(info), name(gt));
                let skipped = bag.skipped_inputs();
                if !skipped.is_empty() {
                    eprintln!("{} messages pair with no frame (metrics.json's skipped_inputs lists them){}", skipped.len(), skipped_summary(&skipped));
                }
            }
            execute(Input::Dataset(&bag), &cfg, &args.common, policies, quiet)
        }
        DatasetKind::Folder => {
            let folder_opts = FolderOptions {
                fps: args.fps.unwrap_or(FOLDER_FPS),
                with_depth: cfg.config.mode == Mode::Rgbd,
                stride: opts.stride,
                max_frames: opts.max_frames,
            };
            let listing = if args.follow { Listing::Growing } else { Listing::Complete };
            let folder = FolderDataset::open(&args.path, folder_opts, listing)?;
            if args.follow {
                let mut follow = FollowOptions::for_folder(&args.path);
                follow.idle_timeout = args.follow_timeout;
                if let Some(f) = &args.stop_file {
                    follow.stop_file = f.clone();
                }
                let follower = FolderFollower::new(folder, follow, Box::new(crate::interrupt::stop_requested));
                execute(Input::Follow(Box::new(follower)), &cfg, &args.common, policies, quiet)
            } else {
                if folder.is_empty() {
                    bail!(
                        "{}: the folder holds no complete frame (rgb/ images{}){}",
                        args.path.display(),
                        if cfg.config.mode == Mode::Rgbd { " with depth/ images of the same names" } else { "" },
                        skipped_summary(&folder.skipped_inputs())
                    );
                }
                execute(Input::Dataset(&folder), &cfg, &args.common, policies, quiet)
            }
        }
        _ => execute(Input::Dataset(&TumDataset::open(&args.path, &opts)?), &cfg, &args.common, policies, quiet),
    }
}

/// Frame rate of a plain folder without timestamp names when `--fps` is not given.
const FOLDER_FPS: f64 = 30.0;

/// A frame rate: a positive, finite number of frames per second.
fn parse_fps(text: &str) -> Result<f64, String> {
    let fps: f64 = text.trim().parse().map_err(|_| format!("'{text}' is not a frame rate"))?;
    if !(fps > 0.0 && fps.is_finite()) {
        return Err(format!("{text}: must be a positive, finite number of frames per second"));
    }
    Ok(fps)
}

/// Longest `--follow-timeout`, seconds (about 32 years).
const MAX_TIMEOUT_SECONDS: f64 = 1e9;

/// A timeout in seconds: a positive number up to [`MAX_TIMEOUT_SECONDS`].
fn parse_timeout(text: &str) -> Result<std::time::Duration, String> {
    let s: f64 = text.trim().parse().map_err(|_| format!("'{text}' is not a number of seconds"))?;
    if !(s > 0.0 && s <= MAX_TIMEOUT_SECONDS) {
        return Err(format!("{text}: must be more than 0 and at most {MAX_TIMEOUT_SECONDS:e} seconds"));
    }
    std::time::Duration::try_from_secs_f64(s).map_err(|e| format!("{text}: {e}"))
}

/// `: a (reason); b (reason); ...` for an error message, the first few of `skipped`.
fn skipped_summary(skipped: &[SkippedInput]) -> String {
    if skipped.is_empty() {
        return String::new();
    }
    let shown: Vec<String> = skipped.iter().take(3).map(|s| format!("{} ({})", s.name, s.reason)).collect();
    format!("; not frames: {}{}", shown.join("; "), if skipped.len() > 3 { format!("; and {} more", skipped.len() - 3) } else { String::new() })
}

/// Seconds between two progress lines when stderr is not a terminal.
const PROGRESS_LINE_SECONDS: f64 = 5.0;

/// Progress as plain lines, for a log file (indicatif hides its bar when stderr is not a
/// terminal, and a long run would print nothing between its first and last lines).
struct ProgressLines {
    start: std::time::Instant,
    /// Seconds since `start` of the last line.
    last: f64,
    /// The newest running ATE (m): frames that are not tracked report none.
    ate: Option<f64>,
}

impl ProgressLines {
    /// The line for `p` when one is due at `elapsed` seconds (every [`PROGRESS_LINE_SECONDS`],
    /// and at the last frame).
    fn line(&mut self, p: &motiongs_slam::Progress, elapsed: f64) -> Option<String> {
        self.ate = p.running_ate_m.or(self.ate);
        let last_frame = p.frames > 0 && p.frame >= p.frames;
        if !(elapsed - self.last >= PROGRESS_LINE_SECONDS || last_frame) {
            return None;
        }
        self.last = elapsed;
        let fps = p.frame as f64 / elapsed.max(1e-9);
        let mut line = match p.frames {
            0 => format!("frame {}", p.frame),
            n => format!("frame {}/{n}", p.frame),
        };
        line += &format!(" | {fps:.2} fps | tracked {} | keyframes {}", p.tracked, p.information);
        if let Some(ate) = self.ate {
            line += &format!(" | ATE {:.2} cm", 100.0 * ate);
        }
        if p.frames > p.frame && fps > 0.0 {
            line += &format!(" | ETA {:.0} s", (p.frames - p.frame) as f64 / fps);
        }
        Some(line)
    }
}

/// The CLI's view of a run: the progress bar and, when asked for, the Rerun recording.
struct Observer<'a> {
    bar: &'a indicatif::ProgressBar,
    /// Plain progress lines instead of the bar (stderr not a terminal, not `--quiet`).
    lines: Option<ProgressLines>,
    ate_text: String,
    /// The last pose solve's milliseconds and iterations, and the mapping queue.
    timing_text: String,
    recorder: Option<crate::viewer::Recorder>,
}

impl Observer<'_> {
    /// A recording error does not end the run: it is reported once and the recording stops.
    fn record(&mut self, f: impl FnOnce(&mut crate::viewer::Recorder) -> Result<()>) {
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = f(r)
        {
            eprintln!("warning: the Rerun recording stopped: {e:#}");
            self.recorder = None;
        }
    }
}

impl<R: Rasterizer + Send + 'static> motiongs_slam::RunObserver<R> for Observer<'_> {
    fn frame_in(&mut self, frame: &motiongs_core::Frame) {
        self.record(|r| r.frame_in(frame));
    }
    fn frame_done(&mut self, report: &motiongs_slam::FrameReport, session: &mut motiongs_slam::Session<R>) {
        if report.tracking_iterations > 0 {
            self.timing_text = format!(
                " | track {:.0} ms ({} it) | mapping queue {}",
                1e3 * report.seconds.tracking,
                report.tracking_iterations,
                report.mapping_queue
            );
        }
        self.record(|r| r.frame_done(report, session));
    }
    fn progress(&mut self, p: motiongs_slam::Progress) {
        if let Some(lines) = self.lines.as_mut()
            && let Some(line) = lines.line(&p, lines.start.elapsed().as_secs_f64())
        {
            eprintln!("{line}");
        }
        self.bar.set_position(p.frame as u64);
        if let Some(ate) = p.running_ate_m {
            self.ate_text = format!(" ATE {:.2} cm", ate * 100.0);
        }
        self.bar.set_message(format!("tracked {} keyframes {}{}{}", p.tracked, p.information, self.ate_text, self.timing_text));
    }
}

/// Where the frames come from.
pub enum Input<'a> {
    /// A whole dataset, known in advance.
    Dataset(&'a dyn Dataset),
    /// A folder another program is writing.
    Follow(Box<FolderFollower>),
}

pub fn demo(args: &DemoArgs, policies: &PolicyRegistry, quiet: bool) -> Result<()> {
    // Checked before the synthetic room is written: a bad --out or --config fails at once.
    let cfg = load_config(&args.common, Preset::Synthetic)?;
    // A fresh, unpredictable folder (tempfile), removed when `dir` drops on every return path,
    // and by the interrupt handler on Ctrl-C.
    let dir = tempfile::Builder::new().prefix("motiongs-demo-").tempdir().context("cannot create a temporary folder")?;
    let _cleanup = crate::interrupt::RemoveOnInterrupt::new(dir.path());
    let w = args.width / 8 * 8;
    let synth = SyntheticConfig {
        width: w,
        height: w * 3 / 4,
        frames: args.frames as usize,
        texture: args.texture,
        supersample: args.texture.default_supersample(),
        ..Default::default()
    };
    if !quiet {
        eprintln!("writing the synthetic room ({} frames, {}x{}) to {}", synth.frames, synth.width, synth.height, dir.path().display());
    }
    motiongs_core::write_tum_layout(&synth, dir.path())?;
    let dataset = TumDataset::open(dir.path(), &DatasetOptions::default())?;
    execute(Input::Dataset(&dataset), &cfg, &args.common, policies, quiet)
}

fn execute(input: Input<'_>, cfg: &LoadedConfig, common: &CommonArgs, policies: &PolicyRegistry, quiet: bool) -> Result<()> {
    match common.backend {
        BackendArg::Cpu => execute_with(input, cfg, common, policies, quiet, || cpu_rasterizer(common.cpu_simd)),
        BackendArg::Wgpu => execute_with(input, cfg, common, policies, quiet, GpuRasterizer::new),
    }
}

fn execute_with<R, F>(
    input: Input<'_>,
    loaded: &LoadedConfig,
    common: &CommonArgs,
    policies: &PolicyRegistry,
    quiet: bool,
    make_raster: F,
) -> Result<()>
where
    R: Rasterizer + Send + 'static,
    F: Fn() -> Result<R, R::Error>,
{
    let cfg = &loaded.config;
    // Before the run: the results folder exists, is writable and is ours to write.
    let results = ResultsDir::prepare(&common.out, Overwrite::from(common.force))?;
    let policy = policies.build(&cfg.keyframes)?;
    let frames = match &input {
        Input::Dataset(d) => Some(d.len()),
        Input::Follow(_) => None,
    };
    let bar = match (quiet, frames) {
        (true, _) => indicatif::ProgressBar::hidden(),
        (false, Some(n)) => indicatif::ProgressBar::new(n as u64),
        (false, None) => indicatif::ProgressBar::new_spinner(),
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} frames {per_sec} {msg}").expect("valid template"),
    );
    let sink = match (&common.rerun, &common.rerun_connect) {
        (Some(_), Some(_)) => bail!("--rerun and --rerun-connect: choose one"),
        (Some(f), None) => Some(crate::viewer::Sink::File(f.clone())),
        (None, Some(addr)) => Some(crate::viewer::Sink::Connect(addr.clone())),
        (None, None) => None,
    };
    let camera = match &input {
        Input::Dataset(d) => d.camera(),
        Input::Follow(f) => motiongs_core::FrameSource::camera(f.as_ref()),
    };
    let recorder = sink.map(|s| crate::viewer::Recorder::new(&s, camera)).transpose()?;
    use std::io::IsTerminal;
    let lines = (!quiet && !std::io::stderr().is_terminal()).then(|| ProgressLines { start: std::time::Instant::now(), last: 0.0, ate: None });
    let mut on_progress = Observer { bar: &bar, lines, ate_text: String::new(), timing_text: String::new(), recorder };
    let _graceful = crate::interrupt::Graceful::new();
    if !quiet {
        match frames {
            Some(n) => eprintln!("running on {n} frames (Ctrl-C stops and writes the results of the frames so far)"),
            None => eprintln!("following the folder (stops on the stop file, a timeout without frames, or Ctrl-C)"),
        }
    }
    let stop = crate::interrupt::stop_requested;
    let (out, gt) = match input {
        Input::Dataset(d) => (motiongs_slam::try_run(d, make_raster, policy, cfg, &mut on_progress, &stop)?, d.ground_truth()?),
        Input::Follow(mut follower) => {
            let run = motiongs_slam::run_source(follower.as_mut(), None, make_raster, policy, cfg, &mut on_progress, &stop);
            if follower.served() == 0 {
                let why = if stop() { "the run was interrupted".to_string() } else { "the stop file appeared or the timeout passed".to_string() };
                bail!(
                    "--follow: no complete frame arrived in {} before {why}{}",
                    follower.folder().name(),
                    skipped_summary(&follower.folder().skipped_inputs())
                );
            }
            let mut finished = run?;
            // Every frame served is in the folder now: evaluate against it.
            let folder = follower.into_folder();
            finished.evaluate(&folder)?;
            (finished.into_output(), folder.ground_truth()?)
        }
    };
    bar.finish_and_clear();
    if let Some(r) = on_progress.recorder.take() {
        r.finish()?;
    }
    write_results(&out, loaded, results, &gt, common.map_format)?;
    if !quiet {
        let m = &out.metrics;
        let cm = |x: Option<f64>| x.map_or("n/a".into(), |v| format!("{:.2} cm", v * 100.0));
        println!("{}: {} frames, {} tracked, {} keyframes, backend {}", m.dataset, m.frames, m.tracked_frames, m.information_keyframes, m.backend);
        if m.has_ground_truth {
            println!(
                "ATE keyframes {} (information keyframes {}) | all frames {} ({:?} aligned{})",
                cm(m.ate_keyframes_m),
                cm(m.ate_information_keyframes_m),
                cm(m.ate_all_frames_m),
                m.ate_alignment,
                match (m.ate_alignment, m.ate_scale) {
                    (Alignment::Sim3, Some(s)) => format!(", scale {s:.3}"),
                    _ => String::new(),
                }
            );
            if m.ate_all_frames_m.is_none() {
                println!(
                    "  (fewer than 3 frames have a ground-truth pose within {} s of their timestamp: do the frames' timestamps match the ground truth's, or are they timed by --fps?)",
                    metrics::DEFAULT_MAX_TIME_DIFF
                );
            }
            if let (Some(t), Some(r)) = (m.rpe_keyframes_translation_m, m.rpe_keyframes_rotation_deg) {
                println!("RPE between keyframes: {:.2} cm, {r:.3} deg", t * 100.0);
            }
        } else {
            println!("ATE: no ground truth for this data");
        }
        println!(
            "PSNR {} | SSIM {} | LPIPS {} over {} frames ({} protocol)",
            m.psnr_db.map_or("n/a".into(), |v| format!("{v:.2} dB")),
            m.ssim.map_or("n/a".into(), |v| format!("{v:.3}")),
            m.lpips.map_or("n/a (no weights given)".into(), |v| format!("{v:.3}")),
            m.eval_frames,
            m.evaluation.protocol.name()
        );
        println!("map {} Gaussians, {:.2} MB | {:.2} fps ({:.1} s)", m.gaussians, m.map_bytes as f64 / 1e6, m.fps, m.seconds.total);
        let pf = &m.per_frame;
        println!(
            "tracking {:.0} ms, {:.1} renders and {:.1} alignment iterations per tracked frame | mapping {:.0} ms per keyframe | mapping queue mean {:.2}, max {}",
            pf.tracking_ms_per_tracked_frame,
            pf.tracking_iterations_per_tracked_frame,
            pf.alignment_iterations_per_tracked_frame,
            pf.mapping_ms_per_keyframe,
            pf.mapping_queue_mean,
            pf.mapping_queue_max
        );
        if !m.skipped_inputs.is_empty() {
            println!("{} input files are not frames (metrics.json's skipped_inputs lists them all):", m.skipped_inputs.len());
            for s in m.skipped_inputs.iter().take(5) {
                println!("  {}: {}", s.name, s.reason);
            }
        }
        if let motiongs_slam::Completion::Interrupted { frames_processed, frames_in_input } = m.completion {
            let of = frames_in_input.map_or(String::new(), |n| format!(" of {n}"));
            println!("interrupted after {frames_processed}{of} frames: the results cover those frames");
        }
        if !m.degraded_frames.is_empty() {
            println!("{} frame problems (metrics.json lists them all):", m.degraded_frames.len());
            for f in m.degraded_frames.iter().take(5) {
                println!("  frame {}: {}", f.frame, f.problem);
            }
        }
        println!("results in {}", common.out.display());
    }
    Ok(())
}

fn write_results(out: &SlamOutput, cfg: &LoadedConfig, results: ResultsDir, gt: &Trajectory, map_format: MapFormatArg) -> Result<()> {
    let map = match map_format {
        MapFormatArg::Ply => ("map.ply", ply::encode_ply(&out.map)),
        MapFormatArg::Compressed => ("map.compressed.ply", ply::encode_compressed_ply(&out.map)),
    };
    let mut files: Vec<(&'static str, Vec<u8>)> = vec![
        ("trajectory.txt", out.trajectory.to_tum().into_bytes()),
        ("keyframes.txt", out.keyframes.to_tum().into_bytes()),
        map,
        ("metrics.json", serde_json::to_vec_pretty(&out.metrics)?),
        ("config.toml", cfg.to_toml().into_bytes()),
    ];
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
        files.push(("views.png", sheet.to_png()?));
    }
    if let Some(plot) = plot_trajectories(gt, &out.trajectory, out.alignment.as_ref())? {
        files.push(("trajectory.png", plot));
    }
    let dir = results.path().to_path_buf();
    results.commit(files).with_context(|| format!("writing the results to {}", dir.display()))
}

/// Top-down (x, y) plot of the estimate (red, aligned to the ground truth with the evaluation's
/// alignment when there is one) and the ground truth (black), as PNG bytes; `None` when there is
/// nothing to draw.
fn plot_trajectories(gt: &Trajectory, est: &Trajectory, alignment: Option<&Sim3>) -> Result<Option<Vec<u8>>> {
    use plotters::prelude::*;
    let aligned = match alignment {
        Some(a) => metrics::apply_alignment(est, a),
        None => est.clone(),
    };
    let pts = |t: &Trajectory| t.poses.iter().map(|p| (p.translation.x, p.translation.y)).collect::<Vec<_>>();
    let (g, e) = (pts(gt), pts(&aligned));
    let all: Vec<&(f64, f64)> = g.iter().chain(e.iter()).collect();
    if all.is_empty() {
        return Ok(None);
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in &all {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1e-3);
    const SIZE: u32 = 640;
    let mut pixels = vec![0u8; (SIZE * SIZE * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (SIZE, SIZE)).into_drawing_area();
        root.fill(&WHITE).context("plot")?;
        let mut chart = ChartBuilder::on(&root)
            .margin(20)
            .build_cartesian_2d((x0 - pad)..(x1 + pad), (y0 - pad)..(y1 + pad))
            .context("plot")?;
        chart.draw_series(LineSeries::new(g, BLACK.stroke_width(2))).context("plot")?;
        chart.draw_series(LineSeries::new(e, RED.stroke_width(2))).context("plot")?;
        root.present().context("plot")?;
    }
    let image = RgbImage::from_vec(SIZE, SIZE, pixels.iter().map(|&b| b as f32 / 255.0).collect())?;
    Ok(Some(image.to_png()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn progress(frame: usize, frames: usize) -> motiongs_slam::Progress {
        motiongs_slam::Progress { frame, frames, tracked: frame, information: 2, tracked_pose: None, running_ate_m: Some(0.0123) }
    }

    #[derive(clap::Parser)]
    struct Common {
        #[command(flatten)]
        common: CommonArgs,
    }

    fn loaded(args: &[&str], dataset: Preset) -> LoadedConfig {
        use clap::Parser;
        let parsed = Common::try_parse_from(std::iter::once("motiongs").chain(args.iter().copied())).unwrap();
        load_config(&parsed.common, dataset).unwrap()
    }

    #[test]
    fn a_runs_mode_picks_its_familys_preset_for_that_mode() {
        let dir = tempfile::tempdir().unwrap();
        let mono_file = dir.path().join("mono.toml");
        std::fs::write(&mono_file, "mode = \"mono\"\n[tracking]\niterations = 7\n").unwrap();
        let rgbd_file = dir.path().join("rgbd.toml");
        std::fs::write(&rgbd_file, "[tracking]\niterations = 7\n").unwrap();
        let (mono, rgbd) = (mono_file.to_str().unwrap(), rgbd_file.to_str().unwrap());
        let with_iterations = |preset: Preset| {
            let mut c = preset.config();
            c.tracking.iterations = 7;
            c
        };
        let cases: [(&[&str], Preset, SlamConfig); 6] = [
            (&[], Preset::Tum, SlamConfig::tum()),
            (&["--mode", "mono"], Preset::TumMono, SlamConfig::tum_mono()),
            (&["--family", "tum-mono", "--mode", "rgbd"], Preset::Tum, SlamConfig::tum()),
            (&["--config", mono], Preset::TumMono, with_iterations(Preset::TumMono)),
            (&["--config", mono, "--mode", "rgbd"], Preset::Tum, with_iterations(Preset::Tum)),
            (&["--config", rgbd, "--mode", "mono"], Preset::TumMono, with_iterations(Preset::TumMono)),
        ];
        let mut failures = Vec::new();
        for (args, preset, config) in cases {
            let got = loaded(args, Preset::Tum);
            if got.preset != preset || *got.config != config {
                failures.push(format!("{args:?}: preset {}, still start {:?}", got.preset.name(), got.config.tracking.still_start));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    #[test]
    fn progress_lines_come_every_few_seconds_and_at_the_end() {
        let mut lines = ProgressLines { start: std::time::Instant::now(), last: 0.0, ate: None };
        assert_eq!(lines.line(&progress(1, 100), 1.0), None);
        let line = lines.line(&progress(10, 100), PROGRESS_LINE_SECONDS).expect("due");
        // 10 frames in 5 s: 2 fps, 90 frames left: 45 s.
        assert_eq!(line, "frame 10/100 | 2.00 fps | tracked 10 | keyframes 2 | ATE 1.23 cm | ETA 45 s");
        assert_eq!(lines.line(&progress(11, 100), PROGRESS_LINE_SECONDS + 1.0), None);
        // The last frame was not tracked (no running ATE of its own): the newest ATE stays.
        let untracked = motiongs_slam::Progress { running_ate_m: None, ..progress(100, 100) };
        let line = lines.line(&untracked, PROGRESS_LINE_SECONDS + 2.0).expect("the last frame");
        assert!(line.starts_with("frame 100/100 |") && line.contains("ATE 1.23 cm"), "{line}");
        // A followed folder has no length: no ETA.
        let line = lines.line(&progress(12, 0), 4.0 * PROGRESS_LINE_SECONDS).expect("due");
        assert!(line.starts_with("frame 12 |") && !line.contains("ETA"), "{line}");
    }
}
