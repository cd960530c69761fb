// Exclusive prefix sum, step 1 of 3: each workgroup scans 256 consecutive values of `data`
// in place and writes its total to `sums`. prm.len: length.
@group(0) @binding(0) var<uniform> prm: ScanParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * WORKGROUP + lid;
    var v = 0u;
    if i < prm.len {
        v = data[i];
    }
    let inclusive = workgroup_inclusive_scan(lid, v);
    if i < prm.len {
        data[i] = inclusive - v;
    }
    if lid == WORKGROUP - 1u {
        sums[wid.x] = inclusive;
    }
}
