// Workgroup-wide inclusive prefix sum of one u32 per invocation (256 invocations,
// Hillis-Steele); every invocation must call it (it has barriers).
var<workgroup> scan_tmp: array<u32, WORKGROUP>;

fn workgroup_inclusive_scan(lid: u32, v: u32) -> u32 {
    scan_tmp[lid] = v;
    workgroupBarrier();
    for (var off = 1u; off < WORKGROUP; off <<= 1u) {
        var add = 0u;
        if lid >= off {
            add = scan_tmp[lid - off];
        }
        workgroupBarrier();
        scan_tmp[lid] += add;
        workgroupBarrier();
    }
    return scan_tmp[lid];
}
