//! Weight-free feature extraction plus the motion decision, per frame.
//! Run: `cargo bench -p motiongs-features --bench motion`.

use motiongs_core::SyntheticConfig;
use motiongs_features::{GradientFeatures, MotionFilter, MotionFilterConfig};

fn main() {
    divan::main();
}

#[divan::bench(args = [(320u32, 240u32), (640, 480)], sample_count = 20)]
fn weight_free_frame(bencher: divan::Bencher, (w, h): (u32, u32)) {
    let seq = SyntheticConfig { width: w, height: h, frames: 2, ..Default::default() }.generate().unwrap();
    // max_interval 1: every frame becomes the keyframe of the next, so each call does the full work.
    let mut filter = MotionFilter::new(GradientFeatures::default(), MotionFilterConfig { max_interval: 1, threshold: f32::INFINITY, ..Default::default() });
    filter.process(&seq.frames[0].rgb).unwrap();
    let mut i = 0;
    bencher.bench_local(|| {
        i += 1;
        filter.process(&seq.frames[i % 2].rgb).unwrap()
    });
}
