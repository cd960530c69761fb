// Front-to-back compositing: one workgroup per 16x16 tile, one invocation per pixel; the
// tile's depth-ordered splats are staged through workgroup memory 64 at a time.
@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var<storage, read> splats: array<f32>;
@group(0) @binding(2) var<storage, read> ranges: array<u32>;
@group(0) @binding(3) var<storage, read> tile_vals: array<u32>;
@group(0) @binding(4) var<storage, read> entry_gauss: array<u32>;
// Per pixel: r, g, b (background composited), expected depth, accumulated opacity.
@group(0) @binding(5) var<storage, read_write> out_pix: array<f32>;
@group(0) @binding(6) var<storage, read_write> final_t: array<f32>;
@group(0) @binding(7) var<storage, read_write> last_entry: array<u32>;
@group(0) @binding(8) var<storage, read_write> visible: array<atomic<u32>>;

const BATCH: u32 = 64u;
var<workgroup> sh_splat: array<f32, BATCH * SPLAT_SHADED>; // BATCH x (u v A B C opacity r g b depth)
var<workgroup> sh_box: array<vec4<i32>, BATCH>; // opacity-aware pixel boxes
var<workgroup> sh_gauss: array<u32, BATCH>;
var<workgroup> sh_vis: array<atomic<u32>, BATCH>; // some pixel of the tile saw the entry with T > vis
var<workgroup> range_s: vec2<u32>;

@compute @workgroup_size(TILE, TILE)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x;
    let px = (tile % g.tiles_x) * TILE + lid.x;
    let py = (tile / g.tiles_x) * TILE + lid.y;
    let inside = px < g.width && py < g.height;
    if li == 0u {
        range_s = vec2<u32>(ranges[2u * tile], ranges[2u * tile + 1u]);
    }
    let range = workgroupUniformLoad(&range_s);
    let fx = f32(px);
    let fy = f32(py);
    var t = 1.0;
    var color = vec3<f32>(0.0);
    var depth = 0.0;
    var last = 0u;
    var done = !inside;
    for (var b = range.x; b < range.y; b += BATCH) {
        workgroupBarrier();
        let e = b + li;
        if li < BATCH {
            atomicStore(&sh_vis[li], 0u);
        }
        if li < BATCH && e < range.y {
            let gi = entry_gauss[tile_vals[e]];
            sh_gauss[li] = gi;
            for (var k = 0u; k < SPLAT_SHADED; k++) {
                sh_splat[li * SPLAT_SHADED + k] = splats[gi * SPLAT + k];
            }
            let bb = gi * SPLAT + SPLAT_BOX;
            sh_box[li] = vec4<i32>(bitcast<i32>(splats[bb]), bitcast<i32>(splats[bb + 1u]), bitcast<i32>(splats[bb + 2u]), bitcast<i32>(splats[bb + 3u]));
        }
        workgroupBarrier();
        let nb = min(BATCH, range.y - b);
        for (var k = 0u; k < nb; k++) {
            if done {
                break;
            }
            // Outside the opacity-aware box alpha < 1/255: skipped without the exponential
            // (the hard cutoff only; the smooth one has no box).
            let bx = sh_box[k];
            if g.smooth_cutoff != FLAG_ON && (i32(px) < bx.x || i32(px) > bx.y || i32(py) < bx.z || i32(py) > bx.w) {
                continue;
            }
            let s = k * SPLAT_SHADED;
            let dx = sh_splat[s] - fx;
            let dy = sh_splat[s + 1u] - fy;
            let power = -0.5 * (sh_splat[s + 2u] * dx * dx + sh_splat[s + 4u] * dy * dy) - sh_splat[s + 3u] * dx * dy;
            let alpha = min(sh_splat[s + 5u] * exp(power), g.alpha_max);
            if !(power <= 0.0 && alpha >= g.alpha_min) {
                continue;
            }
            let t_new = t * (1.0 - alpha);
            if t_new < g.t_min {
                done = true;
                break;
            }
            let w = alpha * t;
            color += w * vec3<f32>(sh_splat[s + 6u], sh_splat[s + 7u], sh_splat[s + 8u]);
            depth += w * sh_splat[s + 9u];
            if t > g.visibility_transmittance {
                atomicStore(&sh_vis[k], 1u);
            }
            t = t_new;
            last = b - range.x + k + 1u;
        }
        // One global flag write per visible entry, not one per pixel.
        workgroupBarrier();
        if li < nb && atomicLoad(&sh_vis[li]) != 0u {
            atomicMax(&visible[sh_gauss[li]], 1u);
        }
    }
    if inside {
        let p = py * g.width + px;
        out_pix[5u * p] = color.x + t * g.background.x;
        out_pix[5u * p + 1u] = color.y + t * g.background.y;
        out_pix[5u * p + 2u] = color.z + t * g.background.z;
        out_pix[5u * p + 3u] = depth;
        out_pix[5u * p + 4u] = 1.0 - t;
        final_t[p] = t;
        last_entry[p] = last;
    }
}
