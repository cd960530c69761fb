// Backward of the compositing: one workgroup per tile, one invocation per pixel, the tile's
// entries back to front in batches of 16. Each entry's screen-space gradient is summed per
// tile row in workgroup memory (float adds by compare-and-swap on u32 bit patterns: portable,
// no float-atomic feature; only pixels that contribute add, at most 16 per address), then the
// 16 row sums are added in order and stored at the entry's emission position. Every entry
// belongs to one tile: no global atomics.
@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var<storage, read> splats: array<f32>;
@group(0) @binding(2) var<storage, read> ranges: array<u32>;
@group(0) @binding(3) var<storage, read> tile_vals: array<u32>;
@group(0) @binding(4) var<storage, read> entry_gauss: array<u32>;
@group(0) @binding(5) var<storage, read> final_t: array<f32>;
@group(0) @binding(6) var<storage, read> last_entry: array<u32>;
// Per pixel: dL/d r, g, b, depth, opacity.
@group(0) @binding(7) var<storage, read> d_pix: array<f32>;
@group(0) @binding(8) var<storage, read_write> entry_grads: array<f32>;

const BATCH: u32 = 16u;
var<workgroup> sh_splat: array<f32, BATCH * SPLAT_SHADED>;
var<workgroup> sh_box: array<vec4<i32>, BATCH>;
var<workgroup> sh_pos: array<u32, BATCH>;
var<workgroup> acc_grad: array<atomic<u32>, BATCH * TILE * SGRAD>; // f32 bit patterns
var<workgroup> range_s: vec2<u32>;
var<workgroup> max_last: atomic<u32>;
var<workgroup> max_last_s: u32;

fn add_to(idx: u32, v: f32) {
    var old = atomicLoad(&acc_grad[idx]);
    loop {
        let r = atomicCompareExchangeWeak(&acc_grad[idx], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}

@compute @workgroup_size(TILE, TILE)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x;
    let px = (tile % g.tiles_x) * TILE + lid.x;
    let py = (tile / g.tiles_x) * TILE + lid.y;
    let inside = px < g.width && py < g.height;
    var t = 1.0;
    var last = 0u;
    var gc = vec3<f32>(0.0);
    var gd = 0.0;
    var go = 0.0;
    if inside {
        let p = py * g.width + px;
        t = final_t[p];
        last = last_entry[p];
        gc = vec3<f32>(d_pix[PIXEL * p], d_pix[PIXEL * p + 1u], d_pix[PIXEL * p + 2u]);
        gd = d_pix[PIXEL * p + 3u];
        go = d_pix[PIXEL * p + 4u];
    }
    if li == 0u {
        range_s = vec2<u32>(ranges[2u * tile], ranges[2u * tile + 1u]);
        atomicStore(&max_last, 0u);
    }
    workgroupBarrier();
    atomicMax(&max_last, last);
    workgroupBarrier();
    if li == 0u {
        max_last_s = atomicLoad(&max_last);
    }
    let ml = workgroupUniformLoad(&max_last_s);
    let range = workgroupUniformLoad(&range_s);
    // Terms of dL/dalpha that do not depend on the Gaussian.
    let extra = t * (go - dot(g.background, gc));
    var acc = vec4<f32>(0.0); // colour and depth behind, normalised
    var la = 0.0;             // alpha of the last included splat
    var lc = vec4<f32>(0.0);  // its colour and depth
    let fx = f32(px);
    let fy = f32(py);
    var hi = ml;
    loop {
        if hi == 0u {
            break;
        }
        let lo = max(hi, BATCH) - BATCH;
        workgroupBarrier();
        for (var q = li; q < (hi - lo) * TILE * SGRAD; q += TILE_PIXELS) {
            atomicStore(&acc_grad[q], 0u);
        }
        if li < hi - lo {
            let pos = tile_vals[range.x + lo + li];
            sh_pos[li] = pos;
            let gi = entry_gauss[pos];
            for (var k = 0u; k < SPLAT_SHADED; k++) {
                sh_splat[li * SPLAT_SHADED + k] = splats[gi * SPLAT + k];
            }
            let bb = gi * SPLAT + SPLAT_BOX;
            sh_box[li] = vec4<i32>(bitcast<i32>(splats[bb]), bitcast<i32>(splats[bb + 1u]), bitcast<i32>(splats[bb + 2u]), bitcast<i32>(splats[bb + 3u]));
        }
        workgroupBarrier();
        for (var kk = hi - lo; kk > 0u; kk--) {
            let k = lo + kk - 1u;
            let s = (kk - 1u) * SPLAT_SHADED;
            let bx = sh_box[kk - 1u];
            let in_box = g.smooth_cutoff == FLAG_ON || (i32(px) >= bx.x && i32(px) <= bx.y && i32(py) >= bx.z && i32(py) <= bx.w);
            if k < last && in_box {
                let a = sh_splat[s + 2u];
                let b = sh_splat[s + 3u];
                let c = sh_splat[s + 4u];
                let opacity = sh_splat[s + 5u];
                let sc = vec4<f32>(sh_splat[s + 6u], sh_splat[s + 7u], sh_splat[s + 8u], sh_splat[s + 9u]);
                let dx = sh_splat[s] - fx;
                let dy = sh_splat[s + 1u] - fy;
                let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
                let gauss = exp(power);
                let raw_alpha = opacity * gauss;
                let alpha = min(raw_alpha, g.alpha_max);
                if power <= 0.0 && alpha >= g.alpha_min {
                    let one_minus = 1.0 - alpha;
                    let t_before = t / one_minus;
                    let w = alpha * t_before;
                    let ar = la * lc + (1.0 - la) * acc;
                    var d_alpha = t_before * dot(sc - ar, vec4<f32>(gc, gd)) + extra / one_minus;
                    if !(raw_alpha <= g.alpha_max) {
                        d_alpha = 0.0;
                    }
                    let d_power = gauss * opacity * d_alpha;
                    let o = ((kk - 1u) * TILE + lid.y) * SGRAD;
                    add_to(o, -d_power * (a * dx + b * dy));
                    add_to(o + 1u, -d_power * (c * dy + b * dx));
                    add_to(o + 2u, -0.5 * dx * dx * d_power);
                    add_to(o + 3u, -dx * dy * d_power);
                    add_to(o + 4u, -0.5 * dy * dy * d_power);
                    add_to(o + 5u, gauss * d_alpha);
                    add_to(o + 6u, w * gc.x);
                    add_to(o + 7u, w * gc.y);
                    add_to(o + 8u, w * gc.z);
                    add_to(o + 9u, w * gd);
                    acc = ar;
                    lc = sc;
                    la = alpha;
                    t = t_before;
                }
            }
        }
        workgroupBarrier();
        for (var q = li; q < (hi - lo) * SGRAD; q += TILE_PIXELS) {
            let e = q / SGRAD;
            let j = q % SGRAD;
            var sum = 0.0;
            for (var r = 0u; r < TILE; r++) {
                sum += bitcast<f32>(atomicLoad(&acc_grad[(e * TILE + r) * SGRAD + j]));
            }
            entry_grads[sh_pos[e] * SGRAD + j] = sum;
        }
        hi = lo;
    }
}
