//! Image types: RGB (interleaved f32 in `[0, 1]`) and depth (f32 metres, `0` = invalid), both
//! row-major with checked sizes; area downsampling for pyramids; PNG/JPEG I/O via `image`.

use crate::CoreError;
use crate::io::FileKind;
use std::path::Path;

/// An RGB image, interleaved `f32` channels, row-major, values nominally in `[0, 1]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    width: u32,
    height: u32,
    data: Vec<f32>,
}

/// A depth image in metres, row-major; `0` (or anything not finite and positive) is invalid.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: u32,
    height: u32,
    data: Vec<f32>,
}

fn check_size(width: u32, height: u32, channels: usize, len: usize) -> Result<(), CoreError> {
    let expected = width as usize * height as usize * channels;
    if width == 0 || height == 0 || len != expected {
        Err(CoreError::ImageSize { width, height, channels, len })
    } else {
        Ok(())
    }
}

impl RgbImage {
    /// A black image. Panics on a zero size (an invariant of the caller).
    pub fn new(width: u32, height: u32) -> Self {
        assert!(width > 0 && height > 0, "image size must be non-zero");
        Self { width, height, data: vec![0.0; width as usize * height as usize * 3] }
    }

    /// From interleaved data; the length must be `3 * width * height`.
    pub fn from_vec(width: u32, height: u32, data: Vec<f32>) -> Result<Self, CoreError> {
        check_size(width, height, 3, data.len())?;
        Ok(Self { width, height, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Interleaved data.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    /// Mutable interleaved data.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }
    /// Pixel `(u, v)`.
    pub fn get(&self, u: u32, v: u32) -> [f32; 3] {
        let i = 3 * (v as usize * self.width as usize + u as usize);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
    /// Sets pixel `(u, v)`.
    pub fn set(&mut self, u: u32, v: u32, px: [f32; 3]) {
        let i = 3 * (v as usize * self.width as usize + u as usize);
        self.data[i..i + 3].copy_from_slice(&px);
    }

    /// Bilinear sample at continuous pixel coordinates (pixel centres at integers), clamped
    /// to the border.
    pub fn sample_bilinear(&self, x: f32, y: f32) -> [f32; 3] {
        let xm = (self.width - 1) as f32;
        let ym = (self.height - 1) as f32;
        let x = if x.is_finite() { x.clamp(0.0, xm) } else { 0.0 };
        let y = if y.is_finite() { y.clamp(0.0, ym) } else { 0.0 };
        let x0 = x.floor() as u32;
        let y0 = y.floor() as u32;
        let x1 = (x0 + 1).min(self.width - 1);
        let y1 = (y0 + 1).min(self.height - 1);
        let fx = x - x0 as f32;
        let fy = y - y0 as f32;
        let (a, b, c, d) = (self.get(x0, y0), self.get(x1, y0), self.get(x0, y1), self.get(x1, y1));
        std::array::from_fn(|k| {
            (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
        })
    }

    /// Luminance (Rec. 601 weights) as a single-channel buffer.
    pub fn to_gray(&self) -> Vec<f32> {
        self.data.chunks_exact(3).map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]).collect()
    }

    /// Area downsampling by `factor` (mean of each `factor x factor` block; a remainder at the
    /// right or bottom edge is dropped). Pair with [`crate::Intrinsics::downsampled`].
    pub fn downsampled(&self, factor: u32) -> RgbImage {
        assert!(factor >= 1 && self.width >= factor && self.height >= factor, "bad downsampling factor");
        let (w, h) = (self.width / factor, self.height / factor);
        let mut out = RgbImage::new(w, h);
        let inv = 1.0 / (factor * factor) as f32;
        for v in 0..h {
            for u in 0..w {
                let mut acc = [0.0f32; 3];
                for dv in 0..factor {
                    for du in 0..factor {
                        let p = self.get(u * factor + du, v * factor + dv);
                        for k in 0..3 {
                            acc[k] += p[k];
                        }
                    }
                }
                out.set(u, v, acc.map(|a| a * inv));
            }
        }
        out
    }

    /// Reads an 8- or 16-bit PNG or a JPEG (grey images are expanded to RGB).
    pub fn read(path: &Path) -> Result<Self, CoreError> {
        let img = open_image(path)?;
        let rgb = img.to_rgb32f();
        let (w, h) = rgb.dimensions();
        Self::from_vec(w, h, rgb.into_raw())
    }

    /// Encodes as an 8-bit PNG, clamping to `[0, 1]`.
    pub fn to_png(&self) -> Result<Vec<u8>, CoreError> {
        let bytes: Vec<u8> = self.data.iter().map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
        let buf = image::RgbImage::from_raw(self.width, self.height, bytes).expect("size checked at construction");
        let mut out = std::io::Cursor::new(Vec::new());
        buf.write_to(&mut out, image::ImageFormat::Png).map_err(|e| CoreError::image(Path::new("<png>"), e))?;
        Ok(out.into_inner())
    }

    /// Writes an 8-bit image (PNG or JPEG by extension), clamping to `[0, 1]`.
    pub fn write(&self, path: &Path) -> Result<(), CoreError> {
        let bytes: Vec<u8> = self.data.iter().map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
        let buf = image::RgbImage::from_raw(self.width, self.height, bytes).expect("size checked at construction");
        write_image_atomically(path, |w, format| buf.write_to(w, format))
    }
}

impl DepthImage {
    /// An all-invalid depth image. Panics on a zero size.
    pub fn new(width: u32, height: u32) -> Self {
        assert!(width > 0 && height > 0, "image size must be non-zero");
        Self { width, height, data: vec![0.0; width as usize * height as usize] }
    }

    /// From row-major depths in metres.
    pub fn from_vec(width: u32, height: u32, data: Vec<f32>) -> Result<Self, CoreError> {
        check_size(width, height, 1, data.len())?;
        Ok(Self { width, height, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Row-major depths.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    /// Mutable row-major depths.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }
    /// Depth at `(u, v)`.
    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.data[v as usize * self.width as usize + u as usize]
    }
    /// Sets the depth at `(u, v)`.
    pub fn set(&mut self, u: u32, v: u32, d: f32) {
        self.data[v as usize * self.width as usize + u as usize] = d;
    }

    /// Whether a depth value is valid (finite and positive; NaN fails).
    pub fn is_valid(d: f32) -> bool {
        d > 0.0 && d.is_finite()
    }

    /// Area downsampling averaging the valid depths of each block (invalid if none).
    pub fn downsampled(&self, factor: u32) -> DepthImage {
        self.downsampled_where(factor, |b| b.valid > 0)
    }

    /// Downsampling for a sensor's depth: each block keeps the mean of its valid depths only
    /// when every one of them lies within `max_relative_spread` of the block's nearest depth
    /// (`max - min <= spread * min`); a block that straddles a depth edge, or holds fewer than
    /// half valid samples, becomes invalid. Averaging across an edge would invent a surface
    /// between foreground and background (a "flying pixel"), and a block half missing is
    /// what a Kinect leaves at edges and on dark or shiny surfaces.
    pub fn downsampled_edge_aware(&self, factor: u32, max_relative_spread: f32) -> DepthImage {
        let need = (factor * factor).div_ceil(2);
        self.downsampled_where(factor, |b| b.valid >= need && b.max - b.min <= max_relative_spread * b.min)
    }

    /// Each `factor` x `factor` block becomes the mean of its valid depths where `keep` accepts
    /// the block's statistics, invalid elsewhere.
    fn downsampled_where(&self, factor: u32, keep: impl Fn(&DepthBlock) -> bool) -> DepthImage {
        assert!(factor >= 1 && self.width >= factor && self.height >= factor, "bad downsampling factor");
        let (w, h) = (self.width / factor, self.height / factor);
        let mut out = DepthImage::new(w, h);
        for v in 0..h {
            for u in 0..w {
                let mut b = DepthBlock { sum: 0.0, valid: 0, min: f32::INFINITY, max: 0.0 };
                for dv in 0..factor {
                    for du in 0..factor {
                        let d = self.get(u * factor + du, v * factor + dv);
                        if Self::is_valid(d) {
                            b.sum += d;
                            b.valid += 1;
                            b.min = b.min.min(d);
                            b.max = b.max.max(d);
                        }
                    }
                }
                if keep(&b) {
                    out.set(u, v, b.sum / b.valid as f32);
                }
            }
        }
        out
    }

    /// Reads a 16-bit depth PNG, dividing raw values by `factor` (TUM 5000, Replica 6553.5).
    /// 8-bit images are rejected: they cannot hold metric depth.
    pub fn read_png16(path: &Path, factor: f64) -> Result<Self, CoreError> {
        let img = open_image(path)?;
        let luma = match img {
            image::DynamicImage::ImageLuma16(l) => l,
            other => {
                return Err(CoreError::DepthFormat {
                    path: path.to_path_buf(),
                    found: format!("{:?}", other.color()),
                });
            }
        };
        let (w, h) = luma.dimensions();
        let inv = 1.0 / factor;
        let data = luma.into_raw().into_iter().map(|r| (r as f64 * inv) as f32).collect();
        Self::from_vec(w, h, data)
    }

    /// Writes a 16-bit PNG with raw value `round(depth * factor)`, saturating; invalid as 0.
    pub fn write_png16(&self, path: &Path, factor: f64) -> Result<(), CoreError> {
        let raw: Vec<u16> = self
            .data
            .iter()
            .map(|&d| if Self::is_valid(d) { (d as f64 * factor).round().clamp(0.0, 65535.0) as u16 } else { 0 })
            .collect();
        let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(self.width, self.height, raw)
            .expect("size checked at construction");
        write_image_atomically(path, |w, format| buf.write_to(w, format))
    }
}

/// Encodes an image atomically into `path` in the format its extension names (see
/// [`crate::io::write_atomically`]: no torn or empty file is left on failure).
fn write_image_atomically(
    path: &Path,
    encode: impl FnOnce(&mut std::io::Cursor<Vec<u8>>, image::ImageFormat) -> image::ImageResult<()>,
) -> Result<(), CoreError> {
    let format = image::ImageFormat::from_path(path).map_err(|e| CoreError::image(path, e))?;
    let mut bytes = std::io::Cursor::new(Vec::new());
    encode(&mut bytes, format).map_err(|e| CoreError::image(path, e))?;
    crate::io::write_bytes_atomically(path, bytes.get_ref())
}

/// The size of the image in `path`, read from its header only (nothing is decoded).
pub fn image_size(path: &Path) -> Result<(u32, u32), CoreError> {
    image_reader(path)?.into_dimensions().map_err(|e| CoreError::image(path, e))
}

/// A decoder of the image file `path`: a regular file within [`FileKind::Image`]'s limit, its
/// format from its contents (the extension where the contents say nothing).
fn image_reader(path: &Path) -> Result<image::ImageReader<std::io::BufReader<std::fs::File>>, CoreError> {
    let (file, size) = crate::io::open_regular(path, FileKind::Image)?;
    if size == 0 {
        return Err(CoreError::image(path, "empty file (0 bytes)"));
    }
    let mut reader = image::ImageReader::new(std::io::BufReader::new(file));
    if let Ok(format) = image::ImageFormat::from_path(path) {
        reader.set_format(format);
    }
    reader.with_guessed_format().map_err(|e| CoreError::io(path, e))
}

/// Decodes the image file `path` (see [`image_reader`]).
fn open_image(path: &Path) -> Result<image::DynamicImage, CoreError> {
    image_reader(path)?.decode().map_err(|e| CoreError::image(path, e))
}

/// The valid depths of one block of a downsampling: their sum, count and range.
struct DepthBlock {
    sum: f32,
    valid: u32,
    min: f32,
    max: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_is_checked() {
        assert!(RgbImage::from_vec(2, 2, vec![0.0; 11]).is_err());
        assert!(RgbImage::from_vec(0, 2, vec![]).is_err());
        assert!(DepthImage::from_vec(3, 2, vec![0.0; 6]).is_ok());
    }

    #[test]
    fn area_downsampling_averages_blocks() {
        let img = RgbImage::from_vec(2, 2, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.0, 1.0]).unwrap();
        let d = img.downsampled(2);
        assert_eq!(d.get(0, 0), [0.5, 0.375, 0.625]);
        let depth = DepthImage::from_vec(2, 2, vec![1.0, 0.0, 3.0, f32::NAN]).unwrap();
        assert_eq!(depth.downsampled(2).get(0, 0), 2.0);
    }

    #[test]
    fn edge_aware_depth_downsampling_drops_edges_and_holes() {
        // Four 2x2 blocks: flat (kept, averaged), across an edge (1 m beside 3 m: dropped),
        // half missing (kept: 2 of 4 valid), one valid (dropped).
        #[rustfmt::skip]
        let data = vec![
            2.0, 2.02, 1.0, 3.0,   1.5, 0.0, 4.0, 0.0,
            2.0, 2.02, 1.0, 3.0,   1.5, 0.0, 0.0, f32::NAN,
        ];
        let depth = DepthImage::from_vec(8, 2, data).unwrap();
        let d = depth.downsampled_edge_aware(2, 0.05);
        assert_eq!((d.width(), d.height()), (4, 1));
        assert!((d.get(0, 0) - 2.01).abs() < 1e-6, "{}", d.get(0, 0));
        assert_eq!(d.get(1, 0), 0.0);
        assert_eq!(d.get(2, 0), 1.5);
        assert_eq!(d.get(3, 0), 0.0);
        // The plain average keeps the edge block as a surface that is not there.
        assert_eq!(depth.downsampled(2).get(1, 0), 2.0);
    }

    #[test]
    fn png_roundtrips() {
        let dir = tempfile::tempdir().unwrap();
        let mut img = RgbImage::new(5, 3);
        img.set(1, 2, [1.0, 0.5, 0.0]);
        let p = dir.path().join("a.png");
        img.write(&p).unwrap();
        let back = RgbImage::read(&p).unwrap();
        assert!((back.get(1, 2)[1] - 128.0 / 255.0).abs() < 1e-6);
        let mut depth = DepthImage::new(4, 4);
        depth.set(3, 1, 1.2345);
        let pd = dir.path().join("d.png");
        depth.write_png16(&pd, 5000.0).unwrap();
        let back = DepthImage::read_png16(&pd, 5000.0).unwrap();
        assert!((back.get(3, 1) - 1.2345).abs() < 1e-4);
        // An 8-bit image is not a depth map.
        let err = DepthImage::read_png16(&p, 5000.0).unwrap_err();
        assert!(err.to_string().contains("a.png"), "{err}");
    }
}
