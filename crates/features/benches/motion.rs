//! Feature extraction plus the motion decision, per frame, for the weight-free path and the
//! DROID-style path (seeded untrained weights: the cost does not depend on the values).
//! Run: `cargo bench -p motiongs-features --bench motion`.

use motiongs_core::SyntheticConfig;
use motiongs_features::{DroidNet, DroidWeights, FeatureNet, GradientFeatures, MotionFilter, MotionFilterConfig};

fn main() {
    divan::main();
}

/// Alternates two frames through `filter`, one frame a call.
fn run<N: FeatureNet>(bencher: divan::Bencher, (w, h): (u32, u32), mut filter: MotionFilter<N>) {
    let seq = SyntheticConfig { width: w, height: h, frames: 2, ..Default::default() }.generate().unwrap();
    filter.process(&seq.frames[0].rgb).unwrap();
    let mut i = 0;
    bencher.bench_local(|| {
        i += 1;
        filter.process(&seq.frames[i % 2].rgb).unwrap()
    });
}

/// Every frame becomes the keyframe of the next (max_interval 1): the full work each call.
fn every_frame_a_keyframe() -> MotionFilterConfig {
    MotionFilterConfig { max_interval: 1, threshold: f32::INFINITY, ..Default::default() }
}

/// No frame after the first becomes a keyframe: features, correlation and motion only.
fn no_new_keyframes() -> MotionFilterConfig {
    MotionFilterConfig { max_interval: usize::MAX, threshold: f32::INFINITY, ..Default::default() }
}

#[divan::bench(args = [(320u32, 240u32), (640, 480)], sample_count = 20)]
fn weight_free_frame(bencher: divan::Bencher, size: (u32, u32)) {
    run(bencher, size, MotionFilter::new(GradientFeatures::default(), every_frame_a_keyframe()));
}

/// A frame that stays a non-keyframe: fnet, correlation, one update step.
#[divan::bench(args = [(320u32, 240u32), (640, 480)], sample_count = 5)]
fn droid_frame(bencher: divan::Bencher, size: (u32, u32)) {
    let net = DroidNet::new(&DroidWeights::seeded(1)).unwrap();
    run(bencher, size, MotionFilter::new(net, no_new_keyframes()));
}

/// A frame that becomes a keyframe: the above plus the context encoder.
#[divan::bench(args = [(320u32, 240u32), (640, 480)], sample_count = 5)]
fn droid_keyframe(bencher: divan::Bencher, size: (u32, u32)) {
    let net = DroidNet::new(&DroidWeights::seeded(1)).unwrap();
    run(bencher, size, MotionFilter::new(net, every_frame_a_keyframe()));
}
