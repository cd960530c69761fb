//! The WGSL kernels: one entry point (`main`) per file, with the shared declarations of
//! `common.wgsl` and, where a kernel needs them, the projection of `gaussian.wgsl` or the
//! workgroup scan of `scan.wgsl` prepended.

const COMMON: &str = include_str!("shaders/common.wgsl");
const GAUSSIAN: &str = include_str!("shaders/gaussian.wgsl");
const SCAN: &str = include_str!("shaders/scan.wgsl");

/// Every kernel: name, file body, the shared files it includes after `common.wgsl`.
pub const KERNELS: [(&str, &str, &[&str]); 13] = [
    ("project", include_str!("shaders/project.wgsl"), &[GAUSSIAN]),
    ("scan_block", include_str!("shaders/scan_block.wgsl"), &[SCAN]),
    ("scan_sums", include_str!("shaders/scan_sums.wgsl"), &[SCAN]),
    ("scan_add", include_str!("shaders/scan_add.wgsl"), &[]),
    ("radix_count", include_str!("shaders/radix_count.wgsl"), &[]),
    ("radix_scatter", include_str!("shaders/radix_scatter.wgsl"), &[]),
    ("gather_counts", include_str!("shaders/gather_counts.wgsl"), &[]),
    ("emit_entries", include_str!("shaders/emit_entries.wgsl"), &[]),
    ("tile_ranges", include_str!("shaders/tile_ranges.wgsl"), &[]),
    ("raster_forward", include_str!("shaders/raster_forward.wgsl"), &[]),
    ("raster_backward", include_str!("shaders/raster_backward.wgsl"), &[]),
    ("project_backward", include_str!("shaders/project_backward.wgsl"), &[GAUSSIAN]),
    ("twist_reduce", include_str!("shaders/twist_reduce.wgsl"), &[]),
];

/// The full source of kernel `name` as compiled (for the naga validation test and the device).
pub fn kernel_source(name: &str) -> Option<String> {
    let (_, body, includes) = KERNELS.iter().find(|(n, _, _)| *n == name)?;
    let mut s = String::from(COMMON);
    for inc in *includes {
        s.push_str(inc);
    }
    s.push_str(body);
    Some(s)
}
