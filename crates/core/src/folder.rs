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

use crate::dataset::{Calibration, Dataset, Frame, SkippedInput};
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
    /// Input files that are not frames of the run, with the reason (see [`SkippedInput`]).
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        Vec::new()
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
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        self.dataset.skipped_inputs()
    }
}

/// Options of the folder layout.
#[derive(Debug, Clone, PartialEq)]
pub struct FolderOptions {
    /// Frame rate for folders whose file names are not timestamps (frames per second).
    pub fps: f64,
    /// Whether depth is used (RGB-D): then a frame needs its depth file too.
    pub with_depth: bool,
    /// Take every `stride`-th frame in order (at least 1), as [`crate::DatasetOptions::stride`].
    pub stride: usize,
    /// Stop after this many frames, as [`crate::DatasetOptions::max_frames`].
    pub max_frames: Option<usize>,
}

impl Default for FolderOptions {
    fn default() -> Self {
        Self { fps: 30.0, with_depth: true, stride: 1, max_frames: None }
    }
}

/// Whether the files present when a folder is opened are complete.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Listing {
    /// Every file present is complete (a recorded sequence).
    Complete,
    /// Another program may still be writing: a file counts once its size is the same at two
    /// scans, also a file present at the start.
    Growing,
}

const COLOUR_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// One frame's files.
#[derive(Debug, Clone, PartialEq)]
struct FolderFrame {
    stem: String,
    rgb: PathBuf,
    depth: Option<PathBuf>,
}

/// How frames are timed and ordered, fixed by the first scan that finds frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Timing {
    /// The names are timestamps (`1305031102.175304`): frames in time order.
    Timestamps,
    /// Names in natural order, timed by the frame rate.
    Names,
}

/// A folder in the plain layout (see the module docs).
#[derive(Debug, Clone)]
pub struct FolderDataset {
    root: PathBuf,
    calibration: Calibration,
    options: FolderOptions,
    /// The frames of the run (after stride and max-frames).
    frames: Vec<(f64, FolderFrame)>,
    /// Frames listed in order before stride and max-frames; their stems are never listed again.
    listed: usize,
    taken: std::collections::HashSet<String>,
    /// The key of the last frame listed: later frames must sort after it.
    last_key: Option<(f64, Vec<(String, u128)>)>,
    timing: Option<Timing>,
    ground_truth: Trajectory,
    /// Sizes seen by the previous scan, to tell a complete file from one being written.
    sizes: HashMap<PathBuf, u64>,
    /// Inputs left out for good (late, a repeated timestamp, a name that is no timestamp).
    rejected: Vec<SkippedInput>,
    /// Inputs the latest scan found that are not frames (yet): unpaired, empty, unreadable.
    pending: Vec<SkippedInput>,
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

/// A file of `rgb/` or `depth/` that can be a frame's: its stem, path and size.
struct Candidate {
    stem: String,
    name: String,
    path: PathBuf,
    size: u64,
}

/// Lists `root/sub`: the image files with one of `extensions` as candidates; everything else
/// it holds as skipped inputs, with the reason.
fn list_images(root: &Path, sub: &str, extensions: &[&str], skipped: &mut Vec<SkippedInput>) -> Result<Vec<Candidate>, CoreError> {
    let dir = root.join(sub);
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(CoreError::io(&dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| CoreError::io(&dir, e))?;
        let path = entry.path();
        let file_name = entry.file_name();
        let name = format!("{sub}/{}", file_name.to_string_lossy());
        let mut skip = |reason: String| skipped.push(SkippedInput { name: name.clone(), reason });
        let Some(utf8) = file_name.to_str() else {
            skip("the name is not UTF-8".into());
            continue;
        };
        let ext = Path::new(utf8).extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        if !ext.as_deref().is_some_and(|e| extensions.contains(&e)) {
            skip(format!("not an image name (.{})", extensions.join(", .")));
            continue;
        }
        let meta = match std::fs::metadata(&path) {
            Ok(m) => m,
            Err(e) => {
                skip(format!("cannot be read: {e}"));
                continue;
            }
        };
        if !meta.is_file() {
            skip(if meta.is_dir() { "a folder, not an image file".into() } else { "not a regular file (a device, pipe or socket)".into() });
            continue;
        }
        let stem = Path::new(utf8).file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
        out.push(Candidate { stem, name, path, size: meta.len() });
    }
    // Stable order whatever the file system's: the name decides.
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

impl FolderDataset {
    /// Opens a folder and lists the frames complete now (see [`Listing`]).
    pub fn open(root: &Path, options: FolderOptions, listing: Listing) -> Result<Self, CoreError> {
        if !(options.fps > 0.0 && options.fps.is_finite()) {
            return Err(CoreError::InvalidInput(format!("frame rate {}: must be positive and finite", options.fps)));
        }
        if options.stride == 0 || options.max_frames == Some(0) {
            return Err(CoreError::InvalidInput("stride and max_frames must be at least 1".into()));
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
        let ground_truth = if gt_path.exists() { Trajectory::read_tum(&gt_path)? } else { Trajectory::default() };
        let mut ds = Self {
            root: root.to_path_buf(),
            calibration,
            options,
            frames: Vec::new(),
            listed: 0,
            taken: Default::default(),
            last_key: None,
            timing: None,
            ground_truth,
            sizes: HashMap::new(),
            rejected: Vec::new(),
            pending: Vec::new(),
        };
        ds.rescan(listing == Listing::Complete)?;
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

    /// Whether `max_frames` frames are listed: no scan adds more.
    pub fn is_full(&self) -> bool {
        self.options.max_frames.is_some_and(|m| self.frames.len() >= m)
    }

    fn rescan(&mut self, trust_sizes: bool) -> Result<(), CoreError> {
        let mut pending = Vec::new();
        let rgb = list_images(&self.root, "rgb", &COLOUR_EXTENSIONS, &mut pending)?;
        let depth = if self.options.with_depth { list_images(&self.root, "depth", &["png"], &mut pending)? } else { Vec::new() };
        let mut sizes = HashMap::new();
        let mut stable = |c: &Candidate| -> bool {
            let same = self.sizes.get(&c.path) == Some(&c.size);
            sizes.insert(c.path.clone(), c.size);
            trust_sizes || same
        };
        let mut depth_of: HashMap<&str, &Candidate> = HashMap::new();
        for d in &depth {
            if let Some(first) = depth_of.get(d.stem.as_str()) {
                pending.push(SkippedInput { name: d.name.clone(), reason: format!("{} has the same name", first.name) });
            } else {
                depth_of.insert(&d.stem, d);
            }
        }
        let rgb_stems: std::collections::HashSet<&str> = rgb.iter().map(|c| c.stem.as_str()).collect();
        for d in &depth {
            if !rgb_stems.contains(d.stem.as_str()) {
                pending.push(SkippedInput { name: d.name.clone(), reason: "no rgb/ image of the same name".into() });
            }
        }
        let mut seen_rgb: HashMap<&str, &str> = HashMap::new();
        let mut new: Vec<FolderFrame> = Vec::new();
        for c in &rgb {
            if let Some(first) = seen_rgb.insert(&c.stem, &c.name) {
                pending.push(SkippedInput { name: c.name.clone(), reason: format!("{first} has the same name") });
                seen_rgb.insert(&c.stem, first);
                continue;
            }
            if self.taken.contains(&c.stem) {
                continue;
            }
            let d = depth_of.get(c.stem.as_str()).copied();
            if self.options.with_depth && d.is_none() {
                pending.push(SkippedInput { name: c.name.clone(), reason: format!("no depth/{}.png of the same name", c.stem) });
                continue;
            }
            let complete = stable(c) & d.is_none_or(&mut stable);
            let empty = [Some(c), d].into_iter().flatten().find(|f| f.size == 0);
            if let Some(e) = empty {
                pending.push(SkippedInput { name: e.name.clone(), reason: "empty file (0 bytes)".into() });
                continue;
            }
            if !complete {
                pending.push(SkippedInput { name: c.name.clone(), reason: "still being written (its size changed between two scans)".into() });
                continue;
            }
            new.push(FolderFrame { stem: c.stem.clone(), rgb: c.path.clone(), depth: d.map(|d| d.path.clone()) });
        }
        self.sizes = sizes;
        self.pending = pending;
        if new.is_empty() {
            return Ok(());
        }
        let timing = *self.timing.get_or_insert_with(|| {
            let stamped = new.iter().filter(|f| stem_timestamp(&f.stem).is_some()).count();
            if 2 * stamped > new.len() { Timing::Timestamps } else { Timing::Names }
        });
        let key = |f: &FolderFrame| (stem_timestamp(&f.stem).unwrap_or(f64::NAN), natural_key(&f.stem));
        match timing {
            Timing::Timestamps => new.sort_by(|a, b| key(a).0.total_cmp(&key(b).0).then_with(|| a.stem.cmp(&b.stem))),
            Timing::Names => new.sort_by_key(|f| natural_key(&f.stem)),
        }
        let name_of = |f: &FolderFrame| format!("rgb/{}", f.rgb.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        let mut stamp_owner: HashMap<u64, String> = self.frames.iter().map(|(t, f)| (t.to_bits(), name_of(f))).collect();
        for f in new {
            let k = key(&f);
            let reject = |reason: String| SkippedInput { name: name_of(&f), reason };
            if timing == Timing::Timestamps && !k.0.is_finite() {
                self.taken.insert(f.stem.clone());
                self.rejected.push(reject("the name is not a timestamp, as the folder's other names are (frames are timed by them)".into()));
                continue;
            }
            if timing == Timing::Timestamps
                && let Some(owner) = stamp_owner.get(&k.0.to_bits())
            {
                self.taken.insert(f.stem.clone());
                self.rejected.push(reject(format!("the same timestamp as {owner}")));
                continue;
            }
            let in_order = match (&self.last_key, timing) {
                (None, _) => true,
                (Some(last), Timing::Timestamps) => k.0 > last.0,
                (Some(last), Timing::Names) => k.1 > last.1,
            };
            self.taken.insert(f.stem.clone());
            if !in_order {
                self.rejected.push(reject("arrived after frames that sort after it were taken (frames are used in order)".into()));
                continue;
            }
            let index = self.listed;
            self.listed += 1;
            let t = match timing {
                Timing::Timestamps => k.0,
                Timing::Names => index as f64 / self.options.fps,
            };
            stamp_owner.insert(t.to_bits(), name_of(&f));
            self.last_key = Some(k);
            if index.is_multiple_of(self.options.stride) && !self.is_full() {
                self.frames.push((t, f));
            }
        }
        Ok(())
    }

    /// The calibration in use.
    pub fn calibration(&self) -> Calibration {
        self.calibration
    }

    /// Every input file that is not a frame of the run, with the reason: those left out for
    /// good and those the latest scan found incomplete or unpaired.
    pub fn skipped_inputs(&self) -> Vec<SkippedInput> {
        self.rejected.iter().chain(&self.pending).cloned().collect()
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
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        FolderDataset::skipped_inputs(self)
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
    /// Since when the follower has been waiting for a frame (`None` while frames are served):
    /// the idle timeout counts this, not the time the caller spends on a frame.
    waiting_since: Option<Instant>,
    /// The scans made on stopping (so that a frame renamed into place just before the stop
    /// file, or just before the timeout, is still compared between two scans and served).
    final_scans_done: bool,
    stop: Box<dyn Fn() -> bool + Send>,
}

impl FolderFollower {
    /// Follows `folder` (open it with [`Listing::Growing`]); `stop` is polled between scans
    /// (Ctrl-C), and ends the run at once.
    pub fn new(folder: FolderDataset, options: FollowOptions, stop: Box<dyn Fn() -> bool + Send>) -> Self {
        Self { folder, options, next: 0, waiting_since: None, final_scans_done: false, stop }
    }

    /// Frames served so far.
    pub fn served(&self) -> usize {
        self.next
    }

    /// The folder with every frame served so far (for evaluation after the run).
    pub fn into_folder(self) -> FolderDataset {
        self.folder
    }

    /// The folder as it stands.
    pub fn folder(&self) -> &FolderDataset {
        &self.folder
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
                self.waiting_since = None;
                self.final_scans_done = false;
                return Some(self.folder.frame(i).map_err(|e| (i, e)));
            }
            if (self.stop)() || self.folder.is_full() {
                return None;
            }
            let since = *self.waiting_since.get_or_insert_with(Instant::now);
            let stopping = self.options.stop_file.exists() || since.elapsed() >= self.options.idle_timeout;
            if stopping && self.final_scans_done {
                return None;
            }
            if stopping {
                // Two scans a poll apart: every file present now gets its size compared.
                self.final_scans_done = true;
                if let Err(e) = self.folder.scan() {
                    return Some(Err((self.next, e)));
                }
            }
            std::thread::sleep(self.options.poll);
            if let Err(e) = self.folder.scan() {
                return Some(Err((self.next, e)));
            }
        }
    }
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        self.folder.skipped_inputs()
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
        let ds = FolderDataset::open(d.path(), FolderOptions { fps: 10.0, ..Default::default() }, Listing::Complete).unwrap();
        assert_eq!(ds.len(), 3);
        let f = ds.frame(1).unwrap();
        assert!((f.timestamp - 0.1).abs() < 1e-12);
        assert!(ds.frames[0].1.stem == "frame9" && ds.frames[2].1.stem == "frame100");
        assert!((f.depth.unwrap().get(1, 1) - 1.5).abs() < 1e-3);
        assert!(ds.ground_truth().unwrap().is_empty());

        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["1305031102.211214", "1305031102.175304"], false);
        let ds = FolderDataset::open(d.path(), FolderOptions { with_depth: false, ..Default::default() }, Listing::Complete).unwrap();
        assert_eq!(ds.frame(0).unwrap().timestamp, 1305031102.175304);
        assert!(!ds.has_depth());
        // RGB-D without depth files: nothing is complete.
        let ds = FolderDataset::open(d.path(), FolderOptions::default(), Listing::Complete).unwrap();
        assert_eq!(ds.len(), 0);
    }

    #[test]
    fn bad_folders_are_named() {
        let d = tempfile::tempdir().unwrap();
        let e = FolderDataset::open(d.path(), FolderOptions::default(), Listing::Complete).unwrap_err().to_string();
        assert!(e.contains("calibration.json"), "{e}");
        folder(d.path(), &["a"], true);
        let e = FolderDataset::open(d.path(), FolderOptions { fps: f64::NAN, ..Default::default() }, Listing::Complete).unwrap_err().to_string();
        assert!(e.contains("frame rate NaN"), "{e}");
        RgbImage::new(9, 6).write(&d.path().join("rgb/b.png")).unwrap();
        DepthImage::new(9, 6).write_png16(&d.path().join("depth/b.png"), 1000.0).unwrap();
        let ds = FolderDataset::open(d.path(), FolderOptions::default(), Listing::Complete).unwrap();
        let e = ds.frame(1).unwrap_err().to_string();
        assert!(e.contains("b.png") && e.contains("9x6"), "{e}");
    }

    #[test]
    fn a_file_counts_once_its_size_is_stable() {
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["f0"], false);
        let mut ds = FolderDataset::open(d.path(), FolderOptions { with_depth: false, ..Default::default() }, Listing::Complete).unwrap();
        assert_eq!(ds.len(), 1);
        RgbImage::new(8, 6).write(&d.path().join("rgb/f1.png")).unwrap();
        assert_eq!(ds.scan().unwrap(), 1, "seen once: not yet known to be complete");
        assert_eq!(ds.scan().unwrap(), 2);
        // A folder being written: the files present at the start wait for a second scan too.
        let mut ds = FolderDataset::open(d.path(), FolderOptions { with_depth: false, ..Default::default() }, Listing::Growing).unwrap();
        assert_eq!(ds.len(), 0);
        assert!(ds.skipped_inputs().iter().all(|s| s.reason.contains("still being written")), "{:?}", ds.skipped_inputs());
        assert_eq!(ds.scan().unwrap(), 2);
        assert!(ds.skipped_inputs().is_empty());
    }

    fn reasons(ds: &FolderDataset) -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = ds.skipped_inputs().into_iter().map(|s| (s.name, s.reason)).collect();
        v.sort();
        v
    }

    /// Every file of the folder is a frame or a skipped input with its reason.
    #[test]
    fn every_input_is_a_frame_or_reported_with_its_reason() {
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["1.1", "1.100000", "1.2", "1.3"], true);
        // A colour image without depth, depth without colour, an empty image, notes.
        RgbImage::new(8, 6).write(&d.path().join("rgb/1.4.png")).unwrap();
        DepthImage::new(8, 6).write_png16(&d.path().join("depth/1.5.png"), 1000.0).unwrap();
        std::fs::write(d.path().join("rgb/1.6.png"), b"").unwrap();
        DepthImage::new(8, 6).write_png16(&d.path().join("depth/1.6.png"), 1000.0).unwrap();
        std::fs::write(d.path().join("rgb/notes.txt"), "mine").unwrap();
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink("/dev/zero", d.path().join("rgb/1.7.png")).unwrap();
            use std::os::unix::ffi::OsStrExt;
            let bad = std::ffi::OsStr::from_bytes(b"1.8\xff.png");
            std::fs::write(d.path().join("rgb").join(bad), b"x").unwrap();
        }
        let ds = FolderDataset::open(d.path(), FolderOptions::default(), Listing::Complete).unwrap();
        assert_eq!(ds.len(), 3, "1.1 (or 1.100000), 1.2, 1.3");
        let r = reasons(&ds);
        let has = |name: &str, why: &str| r.iter().any(|(n, w)| n == name && w.contains(why));
        assert!(has("rgb/1.100000.png", "the same timestamp as rgb/1.1.png"), "{r:?}");
        assert!(has("rgb/1.4.png", "no depth/1.4.png"), "{r:?}");
        assert!(has("depth/1.5.png", "no rgb/ image"), "{r:?}");
        assert!(has("rgb/1.6.png", "empty file"), "{r:?}");
        assert!(has("rgb/notes.txt", "not an image name"), "{r:?}");
        #[cfg(unix)]
        {
            assert!(has("rgb/1.7.png", "not a regular file"), "{r:?}");
            assert!(r.iter().any(|(n, w)| n.starts_with("rgb/1.8") && w.contains("not UTF-8")), "{r:?}");
            assert_eq!(r.len(), 7, "{r:?}");
        }

        // Mostly timestamps: a stray name is reported, not a switch of every frame to --fps.
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["1305031102.175304", "1305031102.211214", "frame"], false);
        let ds = FolderDataset::open(d.path(), FolderOptions { with_depth: false, ..Default::default() }, Listing::Complete).unwrap();
        assert_eq!(ds.len(), 2);
        assert_eq!(ds.frame(0).unwrap().timestamp, 1305031102.175304);
        assert!(reasons(&ds).iter().any(|(n, w)| n == "rgb/frame.png" && w.contains("not a timestamp")), "{:?}", reasons(&ds));
    }

    #[test]
    fn stride_and_max_frames_mean_what_they_mean_for_the_other_layouts() {
        let d = tempfile::tempdir().unwrap();
        let names: Vec<String> = (0..10).map(|i| format!("f{i}")).collect();
        folder(d.path(), &names.iter().map(String::as_str).collect::<Vec<_>>(), true);
        let opts = FolderOptions { fps: 10.0, stride: 3, max_frames: Some(3), ..Default::default() };
        let ds = FolderDataset::open(d.path(), opts, Listing::Complete).unwrap();
        let stems: Vec<&str> = ds.frames.iter().map(|(_, f)| f.stem.as_str()).collect();
        assert_eq!(stems, ["f0", "f3", "f6"]);
        // Timed by the position in the folder, as TUM keeps its timestamps under a stride.
        assert!((ds.frame(1).unwrap().timestamp - 0.3).abs() < 1e-12);
        assert!(ds.is_full() && ds.skipped_inputs().is_empty());
    }

    #[test]
    fn a_frame_that_sorts_before_those_taken_is_reported_late() {
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["f5", "f6"], false);
        let mut ds = FolderDataset::open(d.path(), FolderOptions { with_depth: false, ..Default::default() }, Listing::Complete).unwrap();
        RgbImage::new(8, 6).write(&d.path().join("rgb/f2.png")).unwrap();
        RgbImage::new(8, 6).write(&d.path().join("rgb/f7.png")).unwrap();
        ds.scan().unwrap();
        assert_eq!(ds.scan().unwrap(), 3);
        assert!(reasons(&ds).iter().any(|(n, w)| n == "rgb/f2.png" && w.contains("arrived after")), "{:?}", reasons(&ds));
    }

    fn follower(dir: &Path, timeout_ms: u64) -> FolderFollower {
        let folder = FolderDataset::open(dir, FolderOptions { with_depth: false, ..Default::default() }, Listing::Growing).unwrap();
        let options = FollowOptions { idle_timeout: Duration::from_millis(timeout_ms), poll: Duration::from_millis(20), ..FollowOptions::for_folder(dir) };
        FolderFollower::new(folder, options, Box::new(|| false))
    }

    /// A writer that renames its last frame into place and creates the stop file at once loses
    /// nothing: the follower scans (twice) before honouring the stop file.
    #[test]
    fn the_stop_file_is_honoured_after_a_last_rescan() {
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["f0"], false);
        let mut f = follower(d.path(), 10_000);
        assert!(f.next_frame().unwrap().is_ok());
        RgbImage::new(8, 6).write(&d.path().join("staged.png")).unwrap();
        std::fs::rename(d.path().join("staged.png"), d.path().join("rgb/f1.png")).unwrap();
        std::fs::write(d.path().join("STOP"), "").unwrap();
        assert!(f.next_frame().unwrap().is_ok(), "the frame placed just before the stop file");
        assert!(f.next_frame().is_none());
        assert_eq!(f.served(), 2);
    }

    /// The idle timeout counts time spent waiting for a frame, not the caller's time on one.
    #[test]
    fn the_idle_timeout_does_not_count_processing_time() {
        let d = tempfile::tempdir().unwrap();
        folder(d.path(), &["f00"], false);
        let mut f = follower(d.path(), 400);
        let writer = {
            let dir = d.path().to_path_buf();
            std::thread::spawn(move || {
                for i in 1..6 {
                    std::thread::sleep(Duration::from_millis(150));
                    let tmp = dir.join(format!("staged{i}.png"));
                    RgbImage::new(8, 6).write(&tmp).unwrap();
                    std::fs::rename(&tmp, dir.join(format!("rgb/f{i:02}.png"))).unwrap();
                }
            })
        };
        let mut served = 0;
        while let Some(frame) = f.next_frame() {
            assert!(frame.is_ok());
            served += 1;
            // Processing a frame takes longer than the idle timeout.
            std::thread::sleep(Duration::from_millis(600));
        }
        writer.join().unwrap();
        assert_eq!(served, 6, "every frame written while the caller was busy was served");
    }
}
