// Front-to-back compositing: one workgroup per 16x16 tile, one invocation per pixel; the
// tile's depth-ordered splats are staged through workgroup memory BATCH at a time. With
// POSE_JACOBIANS (the RasterForwardJacobian pipeline) each pixel also carries the derivatives
// of its transmittance, colour and depth with respect to the pose twist (forward mode:
// d alpha = alpha d power, zero where alpha is clamped; d w = d alpha T + alpha d T;
// d T' = d T (1 - alpha) - T d alpha), from the splats' tangents (project_tangent); the
// outputs are the same arithmetic either way. Without it the two extra bindings are unused.
@group(0) @binding(0) var<uniform> g: Globals;
// Splats as SPLAT / 4 vec4 each (the box is the last, as i32 bit patterns).
@group(0) @binding(1) var<storage, read> splats: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> ranges: array<u32>;
@group(0) @binding(3) var<storage, read> tile_vals: array<u32>;
@group(0) @binding(4) var<storage, read> entry_gauss: array<u32>;
// Per pixel: r, g, b (background composited), expected depth, accumulated opacity.
@group(0) @binding(5) var<storage, read_write> out_pix: array<f32>;
@group(0) @binding(6) var<storage, read_write> final_t: array<f32>;
@group(0) @binding(7) var<storage, read_write> last_entry: array<u32>;
@group(0) @binding(8) var<storage, read_write> visible: array<atomic<u32>>;
// TANGENT_VECS per Gaussian (project_tangent).
@group(0) @binding(9) var<storage, read> tangents: array<vec4<f32>>;
// JACOBIAN_FLOATS per pixel: d colour r, g, b, d depth, d final transmittance (6 each).
@group(0) @binding(10) var<storage, read_write> pix_jac: array<f32>;

override POSE_JACOBIANS: bool = false;

// Splats staged per batch: one bit each in a u32 mask of the ones that may reach a pixel.
const BATCH: u32 = 32u;
// Per staged splat (u v A B) (C opacity r g) (b depth - -): vector loads, which adapters that
// emulate memory access per lane (llvmpipe) run once per vector, not once per float.
var<workgroup> sh_splat: array<vec4<f32>, BATCH * 3u>;
var<workgroup> sh_gauss: array<u32, BATCH>;
var<workgroup> sh_tan: array<vec4<f32>, BATCH * TANGENT_VECS>;
// Bit k: some pixel of the tile composited the batch's splat k while its T > vis. One atomic
// per pixel and batch (atomics are per lane on SIMD-on-CPU adapters); two words, alternating
// by batch, so that one is reset while the other is read.
var<workgroup> sh_vis: array<atomic<u32>, 2>;
var<workgroup> range_s: vec2<u32>;
var<workgroup> saturated: atomic<u32>; // pixels of the tile that stopped compositing
var<workgroup> saturated_s: u32;

@compute @workgroup_size(TILE, TILE)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x;
    let tx0 = (tile % g.tiles_x) * TILE;
    let ty0 = (tile / g.tiles_x) * TILE;
    let px = tx0 + lid.x;
    let py = ty0 + lid.y;
    let inside = px < g.width && py < g.height;
    if li == 0u {
        range_s = vec2<u32>(ranges[2u * tile], ranges[2u * tile + 1u]);
        atomicStore(&saturated, 0u);
    }
    let range = workgroupUniformLoad(&range_s);
    let fx = f32(px);
    let fy = f32(py);
    var t = 1.0;
    var color = vec3<f32>(0.0);
    var depth = 0.0;
    var last = 0u;
    // Forward-mode state, twist components 0..3 and 4..5 (+ 2 unused): d T, d colour, d depth.
    var d_t = array<vec4<f32>, 2>();
    var d_color = array<array<vec4<f32>, 2>, 3>();
    var d_depth = array<vec4<f32>, 2>();
    var done = !inside;
    if done {
        atomicAdd(&saturated, 1u);
    }
    var prev_nb = 0u;
    var prev_parity = 0u;
    for (var b = range.x; b < range.y; b += BATCH) {
        // Every pixel of the tile stopped: the rest of the list changes nothing. (The count
        // may lag behind the pixels still compositing the last batch; it only grows.)
        if li == 0u {
            saturated_s = atomicLoad(&saturated);
        }
        if workgroupUniformLoad(&saturated_s) == TILE_PIXELS {
            break;
        }
        // The previous batch's word, complete after the barrier above; the other one was read
        // a batch ago and collects this batch.
        let parity = ((b - range.x) / BATCH) & 1u;
        let vis_bits = atomicLoad(&sh_vis[1u - parity]);
        if li == 0u {
            atomicStore(&sh_vis[parity], 0u);
        }
        let nb = min(BATCH, range.y - b);
        if li < BATCH {
            // The previous batch's visibility, one global write per visible entry (not one
            // per pixel); this invocation staged that entry, so no other reads its slot.
            if li < prev_nb && (vis_bits & (1u << li)) != 0u {
                atomicMax(&visible[sh_gauss[li]], 1u);
            }
            if li < nb {
                let gi = entry_gauss[tile_vals[b + li]];
                sh_gauss[li] = gi;
                let v = gi * (SPLAT / 4u);
                sh_splat[3u * li] = splats[v];
                sh_splat[3u * li + 1u] = splats[v + 1u];
                sh_splat[3u * li + 2u] = splats[v + 2u];
                sh_span[li] = tile_span(bitcast<vec4<i32>>(splats[v + SPLAT_BOX / 4u]), tx0, ty0);
                if POSE_JACOBIANS {
                    for (var q = 0u; q < TANGENT_VECS; q++) {
                        sh_tan[li * TANGENT_VECS + q] = tangents[gi * TANGENT_VECS + q];
                    }
                }
            }
        }
        prev_nb = nb;
        prev_parity = parity;
        workgroupBarrier();
        fold_masks(li, nb);
        workgroupBarrier();
        let was_done = done;
        // The batch's splats whose box holds this pixel: a pixel walks only its bits, in
        // order, and its subgroup their union (see below), so SIMD-on-CPU adapters
        // (llvmpipe), which run both sides of a branch, do not evaluate every splat of the
        // list at every pixel.
        var mine = 0u;
        if !done {
            mine = pixel_mask(lid);
        }
        // Walk the splats any invocation of this group needs (`group_union`: the subgroup's
        // union where subgroups exist, else every splat of the batch) with a group-uniform
        // index and no divergent break or continue: the staged loads are uniform (a broadcast
        // on GPUs), and the backward can reduce over the subgroup; a pixel applies only its
        // own bits.
        var todo = group_union(mine, 0xffffffffu >> (32u - nb));
        var seen = 0u;
        while todo != 0u {
            if group_all(done) {
                break;
            }
            let k = firstTrailingBit(todo);
            todo &= todo - 1u;
            let s0 = sh_splat[3u * k];
            let s1 = sh_splat[3u * k + 1u];
            let s2 = sh_splat[3u * k + 2u];
            let dx = s0.x - fx;
            let dy = s0.y - fy;
            let power = -0.5 * (s0.z * dx * dx + s1.x * dy * dy) - s0.w * dx * dy;
            let raw_alpha = s1.y * exp(power);
            let alpha = min(raw_alpha, g.alpha_max);
            let t_new = t * (1.0 - alpha);
            let take = !done && (mine & (1u << k)) != 0u && power <= 0.0 && alpha >= g.alpha_min;
            if take && t_new < g.t_min {
                done = true;
            } else if take {
                let w = alpha * t;
                if POSE_JACOBIANS {
                    let slope = select(0.0, raw_alpha, raw_alpha <= g.alpha_max); // d alpha / d power
                    let pu = -(s0.z * dx + s0.w * dy);
                    let pv = -(s1.x * dy + s0.w * dx);
                    let pa = -0.5 * dx * dx;
                    let pb = -dx * dy;
                    let pc = -0.5 * dy * dy;
                    let tb = k * TANGENT_VECS;
                    let color_moves = sh_tan[tb + 1u][TANGENT_COLOR_FLAG_SLOT - 4u] != 0.0;
                    for (var h = 0u; h < 2u; h++) {
                        let row = tb + h;
                        let d_power = pu * sh_tan[row + 2u * TANGENT_MEAN_U] + pv * sh_tan[row + 2u * TANGENT_MEAN_V]
                            + pa * sh_tan[row + 2u * TANGENT_CONIC_A] + pb * sh_tan[row + 2u * TANGENT_CONIC_B]
                            + pc * sh_tan[row + 2u * TANGENT_CONIC_C];
                        let d_alpha = slope * d_power;
                        let d_w = alpha * d_t[h] + d_alpha * t;
                        d_color[0][h] += d_w * s1.z;
                        d_color[1][h] += d_w * s1.w;
                        d_color[2][h] += d_w * s2.x;
                        d_depth[h] += w * sh_tan[row + 2u * TANGENT_DEPTH] + d_w * s2.y;
                        if color_moves {
                            for (var c = 0u; c < 3u; c++) {
                                d_color[c][h] += w * sh_tan[row + 2u * (TANGENT_COLOR + c)];
                            }
                        }
                        d_t[h] = d_t[h] * (1.0 - alpha) - t * d_alpha;
                    }
                }
                color += w * vec3<f32>(s1.z, s1.w, s2.x);
                depth += w * s2.y;
                if t > g.visibility_transmittance {
                    seen |= 1u << k;
                }
                t = t_new;
                last = b - range.x + k + 1u;
            }
        }
        if seen != 0u {
            atomicOr(&sh_vis[parity], seen);
        }
        if done && !was_done {
            atomicAdd(&saturated, 1u);
        }
    }
    workgroupBarrier();
    if li < prev_nb && (atomicLoad(&sh_vis[prev_parity]) & (1u << li)) != 0u {
        atomicMax(&visible[sh_gauss[li]], 1u);
    }
    if inside {
        let p = py * g.width + px;
        out_pix[PIXEL * p] = color.x + t * g.background.x;
        out_pix[PIXEL * p + 1u] = color.y + t * g.background.y;
        out_pix[PIXEL * p + 2u] = color.z + t * g.background.z;
        out_pix[PIXEL * p + 3u] = depth;
        out_pix[PIXEL * p + 4u] = 1.0 - t;
        final_t[p] = t;
        last_entry[p] = last;
        if POSE_JACOBIANS {
            let o = p * JACOBIAN_FLOATS;
            for (var c = 0u; c < 5u; c++) {
                var lo = d_t[0];
                var hi = d_t[1];
                if c < 3u {
                    lo = d_color[c][0];
                    hi = d_color[c][1];
                } else if c == 3u {
                    lo = d_depth[0];
                    hi = d_depth[1];
                }
                let q = o + 6u * c;
                pix_jac[q] = lo.x;
                pix_jac[q + 1u] = lo.y;
                pix_jac[q + 2u] = lo.z;
                pix_jac[q + 3u] = lo.w;
                pix_jac[q + 4u] = hi.x;
                pix_jac[q + 5u] = hi.y;
            }
        }
    }
}
