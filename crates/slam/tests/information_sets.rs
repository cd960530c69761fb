//! The information filter compares visible sets taken at different map revisions: they must
//! name Gaussians by lineage, not by index (pruning compacts indices).

use motiongs_core::{Gaussian, GaussianCloud, MaskMode, Rasterizer, RenderOutput, Se3, View};
use motiongs_raster_cpu::CpuRasterizer;
use motiongs_slam::policy::relative_complement;
use motiongs_slam::tracking::visible_lineages;

#[test]
fn pruning_gaussians_out_of_view_leaves_the_visible_set_unchanged() {
    let k = motiongs_core::Intrinsics { width: 48, height: 36, fx: 40.0, fy: 40.0, cx: 23.5, cy: 17.5 };
    // Every other Gaussian is behind the camera (never visible), the rest in front.
    let gaussians: Vec<Gaussian> = (0..20)
        .map(|i| {
            let z = if i % 2 == 0 { -2.0 } else { 2.0 };
            Gaussian::isotropic([(i as f32 - 10.0) * 0.08, 0.0, z], 0.05, 0.8, [0.5; 3])
        })
        .collect();
    let mut cloud = GaussianCloud::from_gaussians(&gaussians, MaskMode::Unmasked).unwrap();
    let view = View::new(Se3::IDENTITY, k);
    let mut raster = CpuRasterizer::new();
    let mut out = RenderOutput::default();
    raster.forward(&view, &cloud, &mut out).unwrap();
    let before = visible_lineages(&out, &cloud);
    assert!(before.len() >= 5, "{before:?}");
    let indices_before = out.visible_set();
    // Prune the invisible half: the indices of the visible ones shift, their lineages do not.
    let keep: Vec<bool> = (0..cloud.len()).map(|i| i % 2 == 1).collect();
    cloud.retain(&keep);
    raster.forward(&view, &cloud, &mut out).unwrap();
    let after = visible_lineages(&out, &cloud);
    assert_eq!(before, after);
    assert_eq!(relative_complement(&after, &before), 0.0);
    // By index the same view would look mostly new.
    assert!(relative_complement(&out.visible_set(), &indices_before) > 0.2, "{:?} vs {indices_before:?}", out.visible_set());
}
