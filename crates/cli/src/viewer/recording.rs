//! The Rerun recorder (feature `rerun`).

use super::Sink;
use anyhow::{Context, Result};
use motiongs_core::{Frame, Intrinsics, RenderOutput, RgbImage, SH_C0, Se3};
use motiongs_slam::loop_closure::LoopOutcome;
use motiongs_slam::{FrameReport, KeyframeDecision, Session};
use rerun::blueprint::{Blueprint, BlueprintActivation, Horizontal, Spatial2DView, Spatial3DView, TextLogView, Vertical};

/// Application id of the recordings.
pub const APPLICATION_ID: &str = "motiongs";

/// Logs a run to Rerun.
pub struct Recorder {
    rec: rerun::RecordingStream,
    trajectory: Vec<[f32; 3]>,
    render: RenderOutput,
}

fn rgb24(image: &RgbImage) -> Vec<u8> {
    image.data().iter().map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8).collect()
}

fn transform(world_from_camera: &Se3) -> rerun::Transform3D {
    let t = world_from_camera.translation;
    let q = world_from_camera.rotation.quat();
    rerun::Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        rerun::Quaternion::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32]),
    )
}

impl Recorder {
    /// Starts a recording of a camera `k`.
    pub fn new(sink: &Sink, k: Intrinsics) -> Result<Self> {
        let builder = rerun::RecordingStreamBuilder::new(APPLICATION_ID);
        let rec = match sink {
            Sink::File(path) => builder.save(path).with_context(|| format!("--rerun {}: cannot write the recording", path.display()))?,
            Sink::Connect(None) => builder.connect_grpc().context("--rerun-connect: no viewer reached")?,
            Sink::Connect(Some(addr)) => {
                builder.connect_grpc_opts(addr.clone()).with_context(|| format!("--rerun-connect {addr}: no viewer reached"))?
            }
        };
        let r = Self { rec, trajectory: Vec::new(), render: RenderOutput::default() };
        r.rec.log_static("world", &rerun::ViewCoordinates::RDF())?;
        let pinhole = rerun::Pinhole::from_focal_length_and_resolution([k.fx as f32, k.fy as f32], [k.width as f32, k.height as f32])
            .with_principal_point([k.cx as f32 + 0.5, k.cy as f32 + 0.5])
            .with_image_plane_distance(0.2);
        r.rec.log_static("world/camera/image", &pinhole)?;
        let layout = Horizontal::new([
            Spatial3DView::new("map").with_origin("/world").into(),
            Vertical::new([
                Spatial2DView::new("input").with_origin("/world/camera/image").into(),
                Spatial2DView::new("rendered").with_origin("/rendered").into(),
                TextLogView::new("loop closure").with_origin("/loops").into(),
            ])
            .into(),
        ])
        .with_column_shares([2.0, 1.0]);
        Blueprint::new(layout)
            .send(&r.rec, BlueprintActivation { make_active: true, make_default: true })
            .context("cannot send the viewer layout")?;
        Ok(r)
    }

    /// A frame about to be processed: its time and input image.
    pub fn frame_in(&mut self, frame: &Frame) -> Result<()> {
        self.rec.set_time_sequence("frame", frame.index as i64);
        self.rec.set_duration_secs("time", frame.timestamp);
        let (w, h) = (frame.rgb.width(), frame.rgb.height());
        self.rec.log("world/camera/image/rgb", &rerun::Image::from_rgb24(rgb24(&frame.rgb), [w, h]))?;
        Ok(())
    }

    /// What the session did: the pose and trajectory of a tracked frame, its loop-closure
    /// events; at an information keyframe also the rendered image and depth and the map's
    /// centres.
    pub fn frame_done<R: motiongs_core::Rasterizer + Send + 'static>(&mut self, report: &FrameReport, session: &mut Session<R>) -> Result<()> {
        let Some(world_from_camera) = report.world_from_camera else { return Ok(()) };
        self.rec.log("world/camera", &transform(&world_from_camera))?;
        let mut closed = false;
        for event in &report.loop_events {
            let verified = matches!(event.outcome, LoopOutcome::Verified { .. });
            closed |= verified;
            let level = if verified { rerun::TextLogLevel::INFO } else { rerun::TextLogLevel::DEBUG };
            self.rec.log("loops", &rerun::TextLog::new(event.to_string()).with_level(level))?;
        }
        if closed {
            // The loop moved the tracked poses: the trajectory so far as corrected (this
            // frame's pose included).
            self.trajectory = session.trajectory().poses.iter().map(|p| p.translation.as_vec3().to_array()).collect();
        } else {
            let t = world_from_camera.translation;
            self.trajectory.push([t.x as f32, t.y as f32, t.z as f32]);
        }
        self.rec.log("world/trajectory", &rerun::LineStrips3D::new([self.trajectory.clone()]).with_colors([rerun::Color::from_rgb(230, 60, 40)]))?;
        if !matches!(report.keyframe, KeyframeDecision::Information { .. }) {
            return Ok(());
        }
        session.render(world_from_camera.inverse(), &mut self.render)?;
        let out = &self.render;
        let (w, h) = (out.width, out.height);
        let rendered = RgbImage::from_vec(w, h, out.color.clone())?;
        self.rec.log("rendered/rgb", &rerun::Image::from_rgb24(rgb24(&rendered), [w, h]))?;
        // Expected depth where the map is opaque, in millimetres.
        let depth_mm: Vec<u16> = out
            .depth
            .iter()
            .zip(&out.opacity)
            .map(|(d, o)| if *o >= 0.5 { (d / o * 1000.0).round().clamp(0.0, 65535.0) as u16 } else { 0 })
            .collect();
        let bytes: Vec<u8> = depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect();
        self.rec.log("rendered/depth", &rerun::DepthImage::from_gray16(bytes, [w, h]).with_meter(1000.0))?;
        let map = session.map();
        let colour = |sh: [f32; 3]| {
            let c = sh.map(|x| ((SH_C0 * x + 0.5).clamp(0.0, 1.0) * 255.0).round() as u8);
            rerun::Color::from_rgb(c[0], c[1], c[2])
        };
        let colours: Vec<rerun::Color> = (0..map.len()).map(|i| colour(map.sh_of(i)[0])).collect();
        self.rec.log("world/map", &rerun::Points3D::new(map.means().iter().copied()).with_colors(colours).with_radii([0.004]))?;
        Ok(())
    }

    /// Flushes everything to the sink.
    pub fn finish(self) -> Result<()> {
        self.rec.flush_blocking().context("cannot flush the Rerun recording")?;
        Ok(())
    }
}
