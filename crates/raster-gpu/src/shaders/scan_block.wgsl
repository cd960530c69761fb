// Exclusive prefix sum, step 1 of 3: each workgroup scans SCAN_BLOCK consecutive values of
// `data` in place (SCAN_ITEMS consecutive ones per invocation, summed serially around one
// workgroup scan of the invocations' totals: fewer barriers per value) and writes its total to
// `sums`. prm.len: length.

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let base = wid.x * SCAN_BLOCK + lid * SCAN_ITEMS;
    var v = array<u32, SCAN_ITEMS>();
    var own = 0u;
    for (var j = 0u; j < SCAN_ITEMS; j++) {
        if base + j < prm.len {
            v[j] = data[base + j];
        }
        own += v[j];
    }
    let inclusive = workgroup_inclusive_scan(lid, own);
    var run = inclusive - own;
    for (var j = 0u; j < SCAN_ITEMS; j++) {
        if base + j < prm.len {
            data[base + j] = run;
        }
        run += v[j];
    }
    if lid == WORKGROUP - 1u {
        sums[wid.x] = inclusive;
    }
}
