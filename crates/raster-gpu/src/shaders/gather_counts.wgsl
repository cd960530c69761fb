// Tile counts in depth order (to be prefix-summed into each Gaussian's first entry) and the
// depth rank of every Gaussian. prm.gaussians: gaussians.
@group(0) @binding(0) var<uniform> prm: GaussianParams;
@group(0) @binding(1) var<storage, read> order: array<u32>;
@group(0) @binding(2) var<storage, read> counts: array<u32>;
@group(0) @binding(3) var<storage, read_write> offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> rank: array<u32>;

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
