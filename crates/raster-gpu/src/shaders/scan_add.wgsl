// Exclusive prefix sum, step 3 of 3: adds each block's offset. prm.len: length.
@group(0) @binding(0) var<uniform> prm: ScanParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read> sums: array<u32>;

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if gid.x < prm.len {
        data[gid.x] += sums[wid.x];
    }
}
