//! `mapping.final_densify_fraction`: the final refinement densifies in its leading fraction
//! only (3DGS's schedule), and not at all at 0.

use motiongs_core::{Dataset, SyntheticConfig, Texture, View};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::mapping::{Keyframe, Mapper};
use motiongs_slam::{Mode, SlamConfig};

/// Densifications of the final refinement of a two-keyframe map, with `fraction`.
fn final_densified(fraction: f32) -> usize {
    let seq = SyntheticConfig { width: 96, height: 72, frames: 11, texture: Texture::Detailed, supersample: 2, ..Default::default() }.generate().unwrap();
    let k = seq.camera();
    let mut cfg = SlamConfig::synthetic().mapping;
    cfg.iterations = 30;
    cfg.final_iterations = 90;
    cfg.densify_every = 30;
    // Low enough that every densification round clones or splits something.
    cfg.densify_grad = 1e-6;
    cfg.final_densify_fraction = fraction;
    let mut mapper = Mapper::new(CpuRasterizer::new(), cfg, Mode::Rgbd, k, View::new(motiongs_core::Se3::IDENTITY, k), (0.001, 0.003), 0);
    for (n, i) in [0, 10].into_iter().enumerate() {
        let f = seq.frame(i).unwrap();
        let kf = Keyframe { frame: i, timestamp: f.timestamp, camera_from_world: f.gt_world_from_camera.unwrap().inverse(), rgb: f.rgb, depth: f.depth, exposure: [0.0; 2], stereo_partner: None, estimated_depth: None };
        let window: Vec<usize> = [0, 10][..=n].to_vec();
        mapper.add_keyframe(kf, &window).unwrap();
    }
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
