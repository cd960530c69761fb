//! Checks that a bag serves the frames of a TUM folder bit for bit (a conversion's check):
//!
//!     cargo run --release -p motiongs-bag --example compare_frames -- BAG FOLDER
//!
//! Prints the first differences and exits with 1 if there are any.

use motiongs_bag::{BagDataset, BagOptions};
use motiongs_core::{Dataset, DatasetOptions, TumDataset};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, bag, folder] = args.as_slice() else {
        return Err("usage: compare_frames BAG FOLDER".into());
    };
    let bag = BagDataset::open(bag.as_ref(), &BagOptions { with_depth: true, ..BagOptions::default() })?;
    let folder = TumDataset::open(folder.as_ref(), &DatasetOptions::default())?;
    let mut diffs = Vec::new();
    if bag.len() != folder.len() || bag.camera() != folder.camera() {
        diffs.push(format!("{} frames of {:?} against {} of {:?}", bag.len(), bag.camera(), folder.len(), folder.camera()));
    }
    let (gb, gf) = (bag.ground_truth()?, folder.ground_truth()?);
    if gb.stamps != gf.stamps || gb.poses != gf.poses {
        diffs.push(format!("ground truth: {} poses against {}", gb.len(), gf.len()));
    }
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for i in 0..bag.len().min(folder.len()) {
        let (b, f) = (bag.frame(i)?, folder.frame(i)?);
        if b.timestamp.to_bits() != f.timestamp.to_bits() || bits(b.rgb.data()) != bits(f.rgb.data()) || b.gt_world_from_camera != f.gt_world_from_camera {
            diffs.push(format!("frame {i}: timestamp, colour or ground truth differ"));
        }
        if b.depth.as_ref().map(|d| bits(d.data())) != f.depth.as_ref().map(|d| bits(d.data())) {
            diffs.push(format!("frame {i}: depth differs"));
        }
    }
    println!("{} frames compared, {} differences; {} bag messages pair with no frame", bag.len().min(folder.len()), diffs.len(), bag.skipped_inputs().len());
    for d in diffs.iter().take(10) {
        println!("  {d}");
    }
    if diffs.is_empty() { Ok(()) } else { std::process::exit(1) }
}
