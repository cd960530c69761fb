// Stable LSD radix sort, pass step 3 of 3: invocation `blk` moves its 256 keys (and values),
// in order, to the offsets of the scanned histogram. params as radix_count.
@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> vals_in: array<u32>;
@group(0) @binding(3) var<storage, read> hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> vals_out: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let blk = gid.x;
    if blk >= prm.c {
        return;
    }
    var cursor: array<u32, 256>;
    for (var d = 0u; d < 256u; d++) {
        cursor[d] = hist[d * prm.c + blk];
    }
    let lo = blk * 256u;
    let hi = min(lo + 256u, prm.a);
    for (var i = lo; i < hi; i++) {
        let k = keys_in[i];
        let d = (k >> prm.b) & 255u;
        let dst = cursor[d];
        cursor[d] = dst + 1u;
        keys_out[dst] = k;
        vals_out[dst] = vals_in[i];
    }
}
