//! The message types a bag's frames come from, decoded from either wire format, and their
//! conversion into the core's images.
//!
//! | type (ROS 2 / ROS 1 names) | fields read |
//! | --- | --- |
//! | `sensor_msgs/Image` | header, height, width, encoding (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8` colour; `16UC1`/`mono16` millimetres and `32FC1` metres depth), is_bigendian, step, data |
//! | `sensor_msgs/CompressedImage` | header, format (`jpeg`/`png` colour; `png` 16-bit and `compressedDepth` png depth), data |
//! | `sensor_msgs/CameraInfo` | header, height, width, distortion_model (`plumb_bob`, `rational_polynomial` when its k4..k6 are 0, or none), D, K |
//! | `geometry_msgs/PoseStamped` | header, pose |
//! | `nav_msgs/Odometry` | header, child_frame_id, pose.pose |
//! | `tf2_msgs/TFMessage` (`tf/tfMessage`) | transforms: header, child_frame_id, transform |

use crate::wire::{Encoding, Wire, WireError};
use motiongs_core::{DepthImage, RgbImage};

/// A message timestamp (`builtin_interfaces/Time`, ROS 1's `time`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Stamp {
    /// Whole seconds.
    pub sec: i64,
    /// Nanoseconds, `0..1e9`.
    pub nanosec: u32,
}

impl Stamp {
    /// Seconds as the decimal `sec.nanosec` reads: one correctly rounded conversion, the
    /// value a TUM list's `1305031102.175304` parses to, so that a bag and the folder it was
    /// written from give the same timestamps to the bit.
    pub fn seconds(&self) -> f64 {
        if self.sec >= 0 {
            format!("{}.{:09}", self.sec, self.nanosec).parse().expect("a decimal number")
        } else {
            self.sec as f64 + self.nanosec as f64 * 1e-9
        }
    }
}

/// `std_msgs/Header` (ROS 1's `seq` is read and dropped).
#[derive(Debug, Clone, PartialEq)]
pub struct Header<'a> {
    /// Acquisition time.
    pub stamp: Stamp,
    /// Coordinate frame.
    pub frame_id: &'a str,
}

/// Reads a `std_msgs/Header`.
pub(crate) fn header<'a>(w: &mut Wire<'a>) -> Result<Header<'a>, WireError> {
    let stamp = match w.encoding() {
        Encoding::Ros1 => {
            w.u32("header.seq")?;
            let sec = w.u32("header.stamp.sec")? as i64;
            Stamp { sec, nanosec: w.u32("header.stamp.nsec")? }
        }
        Encoding::Cdr => {
            let sec = w.i32("header.stamp.sec")? as i64;
            Stamp { sec, nanosec: w.u32("header.stamp.nanosec")? }
        }
    };
    if stamp.nanosec >= 1_000_000_000 {
        return Err(WireError::Invalid { field: "header.stamp.nanosec", detail: format!("{} is not below 1e9", stamp.nanosec) });
    }
    Ok(Header { stamp, frame_id: w.string("header.frame_id")? })
}

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageMsg<'a> {
    /// Header.
    pub header: Header<'a>,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `16UC1`, ...).
    pub encoding: &'a str,
    /// Multi-byte pixels are big-endian.
    pub big_endian: bool,
    /// Bytes a row.
    pub step: u32,
    /// Pixels.
    pub data: &'a [u8],
}

impl<'a> ImageMsg<'a> {
    /// Decodes the message bytes.
    pub fn decode(buf: &'a [u8], encoding: Encoding) -> Result<Self, WireError> {
        let mut w = Wire::new(buf, encoding)?;
        Ok(Self {
            header: header(&mut w)?,
            height: w.u32("height")?,
            width: w.u32("width")?,
            encoding: w.string("encoding")?,
            big_endian: w.u8("is_bigendian")? != 0,
            step: w.u32("step")?,
            data: w.bytes("data")?,
        })
    }
}

/// `sensor_msgs/CompressedImage`.
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImageMsg<'a> {
    /// Header.
    pub header: Header<'a>,
    /// `jpeg`, `png`, `16UC1; compressedDepth png`, ...
    pub format: &'a str,
    /// The compressed image.
    pub data: &'a [u8],
}

impl<'a> CompressedImageMsg<'a> {
    /// Decodes the message bytes.
    pub fn decode(buf: &'a [u8], encoding: Encoding) -> Result<Self, WireError> {
        let mut w = Wire::new(buf, encoding)?;
        Ok(Self { header: header(&mut w)?, format: w.string("format")?, data: w.bytes("data")? })
    }
}

/// The fields of `sensor_msgs/CameraInfo` a pinhole camera needs.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfoMsg {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`, or empty.
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Row-major 3x3 camera matrix.
    pub k: [f64; 9],
}

impl CameraInfoMsg {
    /// Decodes the message bytes (the fields after K are not read).
    pub fn decode(buf: &[u8], encoding: Encoding) -> Result<Self, WireError> {
        let mut w = Wire::new(buf, encoding)?;
        header(&mut w)?;
        let height = w.u32("height")?;
        let width = w.u32("width")?;
        let distortion_model = w.string("distortion_model")?.to_string();
        let d = w.f64_seq("d")?;
        let k = w.f64s::<9>("k")?;
        Ok(Self { height, width, distortion_model, d, k })
    }
}

/// A stamped pose of `child` in `parent` (translation metres, quaternion x, y, z, w).
#[derive(Debug, Clone, PartialEq)]
pub struct StampedPose<'a> {
    /// Time of the pose.
    pub stamp: Stamp,
    /// The frame the pose is expressed in.
    pub parent: &'a str,
    /// The frame it places (empty for `PoseStamped`, which names none).
    pub child: &'a str,
    /// Translation.
    pub translation: [f64; 3],
    /// Rotation, `x, y, z, w`.
    pub rotation_xyzw: [f64; 4],
}

/// Which message type a ground-truth topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseKind {
    /// `geometry_msgs/PoseStamped`.
    PoseStamped,
    /// `nav_msgs/Odometry`.
    Odometry,
    /// `tf2_msgs/TFMessage` (a list of transforms).
    Tf,
}

/// Smallest CDR / ROS 1 size of a `TransformStamped` (a header of 12 bytes and two strings'
/// lengths, 7 doubles), bounding a TF message's element count by its length.
const MIN_TRANSFORM_BYTES: usize = 12 + 4 + 7 * 8;

impl PoseKind {
    /// The poses in one message of this kind.
    pub fn decode<'a>(self, buf: &'a [u8], encoding: Encoding) -> Result<Vec<StampedPose<'a>>, WireError> {
        let mut w = Wire::new(buf, encoding)?;
        let pose = |w: &mut Wire<'a>| -> Result<([f64; 3], [f64; 4]), WireError> { Ok((w.f64s::<3>("position")?, w.f64s::<4>("orientation")?)) };
        match self {
            Self::PoseStamped => {
                let h = header(&mut w)?;
                let (translation, rotation_xyzw) = pose(&mut w)?;
                Ok(vec![StampedPose { stamp: h.stamp, parent: h.frame_id, child: "", translation, rotation_xyzw }])
            }
            Self::Odometry => {
                let h = header(&mut w)?;
                let child = w.string("child_frame_id")?;
                let (translation, rotation_xyzw) = pose(&mut w)?;
                Ok(vec![StampedPose { stamp: h.stamp, parent: h.frame_id, child, translation, rotation_xyzw }])
            }
            Self::Tf => {
                let n = w.seq_len("transforms", MIN_TRANSFORM_BYTES)?;
                let mut out = Vec::with_capacity(n);
                for _ in 0..n {
                    let h = header(&mut w)?;
                    let child = w.string("child_frame_id")?;
                    let (translation, rotation_xyzw) = pose(&mut w)?;
                    out.push(StampedPose { stamp: h.stamp, parent: h.frame_id, child, translation, rotation_xyzw });
                }
                Ok(out)
            }
        }
    }
}

/// Why an image message cannot be a frame's image.
#[derive(Debug, Clone, PartialEq)]
pub enum PixelError {
    /// An encoding or format this crate does not read.
    Unsupported(String),
    /// Sizes that do not fit the data or the camera.
    Size(String),
    /// The compressed image does not decode.
    Decode(String),
}

impl std::fmt::Display for PixelError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Unsupported(s) | Self::Size(s) | Self::Decode(s) => f.write_str(s),
        }
    }
}

/// Raw depth units per metre of a 16-bit depth image (REP 118: millimetres).
pub const DEPTH_UNITS_PER_METRE_16U: f64 = 1000.0;

/// Checks the image's size against the camera's and the data against the size; returns the
/// bytes of each row.
fn rows<'a>(m: &ImageMsg<'a>, bytes_per_pixel: usize, size: (u32, u32)) -> Result<impl Iterator<Item = &'a [u8]>, PixelError> {
    if (m.width, m.height) != size {
        return Err(PixelError::Size(format!("image is {}x{}, the camera is {}x{}", m.width, m.height, size.0, size.1)));
    }
    let row = m.width as usize * bytes_per_pixel;
    let step = m.step as usize;
    let needed = step.checked_mul(m.height as usize);
    if step < row || needed.is_none_or(|n| m.data.len() < n) {
        return Err(PixelError::Size(format!(
            "{} bytes with step {} for {} rows of {} bytes",
            m.data.len(),
            m.step,
            m.height,
            row
        )));
    }
    Ok(m.data.chunks(step).take(m.height as usize).map(move |r| &r[..row]))
}

/// A colour image from an `Image` message of `size` (width, height): converted as the
/// `image` crate converts 8-bit pixels (the same values as a PNG of the same pixels).
pub fn colour_from_raw(m: &ImageMsg<'_>, size: (u32, u32)) -> Result<RgbImage, PixelError> {
    let (w, h) = size;
    let dynamic = match m.encoding {
        "rgb8" | "bgr8" => {
            let bgr = m.encoding == "bgr8";
            let mut v = Vec::with_capacity(w as usize * h as usize * 3);
            for r in rows(m, 3, size)? {
                if bgr {
                    v.extend(r.chunks_exact(3).flat_map(|p| [p[2], p[1], p[0]]));
                } else {
                    v.extend_from_slice(r);
                }
            }
            image::DynamicImage::ImageRgb8(image::RgbImage::from_raw(w, h, v).expect("sized"))
        }
        "rgba8" | "bgra8" => {
            let bgra = m.encoding == "bgra8";
            let mut v = Vec::with_capacity(w as usize * h as usize * 4);
            for r in rows(m, 4, size)? {
                if bgra {
                    v.extend(r.chunks_exact(4).flat_map(|p| [p[2], p[1], p[0], p[3]]));
                } else {
                    v.extend_from_slice(r);
                }
            }
            image::DynamicImage::ImageRgba8(image::RgbaImage::from_raw(w, h, v).expect("sized"))
        }
        "mono8" | "8UC1" => {
            let v: Vec<u8> = rows(m, 1, size)?.flatten().copied().collect();
            image::DynamicImage::ImageLuma8(image::GrayImage::from_raw(w, h, v).expect("sized"))
        }
        other => return Err(PixelError::Unsupported(format!("colour encoding '{other}' (supported: rgb8, bgr8, rgba8, bgra8, mono8)"))),
    };
    let rgb = dynamic.to_rgb32f();
    RgbImage::from_vec(w, h, rgb.into_raw()).map_err(|e| PixelError::Size(e.to_string()))
}

/// `raw` 16-bit depth in millimetres as metres, as [`DepthImage::read_png16`] converts with a
/// factor of 1000 (0 stays 0: no depth).
fn depth_from_u16(raw: impl Iterator<Item = u16>, size: (u32, u32)) -> Result<DepthImage, PixelError> {
    let inv = 1.0 / DEPTH_UNITS_PER_METRE_16U;
    let data = raw.map(|r| (r as f64 * inv) as f32).collect();
    DepthImage::from_vec(size.0, size.1, data).map_err(|e| PixelError::Size(e.to_string()))
}

/// A depth image from an `Image` message: `16UC1` (and `mono16`) millimetres, `32FC1` metres
/// (NaN, infinite and non-positive values become 0: no depth).
pub fn depth_from_raw(m: &ImageMsg<'_>, size: (u32, u32)) -> Result<DepthImage, PixelError> {
    let be = m.big_endian;
    match m.encoding {
        "16UC1" | "mono16" => {
            let rows = rows(m, 2, size)?;
            let raw = rows.flat_map(|r| r.chunks_exact(2).map(move |b| if be { u16::from_be_bytes([b[0], b[1]]) } else { u16::from_le_bytes([b[0], b[1]]) }));
            depth_from_u16(raw, size)
        }
        "32FC1" => {
            let rows = rows(m, 4, size)?;
            let data = rows
                .flat_map(|r| {
                    r.chunks_exact(4).map(move |b| {
                        let b = [b[0], b[1], b[2], b[3]];
                        let z = if be { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) };
                        if z > 0.0 && z.is_finite() { z } else { 0.0 }
                    })
                })
                .collect();
            DepthImage::from_vec(size.0, size.1, data).map_err(|e| PixelError::Size(e.to_string()))
        }
        other => Err(PixelError::Unsupported(format!("depth encoding '{other}' (supported: 16UC1 and mono16 millimetres, 32FC1 metres)"))),
    }
}

/// Decodes a compressed image no larger than `size`, then checks it is exactly `size`.
fn decode_compressed(data: &[u8], size: (u32, u32)) -> Result<image::DynamicImage, PixelError> {
    let mut reader = image::ImageReader::new(std::io::Cursor::new(data))
        .with_guessed_format()
        .map_err(|e| PixelError::Decode(e.to_string()))?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(size.0);
    limits.max_image_height = Some(size.1);
    reader.limits(limits);
    let img = reader.decode().map_err(|e| PixelError::Decode(e.to_string()))?;
    if (img.width(), img.height()) != size {
        return Err(PixelError::Size(format!("image is {}x{}, the camera is {}x{}", img.width(), img.height(), size.0, size.1)));
    }
    Ok(img)
}

/// A colour image from a `CompressedImage` (JPEG or PNG; converted as a file of the same
/// bytes is).
pub fn colour_from_compressed(m: &CompressedImageMsg<'_>, size: (u32, u32)) -> Result<RgbImage, PixelError> {
    if m.format.contains("compressedDepth") {
        return Err(PixelError::Unsupported(format!("format '{}' is a depth image, on the colour topic", m.format)));
    }
    let rgb = decode_compressed(m.data, size)?.to_rgb32f();
    RgbImage::from_vec(size.0, size.1, rgb.into_raw()).map_err(|e| PixelError::Size(e.to_string()))
}

/// Bytes before the PNG of a `compressedDepth` message (compressed_depth_image_transport's
/// `ConfigHeader`: an int32 format and two float32 quantisation parameters).
const COMPRESSED_DEPTH_HEADER: usize = 12;

/// A depth image from a `CompressedImage`: a 16-bit PNG in millimetres, or
/// compressed_depth_image_transport's `compressedDepth` (`16UC1`: a 12-byte header then a
/// 16-bit PNG in millimetres; `32FC1`: inverse depth quantised as `a / (raw - b)` metres).
pub fn depth_from_compressed(m: &CompressedImageMsg<'_>, size: (u32, u32)) -> Result<DepthImage, PixelError> {
    let (png, quant) = if m.format.contains("compressedDepth") {
        let head = m.data.get(..COMPRESSED_DEPTH_HEADER).ok_or_else(|| PixelError::Size("compressedDepth: shorter than its 12-byte header".into()))?;
        let quant = if m.format.starts_with("32FC1") {
            let f = |i: usize| f32::from_le_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
            Some((f(4), f(8)))
        } else if m.format.starts_with("16UC1") || m.format.trim_start().starts_with("compressedDepth") {
            None
        } else {
            return Err(PixelError::Unsupported(format!("compressedDepth format '{}' (supported: 16UC1, 32FC1)", m.format)));
        };
        (&m.data[COMPRESSED_DEPTH_HEADER..], quant)
    } else {
        (m.data, None)
    };
    let img = decode_compressed(png, size)?;
    let image::DynamicImage::ImageLuma16(luma) = img else {
        return Err(PixelError::Unsupported(format!("compressed depth must be a 16-bit single-channel PNG, found {:?}", img.color())));
    };
    match quant {
        None => depth_from_u16(luma.into_raw().into_iter(), size),
        Some((a, b)) => {
            let data = luma
                .into_raw()
                .into_iter()
                .map(|r| {
                    let z = if r == 0 { 0.0 } else { a / (r as f32 - b) };
                    if z > 0.0 && z.is_finite() { z } else { 0.0 }
                })
                .collect();
            DepthImage::from_vec(size.0, size.1, data).map_err(|e| PixelError::Size(e.to_string()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_read_as_their_decimal_spelling() {
        let s = Stamp { sec: 1305031102, nanosec: 175304000 };
        assert_eq!(s.seconds(), "1305031102.175304".parse::<f64>().unwrap());
        assert_eq!(Stamp { sec: 0, nanosec: 33333000 }.seconds(), 0.033333);
    }

    #[test]
    fn bgr_swaps_to_rgb_and_row_padding_is_skipped() {
        let data = [10u8, 20, 30, 40, 50, 60, 99, 99];
        let m = ImageMsg { header: Header { stamp: Stamp { sec: 0, nanosec: 0 }, frame_id: "" }, height: 1, width: 2, encoding: "bgr8", big_endian: false, step: 8, data: &data };
        let img = colour_from_raw(&m, (2, 1)).unwrap();
        assert_eq!(img.get(0, 0), [30.0 / 255.0, 20.0 / 255.0, 10.0 / 255.0]);
        assert_eq!(img.get(1, 0), [60.0 / 255.0, 50.0 / 255.0, 40.0 / 255.0]);
        assert!(colour_from_raw(&m, (3, 1)).is_err(), "a size other than the camera's");
        let short = ImageMsg { data: &data[..5], ..m.clone() };
        assert!(matches!(colour_from_raw(&short, (2, 1)), Err(PixelError::Size(_))));
        let odd = ImageMsg { encoding: "yuv422", ..m };
        assert!(matches!(colour_from_raw(&odd, (2, 1)), Err(PixelError::Unsupported(_))));
    }

    #[test]
    fn depth_in_millimetres_and_metres() {
        let h = Header { stamp: Stamp { sec: 0, nanosec: 0 }, frame_id: "" };
        let mm = [0u8, 0, 0xe8, 0x03]; // 0, 1000
        let m = ImageMsg { header: h.clone(), height: 1, width: 2, encoding: "16UC1", big_endian: false, step: 4, data: &mm };
        assert_eq!(depth_from_raw(&m, (2, 1)).unwrap().data(), &[0.0, 1.0]);
        let be = [0u8, 0, 0x03, 0xe8];
        let m = ImageMsg { big_endian: true, data: &be, ..m };
        assert_eq!(depth_from_raw(&m, (2, 1)).unwrap().data(), &[0.0, 1.0]);
        let mut f = Vec::new();
        f.extend(2.5f32.to_le_bytes());
        f.extend(f32::NAN.to_le_bytes());
        let m = ImageMsg { header: h, height: 1, width: 2, encoding: "32FC1", big_endian: false, step: 8, data: &f };
        assert_eq!(depth_from_raw(&m, (2, 1)).unwrap().data(), &[2.5, 0.0]);
    }
}

#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]
        /// Any bytes, in either wire format: every decoder and image conversion returns a value
        /// or an error, and allocates no more than the message holds.
        #[test]
        fn decoders_take_any_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..256), ros1 in any::<bool>()) {
            let e = if ros1 { Encoding::Ros1 } else { Encoding::Cdr };
            let mut b = bytes.clone();
            if !ros1 && b.len() >= 2 {
                b[0] = 0;
                b[1] = 1;
            }
            if let Ok(m) = ImageMsg::decode(&b, e) {
                let size = (m.width.min(64), m.height.min(64));
                let colour = colour_from_raw(&m, size);
                let depth = depth_from_raw(&m, size);
                prop_assert!(colour.is_err() || depth.is_err() || m.data.len() >= (size.0 * size.1) as usize);
            }
            if let Ok(m) = CompressedImageMsg::decode(&b, e) {
                prop_assert!(colour_from_compressed(&m, (8, 8)).is_err() || m.data.len() > 8);
                prop_assert!(depth_from_compressed(&m, (8, 8)).is_err() || m.data.len() > 8);
            }
            if let Ok(info) = CameraInfoMsg::decode(&b, e) {
                prop_assert!(info.d.len() * 8 <= b.len());
            }
            for kind in [PoseKind::PoseStamped, PoseKind::Odometry, PoseKind::Tf] {
                if let Ok(poses) = kind.decode(&b, e) {
                    prop_assert!(poses.len() * 56 <= b.len());
                }
            }
        }
    }
}
