//! A frame prepared for tracking: colour, depth, intrinsics and the gradient mask at each
//! level of a 2x2 area pyramid.

use crate::losses::gradient_mask;
use motiongs_core::{DepthImage, Intrinsics, RgbImage};

/// One level of a frame's pyramid.
pub struct FrameLevel {
    /// Colour.
    pub rgb: RgbImage,
    /// Depth, when the frame has it (and the mode uses it).
    pub depth: Option<DepthImage>,
    /// Intrinsics of this level.
    pub intrinsics: Intrinsics,
    /// High-gradient pixel mask.
    pub mask: Vec<bool>,
}

/// A frame prepared for tracking: level 0 is full resolution.
pub struct FramePyramid {
    /// Levels, finest first.
    pub levels: Vec<FrameLevel>,
}

impl FramePyramid {
    /// Builds `levels` levels by 2x2 area downsampling.
    pub fn new(rgb: &RgbImage, depth: Option<&DepthImage>, k: Intrinsics, levels: u32) -> Self {
        let mut out = Vec::new();
        let (mut r, mut d, mut kk) = (rgb.clone(), depth.cloned(), k);
        for l in 0..levels.max(1) {
            if l > 0 {
                if r.width() < 16 || r.height() < 16 {
                    break;
                }
                r = r.downsampled(2);
                d = d.map(|x| x.downsampled(2));
                kk = kk.downsampled(2);
            }
            let mask = gradient_mask(r.data(), r.width() as usize, r.height() as usize);
            out.push(FrameLevel { rgb: r.clone(), depth: d.clone(), intrinsics: kk, mask });
        }
        Self { levels: out }
    }
}

