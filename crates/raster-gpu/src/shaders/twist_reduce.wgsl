// Sum of the per-Gaussian twist contributions: one workgroup, strided partial sums then a
// tree (deterministic). params.a: gaussians.
@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read> twists: array<f32>;
@group(0) @binding(2) var<storage, read_write> twist_out: array<f32>;

var<workgroup> tmp: array<f32, 1536>; // 6 x 256

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) li: u32) {
    var s: array<f32, 6>;
    for (var k = 0u; k < 6u; k++) {
        s[k] = 0.0;
    }
    for (var i = li; i < prm.a; i += 256u) {
        for (var k = 0u; k < 6u; k++) {
            s[k] += twists[i * 6u + k];
        }
    }
    for (var k = 0u; k < 6u; k++) {
        tmp[k * 256u + li] = s[k];
    }
    workgroupBarrier();
    for (var off = 128u; off > 0u; off >>= 1u) {
        if li < off {
            for (var k = 0u; k < 6u; k++) {
                tmp[k * 256u + li] += tmp[k * 256u + li + off];
            }
        }
        workgroupBarrier();
    }
    if li < 6u {
        twist_out[li] = tmp[li * 256u];
    }
}
