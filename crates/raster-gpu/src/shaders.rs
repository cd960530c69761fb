//! The WGSL kernels: one entry point (`main`) per file, with the shared declarations of
//! `common.wgsl` (and the projection of `gaussian.wgsl` where a kernel needs it) prepended.

const COMMON: &str = include_str!("shaders/common.wgsl");
const GAUSSIAN: &str = include_str!("shaders/gaussian.wgsl");

/// Every kernel: name, file body, whether it includes the projection code.
pub const KERNELS: [(&str, &str, bool); 13] = [
    ("project", include_str!("shaders/project.wgsl"), true),
    ("scan_block", include_str!("shaders/scan_block.wgsl"), false),
    ("scan_sums", include_str!("shaders/scan_sums.wgsl"), false),
    ("scan_add", include_str!("shaders/scan_add.wgsl"), false),
    ("radix_count", include_str!("shaders/radix_count.wgsl"), false),
    ("radix_scatter", include_str!("shaders/radix_scatter.wgsl"), false),
    ("gather_counts", include_str!("shaders/gather_counts.wgsl"), false),
    ("emit_entries", include_str!("shaders/emit_entries.wgsl"), false),
    ("tile_ranges", include_str!("shaders/tile_ranges.wgsl"), false),
    ("raster_forward", include_str!("shaders/raster_forward.wgsl"), false),
    ("raster_backward", include_str!("shaders/raster_backward.wgsl"), false),
    ("project_backward", include_str!("shaders/project_backward.wgsl"), true),
    ("twist_reduce", include_str!("shaders/twist_reduce.wgsl"), false),
];

/// The full source of kernel `name` as compiled (for the naga validation test and the device).
pub fn kernel_source(name: &str) -> Option<String> {
    let (_, body, gaussian) = KERNELS.iter().find(|(n, _, _)| *n == name)?;
    let mut s = String::from(COMMON);
    if *gaussian {
        s.push_str(GAUSSIAN);
    }
    s.push_str(body);
    Some(s)
}
