// Tile counts in depth order (to be prefix-summed into each Gaussian's first entry) and the
// depth rank of every Gaussian. prm.gaussians: gaussians.

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if j >= prm.gaussians {
        return;
    }
    let i = order[j];
    offsets[j] = counts[i];
    rank[i] = j;
}
