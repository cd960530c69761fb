// Exclusive prefix sum, step 2 of 3: one workgroup scans the block totals in place, 256 at a
// time with a running carry, and writes the grand total to `total`. prm.len: block count, prm.total_index: where in `total`.

var<workgroup> chunk_total: u32;

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(local_invocation_index) lid: u32) {
    var carry = 0u;
    let n = prm.len;
    let chunks = (n + WORKGROUP - 1u) / WORKGROUP;
    for (var c = 0u; c < chunks; c++) {
        let i = c * WORKGROUP + lid;
        var v = 0u;
        if i < n {
            v = sums[i];
        }
        let inclusive = workgroup_inclusive_scan(lid, v);
        if lid == WORKGROUP - 1u {
            chunk_total = inclusive;
        }
        if i < n {
            sums[i] = carry + inclusive - v;
        }
        carry += workgroupUniformLoad(&chunk_total);
    }
    if lid == 0u {
        total[prm.total_index] = carry;
    }
}
