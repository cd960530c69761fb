//! A bag as a [`Dataset`]: one index pass over the container picks the frames (colour paired
//! with the nearest depth by header stamp, as the TUM tools associate their lists), reads the
//! camera and the ground truth; frames are then decoded from a second, streaming pass in the
//! order the session asks for them.

use crate::msgs::{CameraInfoMsg, CompressedImageMsg, ImageMsg, PixelError, PoseKind, Stamp, colour_from_compressed, colour_from_raw, depth_from_compressed, depth_from_raw};
use crate::storage::{BagFiles, MessageStream, RawMessage, TopicInfo, locate, topics};
use crate::wire::{Encoding, Wire};
use crate::BagError;
use glam::{DQuat, DVec3};
use motiongs_core::{Calibration, CoreError, Dataset, DatasetOptions, Frame, Intrinsics, Se3, SkippedInput, So3, Trajectory, nearest_stamp};
use std::path::{Path, PathBuf};
use std::collections::HashMap;
use std::sync::Mutex;

/// Which topics a bag's frames come from, and how they are paired.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BagOptions {
    /// Colour images (`sensor_msgs/Image` or `CompressedImage`); automatic when the bag holds
    /// one image topic whose name does not say `depth`.
    pub rgb_topic: Option<String>,
    /// Depth images; automatic when the bag holds one image topic whose name says `depth`.
    pub depth_topic: Option<String>,
    /// `sensor_msgs/CameraInfo`; automatic when there is one, or one beside the colour topic.
    pub camera_info_topic: Option<String>,
    /// Ground truth: `geometry_msgs/PoseStamped`, `nav_msgs/Odometry` or a TF topic (with
    /// [`BagOptions::gt_frames`]); automatic when the bag holds one PoseStamped or Odometry topic.
    pub gt_topic: Option<String>,
    /// The parent and child frames of the ground-truth transform on a TF topic (`/tf` when
    /// no topic is named): the camera's pose in the world.
    pub gt_frames: Option<(String, String)>,
    /// Read depth (RGB-D); without it colour frames are served alone.
    pub with_depth: bool,
    /// Stride, frame limit, pairing tolerance and a camera overriding the bag's CameraInfo.
    pub dataset: DatasetOptions,
}

/// Which of the two image message types a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ImageKind {
    Raw,
    Compressed,
}

fn image_kind(t: &TopicInfo) -> Option<ImageKind> {
    match t.msg_type.as_str() {
        "sensor_msgs/Image" => Some(ImageKind::Raw),
        "sensor_msgs/CompressedImage" => Some(ImageKind::Compressed),
        _ => None,
    }
}

fn pose_kind(t: &TopicInfo) -> Option<PoseKind> {
    match t.msg_type.as_str() {
        "geometry_msgs/PoseStamped" => Some(PoseKind::PoseStamped),
        "nav_msgs/Odometry" => Some(PoseKind::Odometry),
        "tf2_msgs/TFMessage" | "tf/tfMessage" => Some(PoseKind::Tf),
        _ => None,
    }
}

/// The topics chosen, as indices into the bag's topics.
#[derive(Debug, Clone, Copy)]
struct Chosen {
    rgb: usize,
    depth: Option<usize>,
    camera_info: Option<usize>,
    gt: Option<usize>,
}

fn listing(topics: &[TopicInfo], keep: impl Fn(&TopicInfo) -> bool) -> String {
    let names: Vec<String> = topics.iter().filter(|t| keep(t)).map(|t| format!("{} ({})", t.name, t.msg_type)).collect();
    if names.is_empty() { "none".into() } else { names.join(", ") }
}

/// The topic named `name`, checked to be of a type `ok` accepts.
fn named(topics: &[TopicInfo], name: &str, what: &str, ok: impl Fn(&TopicInfo) -> bool) -> Result<usize, BagError> {
    let i = topics.iter().position(|t| t.name == name).ok_or_else(|| BagError::Topics(format!("{what} topic {name} is not in the bag; its topics: {}", listing(topics, |_| true))))?;
    if !ok(&topics[i]) {
        return Err(BagError::Topics(format!("{what} topic {name} carries {}, not a {what} message type", topics[i].msg_type)));
    }
    Ok(i)
}

/// The one topic `ok` accepts, or an error that lists the candidates and the flag to choose.
fn only(topics: &[TopicInfo], what: &str, flag: &str, ok: impl Fn(&TopicInfo) -> bool) -> Result<Option<usize>, BagError> {
    let found: Vec<usize> = (0..topics.len()).filter(|&i| ok(&topics[i])).collect();
    match found.as_slice() {
        [] => Ok(None),
        [i] => Ok(Some(*i)),
        _ => Err(BagError::Topics(format!("several {what} topics: {}; choose one with {flag}", listing(topics, ok)))),
    }
}

fn says_depth(t: &TopicInfo) -> bool {
    t.name.to_ascii_lowercase().contains("depth")
}

/// The topic's namespace: `/camera/rgb` of `/camera/rgb/image_color`.
fn namespace(name: &str) -> &str {
    name.rsplit_once('/').map_or("", |(ns, _)| ns)
}

fn choose(topics: &[TopicInfo], o: &BagOptions) -> Result<Chosen, BagError> {
    let is_image = |t: &TopicInfo| image_kind(t).is_some();
    let rgb = match &o.rgb_topic {
        Some(n) => named(topics, n, "colour", is_image)?,
        None => only(topics, "colour image", "--rgb-topic", |t| is_image(t) && !says_depth(t))?
            .ok_or_else(|| BagError::Topics(format!("no colour image topic (an Image or CompressedImage topic whose name does not say depth); the bag's topics: {}", listing(topics, |_| true))))?,
    };
    let depth = match (&o.depth_topic, o.with_depth) {
        (_, false) => None,
        (Some(n), true) => Some(named(topics, n, "depth", is_image)?),
        (None, true) => Some(only(topics, "depth image", "--depth-topic", |t| is_image(t) && says_depth(t))?.ok_or_else(|| {
            BagError::Topics(format!("RGB-D needs a depth topic and none was found (an image topic whose name says depth); image topics: {}; name one with --depth-topic or run monocular", listing(topics, is_image)))
        })?),
    };
    let is_info = |t: &TopicInfo| t.msg_type == "sensor_msgs/CameraInfo";
    let camera_info = match &o.camera_info_topic {
        Some(n) => Some(named(topics, n, "camera info", is_info)?),
        None => {
            let infos: Vec<usize> = (0..topics.len()).filter(|&i| is_info(&topics[i])).collect();
            let beside: Vec<usize> = infos.iter().copied().filter(|&i| namespace(&topics[i].name) == namespace(&topics[rgb].name)).collect();
            match (infos.as_slice(), beside.as_slice()) {
                ([], _) => None,
                ([i], _) | (_, [i]) => Some(*i),
                _ => return Err(BagError::Topics(format!("several CameraInfo topics: {}; choose one with --camera-info-topic", listing(topics, is_info)))),
            }
        }
    };
    let gt = match (&o.gt_topic, &o.gt_frames) {
        (Some(n), _) => Some(named(topics, n, "ground-truth", |t| pose_kind(t).is_some())?),
        (None, Some(_)) => Some(named(topics, "/tf", "ground-truth", |t| pose_kind(t) == Some(PoseKind::Tf))?),
        (None, None) => only(topics, "ground-truth pose", "--gt-topic", |t| matches!(pose_kind(t), Some(PoseKind::PoseStamped | PoseKind::Odometry)))?,
    };
    if let Some(g) = gt
        && pose_kind(&topics[g]) == Some(PoseKind::Tf)
        && o.gt_frames.is_none()
    {
        return Err(BagError::Topics(format!("ground truth from the TF topic {} needs the parent and child frames (--gt-frames PARENT,CHILD)", topics[g].name)));
    }
    Ok(Chosen { rgb, depth, camera_info, gt })
}

/// The camera of a CameraInfo message: K's pinhole and D's distortion for the models the core
/// camera has (Brown-Conrady with k1, k2, p1, p2, k3).
pub fn camera_from_info(info: &CameraInfoMsg) -> Result<Calibration, String> {
    let k = &info.k;
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(format!("K = {k:?} is not a pinhole matrix without skew (fx 0 cx; 0 fy cy; 0 0 1)"));
    }
    let d = &info.d;
    let coeff = |i: usize| d.get(i).copied().unwrap_or(0.0);
    let all_zero = d.iter().all(|x| *x == 0.0);
    match info.distortion_model.as_str() {
        _ if all_zero => {}
        "plumb_bob" if d.len() <= 5 => {}
        "rational_polynomial" if d.len() <= 8 && d.iter().skip(5).all(|x| *x == 0.0) => {}
        "rational_polynomial" => return Err(format!("distortion model rational_polynomial with k4..k6 = {:?}: the camera model has k1, k2, p1, p2, k3 only", &d[5.min(d.len())..])),
        other => return Err(format!("distortion model '{other}' with D = {d:?} (supported: plumb_bob, and rational_polynomial with k4..k6 = 0)")),
    }
    let c = Calibration {
        width: info.width,
        height: info.height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        depth_factor: crate::msgs::DEPTH_UNITS_PER_METRE_16U,
        k1: coeff(0),
        k2: coeff(1),
        p1: coeff(2),
        p2: coeff(3),
        k3: coeff(4),
    };
    c.intrinsics().validate().map_err(|e| e.to_string())?;
    Ok(c)
}

/// One frame of the bag: its colour and depth messages (indices among their topic's).
#[derive(Debug, Clone)]
struct FrameRef {
    timestamp: f64,
    rgb: u64,
    depth: Option<u64>,
    gt: Option<Se3>,
}

/// The header stamp of an Image or CompressedImage message (both open with the header).
fn header_stamp(data: &[u8], encoding: Encoding) -> Result<Stamp, crate::wire::WireError> {
    Ok(crate::msgs::header(&mut Wire::new(data, encoding)?)?.stamp)
}

/// A ROS bag (MCAP, SQLite or ROS 1) as a [`Dataset`].
pub struct BagDataset {
    name: String,
    bag: BagFiles,
    topics: Vec<TopicInfo>,
    chosen: Chosen,
    calibration: Calibration,
    frames: Vec<FrameRef>,
    /// The last frame that needs each colour and depth message (`(topic, index)`).
    last_use: HashMap<(usize, u64), usize>,
    skipped: Vec<SkippedInput>,
    /// The streaming pass that serves frames, kept between calls (frames are asked for in order).
    cursor: Mutex<Option<Cursor>>,
}

impl std::fmt::Debug for BagDataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagDataset").field("name", &self.name).field("files", &self.bag.files).field("frames", &self.frames.len()).finish()
    }
}

/// What the index pass found.
#[derive(Default)]
struct Index {
    rgb: Vec<(f64, u64)>,
    depth: Vec<(f64, u64)>,
    info: Option<CameraInfoMsg>,
    gt: Vec<(f64, Se3)>,
}

fn message_error(topic: &TopicInfo, index: u64, detail: impl std::fmt::Display) -> BagError {
    BagError::Message { topic: topic.name.clone(), index, detail: detail.to_string() }
}

impl BagDataset {
    /// Opens the bag at `path` (a `.mcap`, `.db3` or `.bag` file, or a ROS 2 bag folder).
    pub fn open(path: &Path, options: &BagOptions) -> Result<Self, BagError> {
        let bag = locate(path)?;
        let topics = topics(&bag)?;
        let chosen = choose(&topics, options)?;
        let index = index_pass(&bag, &topics, &chosen, options)?;
        let calibration = match (&options.dataset.camera, &index.info) {
            (Some(c), _) => *c,
            (None, Some(info)) => camera_from_info(info).map_err(|e| BagError::Camera(format!("{}: {e}", topics[chosen.camera_info.expect("info read from the topic")].name)))?,
            (None, None) => {
                return Err(BagError::Camera(match chosen.camera_info {
                    Some(t) => format!("the camera info topic {} holds no message", topics[t].name),
                    None => format!("the bag has no sensor_msgs/CameraInfo topic (topics: {}); a camera is needed", listing(&topics, |_| true)),
                }));
            }
        };
        let mut ground_truth = Trajectory::default();
        let mut gt = index.gt;
        gt.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (t, pose) in gt {
            // Repeated stamps (a pose published twice) keep the first.
            if ground_truth.stamps.last().is_none_or(|&last| t > last) {
                ground_truth.push(t, pose);
            }
        }
        let tol = options.dataset.max_time_diff;
        let mut depth = index.depth;
        depth.sort_by(|a, b| a.0.total_cmp(&b.0));
        let depth_stamps: Vec<f64> = depth.iter().map(|d| d.0).collect();
        let mut used = vec![false; depth.len()];
        let mut skipped = Vec::new();
        let mut all = Vec::new();
        let mut last = f64::NEG_INFINITY;
        for &(t, i) in &index.rgb {
            let name = format!("{} #{i} (t = {t} s)", topics[chosen.rgb].name);
            if !(t > last) {
                skipped.push(SkippedInput { name, reason: format!("its stamp does not increase (the previous colour image has {last})") });
                continue;
            }
            last = t;
            let d = match chosen.depth {
                None => None,
                Some(_) => match nearest_stamp(&depth_stamps, t, tol) {
                    Some(j) => {
                        used[j] = true;
                        Some(depth[j].1)
                    }
                    None => {
                        skipped.push(SkippedInput { name, reason: format!("no depth image within {tol} s") });
                        continue;
                    }
                },
            };
            all.push(FrameRef { timestamp: t, rgb: i, depth: d, gt: ground_truth.interpolate(t, tol) });
        }
        if let Some(dt) = chosen.depth {
            for &(t, i) in depth.iter().zip(&used).filter(|(_, u)| !**u).map(|(d, _)| d) {
                skipped.push(SkippedInput { name: format!("{} #{i} (t = {t} s)", topics[dt].name), reason: format!("no colour image within {tol} s is nearest to it") });
            }
        }
        if all.is_empty() {
            return Err(BagError::Topics(match chosen.depth {
                Some(d) => format!("no colour image on {} has a depth image on {} within {tol} s", topics[chosen.rgb].name, topics[d].name),
                None => format!("no message on the colour topic {}", topics[chosen.rgb].name),
            }));
        }
        let frames: Vec<FrameRef> = options.dataset.select(all.len()).into_iter().map(|i| all[i].clone()).collect();
        let mut last_use = HashMap::new();
        for (i, f) in frames.iter().enumerate() {
            last_use.insert((chosen.rgb, f.rgb), i);
            if let Some((t, d)) = chosen.depth.zip(f.depth) {
                last_use.insert((t, d), i);
            }
        }
        let name = path.file_stem().map_or_else(|| "bag".into(), |n| n.to_string_lossy().into_owned());
        Ok(Self { name, bag, topics, chosen, calibration, frames, last_use, skipped, cursor: Mutex::new(None) })
    }

    /// The calibration in use (from CameraInfo, or the override).
    pub fn calibration(&self) -> Calibration {
        self.calibration
    }

    /// The files read.
    pub fn files(&self) -> &[PathBuf] {
        &self.bag.files
    }

    /// The topics the frames come from: colour, depth, camera info, ground truth.
    pub fn chosen_topics(&self) -> [Option<&str>; 4] {
        let name = |i: Option<usize>| i.map(|i| self.topics[i].name.as_str());
        [name(Some(self.chosen.rgb)), name(self.chosen.depth), name(self.chosen.camera_info), name(self.chosen.gt)]
    }

    fn load(&self, index: usize) -> Result<Frame, BagError> {
        let r = self.frames.get(index).ok_or_else(|| BagError::Topics(format!("frame {index} out of range (the bag has {})", self.frames.len())))?;
        let mut guard = self.cursor.lock().map_err(|_| BagError::Topics("a previous frame's reader panicked".into()))?;
        let reopen = guard.as_ref().is_none_or(|c| !c.can_reach((self.chosen.rgb, r.rgb)) || r.depth.zip(self.chosen.depth).is_some_and(|(d, t)| !c.can_reach((t, d))));
        if reopen {
            *guard = Some(Cursor::open(&self.bag, &self.topics, &self.chosen));
        }
        let cursor = guard.as_mut().expect("opened above");
        let (rgb, depth) = match (self.chosen.depth, r.depth) {
            (Some(t), Some(d)) => {
                let [rgb, depth] = cursor.fetch([(self.chosen.rgb, r.rgb), (t, d)], index, &self.last_use, &self.topics)?;
                (rgb, Some((t, depth)))
            }
            _ => {
                let [rgb] = cursor.fetch([(self.chosen.rgb, r.rgb)], index, &self.last_use, &self.topics)?;
                (rgb, None)
            }
        };
        let cam = self.calibration.camera();
        let size = (self.calibration.width, self.calibration.height);
        let px = |t: usize, m: &RawMessage, e: PixelError| message_error(&self.topics[t], m.index, e);
        let wire = |t: usize, m: &RawMessage, e: crate::wire::WireError| message_error(&self.topics[t], m.index, e);
        let rt = &self.topics[self.chosen.rgb];
        let colour = match image_kind(rt).expect("an image topic") {
            ImageKind::Raw => colour_from_raw(&ImageMsg::decode(&rgb.data, rt.encoding).map_err(|e| wire(self.chosen.rgb, &rgb, e))?, size),
            ImageKind::Compressed => colour_from_compressed(&CompressedImageMsg::decode(&rgb.data, rt.encoding).map_err(|e| wire(self.chosen.rgb, &rgb, e))?, size),
        }
        .map_err(|e| px(self.chosen.rgb, &rgb, e))?;
        let depth = match depth {
            None => None,
            Some((t, m)) => {
                let dt = &self.topics[t];
                let d = match image_kind(dt).expect("an image topic") {
                    ImageKind::Raw => depth_from_raw(&ImageMsg::decode(&m.data, dt.encoding).map_err(|e| wire(t, &m, e))?, size),
                    ImageKind::Compressed => depth_from_compressed(&CompressedImageMsg::decode(&m.data, dt.encoding).map_err(|e| wire(t, &m, e))?, size),
                }
                .map_err(|e| px(t, &m, e))?;
                Some(cam.undistort_depth(&d))
            }
        };
        Ok(Frame { index, timestamp: r.timestamp, rgb: cam.undistort_rgb(&colour), depth, gt_world_from_camera: r.gt })
    }
}

/// The index pass: stamps of every colour and depth message, the first CameraInfo, the poses.
fn index_pass(bag: &BagFiles, topics: &[TopicInfo], c: &Chosen, o: &BagOptions) -> Result<Index, BagError> {
    let mut wanted = vec![false; topics.len()];
    for t in [Some(c.rgb), c.depth, c.camera_info, c.gt].into_iter().flatten() {
        wanted[t] = true;
    }
    let mut stream = MessageStream::open(bag, topics, &wanted);
    let mut index = Index::default();
    while let Some(m) = stream.next_message() {
        let m = m?;
        let t = &topics[m.topic];
        if m.topic == c.rgb || Some(m.topic) == c.depth {
            let stamp = header_stamp(&m.data, t.encoding).map_err(|e| message_error(t, m.index, e))?.seconds();
            let list = if m.topic == c.rgb { &mut index.rgb } else { &mut index.depth };
            list.push((stamp, m.index));
        } else if Some(m.topic) == c.camera_info {
            if index.info.is_none() {
                index.info = Some(CameraInfoMsg::decode(&m.data, t.encoding).map_err(|e| message_error(t, m.index, e))?);
            }
        } else if Some(m.topic) == c.gt {
            let kind = pose_kind(t).expect("a pose topic");
            for p in kind.decode(&m.data, t.encoding).map_err(|e| message_error(t, m.index, e))? {
                if let Some((parent, child)) = &o.gt_frames
                    && kind == PoseKind::Tf
                    && !(same_frame(p.parent, parent) && same_frame(p.child, child))
                {
                    continue;
                }
                let [x, y, z, w] = p.rotation_xyzw;
                let rotation = So3::from_quat(DQuat::from_xyzw(x, y, z, w)).ok_or_else(|| message_error(t, m.index, "a zero or non-finite quaternion"))?;
                let [tx, ty, tz] = p.translation;
                if !(tx.abs() <= motiongs_core::io::MAX_POSITION_M && ty.abs() <= motiongs_core::io::MAX_POSITION_M && tz.abs() <= motiongs_core::io::MAX_POSITION_M) {
                    return Err(message_error(t, m.index, format!("position {:?} is not finite or beyond {:e} m", p.translation, motiongs_core::io::MAX_POSITION_M)));
                }
                index.gt.push((p.stamp.seconds(), Se3::new(rotation, DVec3::new(tx, ty, tz))));
            }
        }
    }
    Ok(index)
}

/// TF frame names with and without ROS 1's leading slash.
fn same_frame(a: &str, b: &str) -> bool {
    a.trim_start_matches('/') == b.trim_start_matches('/')
}

/// The streaming pass behind [`BagDataset::frame`], over the colour and depth topics: a
/// message read ahead is kept while a frame still to be served needs it (colour and depth
/// arrive in recording order, which may lag one topic behind the other, and a depth image may
/// pair with two colour images), so what it holds is the topics' skew, not the bag.
struct Cursor {
    stream: MessageStream,
    /// Messages read so far of each topic (the next index the stream gives).
    read: Vec<u64>,
    kept: HashMap<(usize, u64), RawMessage>,
}

impl Cursor {
    fn open(bag: &BagFiles, topics: &[TopicInfo], c: &Chosen) -> Self {
        let mut wanted = vec![false; topics.len()];
        wanted[c.rgb] = true;
        if let Some(d) = c.depth {
            wanted[d] = true;
        }
        Self { stream: MessageStream::open(bag, topics, &wanted), read: vec![0; topics.len()], kept: HashMap::new() }
    }

    /// Whether message `key` is kept or still ahead.
    fn can_reach(&self, key: (usize, u64)) -> bool {
        key.1 >= self.read[key.0] || self.kept.contains_key(&key)
    }

    /// The messages `keys` (each kept or ahead: see [`Cursor::can_reach`]), reading ahead and
    /// keeping what `last_use` says frame `frame` or a later one needs; then drops what only
    /// frames before `frame + 1` needed.
    fn fetch<const N: usize>(&mut self, keys: [(usize, u64); N], frame: usize, last_use: &HashMap<(usize, u64), usize>, topics: &[TopicInfo]) -> Result<[RawMessage; N], BagError> {
        while let Some(&(t, i)) = keys.iter().find(|k| !self.kept.contains_key(k)) {
            if i < self.read[t] {
                return Err(message_error(&topics[t], i, "passed by the stream (internal: the cursor should have been reopened)"));
            }
            let m = self.stream.next_message().ok_or_else(|| message_error(&topics[t], i, "the bag ended before this message (was it changed since it was opened?)"))??;
            self.read[m.topic] = m.index + 1;
            if last_use.get(&(m.topic, m.index)).is_some_and(|&f| f >= frame) {
                self.kept.insert((m.topic, m.index), m);
            }
        }
        let out = keys.map(|k| self.kept[&k].clone());
        self.kept.retain(|k, _| last_use.get(k).is_some_and(|&f| f > frame));
        Ok(out)
    }
}

impl Dataset for BagDataset {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn camera(&self) -> Intrinsics {
        self.calibration.intrinsics()
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn has_depth(&self) -> bool {
        self.chosen.depth.is_some()
    }
    fn frame(&self, index: usize) -> Result<Frame, CoreError> {
        self.load(index).map_err(|e| CoreError::Dataset { path: self.bag.files[0].clone(), message: e.to_string() })
    }
    /// The ground truth at the frames' stamps (interpolated, as a TUM folder gives it).
    fn ground_truth(&self) -> Result<Trajectory, CoreError> {
        let mut t = Trajectory::default();
        for f in &self.frames {
            if let Some(g) = f.gt {
                t.push(f.timestamp, g);
            }
        }
        Ok(t)
    }
    fn skipped_inputs(&self) -> Vec<SkippedInput> {
        self.skipped.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(model: &str, d: Vec<f64>) -> CameraInfoMsg {
        CameraInfoMsg { height: 480, width: 640, distortion_model: model.into(), d, k: [517.3, 0.0, 318.6, 0.0, 516.5, 255.3, 0.0, 0.0, 1.0] }
    }

    #[test]
    fn camera_info_models_the_camera_has_and_clear_errors_for_the_rest() {
        let c = camera_from_info(&info("plumb_bob", vec![0.2624, -0.9531, -0.0054, 0.0026, 1.1633])).unwrap();
        assert_eq!((c.fx, c.fy, c.cx, c.cy, c.k1, c.p2, c.k3), (517.3, 516.5, 318.6, 255.3, 0.2624, 0.0026, 1.1633));
        assert!(camera_from_info(&info("rational_polynomial", vec![0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])).is_ok());
        let e = camera_from_info(&info("rational_polynomial", vec![0.1, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0])).unwrap_err();
        assert!(e.contains("k4..k6"), "{e}");
        let e = camera_from_info(&info("equidistant", vec![0.1, 0.0, 0.0, 0.0])).unwrap_err();
        assert!(e.contains("equidistant"), "{e}");
        // An all-zero D is no distortion whatever the model says.
        assert!(camera_from_info(&info("equidistant", vec![0.0; 4])).is_ok());
        let mut skewed = info("plumb_bob", vec![]);
        skewed.k[1] = 0.5;
        assert!(camera_from_info(&skewed).unwrap_err().contains("skew"));
        let mut empty = info("", vec![]);
        empty.k[0] = 0.0;
        assert!(camera_from_info(&empty).is_err(), "a zero focal length");
    }

    #[test]
    fn topic_choice_by_type_and_name() {
        let t = |name: &str, ty: &str| TopicInfo { name: name.into(), msg_type: ty.into(), encoding: Encoding::Cdr, count: Some(1) };
        let topics = vec![
            t("/camera/rgb/image_color", "sensor_msgs/Image"),
            t("/camera/depth/image", "sensor_msgs/Image"),
            t("/camera/rgb/camera_info", "sensor_msgs/CameraInfo"),
            t("/camera/depth/camera_info", "sensor_msgs/CameraInfo"),
            t("/tf", "tf2_msgs/TFMessage"),
        ];
        let o = BagOptions { with_depth: true, ..BagOptions::default() };
        let c = choose(&topics, &o).unwrap();
        assert_eq!((c.rgb, c.depth, c.camera_info, c.gt), (0, Some(1), Some(2), None), "the CameraInfo beside the colour topic; TF only when asked");
        let mut two = topics.clone();
        two.push(t("/camera/ir/image", "sensor_msgs/CompressedImage"));
        let e = choose(&two, &o).unwrap_err().to_string();
        assert!(e.contains("--rgb-topic") && e.contains("/camera/ir/image") && e.contains("/camera/rgb/image_color"), "{e}");
        let with_tf = BagOptions { gt_frames: Some(("world".into(), "kinect".into())), ..o.clone() };
        assert_eq!(choose(&topics, &with_tf).unwrap().gt, Some(4));
        let mono = choose(&topics[..1], &BagOptions::default()).unwrap();
        assert_eq!((mono.depth, mono.camera_info), (None, None));
        assert!(choose(&topics[..1], &o).unwrap_err().to_string().contains("--depth-topic"));
    }
}
