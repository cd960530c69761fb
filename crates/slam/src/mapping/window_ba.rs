//! The monocular window's photometric bundle adjustment before a keyframe's depth search
//! ([`crate::photo_ba`]): the window's poses and the inverse depths of points earlier keyframes'
//! search found.

use super::Mapper;
use crate::photo_ba::{self, BaConfig, BaFrame, BaPoint, PoseFreedom};
use motiongs_core::GrayImage;
use motiongs_core::Rasterizer;

/// Monocular bundle adjustment: points are picked one per cell of this many pixels (at the
/// depth search's resolution) ...
const BA_CELL: usize = 8;

/// ... where the luminance gradient (central differences) is at least this.
const BA_MIN_GRADIENT: f32 = 4.0 / 255.0;

impl<R: Rasterizer> Mapper<R> {
    /// Monocular: the photometric bundle adjustment ([`crate::photo_ba`]) of the window's
    /// poses, on images at the depth search's resolution, with points where earlier keyframes'
    /// depth search found a depth (the strongest gradient per cell). The oldest member and the
    /// first keyframe stay fixed; a window longer than [`photo_ba::MAX_FRAMES`] gives the
    /// adjustment its newest members only.
    pub(super) fn adjust_window(&mut self) {
        let start = std::time::Instant::now();
        let mut factor = 1usize;
        while self.intrinsics.width as usize / factor > self.cfg.mono_search_width as usize {
            factor *= 2;
        }
        let k = self.intrinsics.downsampled(factor as u32);
        let (w, cw, ch) = (self.intrinsics.width as usize, k.width as usize, k.height as usize);
        let members = &self.window[self.window.len().saturating_sub(photo_ba::MAX_FRAMES)..];
        let mut frames = Vec::with_capacity(members.len());
        let mut points = Vec::new();
        for (n, &i) in members.iter().enumerate() {
            let kf = &self.keyframes[i];
            let gray = GrayImage::from_rgb(&kf.rgb).downsampled_by_halving(factor as u32);
            let held = n == 0 || i == 0 || n + self.cfg.mono_ba_free_poses < members.len();
            let freedom = if held { PoseFreedom::Fixed } else { PoseFreedom::Free };
            let frame = BaFrame::new(gray, kf.camera_from_world, freedom);
            if let Some(depth) = &kf.estimated_depth {
                let mut host = Vec::new();
                for cy in (BA_CELL / 2..ch.saturating_sub(BA_CELL / 2)).step_by(BA_CELL) {
                    for cx in (BA_CELL / 2..cw.saturating_sub(BA_CELL / 2)).step_by(BA_CELL) {
                        // The strongest gradient of the cell where the search found a depth.
                        let mut best: Option<(f32, usize, usize, f32)> = None;
                        for y in cy - BA_CELL / 2..cy + BA_CELL / 2 {
                            for x in cx - BA_CELL / 2..cx + BA_CELL / 2 {
                                let z = depth.data()[(y * factor) * w + x * factor];
                                let g = frame.gradient_sq(x, y);
                                if z > 0.0 && g >= BA_MIN_GRADIENT * BA_MIN_GRADIENT && best.is_none_or(|b| g > b.0) {
                                    best = Some((g, x, y, z));
                                }
                            }
                        }
                        if let Some((g, x, y, z)) = best {
                            host.push((g, BaPoint { host: n, pixel: (x, y), inv_depth: 1.0 / z as f64 }));
                        }
                    }
                }
                host.sort_by(|a, b| b.0.total_cmp(&a.0));
                points.extend(host.into_iter().take(self.cfg.mono_ba_points).map(|(_, p)| p));
            }
            frames.push(frame);
        }
        if points.is_empty() || frames.iter().all(|f| f.freedom == PoseFreedom::Fixed) {
            return;
        }
        let report = photo_ba::adjust(&mut frames, &mut points, &k, &BaConfig { iterations: self.cfg.mono_ba_iterations, ..Default::default() });
        tracing::debug!(?report, points = points.len(), "window bundle adjustment");
        for (&i, f) in members.iter().zip(&frames) {
            self.keyframes[i].camera_from_world = f.camera_from_world;
        }
        self.stats.bundle_adjustments += 1;
        self.stats.bundle_adjustment_seconds += start.elapsed().as_secs_f64();
    }
}
