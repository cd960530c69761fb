//! The motion filter: motion keyframes from the mean flow against the last motion keyframe.

use crate::corr::{CellFlow, LocalCorr, estimate_flow, mean_motion};
use crate::{ContextMap, FeatureError, FeatureMap, FeatureNet};
use motiongs_core::RgbImage;

/// Settings of the motion filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionFilterConfig {
    /// A frame is a motion keyframe when its mean motion against the last one exceeds this,
    /// in 1/8-resolution pixels (DROID-SLAM uses 1.5 to 2.5).
    pub threshold: f32,
    /// ... or when this many frames passed since the last motion keyframe.
    pub max_interval: usize,
    /// Cells whose best match has a lower cosine similarity are left out of the mean (they are
    /// textureless or occluded).
    pub min_confidence: f32,
}

impl Default for MotionFilterConfig {
    fn default() -> Self {
        Self { threshold: 1.5, max_interval: 10, min_confidence: 0.6 }
    }
}

/// Why a frame is or is not a motion keyframe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyframeReason {
    /// The first frame of a sequence.
    First,
    /// Mean motion above the threshold.
    Motion,
    /// The maximum interval was reached.
    MaxInterval,
    /// Not a keyframe.
    None,
}

/// The decision for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionDecision {
    /// Mean motion norm against the last motion keyframe (cells); `None` for the first frame.
    pub motion: Option<f32>,
    /// Whether the frame becomes a motion keyframe.
    pub is_keyframe: bool,
    /// Why.
    pub reason: KeyframeReason,
}

/// The motion filter over any feature network.
pub struct MotionFilter<N: FeatureNet> {
    net: N,
    config: MotionFilterConfig,
    keyframe: Option<FeatureMap>,
    context: ContextMap,
    current: FeatureMap,
    since: usize,
    flow: Vec<CellFlow>,
}

impl<N: FeatureNet> MotionFilter<N> {
    /// A filter with no keyframe yet.
    pub fn new(net: N, config: MotionFilterConfig) -> Self {
        Self { net, config, keyframe: None, context: ContextMap::default(), current: FeatureMap::default(), since: 0, flow: Vec::new() }
    }

    /// The settings.
    pub fn config(&self) -> &MotionFilterConfig {
        &self.config
    }

    /// The feature network.
    pub fn net(&self) -> &N {
        &self.net
    }

    /// Mean flow norm (cells) of `image` against the last keyframe, without deciding.
    pub fn measure(&mut self, image: &RgbImage) -> Result<Option<f32>, FeatureError> {
        self.net.extract(image, &mut self.current)?;
        let Some(kf) = &self.keyframe else { return Ok(None) };
        if let Some(m) = self.net.motion(kf, &self.context, &self.current)? {
            return Ok(Some(m));
        }
        let corr = LocalCorr::new(kf, &self.current)?;
        estimate_flow(&corr, self.config.min_confidence, &mut self.flow);
        Ok(Some(mean_motion(&self.flow, kf.width, kf.height, self.config.min_confidence)))
    }

    /// Processes the next frame: measures its motion and decides.
    pub fn process(&mut self, image: &RgbImage) -> Result<MotionDecision, FeatureError> {
        let motion = self.measure(image)?;
        self.since += 1;
        let reason = match motion {
            None => KeyframeReason::First,
            Some(m) if m > self.config.threshold => KeyframeReason::Motion,
            Some(_) if self.since >= self.config.max_interval => KeyframeReason::MaxInterval,
            Some(_) => KeyframeReason::None,
        };
        let is_keyframe = reason != KeyframeReason::None;
        if is_keyframe {
            self.net.context(image, &mut self.context)?;
            std::mem::swap(self.keyframe.get_or_insert_with(FeatureMap::default), &mut self.current);
            self.since = 0;
        }
        Ok(MotionDecision { motion, is_keyframe, reason })
    }

    /// Forgets the keyframe (the next frame is a keyframe again), e.g. after a tracking loss.
    pub fn reset(&mut self) {
        self.keyframe = None;
        self.since = 0;
    }
}

