// Sum of the per-Gaussian twist contributions: one workgroup, strided partial sums then a
// tree (deterministic). prm.gaussians: gaussians.

var<workgroup> tmp: array<f32, TWIST * WORKGROUP>;

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(local_invocation_index) li: u32) {
    var s: array<f32, TWIST>;
    for (var k = 0u; k < TWIST; k++) {
        s[k] = 0.0;
    }
    for (var i = li; i < prm.gaussians; i += WORKGROUP) {
        for (var k = 0u; k < TWIST; k++) {
            s[k] += twists[i * TWIST + k];
        }
    }
    for (var k = 0u; k < TWIST; k++) {
        tmp[k * WORKGROUP + li] = s[k];
    }
    workgroupBarrier();
    for (var off = WORKGROUP / 2u; off > 0u; off >>= 1u) {
        if li < off {
            for (var k = 0u; k < TWIST; k++) {
                tmp[k * WORKGROUP + li] += tmp[k * WORKGROUP + li + off];
            }
        }
        workgroupBarrier();
    }
    if li < TWIST {
        twist_out[li] = tmp[li * WORKGROUP];
    }
}
