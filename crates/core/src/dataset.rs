//! Datasets behind one [`Dataset`] trait: TUM RGB-D, Replica (NICE-SLAM layout) and anything a
//! user implements. Frames are served undistorted, in the camera of [`Dataset::camera`].
//!
//! A `calibration.json` beside the TUM lists (or in the Replica folder), when present, gives the
//! camera: `width, height, fx, fy, cx, cy, depth_factor` and optional `k1, k2, p1, p2, k3`;
//! unknown fields are ignored. [`DatasetOptions::camera`] overrides both.

use crate::trajectory::parse_numbers;
use crate::{Camera, CoreError, DepthImage, Distortion, Intrinsics, RgbImage, Se3, Trajectory};
use glam::{DMat4, DVec4};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One frame of a sequence.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Index in the (strided) sequence, from 0.
    pub index: usize,
    /// Timestamp, seconds.
    pub timestamp: f64,
    /// Colour image, undistorted.
    pub rgb: RgbImage,
    /// Depth in metres, undistorted, when the dataset has depth.
    pub depth: Option<DepthImage>,
    /// Ground-truth camera pose in the world, when known.
    pub gt_world_from_camera: Option<Se3>,
}

/// An input (a folder's file, a bag's message) that is not a frame of the run, and why (`metrics.json`'s
/// `skipped_inputs`). Frames that `stride` and `max_frames` leave out are not listed: they
/// were asked for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedInput {
    /// The file, relative to the folder (`rgb/x.png`; a name that is not UTF-8 is shown lossily).
    pub name: String,
    /// Why it is not a frame.
    pub reason: String,
}

/// A sequence of frames.
pub trait Dataset: Send + Sync {
    /// A name for reports.
    fn name(&self) -> String;
    /// The camera of the frames served (undistorted intrinsics).
    fn camera(&self) -> Intrinsics;
    /// Number of frames (after stride and max-frames).
    fn len(&self) -> usize;
    /// Whether there is no frame.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Whether frames carry depth.
    fn has_depth(&self) -> bool;
    /// Loads frame `index` (`0 <= index < len`).
    fn frame(&self, index: usize) -> Result<Frame, CoreError>;
    /// Ground truth of all frames as a trajectory (frames without ground truth are skipped).
    fn ground_truth(&self) -> Result<Trajectory, CoreError>;
    /// Input files that are not frames, with the reason (a plain folder's unpaired or unreadable
    /// images); none for layouts whose lists name every frame.
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        Vec::new()
    }
}

impl<T: Dataset + ?Sized> Dataset for &T {
    fn name(&self) -> String {
        (**self).name()
    }
    fn camera(&self) -> Intrinsics {
        (**self).camera()
    }
    fn len(&self) -> usize {
        (**self).len()
    }
    fn has_depth(&self) -> bool {
        (**self).has_depth()
    }
    fn frame(&self, index: usize) -> Result<Frame, CoreError> {
        (**self).frame(index)
    }
    fn ground_truth(&self) -> Result<Trajectory, CoreError> {
        (**self).ground_truth()
    }
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        (**self).skipped_inputs()
    }
}

/// Options common to the dataset loaders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DatasetOptions {
    /// Take every `stride`-th frame (at least 1).
    pub stride: usize,
    /// Stop after this many frames.
    pub max_frames: Option<usize>,
    /// Camera overriding `calibration.json` and the built-in intrinsics.
    pub camera: Option<Calibration>,
    /// Largest RGB/depth timestamp difference of an association, seconds.
    pub max_time_diff: f64,
    /// Frame rate of layouts without timestamps (Replica: seconds are frame numbers without
    /// it, i.e. 1 frame a second); TUM's frames carry theirs.
    pub fps: Option<f64>,
}

impl Default for DatasetOptions {
    fn default() -> Self {
        Self { stride: 1, max_frames: None, camera: None, max_time_diff: 0.02, fps: None }
    }
}

impl DatasetOptions {
    /// The indices of `n` frames this stride and frame limit keep.
    pub fn select(&self, n: usize) -> Vec<usize> {
        let stride = self.stride.max(1);
        (0..n).step_by(stride).take(self.max_frames.unwrap_or(usize::MAX)).collect()
    }
}

/// The contents of a `calibration.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Focal x.
    pub fx: f64,
    /// Focal y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Raw depth units per metre.
    #[serde(default = "default_depth_factor")]
    pub depth_factor: f64,
    /// Radial k1.
    #[serde(default)]
    pub k1: f64,
    /// Radial k2.
    #[serde(default)]
    pub k2: f64,
    /// Tangential p1.
    #[serde(default)]
    pub p1: f64,
    /// Tangential p2.
    #[serde(default)]
    pub p2: f64,
    /// Radial k3.
    #[serde(default)]
    pub k3: f64,
}

fn default_depth_factor() -> f64 {
    5000.0
}

impl Calibration {
    /// Intrinsics part.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics { width: self.width, height: self.height, fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy }
    }
    /// The camera with its distortion.
    pub fn camera(&self) -> Camera {
        let d = Distortion { k1: self.k1, k2: self.k2, p1: self.p1, p2: self.p2, k3: self.k3 };
        Camera { intrinsics: self.intrinsics(), distortion: (!d.is_zero()).then_some(d) }
    }
    /// From intrinsics without distortion.
    pub fn from_intrinsics(k: &Intrinsics, depth_factor: f64) -> Self {
        Self {
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            depth_factor,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }
    /// Reads a `calibration.json`.
    pub fn read(path: &Path) -> Result<Self, CoreError> {
        Self::parse(&crate::io::read_text(path, crate::io::FileKind::Config)?, path)
    }

    /// Parses the text of a `calibration.json` (`path` names it in errors) and checks it: the
    /// camera as [`Intrinsics::validate`] (bounded sizes, sane focal lengths), a positive finite
    /// depth factor and finite distortion coefficients.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CoreError> {
        let c: Calibration =
            serde_json::from_str(text).map_err(|e| CoreError::parse(path, e.line(), e.to_string()))?;
        c.intrinsics().validate().map_err(|e| CoreError::parse(path, 0, e.to_string()))?;
        if !(c.depth_factor > 0.0 && c.depth_factor.is_finite()) {
            return Err(CoreError::parse(path, 0, format!("depth_factor = {}: must be positive and finite", c.depth_factor)));
        }
        for (name, k) in [("k1", c.k1), ("k2", c.k2), ("p1", c.p1), ("p2", c.p2), ("k3", c.k3)] {
            if !k.is_finite() {
                return Err(CoreError::parse(path, 0, format!("{name} = {k}: must be finite")));
            }
        }
        Ok(c)
    }

    /// Writes a `calibration.json`, atomically.
    pub fn write(&self, path: &Path) -> Result<(), CoreError> {
        let text = serde_json::to_string_pretty(self).expect("serialisable");
        crate::io::write_bytes_atomically(path, text.as_bytes())
    }

    /// The TUM RGB-D intrinsics of a sequence family (`1`, `2` or `3` for fr1/fr2/fr3).
    pub fn tum_family(family: u32) -> Option<Self> {
        let base = |fx, fy, cx, cy| Calibration {
            width: 640,
            height: 480,
            fx,
            fy,
            cx,
            cy,
            depth_factor: 5000.0,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        match family {
            1 => Some(Calibration {
                k1: 0.2624,
                k2: -0.9531,
                p1: -0.0054,
                p2: 0.0026,
                k3: 1.1633,
                ..base(517.3, 516.5, 318.6, 255.3)
            }),
            2 => Some(base(520.9, 521.0, 325.1, 249.7)),
            3 => Some(base(535.4, 539.2, 320.1, 247.6)),
            _ => None,
        }
    }

    /// The Replica (NICE-SLAM) camera.
    pub fn replica() -> Self {
        Calibration {
            width: 1200,
            height: 680,
            fx: 600.0,
            fy: 600.0,
            cx: 599.5,
            cy: 339.5,
            depth_factor: 6553.5,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }
}

/// TUM family from a sequence folder name (`..._freiburg2_xyz` or `fr2`).
fn tum_family_of(path: &Path) -> Option<u32> {
    let name = path.file_name()?.to_string_lossy().to_lowercase();
    (1..=3).find(|f| name.contains(&format!("freiburg{f}")) || name.contains(&format!("fr{f}")))
}

fn read_text(path: &Path) -> Result<String, CoreError> {
    crate::io::read_text(path, crate::io::FileKind::List)
}

/// Parses the text of a `timestamp filename` list (`rgb.txt`, `depth.txt`); `path` names it in
/// errors. Timestamps must be finite and strictly increasing (a repeated or earlier timestamp
/// is an error naming its line), as TUM's lists are.
pub fn parse_file_list(text: &str, path: &Path) -> Result<Vec<(f64, String)>, CoreError> {
    let mut out: Vec<(f64, String)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let (Some(ts), Some(file), None) = (it.next(), it.next(), it.next()) else {
            return Err(CoreError::parse(path, i + 1, "expected 'timestamp filename'"));
        };
        let t: f64 = ts.parse().map_err(|_| CoreError::parse(path, i + 1, format!("'{ts}' is not a timestamp")))?;
        if !t.is_finite() {
            return Err(CoreError::parse(path, i + 1, format!("'{ts}' is not finite")));
        }
        if let Some((last, _)) = out.last()
            && !(t > *last)
        {
            return Err(CoreError::parse(path, i + 1, format!("timestamp {ts} does not increase (the previous line has {last})")));
        }
        out.push((t, file.to_string()));
    }
    Ok(out)
}

fn read_file_list(path: &Path) -> Result<Vec<(f64, String)>, CoreError> {
    parse_file_list(&read_text(path)?, path)
}

/// Checks before a run starts that every file of the sequence exists, so that a missing image
/// fails in the first second rather than after an hour of tracking.
fn check_files_exist(frames: &[FrameRef]) -> Result<(), CoreError> {
    for f in frames {
        for p in std::iter::once(&f.rgb).chain(f.depth.as_ref()) {
            if !p.is_file() {
                return Err(CoreError::dataset(p, format!("listed for the frame at t = {} s but not found", f.timestamp)));
            }
        }
    }
    Ok(())
}

/// Nearest entry of the sorted `stamps` to `t` within `max_diff` (the TUM tools' association:
/// an entry may be the nearest of several).
pub fn nearest_stamp(stamps: &[f64], t: f64, max_diff: f64) -> Option<usize> {
    let j = stamps.partition_point(|s| *s < t);
    [j.wrapping_sub(1), j]
        .into_iter()
        .filter_map(|k| stamps.get(k).map(|s| (k, (s - t).abs())))
        .filter(|&(_, d)| d <= max_diff)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

#[derive(Debug, Clone)]
struct FrameRef {
    timestamp: f64,
    rgb: PathBuf,
    depth: Option<PathBuf>,
    gt: Option<Se3>,
}

/// Loads frames shared by the TUM and Replica loaders.
#[derive(Debug, Clone)]
struct FrameStore {
    name: String,
    root: PathBuf,
    calibration: Calibration,
    frames: Vec<FrameRef>,
    has_depth: bool,
}

impl FrameStore {
    fn load(&self, index: usize) -> Result<Frame, CoreError> {
        let r = self.frames.get(index).ok_or_else(|| {
            CoreError::InvalidInput(format!("frame {index} out of range (dataset has {})", self.frames.len()))
        })?;
        let cam = self.calibration.camera();
        let k = cam.intrinsics;
        let check = |w: u32, h: u32, p: &Path| {
            if (w, h) != (k.width, k.height) {
                Err(CoreError::dataset(p, format!("image is {w}x{h}, the camera is {}x{}", k.width, k.height)))
            } else {
                Ok(())
            }
        };
        // Sizes from the headers first: a wrong-sized (or absurdly large) image is an error
        // before anything is decoded.
        let (w, h) = crate::image::image_size(&r.rgb)?;
        check(w, h, &r.rgb)?;
        let rgb = RgbImage::read(&r.rgb)?;
        let depth = match &r.depth {
            Some(p) => {
                let (w, h) = crate::image::image_size(p)?;
                check(w, h, p)?;
                let d = DepthImage::read_png16(p, self.calibration.depth_factor)?;
                Some(cam.undistort_depth(&d))
            }
            None => None,
        };
        Ok(Frame { index, timestamp: r.timestamp, rgb: cam.undistort_rgb(&rgb), depth, gt_world_from_camera: r.gt })
    }

    fn ground_truth(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for f in &self.frames {
            if let Some(g) = f.gt {
                t.push(f.timestamp, g);
            }
        }
        t
    }
}

macro_rules! impl_dataset_via_store {
    ($t:ty) => {
        impl Dataset for $t {
            fn name(&self) -> String {
                self.store.name.clone()
            }
            fn camera(&self) -> Intrinsics {
                self.store.calibration.intrinsics()
            }
            fn len(&self) -> usize {
                self.store.frames.len()
            }
            fn has_depth(&self) -> bool {
                self.store.has_depth
            }
            fn frame(&self, index: usize) -> Result<Frame, CoreError> {
                self.store.load(index)
            }
            fn ground_truth(&self) -> Result<Trajectory, CoreError> {
                Ok(self.store.ground_truth())
            }
        }
    };
}

/// A TUM RGB-D sequence folder (`rgb.txt`, optional `depth.txt` and `groundtruth.txt`).
#[derive(Debug, Clone)]
pub struct TumDataset {
    store: FrameStore,
}

impl TumDataset {
    /// Opens a sequence folder. Camera: `options.camera`, else `calibration.json`, else the
    /// fr1/fr2/fr3 intrinsics from the folder name.
    pub fn open(root: &Path, options: &DatasetOptions) -> Result<Self, CoreError> {
        let calib_path = root.join("calibration.json");
        let calibration = match (&options.camera, calib_path.exists()) {
            (Some(c), _) => *c,
            (None, true) => Calibration::read(&calib_path)?,
            (None, false) => tum_family_of(root).and_then(Calibration::tum_family).ok_or_else(|| {
                CoreError::dataset(root, "no calibration.json and the folder name names no freiburg1/2/3 family")
            })?,
        };
        let rgb_list = read_file_list(&root.join("rgb.txt"))?;
        if rgb_list.is_empty() {
            return Err(CoreError::dataset(&root.join("rgb.txt"), "lists no image"));
        }
        let depth_path = root.join("depth.txt");
        let depth_list = if depth_path.exists() { Some(read_file_list(&depth_path)?) } else { None };
        let gt_path = root.join("groundtruth.txt");
        let gt = if gt_path.exists() { Some(Trajectory::read_tum(&gt_path)?) } else { None };
        let depth_sorted = depth_list.clone().unwrap_or_default();
        let depth_stamps: Vec<f64> = depth_sorted.iter().map(|d| d.0).collect();

        let mut all = Vec::new();
        for (t, file) in &rgb_list {
            let depth = match &depth_list {
                Some(_) => match nearest_stamp(&depth_stamps, *t, options.max_time_diff) {
                    Some(j) => Some(root.join(&depth_sorted[j].1)),
                    None => continue,
                },
                None => None,
            };
            let gt_pose = gt.as_ref().and_then(|g| g.interpolate(*t, options.max_time_diff));
            all.push(FrameRef { timestamp: *t, rgb: root.join(file), depth, gt: gt_pose });
        }
        if all.is_empty() {
            return Err(CoreError::dataset(
                root,
                format!("no RGB image has a depth image within {} s", options.max_time_diff),
            ));
        }
        let frames: Vec<FrameRef> = options.select(all.len()).into_iter().map(|i| all[i].clone()).collect();
        check_files_exist(&frames)?;
        let name = root.file_name().map_or_else(|| "tum".into(), |n| n.to_string_lossy().into_owned());
        Ok(Self {
            store: FrameStore { name, root: root.to_path_buf(), calibration, frames, has_depth: depth_list.is_some() },
        })
    }

    /// The sequence folder.
    pub fn root(&self) -> &Path {
        &self.store.root
    }

    /// The calibration in use.
    pub fn calibration(&self) -> Calibration {
        self.store.calibration
    }
}

impl_dataset_via_store!(TumDataset);

/// A Replica sequence in the NICE-SLAM layout: `results/frame%06d.jpg`,
/// `results/depth%06d.png`, `traj.txt` (one row-major 4x4 camera-to-world a line).
/// Timestamps are frame numbers (seconds = index), as the layout has none, or index / `fps` with
/// [`DatasetOptions::fps`].
#[derive(Debug, Clone)]
pub struct ReplicaDataset {
    store: FrameStore,
}

impl ReplicaDataset {
    /// Opens a sequence folder (camera: `options.camera`, else `calibration.json`, else the
    /// standard Replica camera).
    pub fn open(root: &Path, options: &DatasetOptions) -> Result<Self, CoreError> {
        let calib_path = root.join("calibration.json");
        let calibration = match (&options.camera, calib_path.exists()) {
            (Some(c), _) => *c,
            (None, true) => Calibration::read(&calib_path)?,
            (None, false) => Calibration::replica(),
        };
        let traj_path = root.join("traj.txt");
        let mut poses = Vec::new();
        for (i, line) in read_text(&traj_path)?.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let v = parse_numbers(line, &traj_path, i + 1)?;
            if v.len() != 16 {
                return Err(CoreError::parse(&traj_path, i + 1, format!("expected 16 numbers, found {}", v.len())));
            }
            let m = DMat4::from_cols(
                DVec4::new(v[0], v[4], v[8], v[12]),
                DVec4::new(v[1], v[5], v[9], v[13]),
                DVec4::new(v[2], v[6], v[10], v[14]),
                DVec4::new(v[3], v[7], v[11], v[15]),
            );
            poses.push(Se3::from_matrix(m));
        }
        let results = root.join("results");
        let fps = options.fps.unwrap_or(1.0);
        if !(fps > 0.0 && fps.is_finite()) {
            return Err(CoreError::InvalidInput(format!("frame rate {fps}: must be positive and finite")));
        }
        let mut all = Vec::new();
        for (i, pose) in poses.iter().enumerate() {
            let rgb = results.join(format!("frame{i:06}.jpg"));
            let depth = results.join(format!("depth{i:06}.png"));
            if !rgb.exists() {
                return Err(CoreError::dataset(&rgb, format!("traj.txt has {} poses but this image is missing", poses.len())));
            }
            if !depth.exists() {
                return Err(CoreError::dataset(&depth, "depth image missing"));
            }
            all.push(FrameRef { timestamp: i as f64 / fps, rgb, depth: Some(depth), gt: Some(*pose) });
        }
        if all.is_empty() {
            return Err(CoreError::dataset(&traj_path, "no pose"));
        }
        let frames = options.select(all.len()).into_iter().map(|i| all[i].clone()).collect();
        let name = root.file_name().map_or_else(|| "replica".into(), |n| n.to_string_lossy().into_owned());
        Ok(Self { store: FrameStore { name, root: root.to_path_buf(), calibration, frames, has_depth: true } })
    }
}

impl_dataset_via_store!(ReplicaDataset);

/// Frames held in memory (the synthetic generator serves these).
#[derive(Debug, Clone)]
pub struct InMemoryDataset {
    /// Name for reports.
    pub name: String,
    /// Camera.
    pub intrinsics: Intrinsics,
    /// Frames.
    pub frames: Vec<Frame>,
}

impl Dataset for InMemoryDataset {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn camera(&self) -> Intrinsics {
        self.intrinsics
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn has_depth(&self) -> bool {
        self.frames.first().is_some_and(|f| f.depth.is_some())
    }
    fn frame(&self, index: usize) -> Result<Frame, CoreError> {
        self.frames
            .get(index)
            .cloned()
            .ok_or_else(|| CoreError::InvalidInput(format!("frame {index} out of range (dataset has {})", self.frames.len())))
    }
    fn ground_truth(&self) -> Result<Trajectory, CoreError> {
        let mut t = Trajectory::default();
        for f in &self.frames {
            if let Some(g) = f.gt_world_from_camera {
                t.push(f.timestamp, g);
            }
        }
        Ok(t)
    }
}

/// Largest relative depth spread within a block that [`Downscaled`] still averages (see
/// [`DepthImage::downsampled_edge_aware`]): 5%, about twice a Kinect v1's depth noise at 3 m
/// (Khoshelham and Elberink 2012: sigma about 1.4% of the depth there).
pub const DOWNSCALE_DEPTH_SPREAD: f32 = 0.05;

impl Frame {
    /// This frame at `1/factor` of its resolution: colour by area averaging, depth by
    /// edge-aware averaging ([`DepthImage::downsampled_edge_aware`] with
    /// [`DOWNSCALE_DEPTH_SPREAD`]); the camera becomes [`Intrinsics::downsampled`] (pixel
    /// centres kept). A size that is not a multiple of `factor` loses the remainder at the
    /// right and bottom edges. Factor 1 returns the frame unchanged.
    pub fn downscaled(self, factor: u32) -> Frame {
        if factor == 1 {
            return self;
        }
        Frame {
            rgb: self.rgb.downsampled(factor),
            depth: self.depth.map(|d| d.downsampled_edge_aware(factor, DOWNSCALE_DEPTH_SPREAD)),
            ..self
        }
    }
}

/// A downscaled camera must keep at least this many pixels in each direction.
pub const MIN_DOWNSCALED_SIZE: u32 = 16;

/// `camera` at `1/factor` ([`Intrinsics::downsampled`]), or an error naming the factor when it
/// is 0 or would leave fewer than [`MIN_DOWNSCALED_SIZE`] pixels in a direction.
pub fn downscaled_camera(camera: Intrinsics, factor: u32) -> Result<Intrinsics, CoreError> {
    let min = MIN_DOWNSCALED_SIZE;
    if !(factor >= 1 && camera.width / factor.max(1) >= min && camera.height / factor.max(1) >= min) {
        return Err(CoreError::InvalidInput(format!(
            "downscale factor {factor} for a {}x{} camera: it must be at least 1 and leave {min}x{min} pixels",
            camera.width, camera.height
        )));
    }
    Ok(camera.downsampled(factor))
}

/// Any dataset served at `1/factor` of its resolution ([`Frame::downscaled`]).
pub struct Downscaled<D> {
    inner: D,
    factor: u32,
}

impl<D: Dataset> Downscaled<D> {
    /// `inner` at `1/factor`; the factor must leave an image of at least 16x16 pixels.
    pub fn new(inner: D, factor: u32) -> Result<Self, CoreError> {
        downscaled_camera(inner.camera(), factor)?;
        Ok(Self { inner, factor })
    }

    /// The factor.
    pub fn factor(&self) -> u32 {
        self.factor
    }
}

impl<D: Dataset> Dataset for Downscaled<D> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn camera(&self) -> Intrinsics {
        self.inner.camera().downsampled(self.factor)
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn has_depth(&self) -> bool {
        self.inner.has_depth()
    }
    fn frame(&self, index: usize) -> Result<Frame, CoreError> {
        Ok(self.inner.frame(index)?.downscaled(self.factor))
    }
    fn ground_truth(&self) -> Result<Trajectory, CoreError> {
        self.inner.ground_truth()
    }
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        self.inner.skipped_inputs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    #[test]
    fn a_calibration_with_an_unknown_key_is_refused_naming_it() {
        let p = Path::new("cam/calibration.json");
        let ok = r#"{"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5}"#;
        assert_eq!(Calibration::parse(ok, p).unwrap().depth_factor, 5000.0);
        let typo = r#"{"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5,
            "depth_factr": 1000}"#;
        let e = Calibration::parse(typo, p).unwrap_err().to_string();
        assert!(e.starts_with("cam/calibration.json:2") && e.contains("depth_factr"), "{e}");
    }

    #[test]
    fn downscaled_datasets_halve_frames_and_camera() {
        let k = Intrinsics { width: 64, height: 48, fx: 50.0, fy: 50.0, cx: 31.5, cy: 23.5 };
        let mut rgb = RgbImage::new(64, 48);
        rgb.set(10, 6, [1.0, 1.0, 1.0]);
        let mut depth = DepthImage::new(64, 48);
        depth.data_mut().iter_mut().for_each(|d| *d = 2.0);
        depth.set(21, 11, 4.0); // an edge inside the block of half-resolution pixel (10, 5)
        let frame = Frame { index: 0, timestamp: 1.0, rgb, depth: Some(depth), gt_world_from_camera: Some(Se3::IDENTITY) };
        let inner = InMemoryDataset { name: "m".into(), intrinsics: k, frames: vec![frame] };
        let half = Downscaled::new(inner.clone(), 2).unwrap();
        assert_eq!(half.camera(), k.downsampled(2));
        let f = half.frame(0).unwrap();
        assert_eq!((f.rgb.width(), f.rgb.height()), (32, 24));
        assert_eq!(f.rgb.get(5, 3), [0.25, 0.25, 0.25]);
        let d = f.depth.unwrap();
        assert_eq!(d.get(10, 5), 0.0, "the block across the edge is dropped");
        assert_eq!(d.get(3, 3), 2.0);
        assert_eq!(half.ground_truth().unwrap().len(), 1);
        // Factor 1 is the identity; a factor leaving fewer than 16 pixels is refused, naming it.
        assert_eq!(Downscaled::new(inner.clone(), 1).unwrap().frame(0).unwrap().rgb, inner.frame(0).unwrap().rgb);
        let err = Downscaled::new(inner.clone(), 4).err().expect("12 px high").to_string();
        assert!(err.contains("factor 4"), "{err}");
        assert!(Downscaled::new(inner, 0).is_err());
    }

    fn write_tum(dir: &Path, rgb: &str, depth: &str, gt: &str, size: (u32, u32)) {
        fs::create_dir_all(dir.join("rgb")).unwrap();
        fs::create_dir_all(dir.join("depth")).unwrap();
        fs::write(dir.join("rgb.txt"), rgb).unwrap();
        fs::write(dir.join("depth.txt"), depth).unwrap();
        fs::write(dir.join("groundtruth.txt"), gt).unwrap();
        let k = Intrinsics { width: 8, height: 6, fx: 10.0, fy: 10.0, cx: 3.5, cy: 2.5 };
        Calibration::from_intrinsics(&k, 5000.0).write(&dir.join("calibration.json")).unwrap();
        RgbImage::new(size.0, size.1).write(&dir.join("rgb/0.png")).unwrap();
        RgbImage::new(size.0, size.1).write(&dir.join("rgb/1.png")).unwrap();
        DepthImage::new(size.0, size.1).write_png16(&dir.join("depth/0.png"), 5000.0).unwrap();
        RgbImage::new(size.0, size.1).write(&dir.join("depth/8bit.png")).unwrap();
    }

    const GT: &str = "0.9 0 0 0 0 0 0 1\n1.2 0.3 0 0 0 0 0 1\n";

    #[test]
    fn tum_associates_and_interpolates() {
        let d = tempfile::tempdir().unwrap();
        write_tum(d.path(), "1.0 rgb/0.png\n1.1 rgb/1.png\n", "1.005 depth/0.png\n1.2 depth/0.png\n", GT, (8, 6));
        let ds = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap();
        // 1.1 has no depth within 0.02 s: dropped.
        assert_eq!(ds.len(), 1);
        let f = ds.frame(0).unwrap();
        assert!((f.gt_world_from_camera.unwrap().translation.x - 0.1).abs() < 1e-12);
        assert!(f.depth.is_some());
    }

    #[test]
    fn tum_errors_name_file_and_line() {
        let d = tempfile::tempdir().unwrap();
        // Unparsable line.
        write_tum(d.path(), "1.0 rgb/0.png\nabc rgb/1.png\n", "1.0 depth/0.png\n", GT, (8, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("rgb.txt:2"), "{e}");
        // NaN in ground truth.
        write_tum(d.path(), "1.0 rgb/0.png\n", "1.0 depth/0.png\n", "1.0 nan 0 0 0 0 0 1\n", (8, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("groundtruth.txt:1"), "{e}");
        // Nothing associated.
        write_tum(d.path(), "1.0 rgb/0.png\n", "5.0 depth/0.png\n", GT, (8, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("no RGB image has a depth"), "{e}");
        // Missing file: found when the dataset is opened, before any frame is processed.
        write_tum(d.path(), "1.0 rgb/missing.png\n", "1.0 depth/0.png\n", GT, (8, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("missing.png") && e.contains("not found"), "{e}");
        // Unsorted and repeated timestamps name their line.
        write_tum(d.path(), "1.1 rgb/1.png\n1.0 rgb/0.png\n", "1.0 depth/0.png\n", GT, (8, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("rgb.txt:2") && e.contains("does not increase"), "{e}");
        write_tum(d.path(), "1.0 rgb/0.png\n", "1.0 depth/0.png\n1.0 depth/0.png\n", GT, (8, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("depth.txt:2") && e.contains("does not increase"), "{e}");
        // Wrong size.
        write_tum(d.path(), "1.0 rgb/0.png\n", "1.0 depth/0.png\n", GT, (9, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap().frame(0).unwrap_err().to_string();
        assert!(e.contains("0.png") && e.contains("9x6"), "{e}");
        // 8-bit depth.
        write_tum(d.path(), "1.0 rgb/0.png\n", "1.0 depth/8bit.png\n", GT, (8, 6));
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap().frame(0).unwrap_err().to_string();
        assert!(e.contains("8bit.png") && e.contains("16-bit"), "{e}");
        // Missing list.
        fs::remove_file(d.path().join("rgb.txt")).unwrap();
        let e = TumDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("rgb.txt"), "{e}");
    }

    #[test]
    fn tum_family_intrinsics_from_folder_name() {
        assert_eq!(tum_family_of(Path::new("/data/rgbd_dataset_freiburg2_xyz")), Some(2));
        let c = Calibration::tum_family(1).unwrap();
        assert!(c.camera().distortion.is_some());
        assert!(Calibration::tum_family(3).unwrap().camera().distortion.is_none());
    }

    #[test]
    fn replica_layout_loads() {
        let d = tempfile::tempdir().unwrap();
        let res = d.path().join("results");
        fs::create_dir_all(&res).unwrap();
        let k = Intrinsics { width: 8, height: 6, fx: 10.0, fy: 10.0, cx: 3.5, cy: 2.5 };
        let mut c = Calibration::from_intrinsics(&k, 6553.5);
        c.depth_factor = 6553.5;
        c.write(&d.path().join("calibration.json")).unwrap();
        let mut traj = String::new();
        for i in 0..3 {
            traj += &format!("1 0 0 {i} 0 1 0 0 0 0 1 0 0 0 0 1\n");
            RgbImage::new(8, 6).write(&res.join(format!("frame{i:06}.jpg"))).unwrap();
            let mut dimg = DepthImage::new(8, 6);
            dimg.set(1, 1, 2.0);
            dimg.write_png16(&res.join(format!("depth{i:06}.png")), 6553.5).unwrap();
        }
        fs::write(d.path().join("traj.txt"), &traj).unwrap();
        let ds = ReplicaDataset::open(d.path(), &DatasetOptions { stride: 2, ..Default::default() }).unwrap();
        assert_eq!(ds.len(), 2);
        let f = ds.frame(1).unwrap();
        assert_eq!(f.gt_world_from_camera.unwrap().translation.x, 2.0);
        assert!((f.depth.unwrap().get(1, 1) - 2.0).abs() < 1e-3);
        fs::write(d.path().join("traj.txt"), "1 0 0\n").unwrap();
        let e = ReplicaDataset::open(d.path(), &DatasetOptions::default()).unwrap_err().to_string();
        assert!(e.contains("traj.txt:1"), "{e}");
    }
}
