// Group operations of the compositing kernels on subgroups (wgpu: Features::SUBGROUP).

// The union of `m` over the subgroup (`all`: every bit a caller may need).
fn group_union(m: u32, all: u32) -> u32 {
    return subgroupOr(m);
}
