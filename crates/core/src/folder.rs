//! A plain folder of the user's own camera, and frame sources.
//!
//! ## The folder layout
//! ```text
//! DIR/calibration.json     camera (as for TUM: width, height, fx, fy, cx, cy, depth_factor, k1..k3)
//! DIR/rgb/NAME.png|jpg     colour images
//! DIR/depth/NAME.png       optional 16-bit depth, paired with rgb/NAME.* by file stem
//! DIR/groundtruth.txt      optional TUM trajectory (none needed)
//! ```
//! Timestamps come from the file names when every stem is a decimal number with a fractional
//! part (`1305031102.175304.png`, as TUM names its files); otherwise frames are ordered by name
//! (numbers inside names compare as numbers: `frame9` before `frame10`) and stamped from the
//! frame rate (`FolderOptions::fps`). Only names with the extensions above count; anything else
//! in the folders is ignored, so a writer may create `NAME.png.tmp` and rename it into place.
//!
//! ## Following a folder another program writes
//! [`FolderDataset::scan`] lists the frames complete now: a colour file (and, with depth, its
//! depth file) whose size did not change since the previous scan. [`FolderFollower`] calls it
//! repeatedly and serves each new frame once, in order, until a stop file appears, no frame
//! arrives for a timeout, or its caller stops.

use crate::dataset::{Calibration, Dataset, Frame};
use crate::{CoreError, DepthImage, Intrinsics, RgbImage, Trajectory};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A stream of frames (a dataset, a folder being written, a live camera).
pub trait FrameSource {
    /// A name for reports.
    fn name(&self) -> String;
    /// The camera of the frames served.
    fn camera(&self) -> Intrinsics;
    /// Whether frames carry depth.
    fn has_depth(&self) -> bool;
    /// The next frame: `Some(Ok(frame))`, `Some(Err((index, error)))` for a frame that exists
    /// but cannot be loaded (the stream goes on), `None` at the end.
    fn next_frame(&mut self) -> Option<Result<Frame, (usize, CoreError)>>;
    /// Frames in all, when known in advance (for progress bars).
    fn len_hint(&self) -> Option<usize> {
        None
    }
}

/// Any [`Dataset`] as a [`FrameSource`], in index order.
pub struct DatasetFrames<'a> {
    dataset: &'a dyn Dataset,
    next: usize,
}

impl<'a> DatasetFrames<'a> {
    /// Serves `dataset`'s frames from the first.
    pub fn new(dataset: &'a dyn Dataset) -> Self {
        Self { dataset, next: 0 }
    }
}

impl FrameSource for DatasetFrames<'_> {
    fn name(&self) -> String {
        self.dataset.name()
    }
    fn camera(&self) -> Intrinsics {
        self.dataset.camera()
    }
    fn has_depth(&self) -> bool {
        self.dataset.has_depth()
    }
    fn next_frame(&mut self) -> Option<Result<Frame, (usize, CoreError)>> {
        let i = self.next;
        if i >= self.dataset.len() {
            return None;
        }
        self.next += 1;
        Some(self.dataset.frame(i).map_err(|e| (i, e)))
    }
    fn len_hint(&self) -> Option<usize> {
        Some(self.dataset.len())
    }
}

/// Options of the folder layout.
#[derive(Debug, Clone, PartialEq)]
pub struct FolderOptions {
    /// Frame rate for folders whose file names are not timestamps (frames per second).
    pub fps: f64,
    /// Whether depth is used (RGB-D): then a frame needs its depth file too.
    pub with_depth: bool,
}

impl Default for FolderOptions {
    fn default() -> Self {
        Self { fps: 30.0, with_depth: true }
    }
}

const COLOUR_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// One frame's files.
#[derive(Debug, Clone, PartialEq)]
struct FolderFrame {
    stem: String,
    rgb: PathBuf,
    depth: Option<PathBuf>,
}

/// A folder in the plain layout (see the module docs).
#[derive(Debug, Clone)]
pub struct FolderDataset {
    root: PathBuf,
    calibration: Calibration,
    options: FolderOptions,
    frames: Vec<(f64, FolderFrame)>,
    ground_truth: Trajectory,
    /// Sizes seen by the previous scan, to tell a complete file from one being written.
    sizes: HashMap<PathBuf, u64>,
    late: Vec<PathBuf>,
}

/// Splits a name into text and number runs, so that `frame9 < frame10`.
fn natural_key(name: &str) -> Vec<(String, u128)> {
    let mut key = Vec::new();
    let mut text = String::new();
    let mut digits = String::new();
    for c in name.chars() {
        if c.is_ascii_digit() {
            digits.push(c);
        } else {
            if !digits.is_empty() {
                key.push((std::mem::take(&mut text), digits.parse().unwrap_or(u128::MAX)));
                digits.clear();
            }
            text.push(c);
        }
    }
    key.push((text, if digits.is_empty() { 0 } else { digits.parse().unwrap_or(u128::MAX) }));
    key
}

/// A stem that is a timestamp: a finite decimal number with a fractional part.
fn stem_timestamp(stem: &str) -> Option<f64> {
    stem.contains('.').then(|| stem.parse::<f64>().ok()).flatten().filter(|t| t.is_finite())
}

fn list_images(dir: &Path, extensions: &[&str]) -> Result<Vec<(String, PathBuf)>, CoreError> {
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(CoreError::io(dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| CoreError::io(dir, e))?;
        let path = entry.path();
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        if !ext.is_some_and(|e| extensions.contains(&e.as_str())) || !path.is_file() {
            continue;
        }
        if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
            out.push((stem.to_string(), path));
        }
    }
    Ok(out)
}

impl FolderDataset {
    /// Opens a folder and lists the frames complete now (see [`FolderDataset::scan`]: on
    /// opening, every file present counts as complete).
    pub fn open(root: &Path, options: FolderOptions) -> Result<Self, CoreError> {
        if !(options.fps > 0.0 && options.fps.is_finite()) {
            return Err(CoreError::InvalidInput(format!("frame rate {}: must be positive and finite", options.fps)));
        }
        let calib_path = root.join("calibration.json");
        // A calibration.json that exists but is no file (a link to a device) is the reader's
        // to name.
        if !calib_path.exists() {
            return Err(CoreError::dataset(root, "the folder layout needs a calibration.json (width, height, fx, fy, cx, cy)"));
        }
        if !root.join("rgb").is_dir() {
            return Err(CoreError::dataset(root, "the folder layout needs an rgb/ folder of images"));
        }
        let calibration = Calibration::read(&calib_path)?;
        let gt_path = root.join("groundtruth.txt");
        let ground_truth = if gt_path.is_file() { Trajectory::read_tum(&gt_path)? } else { Trajectory::default() };
        let mut ds = Self { root: root.to_path_buf(), calibration, options, frames: Vec::new(), ground_truth, sizes: HashMap::new(), late: Vec::new() };
        ds.rescan(true)?;
        Ok(ds)
    }

    /// Whether `root` looks like this layout (a `calibration.json` and an `rgb/` folder, no
    /// TUM lists).
    pub fn recognise(root: &Path) -> bool {
        root.join("calibration.json").exists() && root.join("rgb").is_dir() && !root.join("rgb.txt").exists()
    }

    /// Rescans the folder; returns how many frames it now has. A file counts once its size is
    /// the same as at the previous scan (so a file still being written waits for the next
    /// scan); frames keep their order and timestamps once listed.
    pub fn scan(&mut self) -> Result<usize, CoreError> {
        self.rescan(false)?;
        Ok(self.frames.len())
    }

    fn rescan(&mut self, trust_sizes: bool) -> Result<(), CoreError> {
        let rgb = list_images(&self.root.join("rgb"), &COLOUR_EXTENSIONS)?;
        let depth: HashMap<String, PathBuf> = if self.options.with_depth {
            list_images(&self.root.join("depth"), &["png"])?.into_iter().collect()
        } else {
            HashMap::new()
        };
        let mut sizes = HashMap::new();
        let mut stable = |p: &Path| -> bool {
            let size = std::fs::metadata(p).map(|m| m.len()).ok();
            let Some(size) = size else { return false };
            let same = self.sizes.get(p) == Some(&size);
            sizes.insert(p.to_path_buf(), size);
            size > 0 && (trust_sizes || same)
        };
        let known: std::collections::HashSet<String> = self.frames.iter().map(|(_, f)| f.stem.clone()).collect();
        let mut new: Vec<FolderFrame> = Vec::new();
        for (stem, path) in rgb {
            let d = depth.get(&stem).cloned();
            if known.contains(&stem) {
                continue;
            }
            let rgb_ok = stable(&path);
            let depth_ok = match (&d, self.options.with_depth) {
                (Some(p), _) => stable(p),
                (None, true) => false,
                (None, false) => true,
            };
            if rgb_ok && depth_ok {
                new.push(FolderFrame { stem, rgb: path, depth: d });
            }
        }
        self.sizes = sizes;
        let by_timestamp = self.frames.iter().all(|(_, f)| stem_timestamp(&f.stem).is_some())
            && new.iter().all(|f| stem_timestamp(&f.stem).is_some());
        if by_timestamp {
            new.sort_by(|a, b| stem_timestamp(&a.stem).unwrap_or(0.0).total_cmp(&stem_timestamp(&b.stem).unwrap_or(0.0)));
        } else {
            new.sort_by_key(|f| natural_key(&f.stem));
        }
        for f in new {
            let t = if by_timestamp { stem_timestamp(&f.stem).unwrap_or(0.0) } else { self.frames.len() as f64 / self.options.fps };
            // A frame that sorts before one already served came too late to be used in order.
            if self.frames.last().is_some_and(|(last, _)| !(t > *last)) {
                self.late.push(f.rgb);
                continue;
            }
            self.frames.push((t, f));
        }
        Ok(())
    }

    /// The calibration in use.
    pub fn calibration(&self) -> Calibration {
        self.calibration
    }

    /// Colour files that appeared after a frame that sorts later had been listed: they are
    /// left out (frames are served in order).
    pub fn late_frames(&self) -> &[PathBuf] {
        &self.late
    }
}

impl Dataset for FolderDataset {
    fn name(&self) -> String {
        self.root.file_name().map_or_else(|| "folder".into(), |n| n.to_string_lossy().into_owned())
    }
    fn camera(&self) -> Intrinsics {
        self.calibration.intrinsics()
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn has_depth(&self) -> bool {
        self.options.with_depth && self.frames.iter().all(|(_, f)| f.depth.is_some())
    }
    fn frame(&self, index: usize) -> Result<Frame, CoreError> {
        let (timestamp, f) = self.frames.get(index).ok_or_else(|| {
            CoreError::InvalidInput(format!("frame {index} out of range (the folder has {})", self.frames.len()))
        })?;
        let cam = self.calibration.camera();
        let k = cam.intrinsics;
        let check = |p: &Path| -> Result<(), CoreError> {
            let (w, h) = crate::image::image_size(p)?;
            if (w, h) != (k.width, k.height) {
                return Err(CoreError::dataset(p, format!("image is {w}x{h}, the camera is {}x{}", k.width, k.height)));
            }
            Ok(())
        };
        check(&f.rgb)?;
        let rgb = RgbImage::read(&f.rgb)?;
        let depth = match &f.depth {
            Some(p) => {
                check(p)?;
                Some(cam.undistort_depth(&DepthImage::read_png16(p, self.calibration.depth_factor)?))
            }
            None => None,
        };
        let gt = self.ground_truth.interpolate(*timestamp, 0.02);
        Ok(Frame { index, timestamp: *timestamp, rgb: cam.undistort_rgb(&rgb), depth, gt_world_from_camera: gt })
    }
    fn ground_truth(&self) -> Result<Trajectory, CoreError> {
        Ok(self.ground_truth.clone())
    }
}

/// Why a [`FolderFollower`] stops.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowOptions {
    /// Stop when this file appears in the folder.
    pub stop_file: PathBuf,
    /// Stop when no new frame arrived for this long.
    pub idle_timeout: Duration,
    /// Time between scans.
    pub poll: Duration,
}

impl FollowOptions {
    /// Defaults for `root`: stop file `root/STOP`, 10 s idle timeout, scans every 50 ms.
    pub fn for_folder(root: &Path) -> Self {
        Self { stop_file: root.join("STOP"), idle_timeout: Duration::from_secs(10), poll: Duration::from_millis(50) }
    }
}

/// Serves the frames of a folder as another program writes them (see the module docs).
pub struct FolderFollower {
    folder: FolderDataset,
    options: FollowOptions,
    next: usize,
    last_new: Instant,
    stop: Box<dyn Fn() -> bool + Send>,
}

impl FolderFollower {
    /// Follows `folder`; `stop` is polled between scans (Ctrl-C).
    pub fn new(folder: FolderDataset, options: FollowOptions, stop: Box<dyn Fn() -> bool + Send>) -> Self {
        Self { folder, options, next: 0, last_new: Instant::now(), stop }
    }

    /// The folder with every frame served so far (for evaluation after the run).
    pub fn into_folder(self) -> FolderDataset {
        self.folder
    }
}

impl FrameSource for FolderFollower {
    fn name(&self) -> String {
        self.folder.name()
    }
    fn camera(&self) -> Intrinsics {
        self.folder.camera()
    }
    fn has_depth(&self) -> bool {
        self.folder.options.with_depth
    }
    fn next_frame(&mut self) -> Option<Result<Frame, (usize, CoreError)>> {
        loop {
            if self.next < self.folder.len() {
                let i = self.next;
                self.next += 1;
                self.last_new = Instant::now();
                return Some(self.folder.frame(i).map_err(|e| (i, e)));
            }
            if (self.stop)() || self.options.stop_file.exists() || self.last_new.elapsed() >= self.options.idle_timeout {
                return None;
            }
            std::thread::sleep(self.options.poll);
            if let Err(e) = self.folder.scan() {
                return Some(Err((self.next, e)));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(dir: &Path, names: &[&str], depth: bool) {
        std::fs::create_dir_all(dir.join("rgb")).unwrap();
        std::fs::create_dir_all(dir.join("depth")).unwrap();
        let k = Intrinsics { width: 8, height: 6, fx: 10.0, fy: 10.0, cx: 3.5, cy: 2.5 };
        Calibration::from_intrinsics(&k, 1000.0).write(&dir.join("calibration.json")).unwrap();
        for n in names {
            RgbImage::new(8, 6).write(&dir.join(format!("rgb/{n}.png"))).unwrap();
            if depth {
                let mut d = DepthImage::new(8, 6);
                d.set(1, 1, 1.5);
                d.write_png16(&dir.join(format!("depth/{n}.png")), 1000.0).unwrap();
            }
        }
    }

    #[test]
    fn names_order_frames_and_give_timestamps_or_the_frame_rate_does() {
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["frame10", "frame9", "frame100"], true);
        std::fs::write(d.path().join("rgb/notes.txt"), "ignored").unwrap();
        let ds = FolderDataset::open(d.path(), FolderOptions { fps: 10.0, with_depth: true }).unwrap();
        assert_eq!(ds.len(), 3);
        let f = ds.frame(1).unwrap();
        assert!((f.timestamp - 0.1).abs() < 1e-12);
        assert!(ds.frames[0].1.stem == "frame9" && ds.frames[2].1.stem == "frame100");
        assert!((f.depth.unwrap().get(1, 1) - 1.5).abs() < 1e-3);
        assert!(ds.ground_truth().unwrap().is_empty());

        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["1305031102.211214", "1305031102.175304"], false);
        let ds = FolderDataset::open(d.path(), FolderOptions { with_depth: false, ..Default::default() }).unwrap();
        assert_eq!(ds.frame(0).unwrap().timestamp, 1305031102.175304);
        assert!(!ds.has_depth());
        // RGB-D without depth files: nothing is complete.
        let ds = FolderDataset::open(d.path(), FolderOptions::default()).unwrap();
        assert_eq!(ds.len(), 0);
    }

    #[test]
    fn bad_folders_are_named() {
        let d = tempfile::tempdir().unwrap();
        let e = FolderDataset::open(d.path(), FolderOptions::default()).unwrap_err().to_string();
        assert!(e.contains("calibration.json"), "{e}");
        folder(d.path(), &["a"], true);
        let e = FolderDataset::open(d.path(), FolderOptions { fps: f64::NAN, ..Default::default() }).unwrap_err().to_string();
        assert!(e.contains("frame rate NaN"), "{e}");
        RgbImage::new(9, 6).write(&d.path().join("rgb/b.png")).unwrap();
        DepthImage::new(9, 6).write_png16(&d.path().join("depth/b.png"), 1000.0).unwrap();
        let ds = FolderDataset::open(d.path(), FolderOptions::default()).unwrap();
        let e = ds.frame(1).unwrap_err().to_string();
        assert!(e.contains("b.png") && e.contains("9x6"), "{e}");
    }

    #[test]
    fn a_file_counts_once_its_size_is_stable() {
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["f0"], false);
        let mut ds = FolderDataset::open(d.path(), FolderOptions { with_depth: false, ..Default::default() }).unwrap();
        assert_eq!(ds.len(), 1);
        RgbImage::new(8, 6).write(&d.path().join("rgb/f1.png")).unwrap();
        assert_eq!(ds.scan().unwrap(), 1, "seen once: not yet known to be complete");
        assert_eq!(ds.scan().unwrap(), 2);
    }
}
