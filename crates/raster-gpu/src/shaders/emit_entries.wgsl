// One tile-list entry per (Gaussian, touched tile), Gaussians in depth order: key = tile,
// value = the entry's own (emission) position, and the Gaussian of every emission position.
// prm: GaussianParams (gaussians, tiles_x).
@group(0) @binding(0) var<uniform> prm: GaussianParams;
@group(0) @binding(1) var<storage, read> order: array<u32>;
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
@group(0) @binding(3) var<storage, read> rects: array<vec4<u32>>;
@group(0) @binding(4) var<storage, read_write> tile_keys: array<u32>;
@group(0) @binding(5) var<storage, read_write> tile_vals: array<u32>;
@group(0) @binding(6) var<storage, read_write> entry_gauss: array<u32>;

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
