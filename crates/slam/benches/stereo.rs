//! The monocular depth search of one keyframe: `motiongs_slam::stereo::sweep` on the
//! synthetic room at 320x240, reference frame 40 against the five keyframes before it
//! (frames 0, 8, 16, 24 and 32, true poses), on the pixels mapping searches for a keyframe: a
//! grid of every 4th pixel in both directions and one in 16 of the rest (the growth
//! candidates of an empty map; the search itself does not depend on which).
//!
//! Run: `cargo bench -p motiongs-slam --bench stereo`.

use motiongs_core::{Dataset, GrayImage, SyntheticConfig};
use motiongs_slam::stereo::{StereoConfig, StereoView, sweep};

fn main() {
    divan::main();
}

#[divan::bench(sample_count = 10)]
fn sweep_one_keyframe(bencher: divan::Bencher) {
    let seq = SyntheticConfig { width: 320, height: 240, frames: 41, ..Default::default() }.generate().expect("the room generates");
    let k = seq.camera();
    let view = |i: usize| {
        let f = seq.frame(i).expect("in the sequence");
        (GrayImage::from_rgb(&f.rgb), f.gt_world_from_camera.expect("ground truth").inverse())
    };
    let (reference, reference_pose) = view(40);
    let sources: Vec<(GrayImage, motiongs_core::Se3)> = [0, 8, 16, 24, 32].into_iter().map(view).collect();
    let views: Vec<StereoView<'_>> = sources.iter().map(|(g, p)| StereoView { gray: g, camera_from_world: *p }).collect();
    let (w, h) = (k.width as usize, k.height as usize);
    let pixels: Vec<usize> = (0..w * h).filter(|&i| ((i % w) % 4 == 0 && (i / w) % 4 == 0) || i % 16 == 1).collect();
    let cfg = StereoConfig::around(2.0);
    let found = sweep(StereoView { gray: &reference, camera_from_world: reference_pose }, &views, &k, &pixels, &cfg);
    eprintln!("{} pixels searched, {} given a depth", pixels.len(), found.iter().flatten().count());
    bencher.bench_local(|| sweep(StereoView { gray: &reference, camera_from_world: reference_pose }, &views, &k, &pixels, &cfg));
}
