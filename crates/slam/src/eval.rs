//! The evaluation protocol: which frames, pixels and trajectory each figure of `metrics.json`
//! measures. Peers disagree on these choices, so every run names the protocol it used
//! ([`EvalDescription`], written as `metrics.json`'s `evaluation`).
//!
//! | | frames rendered | PSNR pixels | SSIM, LPIPS images | headline ATE |
//! |---|---|---|---|---|
//! | `motiongs` (default) | every 5th frame that was not tracked | valid depth (all without depth) | full, unmasked | keyframes |
//! | `monogs` | frames 0, 5, 10, ... before the last, except mapped keyframes | values where the reference is `> 0` | full, unmasked | keyframes |
//! | `splatam` | frame 0 and every frame `t` with `(t + 1) % 5 == 0`, keyframes included | all pixels of both images multiplied by the valid-depth mask | the masked images | all frames |
//!
//! Common to all: renders from the final map at the estimated pose, without exposure
//! compensation (MonoGS renders its evaluation frames without it too); LPIPS (AlexNet,
//! `normalize=True`) on renders clamped to `[0, 1]`, as both peers do; PSNR and SSIM on the
//! render as it is for `motiongs` and clamped for the other two; SSIM with an 11x11 Gaussian
//! window (SplaTAM reports MS-SSIM, which this project does not compute); ATE after SE(3)
//! alignment with RGB-D and Sim(3) monocular, keyframe and all-frame ATE both reported.
//!
//! The default follows the paper as far as it says: keyframe ATE, and PSNR, SSIM and LPIPS on
//! held-out frames (the reference systems' every 5th non-keyframe frame, PSNR over valid depth:
//! `DESIGN.md`); the paper does not name its frame selection or pixel mask.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Frames between rendered evaluation frames, in every protocol.
pub const EVAL_INTERVAL: usize = 5;

/// Which evaluation protocol the figures follow (see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalProtocol {
    /// This project's default, after the paper: held-out frames, PSNR over valid depth.
    #[default]
    MotionGs,
    /// MonoGS's `eval_rendering` and `eval_ate`.
    MonoGs,
    /// SplaTAM's final `eval`.
    SplaTam,
}

/// Evaluation settings: the protocol and the LPIPS weights.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Protocol of the figures.
    pub protocol: EvalProtocol,
    /// A safetensors file of LPIPS-AlexNet weights (`tools/lpips_weights.py` makes it); absent:
    /// `metrics.json` reports no LPIPS and says why. A relative path is taken from the
    /// working directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lpips_weights: Option<PathBuf>,
}

/// Which pixels PSNR compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PsnrPixels {
    /// Pixels with valid depth (every pixel where the frame has no depth).
    ValidDepth,
    /// Values (pixel and channel) where the reference is positive.
    PositiveReference,
    /// Every pixel of the two images multiplied by the valid-depth mask.
    MaskedImages,
}

impl EvalProtocol {
    /// Every protocol.
    pub const ALL: [EvalProtocol; 3] = [EvalProtocol::MotionGs, EvalProtocol::MonoGs, EvalProtocol::SplaTam];

    /// Lower-case name, as in TOML, on the command line and in `metrics.json`.
    pub fn name(self) -> &'static str {
        match self {
            EvalProtocol::MotionGs => "motiongs",
            EvalProtocol::MonoGs => "monogs",
            EvalProtocol::SplaTam => "splatam",
        }
    }

    /// Whether frame `index` (of `frames`) is rendered for evaluation; `tracked` says whether
    /// it was tracked, `mapped` whether it is an information keyframe. For `motiongs` the
    /// caller takes every [`EVAL_INTERVAL`]-th of the frames this accepts.
    pub(crate) fn considers(self, index: usize, frames: usize, tracked: bool, mapped: bool) -> bool {
        match self {
            EvalProtocol::MotionGs => !tracked,
            EvalProtocol::MonoGs => index.is_multiple_of(EVAL_INTERVAL) && index + 1 < frames && !mapped,
            EvalProtocol::SplaTam => index == 0 || (index + 1).is_multiple_of(EVAL_INTERVAL),
        }
    }

    /// Whether the caller thins the accepted frames to every [`EVAL_INTERVAL`]-th.
    pub(crate) fn thins(self) -> bool {
        self == EvalProtocol::MotionGs
    }

    pub(crate) fn psnr_pixels(self) -> PsnrPixels {
        match self {
            EvalProtocol::MotionGs => PsnrPixels::ValidDepth,
            EvalProtocol::MonoGs => PsnrPixels::PositiveReference,
            EvalProtocol::SplaTam => PsnrPixels::MaskedImages,
        }
    }

    /// Whether PSNR and SSIM see the render clamped to `[0, 1]`.
    pub(crate) fn clamps(self) -> bool {
        self != EvalProtocol::MotionGs
    }

    /// The protocol in words, for `metrics.json`.
    pub fn describe(self) -> EvalDescription {
        let every = EVAL_INTERVAL;
        let (frames, psnr_pixels, ssim_lpips_images, headline_ate) = match self {
            EvalProtocol::MotionGs => (
                format!("every {every}th frame that was not tracked (held out from tracking and mapping)"),
                "pixels with valid depth; every pixel where the frame has no depth",
                "full images",
                "keyframes",
            ),
            EvalProtocol::MonoGs => (
                format!("frames 0, {every}, {}, ... before the last frame, except information keyframes", 2 * every),
                "pixel values where the reference is > 0",
                "full images",
                "keyframes",
            ),
            EvalProtocol::SplaTam => (
                format!("frame 0 and every frame t with (t + 1) % {every} == 0, keyframes included"),
                "all pixels of render and reference both multiplied by the valid-depth mask",
                "render and reference multiplied by the valid-depth mask (SSIM, not SplaTAM's MS-SSIM)",
                "all frames",
            ),
        };
        EvalDescription {
            protocol: self,
            frames,
            psnr_pixels: psnr_pixels.into(),
            ssim_lpips_images: ssim_lpips_images.into(),
            rendering: if self.clamps() {
                "final map at the estimated pose, no exposure compensation, clamped to [0, 1]".into()
            } else {
                "final map at the estimated pose, no exposure compensation; clamped to [0, 1] for LPIPS only".into()
            },
            headline_ate: headline_ate.into(),
            ate_alignment: "SE(3) with depth, Sim(3) monocular (Umeyama)".into(),
        }
    }
}

impl std::str::FromStr for EvalProtocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        EvalProtocol::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown evaluation protocol '{s}' (motiongs, monogs, splatam)"))
    }
}

/// What the figures of a run measure (`metrics.json`'s `evaluation`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalDescription {
    /// The protocol.
    pub protocol: EvalProtocol,
    /// Which frames are rendered for PSNR, SSIM and LPIPS.
    pub frames: String,
    /// Which pixels PSNR compares.
    pub psnr_pixels: String,
    /// What SSIM and LPIPS compare.
    pub ssim_lpips_images: String,
    /// How frames are rendered.
    pub rendering: String,
    /// Which ATE the protocol reports as its figure (`metrics.json` has both).
    pub headline_ate: String,
    /// The ATE's alignment.
    pub ate_alignment: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One name per protocol, the same for the command line, TOML and `metrics.json`.
    #[test]
    fn names_parse_back_and_match_serde() {
        for p in EvalProtocol::ALL {
            assert_eq!(p.name().parse::<EvalProtocol>(), Ok(p));
            assert_eq!(serde_json::to_value(p).unwrap(), p.name());
        }
        assert!("MonoGS".parse::<EvalProtocol>().is_err());
    }
}
