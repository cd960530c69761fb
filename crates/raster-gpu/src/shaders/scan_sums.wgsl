// Exclusive prefix sum, step 2 of 3: one workgroup scans the block totals in place, 256 at a
// time with a running carry, and writes the grand total to `total`. params.a: block count.
@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read_write> sums: array<u32>;
@group(0) @binding(2) var<storage, read_write> total: array<u32>;

var<workgroup> chunk_total: u32;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32) {
    var carry = 0u;
    let n = prm.a;
    let chunks = (n + 255u) / 256u;
    for (var c = 0u; c < chunks; c++) {
        let i = c * 256u + lid;
        var v = 0u;
        if i < n {
            v = sums[i];
        }
        let inclusive = workgroup_inclusive_scan(lid, v);
        if lid == 255u {
            chunk_total = inclusive;
        }
        if i < n {
            sums[i] = carry + inclusive - v;
        }
        carry += workgroupUniformLoad(&chunk_total);
    }
    if lid == 0u {
        total[prm.b] = carry;
    }
}
