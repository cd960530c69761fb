// Start and end of every tile's run in the tile-sorted entries (ranges zeroed before).
// prm.entries: entries.

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let e = gid.x;
    let n = prm.entries;
    if e >= n {
        return;
    }
    let t = keys[e];
    if e == 0u || keys[e - 1u] != t {
        ranges[2u * t] = e;
    }
    if e + 1u == n || keys[e + 1u] != t {
        ranges[2u * t + 1u] = e + 1u;
    }
}
