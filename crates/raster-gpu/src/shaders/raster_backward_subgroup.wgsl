// Backward of the compositing with subgroup operations: one workgroup per tile, PIXEL_ROWS
// pixels per invocation (backward.wgsl), the tile's entries back to front in batches of
// BATCH. A subgroup walks the union of its pixels' splats with a uniform index, sums each
// splat's screen-space gradient over its invocation's pixels and then over the subgroup with
// subgroupAdd, and one invocation stores the sum in the subgroup's own slot; the slots are
// then added in order (deterministic, no atomics) and stored at the entry's emission
// position. Needs subgroups of at least MIN_SUBGROUP_SIZE invocations (the host checks).

const BATCH: u32 = 32u;
const INVOCATIONS: u32 = TILE_PIXELS / PIXEL_ROWS;
const MAX_SUBGROUPS: u32 = INVOCATIONS / MIN_SUBGROUP_SIZE;
// Per staged splat, its three gradient vec4 (see back_step), per subgroup; a slot holds a
// value only where its subgroup's bit of the batch is set in sg_union (no clearing).
var<workgroup> acc_sg: array<vec4<f32>, BATCH * 3u * MAX_SUBGROUPS>;
var<workgroup> sg_union: array<u32, MAX_SUBGROUPS>;

// One-dimensional (subgroup builtins need it).
@compute @workgroup_size(INVOCATIONS)
fn main(
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_id) sg: u32,
    @builtin(num_subgroups) subgroups: u32,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let tile = wid.x;
    let col = li % TILE;
    let row0 = (li / TILE) * PIXEL_ROWS;
    var st: array<Back, PIXEL_ROWS>;
    var last = 0u;
    for (var r = 0u; r < PIXEL_ROWS; r++) {
        st[r] = back_start(tile, col, row0 + r);
        last = max(last, st[r].last);
    }
    let range = back_range(tile, li, last);
    var hi = range.z;
    loop {
        if hi == 0u {
            break;
        }
        let lo = max(hi, BATCH) - BATCH;
        let n = hi - lo;
        workgroupBarrier();
        back_prepare(li, range.x, lo, n, tile);
        var mine = array<u32, PIXEL_ROWS>();
        var any = 0u;
        for (var r = 0u; r < PIXEL_ROWS; r++) {
            mine[r] = back_mask(col, row0 + r, st[r], lo, n);
            any |= mine[r];
        }
        var todo = subgroupOr(any);
        if lane == 0u {
            sg_union[sg] = todo;
        }
        while todo != 0u {
            let k = firstLeadingBit(todo);
            todo &= ~(1u << k);
            let s = staged(k);
            var v = array<vec4<f32>, 3>();
            for (var r = 0u; r < PIXEL_ROWS; r++) {
                let step = back_step(s, (mine[r] & (1u << k)) != 0u, st[r]);
                st[r] = step.st;
                v[0] += step.grad[0];
                v[1] += step.grad[1];
                v[2] += step.grad[2];
            }
            // SGRAD = 10 floats: the third vec4's last two are zeros, not reduced.
            let s0 = subgroupAdd(v[0]);
            let s1 = subgroupAdd(v[1]);
            let s2 = subgroupAdd(v[2].xy);
            // Every invocation of the subgroup is here (its union walk is uniform).
            if lane == 0u {
                acc_sg[(3u * k) * MAX_SUBGROUPS + sg] = s0;
                acc_sg[(3u * k + 1u) * MAX_SUBGROUPS + sg] = s1;
                acc_sg[(3u * k + 2u) * MAX_SUBGROUPS + sg] = vec4<f32>(s2, 0.0, 0.0);
            }
        }
        workgroupBarrier();
        // One vec4 of one entry per invocation: the subgroups that walked it, in order.
        for (var q = li; q < n * 3u; q += INVOCATIONS) {
            let e = q / 3u;
            var sum = vec4<f32>(0.0);
            for (var s = 0u; s < subgroups; s++) {
                if (sg_union[s] & (1u << e)) != 0u {
                    sum += acc_sg[q * MAX_SUBGROUPS + s];
                }
            }
            let o = sh_pos[e] * SGRAD + 4u * (q % 3u);
            entry_grads[o] = sum.x;
            entry_grads[o + 1u] = sum.y;
            if q % 3u != 2u {
                entry_grads[o + 2u] = sum.z;
                entry_grads[o + 3u] = sum.w;
            }
        }
        hi = lo;
    }
}
