// One tile-list entry per (Gaussian, touched tile), Gaussians in depth order: key = tile,
// value = the entry's own (emission) position, and the Gaussian of every emission position.
// prm: GaussianParams (gaussians, tiles_x).

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if j >= prm.gaussians {
        return;
    }
    let i = order[j];
    let r = rects[i];
    var p = offsets[j];
    for (var ty = r.z; ty < r.w; ty++) {
        for (var tx = r.x; tx < r.y; tx++) {
            tile_keys[p] = ty * prm.tiles_x + tx;
            tile_vals[p] = p;
            entry_gauss[p] = i;
            p++;
        }
    }
}
