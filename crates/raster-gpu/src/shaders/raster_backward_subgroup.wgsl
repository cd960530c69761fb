// Backward of the compositing with subgroup operations: one workgroup per tile, one
// invocation per pixel, the tile's entries back to front in batches of BATCH. A subgroup
// walks the union of its pixels' splats with a uniform index, sums each
// splat's screen-space gradient over its pixels with subgroupAdd, and one invocation stores
// the sum in the subgroup's own slot; the slots are then added in order (deterministic, no
// atomics) and stored at the entry's emission position. Needs subgroups of at least
// MIN_SUBGROUP_SIZE invocations (the host checks).

const BATCH: u32 = 8u;
const MAX_SUBGROUPS: u32 = TILE_PIXELS / MIN_SUBGROUP_SIZE;
// Per staged splat, its three gradient vec4 (see back_step), per subgroup.
var<workgroup> acc_sg: array<vec4<f32>, BATCH * 3u * MAX_SUBGROUPS>;

// One-dimensional (subgroup builtins need it): invocation li is pixel (li % TILE, li / TILE).
@compute @workgroup_size(TILE_PIXELS)
fn main(
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_id) sg: u32,
    @builtin(num_subgroups) subgroups: u32,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let tile = wid.x;
    let lid = vec3<u32>(li % TILE, li / TILE, 0u);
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
        for (var q = li; q < n * 3u * MAX_SUBGROUPS; q += TILE_PIXELS) {
            acc_sg[q] = vec4<f32>(0.0);
        }
        back_prepare(li, range.x, lo, n, tile);
        let mine = back_mask(lid, st, lo, n);
        var todo = subgroupOr(mine);
        while todo != 0u {
            let k = firstLeadingBit(todo);
            todo &= ~(1u << k);
            let v = back_step(k, (mine & (1u << k)) != 0u, &st);
            let s0 = subgroupAdd(v[0]);
            let s1 = subgroupAdd(v[1]);
            let s2 = subgroupAdd(v[2]);
            // Every invocation of the subgroup is here (its union walk is uniform).
            if lane == 0u {
                acc_sg[(3u * k) * MAX_SUBGROUPS + sg] = s0;
                acc_sg[(3u * k + 1u) * MAX_SUBGROUPS + sg] = s1;
                acc_sg[(3u * k + 2u) * MAX_SUBGROUPS + sg] = s2;
            }
        }
        workgroupBarrier();
        for (var q = li; q < n * SGRAD; q += TILE_PIXELS) {
            let e = q / SGRAD;
            let j = q % SGRAD;
            var sum = 0.0;
            for (var s = 0u; s < subgroups; s++) {
                sum += acc_sg[(3u * e + j / 4u) * MAX_SUBGROUPS + s][j % 4u];
            }
            entry_grads[sh_pos[e] * SGRAD + j] = sum;
        }
        hi = lo;
    }
}
