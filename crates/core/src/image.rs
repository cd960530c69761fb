//! One image type, [`Image<T, C>`]: a row-major image of `C` interleaved channels of `T`, with
//! a checked, non-zero size (kornia-rs's `Image<T, C>` is the model). Its aliases and newtype
//! name what the pipeline holds:
//!
//! - [`RgbImage`] = `Image<f32, 3>`: colour, values nominally in `[0, 1]`;
//! - [`GrayImage`] = `Image<f32, 1>`: luminance (Rec. 601), for the monocular front-end;
//! - [`DepthImage`]: a newtype of `Image<f32, 1>` in metres, `0` (or anything not finite and
//!   positive) invalid. It is its own type because its downsampling averages valid depths
//!   only, where a grey image's averages every pixel (a black pixel is valid luminance).
//!
//! Area downsampling for pyramids; PNG/JPEG I/O via `image`.
//!
//! ```
//! use motiongs_core::{GrayImage, RgbImage};
//! let mut rgb = RgbImage::new(4, 2);
//! rgb.set(1, 0, [1.0, 1.0, 1.0]);
//! let half = rgb.downsampled(2);
//! assert_eq!((half.width(), half.height()), (2, 1));
//! assert_eq!(half.get(0, 0), [0.25, 0.25, 0.25]);
//! let gray: GrayImage = rgb.to_gray();
//! assert!((gray.get(1, 0) - 1.0).abs() < 1e-6);
//! ```

use crate::CoreError;
use crate::io::FileKind;
use std::path::Path;

/// A row-major image of `C` interleaved channels of `T` (pixel `(u, v)`'s channels are
/// `data[C * (v * width + u)..][..C]`); the size is checked at construction and never zero.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<T, const C: usize> {
    width: u32,
    height: u32,
    data: Vec<T>,
}

/// An RGB image, interleaved `f32` channels, values nominally in `[0, 1]`.
pub type RgbImage = Image<f32, 3>;

/// A single-channel luminance image.
pub type GrayImage = Image<f32, 1>;

/// A depth image in metres, row-major; `0` (or anything not finite and positive) is invalid.
/// A newtype of [`GrayImage`]'s storage ([`Self::as_image`]) with depth's own downsampling.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage(Image<f32, 1>);

fn check_size(width: u32, height: u32, channels: usize, len: usize) -> Result<(), CoreError> {
    let expected = width as usize * height as usize * channels;
    if width == 0 || height == 0 || len != expected {
        Err(CoreError::ImageSize { width, height, channels, len })
    } else {
        Ok(())
    }
}

impl<T: Copy + Default, const C: usize> Image<T, C> {
    /// An image of `T::default()` (black, or invalid depth). Panics on a zero size (an
    /// invariant of the caller).
    pub fn new(width: u32, height: u32) -> Self {
        assert!(width > 0 && height > 0, "image size must be non-zero");
        Self { width, height, data: vec![T::default(); width as usize * height as usize * C] }
    }

    /// From interleaved row-major data; the length must be `C * width * height`.
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Result<Self, CoreError> {
        check_size(width, height, C, data.len())?;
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
    /// Interleaved row-major data.
    pub fn data(&self) -> &[T] {
        &self.data
    }
    /// Mutable interleaved row-major data.
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }
    /// The data, consumed.
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
    /// Pixel `(u, v)`'s channels.
    pub fn pixel(&self, u: u32, v: u32) -> [T; C] {
        let i = C * (v as usize * self.width as usize + u as usize);
        std::array::from_fn(|k| self.data[i + k])
    }
    /// Sets pixel `(u, v)`'s channels.
    pub fn set_pixel(&mut self, u: u32, v: u32, px: [T; C]) {
        let i = C * (v as usize * self.width as usize + u as usize);
        self.data[i..i + C].copy_from_slice(&px);
    }
}

impl<const C: usize> Image<f32, C> {
    /// Area downsampling by `factor` (mean of each `factor x factor` block; a remainder at the
    /// right or bottom edge is dropped). Pair with [`crate::Intrinsics::downsampled`].
    pub fn downsampled(&self, factor: u32) -> Self {
        assert!(factor >= 1 && self.width >= factor && self.height >= factor, "bad downsampling factor");
        let (w, h) = (self.width / factor, self.height / factor);
        let mut out = Self::new(w, h);
        let inv = 1.0 / (factor * factor) as f32;
        for v in 0..h {
            for u in 0..w {
                let mut acc = [0.0f32; C];
                for dv in 0..factor {
                    for du in 0..factor {
                        let p = self.pixel(u * factor + du, v * factor + dv);
                        for k in 0..C {
                            acc[k] += p[k];
                        }
                    }
                }
                out.set_pixel(u, v, acc.map(|a| a * inv));
            }
        }
        out
    }
}

impl<T: Copy + Default> Image<T, 3> {
    /// Pixel `(u, v)`.
    pub fn get(&self, u: u32, v: u32) -> [T; 3] {
        self.pixel(u, v)
    }
    /// Sets pixel `(u, v)`.
    pub fn set(&mut self, u: u32, v: u32, px: [T; 3]) {
        self.set_pixel(u, v, px);
    }
}

impl<T: Copy + Default> Image<T, 1> {
    /// The value at `(u, v)`.
    pub fn get(&self, u: u32, v: u32) -> T {
        self.data[v as usize * self.width as usize + u as usize]
    }
    /// Sets the value at `(u, v)`.
    pub fn set(&mut self, u: u32, v: u32, value: T) {
        self.data[v as usize * self.width as usize + u as usize] = value;
    }
}

impl RgbImage {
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

    /// Sharpness: the mean squared central-difference gradient of the Rec. 601 luminance
    /// over the interior pixels (Tenengrad without a threshold; per pixel the sum of
    /// `(L(x+1) - L(x-1))^2` and `(L(y+1) - L(y-1))^2`). Motion blur lowers it, and so does a
    /// view of plain surfaces: compare frames of one sequence by ratio. 0 for an image under
    /// 3x3.
    pub fn sharpness(&self) -> f32 {
        let (w, h) = (self.width as usize, self.height as usize);
        if w < 3 || h < 3 {
            return 0.0;
        }
        let luma = |i: usize| 0.299 * self.data[3 * i] + 0.587 * self.data[3 * i + 1] + 0.114 * self.data[3 * i + 2];
        let mut sum = 0.0f64;
        for y in 1..h - 1 {
            let mut row = 0.0f32;
            for x in 1..w - 1 {
                let i = y * w + x;
                let (gx, gy) = (luma(i + 1) - luma(i - 1), luma(i + w) - luma(i - w));
                row += gx * gx + gy * gy;
            }
            sum += row as f64;
        }
        (sum / ((w - 2) * (h - 2)) as f64) as f32
    }

    /// Luminance (Rec. 601 weights).
    pub fn to_gray(&self) -> GrayImage {
        let data = self.data.chunks_exact(3).map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]).collect();
        GrayImage { width: self.width, height: self.height, data }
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

impl GrayImage {
    /// Rec. 601 luminance of `rgb` ([`RgbImage::to_gray`]).
    pub fn from_rgb(rgb: &RgbImage) -> Self {
        rgb.to_gray()
    }

    /// The value at integer `(x, y)`, indexed as the kernels that use it count.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width as usize + x]
    }

    /// Bilinear sample at `(x, y)`, `None` outside the pixel centres' hull (or non-finite).
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> Option<f32> {
        let (width, height) = (self.width as usize, self.height as usize);
        if !(x >= 0.0 && y >= 0.0 && x <= (width - 1) as f32 && y <= (height - 1) as f32) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let bottom = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }

    /// Downsampled by a power-of-two `factor` as repeated [`Self::half`] (1 is a copy; the
    /// means of means differ from [`Image::downsampled`]'s one mean in the last bits for
    /// factors over 2), as [`crate::Intrinsics::downsampled`] by the same factor describes it.
    pub fn downsampled_by_halving(&self, factor: u32) -> Self {
        assert!(factor.is_power_of_two(), "downsampling factor {factor} is not a power of two");
        (0..factor.trailing_zeros()).fold(self.clone(), |g, _| g.half())
    }

    /// Half resolution by 2x2 box averaging (odd last row/column dropped).
    pub fn half(&self) -> Self {
        let (w, h) = (self.width as usize / 2, self.height as usize / 2);
        assert!(w > 0 && h > 0, "a {}x{} image has no half", self.width, self.height);
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let s = self.at(2 * x, 2 * y) + self.at(2 * x + 1, 2 * y) + self.at(2 * x, 2 * y + 1) + self.at(2 * x + 1, 2 * y + 1);
                data.push(0.25 * s);
            }
        }
        Self { width: w as u32, height: h as u32, data }
    }
}

impl DepthImage {
    /// An all-invalid depth image. Panics on a zero size.
    pub fn new(width: u32, height: u32) -> Self {
        Self(Image::new(width, height))
    }

    /// From row-major depths in metres.
    pub fn from_vec(width: u32, height: u32, data: Vec<f32>) -> Result<Self, CoreError> {
        Image::from_vec(width, height, data).map(Self)
    }

    /// Depths from a single-channel image of metres.
    pub fn from_image(image: Image<f32, 1>) -> Self {
        Self(image)
    }

    /// The depths as a plain single-channel image.
    pub fn as_image(&self) -> &Image<f32, 1> {
        &self.0
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.0.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.0.height
    }
    /// Row-major depths.
    pub fn data(&self) -> &[f32] {
        &self.0.data
    }
    /// Mutable row-major depths.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.0.data
    }
    /// Depth at `(u, v)`.
    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.0.get(u, v)
    }
    /// Sets the depth at `(u, v)`.
    pub fn set(&mut self, u: u32, v: u32, d: f32) {
        self.0.set(u, v, d);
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
        assert!(factor >= 1 && self.width() >= factor && self.height() >= factor, "bad downsampling factor");
        let (w, h) = (self.width() / factor, self.height() / factor);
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
            .data()
            .iter()
            .map(|&d| if Self::is_valid(d) { (d as f64 * factor).round().clamp(0.0, 65535.0) as u16 } else { 0 })
            .collect();
        let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(self.width(), self.height(), raw)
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
    fn sharpness_is_the_mean_squared_gradient_and_blur_lowers_it() {
        // A horizontal ramp of luminance 0.1 a pixel (grey pixels): every interior pixel has
        // gx = 0.2, gy = 0.
        let ramp: Vec<f32> = (0..4 * 5).flat_map(|i| [0.1 * (i % 5) as f32; 3]).collect();
        let ramp = RgbImage::from_vec(5, 4, ramp).unwrap();
        assert!((ramp.sharpness() - 0.04).abs() < 1e-6, "{}", ramp.sharpness());
        // Only the luminance counts, with Rec. 601 weights: a green ramp.
        let green: Vec<f32> = (0..4 * 5).flat_map(|i| [0.0, 0.1 * (i % 5) as f32, 0.0]).collect();
        let expected = (0.587f32 * 0.2).powi(2);
        assert!((RgbImage::from_vec(5, 4, green).unwrap().sharpness() - expected).abs() < 1e-6);
        // A checkerboard, and the same blurred horizontally by a 3-tap box.
        let (w, h) = (16usize, 8usize);
        let sharp: Vec<f32> = (0..w * h).flat_map(|i| [((i % w / 2 + i / w / 2) % 2) as f32; 3]).collect();
        let blurred: Vec<f32> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                let v = (x.saturating_sub(1)..=(x + 1).min(w - 1)).map(|xx| sharp[3 * (y * w + xx)]).sum::<f32>()
                    / ((x + 1).min(w - 1) - x.saturating_sub(1) + 1) as f32;
                [v; 3]
            })
            .collect();
        let (s, b) = (RgbImage::from_vec(w as u32, h as u32, sharp).unwrap().sharpness(), RgbImage::from_vec(w as u32, h as u32, blurred).unwrap().sharpness());
        assert!(b < 0.8 * s, "blurred {b} against sharp {s}");
        assert_eq!(RgbImage::new(2, 5).sharpness(), 0.0);
    }

    #[test]
    fn pixels_are_interleaved_row_major() {
        let mut img = Image::<u8, 2>::from_vec(3, 2, (0..12).collect()).unwrap();
        assert_eq!(img.pixel(1, 1), [8, 9]);
        assert_eq!(img.pixel(2, 0), [4, 5]);
        img.set_pixel(0, 1, [20, 21]);
        assert_eq!(&img.data()[6..8], &[20, 21]);
        assert!(Image::<u8, 2>::from_vec(3, 2, vec![0; 11]).is_err());
        let gray = GrayImage::from_vec(3, 2, vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5]).unwrap();
        assert_eq!((gray.get(2, 1), gray.at(1, 1)), (0.5, 0.4));
    }

    #[test]
    fn grey_and_depth_downsample_differently() {
        // A black pixel is valid luminance but invalid depth.
        let gray = GrayImage::from_vec(2, 2, vec![0.0, 1.0, 1.0, 1.0]).unwrap();
        assert_eq!(gray.downsampled(2).get(0, 0), 0.75);
        assert_eq!(gray.half().get(0, 0), 0.75);
        let depth = DepthImage::from_image(gray);
        assert_eq!(depth.downsampled(2).get(0, 0), 1.0);
        assert_eq!(depth.as_image().get(0, 0), 0.0);
    }

    #[test]
    fn halving_repeats_the_two_by_two_mean() {
        let gray = GrayImage::from_vec(4, 4, (0..16).map(|i| (i * i) as f32).collect()).unwrap();
        let quarter = gray.downsampled_by_halving(4);
        assert_eq!((quarter.width(), quarter.height()), (1, 1));
        // Means of the four 2x2 means: (0+1+16+25)/4, (4+9+36+49)/4, (64+81+144+169)/4, (100+121+196+225)/4.
        assert_eq!(quarter.get(0, 0), (10.5 + 24.5 + 114.5 + 160.5) / 4.0);
        assert_eq!(gray.downsampled_by_halving(1), gray);
        assert_eq!(gray.downsampled_by_halving(2), gray.half());
        let rgb = RgbImage::from_vec(1, 1, vec![1.0, 0.0, 0.5]).unwrap();
        assert!((rgb.to_gray().get(0, 0) - (0.299 + 0.057)).abs() < 1e-6);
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
