// Stable LSD radix sort, 8-bit digits, pass step 1 of 3 (2: prefix sum of the histogram):
// invocation `blk` counts the digits of its RADIX_BLOCK consecutive keys into hist[digit * blocks + blk].
// prm: RadixParams.

@compute @workgroup_size(RADIX_WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let blk = gid.x;
    if blk >= prm.blocks {
        return;
    }
    var count: array<u32, RADIX_DIGITS>;
    for (var d = 0u; d < RADIX_DIGITS; d++) {
        count[d] = 0u;
    }
    let lo = blk * RADIX_BLOCK;
    let hi = min(lo + RADIX_BLOCK, prm.keys);
    for (var i = lo; i < hi; i++) {
        let d = (keys[i] >> prm.shift) & (RADIX_DIGITS - 1u);
        count[d] += 1u;
    }
    for (var d = 0u; d < RADIX_DIGITS; d++) {
        hist[d * prm.blocks + blk] = count[d];
    }
}
