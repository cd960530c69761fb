//! Cost of reading a bag's frames against the folder of the same frames (BENCHMARKS.md,
//! "ROS bags").
//!
//! `MOTIONGS_BENCH_BAG` names a bag and `MOTIONGS_BENCH_FOLDER` its folder (for the real
//! sequence: `python tools/rosbag_fixture.py TUM_DIR OUT --only mcap-raw` writes both);
//! without them, the committed 32x24 fixture. Each sample opens the input (the bag's index
//! pass) and decodes every frame (colour, depth, undistortion), as a run does.

use motiongs_bag::{BagDataset, BagOptions};
use motiongs_core::{Dataset, DatasetOptions, TumDataset};
use std::path::PathBuf;

fn input(var: &str, fixture: &str) -> PathBuf {
    std::env::var_os(var).map(PathBuf::from).unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbags").join(fixture))
}

fn read_all(d: &dyn Dataset) -> usize {
    (0..d.len()).map(|i| d.frame(i).expect("a frame").rgb.data().len()).sum()
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn bag_open_and_every_frame() -> usize {
    let bag = BagDataset::open(&input("MOTIONGS_BENCH_BAG", "mcap_raw"), &BagOptions { with_depth: true, ..BagOptions::default() }).expect("the bag opens");
    read_all(&bag)
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn bag_open_only() -> usize {
    BagDataset::open(&input("MOTIONGS_BENCH_BAG", "mcap_raw"), &BagOptions { with_depth: true, ..BagOptions::default() }).expect("the bag opens").len()
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn folder_open_and_every_frame() -> usize {
    let folder = TumDataset::open(&input("MOTIONGS_BENCH_FOLDER", "folder_mm"), &DatasetOptions::default()).expect("the folder opens");
    read_all(&folder)
}

fn main() {
    divan::main();
}
