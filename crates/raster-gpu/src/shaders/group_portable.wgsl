// Group operations of the compositing kernels without subgroups: the group is the workgroup's
// batch as a whole.

// Every bit a caller may need (no cheaper union without subgroups).
fn group_union(m: u32, all: u32) -> u32 {
    return all;
}
