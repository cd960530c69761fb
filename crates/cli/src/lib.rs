//! `motiongs`: the command-line program of MotionGS-rs, as a library so that users can build
//! their own `motiongs` with their own keyframe policies:
//!
//! ```no_run
//! use motiongs_slam::{EveryK, PolicyRegistry};
//!
//! fn main() -> std::process::ExitCode {
//!     let mut policies = PolicyRegistry::default();
//!     // `--policy every-third` or `keyframes.policy = "every-third"` selects it.
//!     policies.register("every-third", |c| Ok(Box::new(EveryK::new(3, c.window_size))));
//!     motiongs_cli::main_with(policies)
//! }
//! ```
//!
//! Exit codes: 0 success, 1 runtime failure (bad file, failed run), 2 usage error, 130
//! interrupted.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use motiongs_core::metrics::{self, Alignment};
use motiongs_core::{CameraPath, Dataset, DatasetOptions, SurfacePhotos, SyntheticConfig, Texture, Trajectory, TumDataset};
use std::path::{Path, PathBuf};
use std::time::Instant;

mod interrupt;
mod render;
mod results;
mod run;
mod viewer;

/// The command line.
#[derive(Parser)]
#[command(name = "motiongs", version, about = "MotionGS: dense visual SLAM with 3D Gaussian Splatting")]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Print nothing but errors.
    #[arg(long, global = true)]
    quiet: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum AlignArg {
    /// Rotation and translation (RGB-D).
    Se3,
    /// Rotation, translation and scale (monocular).
    Sim3,
    /// No alignment.
    None,
}

#[derive(Subcommand)]
enum Command {
    /// Write a synthetic room sequence in the TUM RGB-D layout (with calibration.json).
    Synth {
        /// Output folder (created; an existing non-empty folder is refused unless --force).
        #[arg(long)]
        out: PathBuf,
        /// Write into an existing non-empty folder (files of the sequence's names are replaced,
        /// others stay).
        #[arg(long)]
        force: bool,
        /// Number of frames.
        #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
        frames: u32,
        /// Image width.
        #[arg(long, default_value_t = 320)]
        width: u32,
        /// Image height.
        #[arg(long, default_value_t = 240)]
        height: u32,
        /// Seed of the scene and noise.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Motion speed multiplier.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// The camera's path: orbit (a slow handheld-like orbit) or loop (two laps of the room
        /// in 600 frames at 30 fps: a revisit for loop closure).
        #[arg(long, default_value_t = CameraPath::Orbit)]
        trajectory: CameraPath,
        /// Multiplicative depth noise (standard deviation).
        #[arg(long, default_value_t = 0.0)]
        depth_noise: f64,
        /// Fraction of depth cells with holes.
        #[arg(long, default_value_t = 0.0)]
        depth_holes: f64,
        /// Surface materials: smooth (low-frequency patterns) or detailed (bricks, gravel,
        /// fine noise).
        #[arg(long, default_value_t = Texture::Smooth)]
        texture: Texture,
        /// Sub-pixel rays per side for colour [default: 1 for smooth, 3 for detailed or with
        /// photographs].
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=motiongs_core::MAX_SUPERSAMPLE as i64))]
        supersample: Option<u32>,
        /// A folder of photographs for the surfaces, by file-name prefix: `wall*`, `floor*`,
        /// `ceiling*`, `object*` (PNG or JPEG; `tools/photo_set.py` writes a default set from
        /// photographs scikit-image ships, CC0 or public domain but one of no known copyright
        /// restrictions). The options below add to it.
        #[arg(long)]
        photos: Option<PathBuf>,
        /// An image (PNG or JPEG) tiled over the walls in place of their material (repeat it:
        /// the four walls take the images in turn).
        #[arg(long)]
        wall_image: Vec<PathBuf>,
        /// An image tiled over the floor.
        #[arg(long)]
        floor_image: Option<PathBuf>,
        /// An image tiled over the ceiling.
        #[arg(long)]
        ceiling_image: Option<PathBuf>,
        /// An image tiled over the objects (repeat it: the objects take the images in turn).
        #[arg(long)]
        object_image: Vec<PathBuf>,
        /// Millimetres of surface one photograph pixel covers (4: about one pixel of a
        /// 640x480 camera at 2 m).
        #[arg(long, default_value_t = 1e3 * motiongs_core::DEFAULT_PHOTO_TEXEL_M)]
        photo_texel_mm: f64,
        /// Width in metres of one tile of each wall image [default: its pixels times
        /// --photo-texel-mm].
        #[arg(long)]
        wall_image_width: Option<f64>,
    },
    /// Absolute trajectory error (RMSE, metres) and relative pose error (translation and
    /// rotation, as `evo_rpe`) of an estimate against ground truth (TUM files, `--gt` and
    /// `--est`), or PSNR, SSIM and LPIPS of one image against a reference
    /// (`--image` and `--reference`).
    #[command(group(clap::ArgGroup::new("what").required(true).args(["gt", "image"])))]
    Eval {
        /// Ground-truth trajectory (TUM format).
        #[arg(long, requires = "est", conflicts_with_all = ["image", "reference"])]
        gt: Option<PathBuf>,
        /// Estimated trajectory (TUM format).
        #[arg(long, requires = "gt")]
        est: Option<PathBuf>,
        /// Alignment before the error.
        #[arg(long, value_enum, default_value_t = AlignArg::Se3)]
        align: AlignArg,
        /// Largest timestamp difference of a match, seconds.
        #[arg(long, default_value_t = metrics::DEFAULT_MAX_TIME_DIFF)]
        max_time_diff: f64,
        /// Pose delta of the RPE, in matched poses (`evo_rpe --delta N --delta_unit f`).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
        rpe_delta: u32,
        /// An image (PNG or JPEG) to measure against `--reference`.
        #[arg(long, requires = "reference")]
        image: Option<PathBuf>,
        /// The reference image, of the same size.
        #[arg(long, requires = "image")]
        reference: Option<PathBuf>,
        /// LPIPS-AlexNet weights (safetensors, from `tools/lpips_weights.py`); without them
        /// there is no LPIPS figure.
        #[arg(long, requires = "image")]
        lpips_weights: Option<PathBuf>,
        /// Print JSON for scripts.
        #[arg(long)]
        json: bool,
    },
    /// Render a 3DGS PLY map from a camera pose to a PNG (CPU rasterizer).
    Render(render::RenderArgs),
    /// Run the SLAM on a TUM RGB-D, Replica or plain sequence folder, or a ROS bag.
    Run(Box<run::RunArgs>),
    /// Write the synthetic room to a temporary folder and run the SLAM on it.
    Demo(run::DemoArgs),
    /// Print the full default configuration as TOML.
    Config {
        /// Defaults of this dataset family.
        #[arg(long, value_enum, default_value_t = run::Family::Tum)]
        family: run::Family,
    },
}

/// The program: parses `std::env::args`, runs, and gives the exit status (see the crate docs).
/// `policies` are the keyframe policies `--policy` and `keyframes.policy` can name.
pub fn main_with(policies: motiongs_slam::PolicyRegistry) -> std::process::ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // Help and version print to stdout and exit 0; usage errors exit 2.
            let code = e.exit_code();
            if let Err(io) = e.print() {
                eprintln!("error: {io}");
            }
            return std::process::ExitCode::from(code as u8);
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = interrupt::install().and_then(|()| execute(cli, &policies)) {
        interrupt::wait_if_exiting();
        eprintln!("error: {e:#}");
        return std::process::ExitCode::FAILURE;
    }
    if interrupt::stop_requested() {
        // The run stopped early on Ctrl-C and wrote the results of the frames it processed.
        return std::process::ExitCode::from(interrupt::INTERRUPTED_EXIT as u8);
    }
    std::process::ExitCode::SUCCESS
}

/// Runs a parsed command line with the given keyframe policies (no signal handler is
/// installed: that is [`main_with`]'s job), for programs and tests that drive the CLI in
/// process.
pub fn execute(cli: Cli, policies: &motiongs_slam::PolicyRegistry) -> Result<()> {
    match cli.command {
        Command::Synth {
            out,
            force,
            frames,
            width,
            height,
            seed,
            speed,
            trajectory,
            depth_noise,
            depth_holes,
            texture,
            supersample,
            photos,
            wall_image,
            floor_image,
            ceiling_image,
            object_image,
            photo_texel_mm,
            wall_image_width,
        } => {
            let mut photos = match photos {
                Some(dir) => SurfacePhotos::from_dir(&dir)?,
                None => SurfacePhotos::default(),
            };
            photos.walls.extend(wall_image);
            photos.floor = floor_image.or(photos.floor);
            photos.ceiling = ceiling_image.or(photos.ceiling);
            photos.objects.extend(object_image);
            photos.texel_m = 1e-3 * photo_texel_mm;
            photos.wall_width_m = wall_image_width;
            let cfg = SyntheticConfig {
                width,
                height,
                frames: frames as usize,
                seed,
                speed,
                path: trajectory,
                depth_noise,
                depth_holes,
                texture,
                supersample: supersample.unwrap_or(if photos.is_empty() { texture.default_supersample() } else { PHOTO_SUPERSAMPLE }),
                photos,
                ..Default::default()
            };
            let start = Instant::now();
            write_synthetic(&cfg, &out, force)?;
            let secs = start.elapsed().as_secs_f64();
            // Read it back through the TUM loader: the summary describes what a user will load.
            let ds = TumDataset::open(&out, &DatasetOptions::default())?;
            let gt = ds.ground_truth()?;
            let path_len: f64 = gt.poses.windows(2).map(|w| (w[1].translation - w[0].translation).length()).sum();
            if !cli.quiet {
                let k = ds.camera();
                println!("wrote {} frames of {}x{} to {} in {secs:.2} s", ds.len(), k.width, k.height, out.display());
                println!("camera fx={:.2} fy={:.2} cx={:.2} cy={:.2}, depth factor 5000", k.fx, k.fy, k.cx, k.cy);
                println!(
                    "duration {:.2} s, path length {path_len:.3} m, ground truth for {} frames",
                    gt.stamps.last().unwrap_or(&0.0) - gt.stamps.first().unwrap_or(&0.0),
                    gt.len()
                );
            }
        }
        Command::Eval { gt, est, align, max_time_diff, rpe_delta, image, reference, lpips_weights, json } => match (gt, est, image, reference) {
            (Some(gt), Some(est), None, None) => eval_trajectories(&gt, &est, align, max_time_diff, rpe_delta as usize, json, cli.quiet)?,
            (None, None, Some(image), Some(reference)) => eval_images(&image, &reference, lpips_weights.as_deref(), json, cli.quiet)?,
            _ => bail!("eval needs --gt and --est (trajectories) or --image and --reference (images)"),
        },
        Command::Render(args) => render::run(&args, cli.quiet)?,
        Command::Run(args) => run::run(&args, policies, cli.quiet)?,
        Command::Demo(args) => run::demo(&args, policies, cli.quiet)?,
        Command::Config { family } => print!("{}", motiongs_slam::Preset::from(family).config().to_toml()),
    }
    Ok(())
}

/// Writes the synthetic sequence to `out`. A new folder is built beside it under a temporary
/// name and renamed into place, so `out` appears complete or not at all; an existing non-empty
/// folder is refused unless `force`, which writes the sequence's files into it.
/// Sub-pixel rays per side `motiongs synth` takes with photographs unless told (as for the
/// `detailed` materials: photographs carry detail down to their pixels).
const PHOTO_SUPERSAMPLE: u32 = 3;

fn write_synthetic(cfg: &SyntheticConfig, out: &Path, force: bool) -> Result<()> {
    let existing = match std::fs::read_dir(out) {
        Ok(mut entries) => Some(entries.next().is_some()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => bail!("{}: {e}", out.display()),
    };
    match existing {
        Some(true) if !force => {
            bail!("{}: the folder is not empty; choose another --out or pass --force to write the sequence into it", out.display())
        }
        Some(_) => Ok(motiongs_core::write_tum_layout(cfg, out)?),
        None => {
            let parent = match out.parent() {
                Some(p) if !p.as_os_str().is_empty() => p,
                _ => Path::new("."),
            };
            std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
            let staging = tempfile::Builder::new()
                .prefix(".motiongs-synth-")
                .tempdir_in(parent)
                .with_context(|| format!("cannot create a folder in {}", parent.display()))?;
            let _cleanup = interrupt::RemoveOnInterrupt::new(staging.path());
            motiongs_core::write_tum_layout(cfg, staging.path())?;
            // A temporary folder is private (0700); the dataset gets an ordinary folder's mode.
            #[cfg(unix)]
            std::fs::set_permissions(staging.path(), std::os::unix::fs::PermissionsExt::from_mode(0o755))
                .with_context(|| format!("cannot set the permissions of {}", staging.path().display()))?;
            std::fs::rename(staging.path(), out).with_context(|| format!("cannot move the sequence to {}", out.display()))?;
            // `staging` now names nothing; dropping it removes nothing.
            Ok(())
        }
    }
}

/// `motiongs eval --gt --est`: the ATE of an estimate.
fn eval_trajectories(gt: &Path, est: &Path, align: AlignArg, max_time_diff: f64, rpe_delta: usize, json: bool, quiet: bool) -> Result<()> {
    let reference = Trajectory::read_tum(gt)?;
    let estimate = Trajectory::read_tum(est)?;
    if reference.is_empty() {
        bail!("{}: no pose", gt.display());
    }
    if estimate.is_empty() {
        bail!("{}: no pose", est.display());
    }
    let alignment = match align {
        AlignArg::Se3 => Alignment::Se3,
        AlignArg::Sim3 => Alignment::Sim3,
        AlignArg::None => Alignment::None,
    };
    let r = metrics::ate(&reference, &estimate, alignment, max_time_diff)?;
    let rpe = metrics::rpe(&reference, &estimate, alignment, rpe_delta, max_time_diff)?;
    if !(r.rmse.is_finite() && rpe.translation_rmse.is_finite() && rpe.rotation_rmse_deg.is_finite()) {
        bail!("{} against {}: the errors are not finite numbers (poses too far apart to compare)", est.display(), gt.display());
    }
    if json {
        println!("{}", serde_json::json!({
            "ate_rmse_m": r.rmse, "ate_mean_m": r.mean, "ate_max_m": r.max,
            "matched": r.matched, "alignment": alignment, "scale": r.alignment.scale,
            "rpe_translation_m": rpe.translation_rmse, "rpe_rotation_deg": rpe.rotation_rmse_deg,
            "rpe_pairs": rpe.pairs, "rpe_delta": rpe_delta,
        }));
    } else if !quiet {
        println!("ATE RMSE {:.6} m over {} matched poses (mean {:.6} m, max {:.6} m, scale {:.6})", r.rmse, r.matched, r.mean, r.max, r.alignment.scale);
        println!("RPE RMSE {:.6} m, {:.6} deg over {} pose pairs {rpe_delta} apart", rpe.translation_rmse, rpe.rotation_rmse_deg, rpe.pairs);
    }
    Ok(())
}

/// `motiongs eval --image --reference`: PSNR (all pixels), SSIM and, with weights, LPIPS of
/// one image against a reference.
fn eval_images(image: &Path, reference: &Path, lpips_weights: Option<&Path>, json: bool, quiet: bool) -> Result<()> {
    // The reader's errors name the file.
    let a = motiongs_core::RgbImage::read(image)?;
    let b = motiongs_core::RgbImage::read(reference)?;
    if (a.width(), a.height()) != (b.width(), b.height()) {
        bail!("{} is {}x{} but {} is {}x{}: the images must have the same size", image.display(), a.width(), a.height(), reference.display(), b.width(), b.height());
    }
    let psnr = metrics::psnr(&a, &b, None)?;
    let ssim = metrics::ssim(&a, &b)?.mean;
    let lpips = match lpips_weights {
        Some(w) => Some(motiongs_features::Lpips::load(w)?.distance(&a, &b)?),
        None => None,
    };
    if json {
        // Infinite PSNR (identical images) is not a JSON number: written as null with a note.
        println!("{}", serde_json::json!({
            "psnr_db": psnr.is_finite().then_some(psnr),
            "identical": psnr.is_infinite(),
            "ssim": ssim,
            "lpips": lpips,
            "lpips_source": lpips_weights.map_or("absent: no --lpips-weights given".to_string(), |w| w.display().to_string()),
        }));
    } else if !quiet {
        let lpips = lpips.map_or("n/a (no --lpips-weights)".into(), |v| format!("{v:.6}"));
        println!("PSNR {psnr:.4} dB | SSIM {ssim:.6} | LPIPS {lpips}");
    }
    Ok(())
}
