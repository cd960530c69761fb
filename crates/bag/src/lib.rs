//! ROS bags as MotionGS datasets: ROS 2 MCAP (the default storage since Iron) and SQLite
//! (`.db3`) bags, and ROS 1 `.bag` files, read into the frames a TUM folder gives.
//!
//! ## Conventions
//! - Frames: colour (`sensor_msgs/Image` or `CompressedImage`) paired with the depth image
//!   nearest in header stamp within [`motiongs_core::DatasetOptions::max_time_diff`], as the
//!   TUM tools associate `rgb.txt` and `depth.txt`; timestamps are the colour header stamps in
//!   seconds, read as the decimal `sec.nanosec` (so a bag written from a TUM folder gives its
//!   timestamps to the bit).
//! - Depth: 16-bit images in millimetres (REP 118), `32FC1` in metres; 0, NaN and infinities
//!   are no depth.
//! - Camera: the first `sensor_msgs/CameraInfo` (K and the plumb_bob distortion; frames are
//!   served undistorted, as from a folder).
//! - Ground truth: `geometry_msgs/PoseStamped`, `nav_msgs/Odometry` or the TF transform
//!   between two named frames, read as the camera's pose in the world (`world_from_camera`,
//!   translation in metres) and interpolated at each frame's stamp.
//!
//! ## Reading
//! [`BagDataset::open`] makes one pass over the container for the stamps, the camera and the
//! ground truth (about 100 bytes a frame are kept), then frames are decoded from a second,
//! streaming pass as the session asks for them; a reader thread keeps
//! [`storage::READ_AHEAD`] messages ahead. Neither pass holds more than a few frames' messages,
//! whatever the bag's length. The index pass needs the whole file, so a bag that a recorder is
//! still writing is not followed: record, then run.
//!
//! ## Example
//! ```no_run
//! use motiongs_bag::{BagDataset, BagOptions};
//! use motiongs_core::Dataset;
//! let options = BagOptions { with_depth: true, ..BagOptions::default() };
//! let bag = BagDataset::open(std::path::Path::new("recording.mcap"), &options)?;
//! println!("{} frames from {:?}", bag.len(), bag.chosen_topics());
//! let first = bag.frame(0)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod dataset;
pub mod msgs;
pub mod storage;
pub mod wire;

pub use dataset::{BagDataset, BagOptions, camera_from_info};
pub use storage::{Storage, TopicInfo, recognise};

use std::path::{Path, PathBuf};

/// What can go wrong reading a bag.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file cannot be read.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        error: std::io::Error,
    },
    /// The container is not what its name says, or is corrupt or truncated.
    #[error("{path}: {message}")]
    Container {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A message that does not decode as its topic's type, or an image the frames cannot use.
    #[error("topic {topic}, message {index}: {detail}")]
    Message {
        /// The topic.
        topic: String,
        /// Index of the message among its topic's, from 0.
        index: u64,
        /// What is wrong.
        detail: String,
    },
    /// Topic selection: a topic missing, of the wrong type, or a choice that needs a flag.
    #[error("{0}")]
    Topics(String),
    /// No usable camera.
    #[error("camera: {0}")]
    Camera(String),
}

impl BagError {
    pub(crate) fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), error }
    }
    pub(crate) fn container(path: &Path, message: impl Into<String>) -> Self {
        Self::Container { path: path.to_path_buf(), message: message.into() }
    }
}
