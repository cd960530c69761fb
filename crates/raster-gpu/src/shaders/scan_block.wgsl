// Exclusive prefix sum, step 1 of 3: each workgroup scans 256 consecutive values of `data`
// in place and writes its total to `sums`. params.a: length.
@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * 256u + lid;
    var v = 0u;
    if i < prm.a {
        v = data[i];
    }
    let inclusive = workgroup_inclusive_scan(lid, v);
    if i < prm.a {
        data[i] = inclusive - v;
    }
    if lid == 255u {
        sums[wid.x] = inclusive;
    }
}
