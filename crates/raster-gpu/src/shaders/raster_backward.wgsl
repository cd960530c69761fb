// Backward of the compositing, portable variant (no subgroup operations): one workgroup per
// tile, PIXEL_ROWS pixels per invocation (backward.wgsl), the tile's entries back to front in
// batches of BATCH. Each entry's screen-space gradient is summed over an invocation's pixels,
// then per band of PIXEL_ROWS tile rows in workgroup memory (float adds by compare-and-swap on
// u32 bit patterns: no float-atomic feature; only contributing invocations add, at most 16
// per address), then the band sums are added in order and stored at the entry's emission
// position. Every entry belongs to one tile: no global atomics.

const BATCH: u32 = 16u;
const BANDS: u32 = TILE / PIXEL_ROWS;
var<workgroup> acc_grad: array<atomic<u32>, BATCH * BANDS * SGRAD>; // f32 bit patterns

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

@compute @workgroup_size(TILE, BANDS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x;
    let row0 = lid.y * PIXEL_ROWS;
    let info = back_tile(tile, li);
    let rules = compositing_rules();
    var st: array<Back, PIXEL_ROWS>;
    var last = 0u;
    for (var r = 0u; r < PIXEL_ROWS; r++) {
        st[r] = back_start(info.origin.x + lid.x, info.origin.y + row0 + r);
        last = max(last, st[r].last);
    }
    var hi = back_max_last(li, last);
    let fx = f32(info.origin.x + lid.x);
    loop {
        if hi == 0u {
            break;
        }
        let lo = max(hi, BATCH) - BATCH;
        let n = hi - lo;
        workgroupBarrier();
        for (var q = li; q < n * BANDS * SGRAD; q += TILE * BANDS) {
            atomicStore(&acc_grad[q], 0u);
        }
        back_prepare(li, info.range.x, lo, n, info.origin, rules);
        let masks = pixel_masks(lid.x, row0);
        var mine = array<u32, PIXEL_ROWS>();
        var any = 0u;
        for (var r = 0u; r < PIXEL_ROWS; r++) {
            mine[r] = back_mask(masks[r], st[r], lo, n);
            any |= mine[r];
        }
        // Every staged splat with a uniform index (uniform loads), back to front.
        for (var kk = n; kk > 0u; kk--) {
            let k = kk - 1u;
            let v = back_rows(k, mine, &st, fx, info.origin.y + row0, rules);
            if (any & (1u << k)) != 0u {
                let o = (k * BANDS + lid.y) * SGRAD;
                for (var j = 0u; j < SGRAD; j++) {
                    add_to(o + j, v[j / 4u][j % 4u]);
                }
            }
        }
        workgroupBarrier();
        for (var q = li; q < n * (SGRAD / 2u); q += TILE * BANDS) {
            let e = q / (SGRAD / 2u);
            let j = 2u * (q % (SGRAD / 2u));
            var sum = vec2<f32>(0.0);
            for (var r = 0u; r < BANDS; r++) {
                let a = (e * BANDS + r) * SGRAD + j;
                sum += vec2<f32>(bitcast<f32>(atomicLoad(&acc_grad[a])), bitcast<f32>(atomicLoad(&acc_grad[a + 1u])));
            }
            entry_grads[sh_pos[e] * (SGRAD / 2u) + j / 2u] = sum;
        }
        hi = lo;
    }
}
