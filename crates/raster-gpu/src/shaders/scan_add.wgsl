// Exclusive prefix sum, step 3 of 3: adds each block's offset (SCAN_ITEMS values per
// invocation, as scan_block). prm.len: length.

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let base = wid.x * SCAN_BLOCK + lid * SCAN_ITEMS;
    let offset = sums[wid.x];
    for (var j = 0u; j < SCAN_ITEMS; j++) {
        if base + j < prm.len {
            data[base + j] += offset;
        }
    }
}
