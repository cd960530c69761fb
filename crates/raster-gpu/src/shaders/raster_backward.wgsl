// Backward of the compositing: one workgroup per tile, one invocation per pixel, the tile's
// entries back to front. Each entry's screen-space gradient is summed over the tile's pixels
// in workgroup memory (a fixed two-level tree: deterministic) and stored at the entry's
// emission position; every entry belongs to one tile, so no global atomics are needed.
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

const BATCH: u32 = 64u;
var<workgroup> sh_splat: array<f32, 640>;
var<workgroup> sh_pos: array<u32, 64>;
var<workgroup> red: array<f32, 2560>; // SGRAD x 256 pixels
var<workgroup> part: array<f32, 160>; // SGRAD x 16 partial sums
var<workgroup> range_s: vec2<u32>;
var<workgroup> max_last: atomic<u32>;
var<workgroup> max_last_s: u32;

@compute @workgroup_size(16, 16)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x;
    let px = (tile % g.dims.z) * TILE + lid.x;
    let py = (tile / g.dims.z) * TILE + lid.y;
    let inside = px < g.dims.x && py < g.dims.y;
    var t = 1.0;
    var last = 0u;
    var gc = vec3<f32>(0.0);
    var gd = 0.0;
    var go = 0.0;
    if inside {
        let p = py * g.dims.x + px;
        t = final_t[p];
        last = last_entry[p];
        gc = vec3<f32>(d_pix[5u * p], d_pix[5u * p + 1u], d_pix[5u * p + 2u]);
        gd = d_pix[5u * p + 3u];
        go = d_pix[5u * p + 4u];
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
    let extra = t * (go - dot(g.bg.xyz, gc));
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
        if li < hi - lo {
            let pos = tile_vals[range.x + lo + li];
            sh_pos[li] = pos;
            let gi = entry_gauss[pos];
            for (var k = 0u; k < 10u; k++) {
                sh_splat[li * 10u + k] = splats[gi * SPLAT + k];
            }
        }
        workgroupBarrier();
        for (var kk = hi - lo; kk > 0u; kk--) {
            let k = lo + kk - 1u;
            let s = (kk - 1u) * 10u;
            var v: array<f32, 10>;
            for (var j = 0u; j < 10u; j++) {
                v[j] = 0.0;
            }
            if k < last {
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
                let alpha = min(raw_alpha, g.rules.x);
                if power <= 0.0 && alpha >= g.rules.y {
                    let one_minus = 1.0 - alpha;
                    let t_before = t / one_minus;
                    let w = alpha * t_before;
                    let ar = la * lc + (1.0 - la) * acc;
                    var d_alpha = t_before * dot(sc - ar, vec4<f32>(gc, gd)) + extra / one_minus;
                    if !(raw_alpha <= g.rules.x) {
                        d_alpha = 0.0;
                    }
                    v[6] = w * gc.x;
                    v[7] = w * gc.y;
                    v[8] = w * gc.z;
                    v[9] = w * gd;
                    v[5] = gauss * d_alpha;
                    let d_power = gauss * opacity * d_alpha;
                    v[0] = -d_power * (a * dx + b * dy);
                    v[1] = -d_power * (c * dy + b * dx);
                    v[2] = -0.5 * dx * dx * d_power;
                    v[3] = -dx * dy * d_power;
                    v[4] = -0.5 * dy * dy * d_power;
                    acc = ar;
                    lc = sc;
                    la = alpha;
                    t = t_before;
                }
            }
            for (var j = 0u; j < 10u; j++) {
                red[j * 256u + li] = v[j];
            }
            workgroupBarrier();
            if li < 160u {
                let j = li / 16u;
                let q = (li % 16u) * 16u;
                var sum = 0.0;
                for (var r = 0u; r < 16u; r++) {
                    sum += red[j * 256u + q + r];
                }
                part[li] = sum;
            }
            workgroupBarrier();
            if li < 10u {
                var sum = 0.0;
                for (var r = 0u; r < 16u; r++) {
                    sum += part[li * 16u + r];
                }
                entry_grads[sh_pos[kk - 1u] * SGRAD + li] = sum;
            }
        }
        hi = lo;
    }
}
