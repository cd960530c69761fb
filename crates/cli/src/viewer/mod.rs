//! Rerun recordings of a run (`--rerun FILE.rrd`, `--rerun-connect [ADDR]`).
//!
//! Entity paths (world = the first camera's frame, OpenCV axes: x right, y down, z forward):
//! - `world/camera`: the camera pose of each tracked frame (`Transform3D`, camera to world);
//! - `world/camera/image`: its pinhole, and `world/camera/image/rgb` the input image of every
//!   frame;
//! - `world/trajectory`: the tracked positions so far (`LineStrips3D`);
//! - `world/map`: the Gaussian centres with their colours, at each new information keyframe;
//! - `rendered/rgb` and `rendered/depth`: the map rendered from each information keyframe.
//!
//! Timelines: `frame` (the frame index) and `time` (the frame's timestamp, seconds). A blueprint
//! opens the 3D map beside the input and the rendered views.
//!
//! The recorder needs the Rerun SDK, behind the cargo feature `rerun` (off by default: the SDK
//! is some 300 crates and triples a fresh build). Without it the flags are still accepted by the
//! parser, and a run that asks for a recording is refused before it starts, saying how to build
//! a `motiongs` that records.

/// Where a recording goes.
#[derive(Debug, Clone)]
pub enum Sink {
    /// An `.rrd` file.
    File(std::path::PathBuf),
    /// A running viewer (gRPC address; `None`: the viewer's default on this machine).
    Connect(Option<String>),
}

#[cfg(feature = "rerun")]
mod recording;
#[cfg(feature = "rerun")]
pub use recording::Recorder;

#[cfg(not(feature = "rerun"))]
pub use without_rerun::Recorder;

#[cfg(not(feature = "rerun"))]
mod without_rerun {
    use super::Sink;
    use anyhow::{Result, bail};
    use motiongs_core::{Frame, Intrinsics};
    use motiongs_slam::{FrameReport, Session};

    /// No recorder can exist in a build without the `rerun` feature: [`Recorder::new`] refuses.
    pub enum Recorder {}

    impl Recorder {
        /// Refuses: this build has no Rerun SDK.
        pub fn new(sink: &Sink, _k: Intrinsics) -> Result<Self> {
            let flag = match sink {
                Sink::File(path) => format!("--rerun {}", path.display()),
                Sink::Connect(addr) => format!("--rerun-connect {}", addr.as_deref().unwrap_or("")).trim_end().to_string(),
            };
            bail!(
                "{flag}: this motiongs was built without Rerun support; rebuild it with the `rerun` feature \
                 (`cargo build --release -p motiongs-cli --features rerun`, or `cargo install motiongs-cli --features rerun`)"
            )
        }
        /// Unreachable: no value exists.
        pub fn frame_in(&mut self, _frame: &Frame) -> Result<()> {
            match *self {}
        }
        /// Unreachable: no value exists.
        pub fn frame_done<R: motiongs_core::Rasterizer + Send + 'static>(&mut self, _report: &FrameReport, _session: &mut Session<R>) -> Result<()> {
            match *self {}
        }
        /// Unreachable: no value exists.
        pub fn finish(self) -> Result<()> {
            match self {}
        }
    }
}
