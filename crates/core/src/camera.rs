//! Pinhole cameras with optional OpenCV radial-tangential distortion.
//!
//! Pixel convention (OpenCV/TUM): pixel `(u, v)` of an image is the point `(u, v)` of the
//! intrinsics' coordinates, so integer coordinates are pixel centres and
//! `u = fx x / z + cx`. (gsplat samples pixel centres at `+0.5`: shift `cx, cy` by 0.5 to compare.)

use crate::{CoreError, DepthImage, RgbImage};
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics of an image of `width x height` pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel-centre convention).
    pub cx: f64,
    /// Principal point y, pixels (pixel-centre convention).
    pub cy: f64,
}

/// Smallest focal length accepted, as a fraction of the larger image side: about 170 degrees of
/// field of view, beyond what a pinhole model describes.
pub const MIN_FOCAL_PER_SIDE: f64 = 0.05;
/// Largest focal length accepted, as a multiple of the larger image side: about 0.06 degrees
/// of field of view, a telescope rather than a SLAM camera.
pub const MAX_FOCAL_PER_SIDE: f64 = 1000.0;

impl Intrinsics {
    /// Checks the camera: sizes non-zero and at most [`crate::io::MAX_IMAGE_SIDE`] a side and
    /// [`crate::io::MAX_IMAGE_PIXELS`] in all; focal lengths finite and within
    /// [`MIN_FOCAL_PER_SIDE`]..=[`MAX_FOCAL_PER_SIDE`] times the larger side; the principal
    /// point finite and no further than one image size outside the image. The error names the
    /// offending value.
    pub fn validate(&self) -> Result<(), CoreError> {
        use crate::io::{MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE};
        let bad = |m: String| Err(CoreError::InvalidCamera(m));
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 || w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE || w as u64 * h as u64 > MAX_IMAGE_PIXELS {
            return bad(format!(
                "image size {w}x{h}: each side must be 1..={MAX_IMAGE_SIDE} and the area at most {MAX_IMAGE_PIXELS} pixels"
            ));
        }
        let side = w.max(h) as f64;
        let (lo, hi) = (MIN_FOCAL_PER_SIDE * side, MAX_FOCAL_PER_SIDE * side);
        for (name, f) in [("fx", self.fx), ("fy", self.fy)] {
            // Phrased so that NaN fails.
            if !(f >= lo && f <= hi) {
                return bad(format!("{name} = {f:?}: must be within [{lo}, {hi}] pixels for a {w}x{h} image"));
            }
        }
        for (name, c, n) in [("cx", self.cx, w as f64), ("cy", self.cy, h as f64)] {
            if !(c >= -n && c <= 2.0 * n) {
                return bad(format!("{name} = {c:?}: must be within [{}, {}] for a {w}x{h} image", -n, 2.0 * n));
            }
        }
        Ok(())
    }

    /// Projects a point in the camera frame to pixel coordinates (`z` must be positive).
    pub fn project(&self, point_in_camera: DVec3) -> DVec2 {
        DVec2::new(
            self.fx * point_in_camera.x / point_in_camera.z + self.cx,
            self.fy * point_in_camera.y / point_in_camera.z + self.cy,
        )
    }

    /// Back-projects pixel `(u, v)` at depth `z` into the camera frame.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> DVec3 {
        DVec3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }

    /// Intrinsics of the image downsampled by an integer `factor` with area averaging
    /// (each output pixel is the mean of a `factor x factor` block). Pixel centres move as
    /// `u' = (u + 0.5) / factor - 0.5`.
    pub fn downsampled(&self, factor: u32) -> Intrinsics {
        assert!(factor >= 1, "downsampling factor must be at least 1");
        let f = factor as f64;
        Intrinsics {
            width: self.width / factor,
            height: self.height / factor,
            fx: self.fx / f,
            fy: self.fy / f,
            cx: (self.cx + 0.5) / f - 0.5,
            cy: (self.cy + 0.5) / f - 0.5,
        }
    }
}

/// OpenCV radial-tangential (plumb bob) distortion `k1, k2, p1, p2, k3`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Distortion {
    /// Radial coefficient r^2.
    pub k1: f64,
    /// Radial coefficient r^4.
    pub k2: f64,
    /// Tangential coefficient 1.
    pub p1: f64,
    /// Tangential coefficient 2.
    pub p2: f64,
    /// Radial coefficient r^6.
    pub k3: f64,
}

impl Distortion {
    /// Whether every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0 && self.k3 == 0.0
    }

    /// Distorts normalised image coordinates `(x, y) = (X/Z, Y/Z)`.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }
}

/// A camera: intrinsics plus optional distortion of the raw images.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Pinhole intrinsics (of the undistorted images).
    pub intrinsics: Intrinsics,
    /// Distortion of the raw images; `None` for an ideal pinhole.
    pub distortion: Option<Distortion>,
}

impl Camera {
    /// An ideal pinhole camera.
    pub fn pinhole(intrinsics: Intrinsics) -> Self {
        Self { intrinsics, distortion: None }
    }

    /// Removes lens distortion from a raw colour image, keeping the same intrinsics
    /// (as OpenCV's `undistort` with `newK = K`). Bilinear sampling; samples outside the raw
    /// image take the nearest border pixel.
    pub fn undistort_rgb(&self, raw: &RgbImage) -> RgbImage {
        let Some(d) = self.active_distortion() else { return raw.clone() };
        let k = &self.intrinsics;
        let mut out = RgbImage::new(raw.width(), raw.height());
        for v in 0..raw.height() {
            for u in 0..raw.width() {
                let (xd, yd) = d.distort((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
                let px = raw.sample_bilinear((xd * k.fx + k.cx) as f32, (yd * k.fy + k.cy) as f32);
                out.set(u, v, px);
            }
        }
        out
    }

    /// Removes lens distortion from a raw depth image with nearest-neighbour sampling (depths
    /// are never blended across edges); samples outside the raw image are invalid (0).
    pub fn undistort_depth(&self, raw: &DepthImage) -> DepthImage {
        let Some(d) = self.active_distortion() else { return raw.clone() };
        let k = &self.intrinsics;
        let mut out = DepthImage::new(raw.width(), raw.height());
        for v in 0..raw.height() {
            for u in 0..raw.width() {
                let (xd, yd) = d.distort((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
                let su = (xd * k.fx + k.cx).round();
                let sv = (yd * k.fy + k.cy).round();
                if su >= 0.0 && sv >= 0.0 && (su as u32) < raw.width() && (sv as u32) < raw.height() {
                    out.set(u, v, raw.get(su as u32, sv as u32));
                }
            }
        }
        out
    }

    fn active_distortion(&self) -> Option<Distortion> {
        self.distortion.filter(|d| !d.is_zero())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        Intrinsics { width: 64, height: 48, fx: 50.0, fy: 52.0, cx: 31.5, cy: 23.5 }
    }

    #[test]
    fn absurd_cameras_are_rejected_naming_the_value() {
        assert!(k().validate().is_ok());
        let cases: [(Intrinsics, &str); 8] = [
            (Intrinsics { width: 100_000, height: 100_000, ..k() }, "100000x100000"),
            (Intrinsics { width: 16_000, height: 16_000, ..k() }, "16000x16000"),
            (Intrinsics { width: 0, ..k() }, "0x48"),
            (Intrinsics { fx: 1e30, ..k() }, "fx = 1e30"),
            (Intrinsics { fy: 1e-9, ..k() }, "fy = 1e-9"),
            (Intrinsics { fx: f64::NAN, ..k() }, "fx = NaN"),
            (Intrinsics { cx: f64::INFINITY, ..k() }, "cx = inf"),
            (Intrinsics { cy: -500.0, ..k() }, "cy = -500.0"),
        ];
        let mut failures = Vec::new();
        for (cam, expected) in cases {
            match cam.validate() {
                Ok(()) => failures.push(format!("accepted {cam:?}")),
                Err(e) if !e.to_string().contains(expected) => failures.push(format!("{expected}: {e}")),
                Err(_) => {}
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    #[test]
    fn project_unproject_roundtrip() {
        let p = DVec3::new(0.3, -0.2, 2.5);
        let uv = k().project(p);
        let back = k().unproject(uv.x, uv.y, 2.5);
        assert!((back - p).length() < 1e-12);
    }

    #[test]
    fn centre_pixel_convention() {
        // A point on the optical axis lands exactly on (cx, cy), which is a pixel centre when
        // cx is an integer or a half-integer of an even-width image.
        let uv = k().project(DVec3::new(0.0, 0.0, 1.0));
        assert_eq!(uv, DVec2::new(31.5, 23.5));
    }

    #[test]
    fn downsampled_intrinsics_follow_area_pooling() {
        // A point projecting to the centre of the 2x2 block at pixels (10..12, 6..8) projects to
        // pixel (5, 3) of the half-resolution image.
        let kk = k();
        let p = kk.unproject(10.5, 6.5, 1.0);
        let half = kk.downsampled(2);
        let uv = half.project(p);
        assert!((uv - DVec2::new(5.0, 3.0)).length() < 1e-12, "{uv:?}");
        assert_eq!((half.width, half.height), (32, 24));
    }

    #[test]
    fn undistort_inverts_distortion() {
        // Make a distorted image of a smooth pattern, then undistort and compare with the
        // pattern rendered directly in undistorted coordinates.
        let d = Distortion { k1: 0.1, k2: -0.05, p1: 0.001, p2: -0.002, k3: 0.0 };
        let cam = Camera { intrinsics: k(), distortion: Some(d) };
        let f = |x: f64, y: f64| ((x * 3.0).sin() * 0.25 + (y * 2.0).cos() * 0.25 + 0.5) as f32;
        let kk = k();
        // raw pixel (u, v) sees normalised undistorted point p with distort(p) = raw point:
        // invert by fixed-point iteration.
        let mut raw = RgbImage::new(kk.width, kk.height);
        for v in 0..kk.height {
            for u in 0..kk.width {
                let (xd, yd) = ((u as f64 - kk.cx) / kk.fx, (v as f64 - kk.cy) / kk.fy);
                let (mut x, mut y) = (xd, yd);
                for _ in 0..50 {
                    let (dx, dy) = d.distort(x, y);
                    x -= dx - xd;
                    y -= dy - yd;
                }
                let val = f(x, y);
                raw.set(u, v, [val, val, val]);
            }
        }
        let und = cam.undistort_rgb(&raw);
        let mut max_err = 0.0f32;
        for v in 4..kk.height - 4 {
            for u in 4..kk.width - 4 {
                let expect = f((u as f64 - kk.cx) / kk.fx, (v as f64 - kk.cy) / kk.fy);
                max_err = max_err.max((und.get(u, v)[0] - expect).abs());
            }
        }
        assert!(max_err < 5e-3, "max error {max_err}");
    }
}
