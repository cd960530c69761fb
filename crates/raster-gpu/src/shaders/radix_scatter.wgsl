// Stable LSD radix sort, pass step 3 of 3: invocation `blk` moves its RADIX_BLOCK keys (and values),
// in order, to the offsets of the scanned histogram. prm: RadixParams.

@compute @workgroup_size(RADIX_WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let blk = gid.x;
    if blk >= prm.blocks {
        return;
    }
    var cursor: array<u32, RADIX_DIGITS>;
    for (var d = 0u; d < RADIX_DIGITS; d++) {
        cursor[d] = hist[d * prm.blocks + blk];
    }
    let lo = blk * RADIX_BLOCK;
    let hi = min(lo + RADIX_BLOCK, prm.keys);
    for (var i = lo; i < hi; i++) {
        let k = keys_in[i];
        let d = (k >> prm.shift) & (RADIX_DIGITS - 1u);
        let dst = cursor[d];
        cursor[d] = dst + 1u;
        keys_out[dst] = k;
        vals_out[dst] = vals_in[i];
    }
}
