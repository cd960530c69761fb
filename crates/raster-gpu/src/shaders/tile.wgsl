// Shared by the compositing kernels (forward and backward): which staged splats can reach
// which pixels of the tile. Each staged splat k gets the tile columns (bits 0..16) and rows
// (bits 16..32) its opacity-aware box meets (outside the box alpha < 1/255; every pixel with
// the smooth cutoff); 2 x 16 invocations fold them into row and column masks, and since a box
// is a rectangle a pixel's splats are row_mask[its row] & col_mask[its column]. The including
// kernel declares `const BATCH: u32` (at most 32: one bit per staged splat).

// Span of staged splat k at [k / 4][k % 4]: the fold reads four with one vector load.
var<workgroup> sh_span: array<vec4<u32>, (BATCH + 3u) / 4u>;
// Row y at [y / 4][y % 4]: an invocation reads its rows four at a time.
var<workgroup> row_mask: array<vec4<u32>, TILE / 4u>;
var<workgroup> col_mask: array<u32, TILE>;

// Bits lo..hi-1 (0 <= lo, hi <= 16).
fn bit_range(lo: u32, hi: u32) -> u32 {
    if hi <= lo {
        return 0u;
    }
    return ((1u << hi) - 1u) & ~((1u << lo) - 1u);
}

// The span of a splat with pixel box `box` (x_min, x_max, y_min, y_max, inclusive) in the tile
// whose first pixel is (tx0, ty0); every tile with the smooth cutoff.
fn tile_span(box: vec4<i32>, tx0: u32, ty0: u32, smooth_cutoff: bool) -> u32 {
    if smooth_cutoff {
        return 0xffffffffu;
    }
    let origin = vec4<i32>(i32(tx0), i32(tx0), i32(ty0), i32(ty0));
    let local = vec4<u32>(clamp(box - origin + vec4<i32>(0, 1, 0, 1), vec4<i32>(0), vec4<i32>(i32(TILE))));
    return bit_range(local.x, local.y) | (bit_range(local.z, local.w) << TILE);
}

// Stages the span of splat k.
fn stage_span(k: u32, span: u32) {
    sh_span[k / 4u][k % 4u] = span;
}

// Folds the spans of the `n` staged splats into the row and column masks (invocations
// 0..2 * TILE; the caller puts barriers around it).
fn fold_masks(li: u32, n: u32) {
    if li < 2u * TILE {
        let bit = 1u << (li ^ TILE); // rows are the high half of a span, columns the low
        var m = 0u;
        for (var q = 0u; q < (BATCH + 3u) / 4u; q++) {
            let spans = sh_span[q];
            for (var c = 0u; c < 4u; c++) {
                m |= select(0u, 1u << (4u * q + c), (spans[c] & bit) != 0u);
            }
        }
        // Spans past n are stale (a previous batch's).
        m &= select(0u, 0xffffffffu >> (32u - n), n > 0u);
        if li < TILE {
            row_mask[li / 4u][li % 4u] = m;
        } else {
            col_mask[li - TILE] = m;
        }
    }
}

// The staged splats that can reach the tile's pixels in column `x`, rows row0 ..
// row0 + PIXEL_ROWS (the including kernel declares PIXEL_ROWS).
fn pixel_masks(x: u32, row0: u32) -> array<u32, PIXEL_ROWS> {
    let col = col_mask[x];
    var m = array<u32, PIXEL_ROWS>();
    var quad = vec4<u32>();
    for (var r = 0u; r < PIXEL_ROWS; r++) {
        let y = row0 + r;
        if r == 0u || y % 4u == 0u {
            quad = row_mask[y / 4u];
        }
        m[r] = quad[y % 4u] & col;
    }
    return m;
}

// The compositing rules of the uniform block, read once into a value: a compiler that keeps
// values across barriers in a frame (llvmpipe's coroutines) reads uniform members used in a
// loop as per-lane gathers at every use.
struct Rules {
    alpha_min: f32,
    alpha_max: f32,
    t_min: f32,
    visibility: f32,
    smooth_cutoff: bool,
}

fn compositing_rules() -> Rules {
    return Rules(g.alpha_min, g.alpha_max, g.t_min, g.visibility_transmittance, g.smooth_cutoff == FLAG_ON);
}
