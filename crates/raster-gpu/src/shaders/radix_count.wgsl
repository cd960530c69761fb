// Stable LSD radix sort, 8-bit digits, pass step 1 of 3 (2: prefix sum of the histogram):
// invocation `blk` counts the digits of its 256 consecutive keys into hist[digit * blocks + blk].
// params: a = keys, b = shift, c = blocks.
@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read> keys: array<u32>;
@group(0) @binding(2) var<storage, read_write> hist: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let blk = gid.x;
    if blk >= prm.c {
        return;
    }
    var count: array<u32, 256>;
    for (var d = 0u; d < 256u; d++) {
        count[d] = 0u;
    }
    let lo = blk * 256u;
    let hi = min(lo + 256u, prm.a);
    for (var i = lo; i < hi; i++) {
        let d = (keys[i] >> prm.b) & 255u;
        count[d] += 1u;
    }
    for (var d = 0u; d < 256u; d++) {
        hist[d * prm.c + blk] = count[d];
    }
}
