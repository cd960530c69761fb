//! LPIPS-AlexNet of one image pair (seeded untrained weights: the cost does not depend on the
//! values). Run: `cargo bench -p motiongs-features --bench lpips`.

use motiongs_core::SyntheticConfig;
use motiongs_features::Lpips;

fn main() {
    divan::main();
}

#[divan::bench(args = [(320, 240), (640, 480)], sample_count = 10)]
fn pair(bencher: divan::Bencher, (w, h): (u32, u32)) {
    let seq = SyntheticConfig { width: w, height: h, frames: 2, ..Default::default() }.generate().unwrap();
    let mut lpips = Lpips::seeded(1);
    lpips.distance(&seq.frames[0].rgb, &seq.frames[1].rgb).unwrap();
    bencher.bench_local(|| lpips.distance(&seq.frames[0].rgb, &seq.frames[1].rgb).unwrap());
}
