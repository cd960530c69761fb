// Exclusive prefix sum, step 1 of 3: each workgroup scans 256 consecutive values of `data`
// in place and writes its total to `sums`. params.a: length.
@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

var<workgroup> tmp: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * 256u + lid;
    var v = 0u;
    if i < prm.a {
        v = data[i];
    }
    tmp[lid] = v;
    workgroupBarrier();
    // Hillis-Steele inclusive scan.
    for (var off = 1u; off < 256u; off <<= 1u) {
        var add = 0u;
        if lid >= off {
            add = tmp[lid - off];
        }
        workgroupBarrier();
        tmp[lid] += add;
        workgroupBarrier();
    }
    if i < prm.a {
        data[i] = tmp[lid] - v;
    }
    if lid == 255u {
        sums[wid.x] = tmp[255];
    }
}
