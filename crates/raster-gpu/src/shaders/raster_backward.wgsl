// Backward of the compositing, portable variant (no subgroup operations): one workgroup per
// tile, one invocation per pixel, the tile's entries back to front in batches of BATCH. Each
// entry's screen-space gradient is summed per tile row in workgroup memory (float adds by
// compare-and-swap on u32 bit patterns: no float-atomic feature; only contributing pixels
// add, at most 16 per address), then the 16 row sums are added in order and stored at the
// entry's emission position. Every entry belongs to one tile: no global atomics.

const BATCH: u32 = 16u;
var<workgroup> acc_grad: array<atomic<u32>, BATCH * TILE * SGRAD>; // f32 bit patterns

fn add_to(idx: u32, v: f32) {
    var old = atomicLoad(&acc_grad[idx]);
    loop {
        let r = atomicCompareExchangeWeak(&acc_grad[idx], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}

@compute @workgroup_size(TILE, TILE)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x;
    var st = back_start(tile, lid);
    let range = back_range(tile, li, st.last);
    var hi = range.z;
    loop {
        if hi == 0u {
            break;
        }
        let lo = max(hi, BATCH) - BATCH;
        let n = hi - lo;
        workgroupBarrier();
        for (var q = li; q < n * TILE * SGRAD; q += TILE_PIXELS) {
            atomicStore(&acc_grad[q], 0u);
        }
        back_prepare(li, range.x, lo, n, tile);
        let mine = back_mask(lid, st, lo, n);
        // Every staged splat with a uniform index (uniform loads), back to front.
        for (var kk = n; kk > 0u; kk--) {
            let k = kk - 1u;
            let apply = (mine & (1u << k)) != 0u;
            let v = back_step(k, apply, &st);
            if apply {
                let o = (k * TILE + lid.y) * SGRAD;
                for (var j = 0u; j < SGRAD; j++) {
                    add_to(o + j, v[j / 4u][j % 4u]);
                }
            }
        }
        workgroupBarrier();
        for (var q = li; q < n * SGRAD; q += TILE_PIXELS) {
            let e = q / SGRAD;
            let j = q % SGRAD;
            var sum = 0.0;
            for (var r = 0u; r < TILE; r++) {
                sum += bitcast<f32>(atomicLoad(&acc_grad[(e * TILE + r) * SGRAD + j]));
            }
            entry_grads[sh_pos[e] * SGRAD + j] = sum;
        }
        hi = lo;
    }
}
