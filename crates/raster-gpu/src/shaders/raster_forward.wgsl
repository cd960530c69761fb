// Front-to-back compositing: one workgroup per 16x16 tile, TILE x TILE / PIXEL_ROWS
// invocations, each carrying PIXEL_ROWS pixels of one column of the tile (rows
// lid.y * PIXEL_ROWS + r), so that a staged splat loaded once serves PIXEL_ROWS pixels; the
// tile's depth-ordered splats are staged through workgroup memory BATCH at a time. With
// POSE_JACOBIANS (the RasterForwardJacobian pipeline) each pixel also carries the derivatives
// of its transmittance, colour and depth with respect to the pose twist (forward mode:
// d alpha = alpha d power, zero where alpha is clamped; d w = d alpha T + alpha d T;
// d T' = d T (1 - alpha) - T d alpha), from the splats' tangents (project_tangent); the
// outputs are the same arithmetic either way. Without it the two extra bindings are unused.
// The bindings are generated (contract.rs, `RasterForwardBuffers`, which says what each holds).

override POSE_JACOBIANS: bool = false;

// Splats staged per batch: one bit each in a u32 mask of the ones that may reach a pixel.
const BATCH: u32 = 32u;
// Per staged splat (u v A B) (C opacity r g) (b depth): vector loads, which adapters that
// emulate memory access per lane (llvmpipe) run once per vector, not once per float, and
// no padding, which they would read per float.
var<workgroup> sh_splat: array<vec4<f32>, BATCH * 2u>;
var<workgroup> sh_splat_tail: array<vec2<f32>, BATCH>;
var<workgroup> sh_gauss: array<u32, BATCH>;
var<workgroup> sh_tan: array<vec4<f32>, BATCH * TANGENT_VECS>;
// Bit k: some pixel of the tile composited the batch's splat k while its T > vis. One atomic
// per invocation and batch (atomics are per lane on SIMD-on-CPU adapters); two words,
// alternating by batch, so that one is reset while the other is read.
var<workgroup> sh_vis: array<atomic<u32>, 2>;
var<workgroup> range_s: vec2<u32>;
var<workgroup> origin_s: vec2<u32>; // the tile's first pixel
var<workgroup> saturated: atomic<u32>; // pixels of the tile that stopped compositing
var<workgroup> saturated_s: u32;

// What one pixel carries front to back.
struct Front {
    t: f32,
    color: vec3<f32>,
    depth: f32,
    // Entries composited (one past the last one taken).
    last: u32,
    // Stopped (transmittance below t_min) or outside the image.
    done: bool,
    // Forward-mode state, twist components 0..3 and 4..5 (+ 2 unused): d T, d colour, d depth.
    d_t: array<vec4<f32>, 2>,
    d_color: array<array<vec4<f32>, 2>, 3>,
    d_depth: array<vec4<f32>, 2>,
}

@compute @workgroup_size(TILE, TILE / PIXEL_ROWS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x;
    if li == 0u {
        range_s = vec2<u32>(ranges[2u * tile], ranges[2u * tile + 1u]);
        origin_s = vec2<u32>(tile % g.tiles_x, tile / g.tiles_x) * TILE;
        atomicStore(&saturated, 0u);
    }
    let range = workgroupUniformLoad(&range_s);
    // Loaded once, outside the loops: a compiler that keeps values across barriers in a frame
    // (llvmpipe's coroutines) recomputes arithmetic at every use, per-lane divisions included.
    let origin = workgroupUniformLoad(&origin_s);
    let tx0 = origin.x;
    let ty0 = origin.y;
    let rules = compositing_rules();
    let px = tx0 + lid.x;
    let row0 = lid.y * PIXEL_ROWS; // this invocation's first row in the tile
    let fx = f32(px);
    var pix: array<Front, PIXEL_ROWS>;
    var outside = 0u;
    for (var r = 0u; r < PIXEL_ROWS; r++) {
        pix[r].t = 1.0;
        pix[r].done = !(px < g.width && ty0 + row0 + r < g.height);
        outside += select(0u, 1u, pix[r].done);
    }
    if outside != 0u {
        atomicAdd(&saturated, outside);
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
                sh_splat[2u * li] = splats[v];
                sh_splat[2u * li + 1u] = splats[v + 1u];
                sh_splat_tail[li] = splats[v + 2u].xy;
                stage_span(li, tile_span(bitcast<vec4<i32>>(splats[v + SPLAT_BOX / 4u]), tx0, ty0, rules.smooth_cutoff));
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
        var newly_done = 0u;
        // The batch's splats whose box holds each pixel: a pixel walks only its bits, in
        // order, and its subgroup their union (see below), so SIMD-on-CPU adapters
        // (llvmpipe), which run both sides of a branch, do not evaluate every splat of the
        // list at every pixel.
        let masks = pixel_masks(lid.x, row0);
        var mine = array<u32, PIXEL_ROWS>();
        var any = 0u;
        for (var r = 0u; r < PIXEL_ROWS; r++) {
            if !pix[r].done {
                mine[r] = masks[r];
                any |= mine[r];
            }
        }
        // Walk the splats any invocation of this group needs (`group_union`: the subgroup's
        // union where subgroups exist, else every splat of the batch) with a group-uniform
        // index and no divergent break or continue: the staged loads are uniform (a broadcast
        // on GPUs) and made once for the invocation's PIXEL_ROWS pixels; a pixel applies only
        // its own bits. Pixels that stop within the batch leave the walk at the next batch
        // (an early exit per splat, a cross-lane vote, cost more than it saved on llvmpipe).
        var todo = group_union(any, 0xffffffffu >> (32u - nb));
        var seen = 0u;
        while todo != 0u {
            let k = firstTrailingBit(todo);
            todo &= todo - 1u;
            let bit = 1u << k;
            let s0 = sh_splat[2u * k];
            let s1 = sh_splat[2u * k + 1u];
            let s2 = sh_splat_tail[k];
            let dx = s0.x - fx;
            let tb = k * TANGENT_VECS; // the splat's staged pose tangent (POSE_JACOBIANS)
            var color_moves = false;
            if POSE_JACOBIANS {
                color_moves = sh_tan[tb + 1u][TANGENT_COLOR_FLAG_SLOT - 4u] != 0.0;
            }
            for (var r = 0u; r < PIXEL_ROWS; r++) {
                let dy = s0.y - f32(ty0 + row0 + r);
                let power = -0.5 * (s0.z * dx * dx + s1.x * dy * dy) - s0.w * dx * dy;
                let raw_alpha = s1.y * exp(power);
                let alpha = min(raw_alpha, rules.alpha_max);
                let t = pix[r].t;
                let t_new = t * (1.0 - alpha);
                let take = !pix[r].done && (mine[r] & bit) != 0u && power <= 0.0 && alpha >= rules.alpha_min;
                if take && t_new < rules.t_min {
                    pix[r].done = true;
                    newly_done += 1u;
                } else if take {
                    let w = alpha * t;
                    if POSE_JACOBIANS {
                        let slope = select(0.0, raw_alpha, raw_alpha <= rules.alpha_max); // d alpha / d power
                        let pu = -(s0.z * dx + s0.w * dy);
                        let pv = -(s1.x * dy + s0.w * dx);
                        let pa = -0.5 * dx * dx;
                        let pb = -dx * dy;
                        let pc = -0.5 * dy * dy;
                        for (var h = 0u; h < 2u; h++) {
                            let row = tb + h;
                            let d_power = pu * sh_tan[row + 2u * TANGENT_MEAN_U] + pv * sh_tan[row + 2u * TANGENT_MEAN_V]
                                + pa * sh_tan[row + 2u * TANGENT_CONIC_A] + pb * sh_tan[row + 2u * TANGENT_CONIC_B]
                                + pc * sh_tan[row + 2u * TANGENT_CONIC_C];
                            let d_alpha = slope * d_power;
                            let d_w = alpha * pix[r].d_t[h] + d_alpha * t;
                            pix[r].d_color[0][h] += d_w * s1.z;
                            pix[r].d_color[1][h] += d_w * s1.w;
                            pix[r].d_color[2][h] += d_w * s2.x;
                            pix[r].d_depth[h] += w * sh_tan[row + 2u * TANGENT_DEPTH] + d_w * s2.y;
                            if color_moves {
                                for (var c = 0u; c < 3u; c++) {
                                    pix[r].d_color[c][h] += w * sh_tan[row + 2u * (TANGENT_COLOR + c)];
                                }
                            }
                            pix[r].d_t[h] = pix[r].d_t[h] * (1.0 - alpha) - t * d_alpha;
                        }
                    }
                    pix[r].color += w * vec3<f32>(s1.z, s1.w, s2.x);
                    pix[r].depth += w * s2.y;
                    if t > rules.visibility {
                        seen |= bit;
                    }
                    pix[r].t = t_new;
                    pix[r].last = b - range.x + k + 1u;
                }
            }
        }
        if seen != 0u {
            atomicOr(&sh_vis[parity], seen);
        }
        if newly_done != 0u {
            atomicAdd(&saturated, newly_done);
        }
    }
    workgroupBarrier();
    if li < prev_nb && (atomicLoad(&sh_vis[prev_parity]) & (1u << li)) != 0u {
        atomicMax(&visible[sh_gauss[li]], 1u);
    }
    for (var r = 0u; r < PIXEL_ROWS; r++) {
        let py = ty0 + row0 + r;
        if px < g.width && py < g.height {
            let p = py * g.width + px;
            let t = pix[r].t;
            out_pix[PIXEL * p] = pix[r].color.x + t * g.background.x;
            out_pix[PIXEL * p + 1u] = pix[r].color.y + t * g.background.y;
            out_pix[PIXEL * p + 2u] = pix[r].color.z + t * g.background.z;
            out_pix[PIXEL * p + 3u] = pix[r].depth;
            out_pix[PIXEL * p + 4u] = 1.0 - t;
            final_t[p] = t;
            last_entry[p] = pix[r].last;
            if POSE_JACOBIANS {
                let o = p * JACOBIAN_FLOATS;
                for (var c = 0u; c < 5u; c++) {
                    var lo = pix[r].d_t[0];
                    var hi = pix[r].d_t[1];
                    if c < 3u {
                        lo = pix[r].d_color[c][0];
                        hi = pix[r].d_color[c][1];
                    } else if c == 3u {
                        lo = pix[r].d_depth[0];
                        hi = pix[r].d_depth[1];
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
}
