//! Synthetic sequence generation: 100 frames at 640x480, rendered and written in the TUM layout.
//! Run: `cargo bench -p motiongs-core --bench synth`.

use motiongs_core::{SyntheticConfig, write_tum_layout};

fn main() {
    divan::main();
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn write_100_frames_640x480(bencher: divan::Bencher) {
    let cfg = SyntheticConfig { width: 640, height: 480, frames: 100, ..Default::default() };
    bencher.bench(|| {
        let dir = tempfile::tempdir().unwrap();
        write_tum_layout(&cfg, dir.path()).unwrap();
    });
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn render_100_frames_640x480_in_memory(bencher: divan::Bencher) {
    let cfg = SyntheticConfig { width: 640, height: 480, frames: 100, ..Default::default() };
    bencher.bench(|| cfg.generate().unwrap());
}
