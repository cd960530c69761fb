// Shared by both variants of the compositing backward: staging, and one pixel's
// step back through one splat. The including kernel declares `const BATCH: u32`. As in the
// forward, an invocation carries PIXEL_ROWS pixels of one column of the tile (rows
// (li / TILE) * PIXEL_ROWS + r): a staged splat is loaded once for all of them.
//
// Back to front, a pixel starts from its final transmittance and, for every splat it
// composited (entries before its `last`, inside the box, alpha >= 1/255), recovers the
// transmittance in front of it and the colour and depth composited behind it, which give
// dL/dalpha; from that the screen-space gradient of the splat at this pixel. The bindings
// are generated (contract.rs, `RasterBackwardBuffers`): `d_pix` holds dL/d r, g, b, depth,
// opacity per pixel, `entry_grads` SGRAD / 2 vec2 per entry (vector stores, see
// raster_forward).

// Per staged splat (u v A B) (C opacity r g) (b depth) (see raster_forward), and its
// emission position.
var<workgroup> sh_splat: array<vec4<f32>, BATCH * 2u>;
var<workgroup> sh_splat_tail: array<vec2<f32>, BATCH>;
var<workgroup> sh_pos: array<u32, BATCH>;
var<workgroup> range_s: vec2<u32>;
var<workgroup> origin_s: vec2<u32>;
var<workgroup> max_last: atomic<u32>;
var<workgroup> max_last_s: u32;

// What a pixel carries back to front (its position is the caller's: fewer values to keep
// per pixel, which a CPU adapter keeps in memory once they outnumber its registers).
struct Back {
    // Transmittance in front of the next splat back.
    t: f32,
    // Entries this pixel composited.
    last: u32,
    // dL/d colour and depth.
    gcd: vec4<f32>,
    // Terms of dL/dalpha that do not depend on the splat: t_final (dL/d opacity - bg . dL/dc).
    extra: f32,
    // Colour and depth composited behind the next splat back, normalised.
    acc: vec4<f32>,
}

// The tile's entry range and first pixel, loaded once (every invocation calls it; a barrier
// inside): see compositing_rules for why loaded, not recomputed.
struct TileInfo {
    range: vec2<u32>,
    origin: vec2<u32>,
}

fn back_tile(tile: u32, li: u32) -> TileInfo {
    if li == 0u {
        range_s = vec2<u32>(ranges[2u * tile], ranges[2u * tile + 1u]);
        origin_s = vec2<u32>(tile % g.tiles_x, tile / g.tiles_x) * TILE;
        atomicStore(&max_last, 0u);
    }
    let range = workgroupUniformLoad(&range_s);
    return TileInfo(range, workgroupUniformLoad(&origin_s));
}

// Pixel (px, py), with its state after the forward.
fn back_start(px: u32, py: u32) -> Back {
    var st: Back;
    st.t = 1.0;
    if px < g.width && py < g.height {
        let p = py * g.width + px;
        st.t = final_t[p];
        st.last = last_entry[p];
        st.gcd = vec4<f32>(d_pix[PIXEL * p], d_pix[PIXEL * p + 1u], d_pix[PIXEL * p + 2u], d_pix[PIXEL * p + 3u]);
        st.extra = st.t * (d_pix[PIXEL * p + 4u] - dot(g.background, st.gcd.xyz));
    }
    return st;
}

// The largest `last` of the tile's pixels (every invocation calls it, after back_tile, with
// the largest of its own; barriers inside).
fn back_max_last(li: u32, last: u32) -> u32 {
    atomicMax(&max_last, last);
    workgroupBarrier();
    if li == 0u {
        max_last_s = atomicLoad(&max_last);
    }
    return workgroupUniformLoad(&max_last_s);
}

// Stages entries range_x + lo .. + n (invocations 0..n).
fn back_stage(li: u32, range_x: u32, lo: u32, n: u32, origin: vec2<u32>, rules: Rules) {
    if li < n {
        let pos = tile_vals[range_x + lo + li];
        sh_pos[li] = pos;
        let v = entry_gauss[pos] * (SPLAT / 4u);
        sh_splat[2u * li] = splats[v];
        sh_splat[2u * li + 1u] = splats[v + 1u];
        sh_splat_tail[li] = splats[v + 2u].xy;
        stage_span(li, tile_span(bitcast<vec4<i32>>(splats[v + SPLAT_BOX / 4u]), origin.x, origin.y, rules.smooth_cutoff));
    }
}

// Stages the batch of entries lo..lo + n and folds its masks (every invocation calls it;
// barriers inside).
fn back_prepare(li: u32, range_x: u32, lo: u32, n: u32, origin: vec2<u32>, rules: Rules) {
    back_stage(li, range_x, lo, n, origin, rules);
    workgroupBarrier();
    fold_masks(li, n);
    workgroupBarrier();
}

// The staged splats a pixel whose box mask is `mask` (pixel_masks) steps back through in the
// batch of entries lo.. (its box splats before its `last`).
fn back_mask(mask: u32, st: Back, lo: u32, n: u32) -> u32 {
    var below = 0u;
    if st.last > lo {
        below = 0xffffffffu >> (32u - min(st.last - lo, n));
    }
    return mask & below;
}

// Staged splat k: (u v A B) (C opacity r g) (b depth 0 0).
fn staged(k: u32) -> array<vec4<f32>, 3> {
    return array<vec4<f32>, 3>(sh_splat[2u * k], sh_splat[2u * k + 1u], vec4<f32>(sh_splat_tail[k], 0.0, 0.0));
}

// A pixel's step back through one splat: its screen-space gradient and its state behind it.
struct Step {
    grad: array<vec4<f32>, 3>,
    st: Back,
}

// The screen-space gradient of staged splat `s` at this pixel when `apply` (zeros otherwise,
// and when alpha < 1/255), SGRAD floats in three vec4 (du dv dA dB) (dC d_opacity dr dg)
// (db d_depth - -), and the pixel's state stepped back through it.
fn back_step(s: array<vec4<f32>, 3>, apply: bool, st_in: Back, fx: f32, fy: f32, rules: Rules) -> Step {
    var out = Step(array<vec4<f32>, 3>(), st_in);
    let s0 = s[0];
    let s1 = s[1];
    let s2 = s[2];
    let a = s0.z;
    let b = s0.w;
    let c = s1.x;
    let opacity = s1.y;
    let sc = vec4<f32>(s1.z, s1.w, s2.x, s2.y);
    let dx = s0.x - fx;
    let dy = s0.y - fy;
    let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
    let gauss = exp(power);
    let raw_alpha = opacity * gauss;
    let alpha = min(raw_alpha, rules.alpha_max);
    if apply && power <= 0.0 && alpha >= rules.alpha_min {
        let one_minus = 1.0 - alpha;
        let t_before = st_in.t / one_minus;
        let w = alpha * t_before;
        var d_alpha = t_before * dot(sc - st_in.acc, st_in.gcd) + st_in.extra / one_minus;
        if !(raw_alpha <= rules.alpha_max) {
            d_alpha = 0.0;
        }
        let d_power = gauss * opacity * d_alpha;
        out.grad[0] = vec4<f32>(-d_power * (a * dx + b * dy), -d_power * (c * dy + b * dx), -0.5 * dx * dx * d_power, -dx * dy * d_power);
        out.grad[1] = vec4<f32>(-0.5 * dy * dy * d_power, gauss * d_alpha, w * st_in.gcd.x, w * st_in.gcd.y);
        out.grad[2] = vec4<f32>(w * st_in.gcd.z, w * st_in.gcd.w, 0.0, 0.0);
        out.st.acc = alpha * sc + (1.0 - alpha) * st_in.acc;
        out.st.t = t_before;
    }
    return out;
}

// Steps the invocation's PIXEL_ROWS pixels (column x = fx, rows y0 ..) back through staged
// splat k where their masks `mine` have it; their screen-space gradients summed.
fn back_rows(k: u32, mine: array<u32, PIXEL_ROWS>, st: ptr<function, array<Back, PIXEL_ROWS>>, fx: f32, y0: u32, rules: Rules) -> array<vec4<f32>, 3> {
    let s = staged(k);
    var v = array<vec4<f32>, 3>();
    for (var r = 0u; r < PIXEL_ROWS; r++) {
        let step = back_step(s, (mine[r] & (1u << k)) != 0u, (*st)[r], fx, f32(y0 + r), rules);
        (*st)[r] = step.st;
        v[0] += step.grad[0];
        v[1] += step.grad[1];
        v[2] += step.grad[2];
    }
    return v;
}
