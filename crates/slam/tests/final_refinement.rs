//! `mapping.final_densify_fraction`: the final refinement densifies in its leading fraction
//! only (3DGS's schedule), and not at all at 0. `mapping.final_mask_fraction`: the compact
//! mask prunes only in its leading fraction, and the refinement runs to its end after it.

use motiongs_core::{Dataset, SyntheticConfig, Texture, View};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::mapping::{Keyframe, Mapper};
use motiongs_slam::{Mode, SlamConfig};

/// A mapper holding a two-keyframe map of a small textured room, under `cfg` (the small
/// sizes below).
fn two_keyframe_map(cfg: motiongs_slam::MappingConfig) -> Mapper<CpuRasterizer> {
    let seq = SyntheticConfig { width: 96, height: 72, frames: 11, texture: Texture::Detailed, supersample: 2, ..Default::default() }.generate().unwrap();
    let k = seq.camera();
    let mut mapper = Mapper::new(CpuRasterizer::new(), cfg, Mode::Rgbd, k, View::new(motiongs_core::Se3::IDENTITY, k), (0.001, 0.003), 0);
    for (n, i) in [0, 10].into_iter().enumerate() {
        let f = seq.frame(i).unwrap();
        let kf = Keyframe { frame: i, timestamp: f.timestamp, camera_from_world: f.gt_world_from_camera.unwrap().inverse(), rgb: f.rgb, depth: f.depth, exposure: [0.0; 2], stereo_partner: None, estimated_depth: None };
        let window: Vec<usize> = [0, 10][..=n].to_vec();
        mapper.add_keyframe(kf, &window).unwrap();
    }
    mapper
}

fn small_config() -> motiongs_slam::MappingConfig {
    let mut cfg = SlamConfig::synthetic().mapping;
    cfg.iterations = 30;
    cfg.final_iterations = 90;
    cfg.densify_every = 30;
    cfg
}

/// Densifications of the final refinement of a two-keyframe map, with `fraction`.
fn final_densified(fraction: f32) -> usize {
    let mut cfg = small_config();
    // Low enough that every densification round clones or splits something.
    cfg.densify_grad = 1e-6;
    cfg.final_densify_fraction = fraction;
    let mut mapper = two_keyframe_map(cfg);
    let before = mapper.stats.densified;
    mapper.final_refine().unwrap();
    mapper.stats.densified - before
}

#[test]
fn final_refinement_densifies_in_its_leading_fraction_only() {
    let (none, third, all) = (final_densified(0.0), final_densified(0.34), final_densified(1.0));
    eprintln!("densified in the final refinement: fraction 0 -> {none}, 0.34 -> {third}, 1 -> {all}");
    assert_eq!(none, 0);
    // One round (iteration 30) against three (30, 60, 90).
    assert!(third > 0 && all > third, "{none} {third} {all}");
}

/// (Gaussians the mask pruned, iterations run) in the final refinement with
/// `final_mask_fraction = fraction`, under a mask loss strong enough to switch Gaussians off
/// within it.
fn final_mask_pruned(fraction: f32) -> (usize, usize) {
    let mut cfg = small_config();
    cfg.mask_weight = 50.0;
    cfg.lr_mask = 0.1;
    cfg.final_mask_fraction = fraction;
    let mut mapper = two_keyframe_map(cfg);
    let (pruned, iterations) = (mapper.stats.pruned_by_mask, mapper.stats.iterations);
    mapper.final_refine().unwrap();
    assert!(mapper.cloud.mask_logits().is_none(), "the masks are discarded");
    (mapper.stats.pruned_by_mask - pruned, mapper.stats.iterations - iterations)
}

#[test]
fn final_refinement_masks_in_its_leading_fraction_only() {
    let (none, half, all) = (final_mask_pruned(0.0), final_mask_pruned(0.5), final_mask_pruned(1.0));
    eprintln!("pruned by the mask, iterations in the final refinement: fraction 0 -> {none:?}, 0.5 -> {half:?}, 1 -> {all:?}");
    // Every fraction runs the whole refinement.
    assert!([none, half, all].iter().all(|(_, it)| *it == 90), "{none:?} {half:?} {all:?}");
    // A longer masked phase switches more Gaussians off.
    assert!(none.0 < half.0 && half.0 < all.0, "{none:?} {half:?} {all:?}");
}
