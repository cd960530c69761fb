//! Tile kernels: front-to-back compositing of one 16x16 tile and its backward.
//!
//! Both kernels walk the tile's depth-ordered Gaussians and, for each, the vectors of the tile
//! that meet the Gaussian's opacity-aware box (everything with the smooth cutoff), `S::LANES`
//! pixels at a time. They are written once, generic over [`Simd`], and entered through
//! [`Isa`] (runtime dispatch: the `#[target_feature]` entry points below inline the generic
//! body for AVX2 + FMA and AVX-512). Lanes of a vector are independent pixels of one block of
//! the tile, [`Simd::BLOCK_W`] columns by [`Simd::BLOCK_H`] rows (4x2 on 8 lanes, 4x4 on 16):
//! a SLAM map's footprints are a few pixels across, and square blocks around them leave fewer
//! lanes idle than runs of a tile row (issue #14: 18% fewer vectors on 8 lanes, 36% on 16, for
//! the benchmark scene's footprints). Masks replace branches. The arithmetic of each pixel does
//! not depend on the block shape: a pixel's outputs are the same bits in any layout.

use crate::math::exp_neg_v;
use crate::project::{Splat, SplatGrad, SplatTangent};
use crate::simd::{Isa, MAX_LANES, MAX_TILE_VECS, Portable, Simd};
use motiongs_core::{Cutoff, RenderOptions};
use motiongs_core::raster::rules;

/// Tile side, pixels.
pub const TILE: usize = rules::TILE as usize;
/// Pixels per tile.
pub const TILE_PIXELS: usize = TILE * TILE;
pub use motiongs_core::raster::rules::{ALPHA_MAX, ALPHA_MIN, T_MIN};

/// Rules of the compositing derived from [`Cutoff`].
#[derive(Debug, Clone, Copy)]
pub struct Rules {
    pub alpha_max: f32,
    pub alpha_min: f32,
    pub t_min: f32,
    pub use_box: bool,
    /// [`motiongs_core::RenderOptions::visibility_transmittance`].
    pub visibility_t: f32,
}

impl Rules {
    pub fn new(options: &RenderOptions) -> Self {
        let visibility_t = options.visibility_transmittance;
        match options.cutoff {
            Cutoff::Hard => Self { alpha_max: ALPHA_MAX, alpha_min: ALPHA_MIN, t_min: T_MIN, use_box: true, visibility_t },
            Cutoff::Smooth => Self { alpha_max: rules::SMOOTH_ALPHA_MAX, alpha_min: 0.0, t_min: 0.0, use_box: false, visibility_t },
        }
    }
}

/// Where a tile lies in the image.
#[derive(Debug, Clone, Copy)]
pub struct TileGeom {
    pub x0: u32,
    pub y0: u32,
    /// Valid columns and rows (edge tiles are partial).
    pub cols: u32,
    pub rows: u32,
}

/// Rows of blocks `[first, last)` and columns of blocks `[first, last)` of the tile a splat
/// can touch.
#[inline(always)]
fn tile_span<S: Simd>(s: &Splat, tile: &TileGeom, rules: &Rules) -> (usize, usize, usize, usize) {
    if !rules.use_box {
        return (0, (tile.rows as usize).div_ceil(S::BLOCK_H), 0, S::BLOCK_COLS);
    }
    let [xmin, xmax, ymin, ymax] = s.bbox;
    let (x0, y0) = (tile.x0 as i32, tile.y0 as i32);
    let r0 = (ymin - y0).max(0);
    let r1 = (ymax - y0 + 1).min(tile.rows as i32);
    let c0 = (xmin - x0).max(0);
    let c1 = (xmax - x0).min(tile.cols as i32 - 1);
    if r1 <= r0 || c1 < c0 {
        return (0, 0, 0, 0);
    }
    (r0 as usize / S::BLOCK_H, (r1 as usize - 1) / S::BLOCK_H + 1, c0 as usize / S::BLOCK_W, c1 as usize / S::BLOCK_W + 1)
}

/// Most blocks across a tile (4 columns a block).
const MAX_BLOCK_COLS: usize = TILE / 4;

/// Image coordinates of the lanes of a tile's blocks, made once per tile: `x` of each column
/// of blocks, and `y` of the first row of blocks (row of blocks `r` adds `r * BLOCK_H`). They
/// are integers, exact in f32 in any order of additions.
#[derive(Clone, Copy)]
struct TileLanes<S: Simd> {
    x: [S::V; MAX_BLOCK_COLS],
    y: S::V,
}

impl<S: Simd> TileLanes<S> {
    #[inline(always)]
    fn new(s: S, tile: &TileGeom) -> Self {
        let (mut x, mut y) = ([0.0f32; MAX_LANES], [0.0f32; MAX_LANES]);
        for l in 0..S::LANES {
            x[l] = (l % S::BLOCK_W) as f32;
            y[l] = (l / S::BLOCK_W) as f32;
        }
        let (lane_x, lane_y) = (s.load(&x), s.load(&y));
        let mut cols = [s.splat(0.0); MAX_BLOCK_COLS];
        // A loop, not `array::from_fn`: closures would not inline into the `#[target_feature]`
        // entry points.
        for (c, col) in cols[..S::BLOCK_COLS].iter_mut().enumerate() {
            *col = lane_x + s.splat((tile.x0 as usize + c * S::BLOCK_W) as f32);
        }
        Self { x: cols, y: lane_y + s.splat(tile.y0 as f32) }
    }

    /// `y` of the lanes of row of blocks `r`.
    #[inline(always)]
    fn row_y(&self, s: S, r: usize) -> S::V {
        self.y + s.splat((r * S::BLOCK_H) as f32)
    }
}

/// Tile row and column of the first pixel (lane 0) of vector `v`'s block.
#[inline(always)]
fn block_origin<S: Simd>(v: usize) -> (usize, usize) {
    ((v / S::BLOCK_COLS) * S::BLOCK_H, (v % S::BLOCK_COLS) * S::BLOCK_W)
}

/// The tile pixel (tile-major index) that lane `lane` of vector `v` covers.
#[inline(always)]
fn pixel_of<S: Simd>(v: usize, lane: usize) -> usize {
    let (row, col) = block_origin::<S>(v);
    (row + lane / S::BLOCK_W) * TILE + col + lane % S::BLOCK_W
}

/// A splat's exponent over a tile, split into column and row terms: with `dx = u - x` and
/// `dy = v - y`, `power = -(A dx^2 + C dy^2) / 2 - B dx dy = col_term + row_term + col_slope dy`,
/// where the column terms are vectors (one per column of blocks the splat touches) made once
/// per list entry and the row terms vectors made once per row of blocks. The forward and the
/// backward both evaluate it this way, so the backward recomputes the forward's alphas bit for
/// bit.
#[derive(Clone, Copy)]
struct Footprint<S: Simd> {
    /// `u - x` of each column of blocks (set in the splat's span only).
    dx: [S::V; MAX_BLOCK_COLS],
    /// `-A dx^2 / 2`.
    col_term: [S::V; MAX_BLOCK_COLS],
    /// `-B dx`.
    col_slope: [S::V; MAX_BLOCK_COLS],
    /// `-C / 2` and the mean's `v`, for the row terms.
    neg_half_c: S::V,
    v: S::V,
}

impl<S: Simd> Footprint<S> {
    /// The footprint over the columns of blocks `[c0, c1)`.
    #[inline(always)]
    fn new(s: S, sp: &Splat, lanes: &TileLanes<S>, c0: usize, c1: usize) -> Self {
        let zero = s.splat(0.0);
        let (mut dx, mut col_term, mut col_slope) = ([zero; MAX_BLOCK_COLS], [zero; MAX_BLOCK_COLS], [zero; MAX_BLOCK_COLS]);
        let (neg_half_a, neg_b) = (s.splat(-0.5 * sp.conic[0]), s.splat(-sp.conic[1]));
        let u = s.splat(sp.mean[0]);
        // A loop, not `array::from_fn`: closures would not inline into the `#[target_feature]`
        // entry points.
        for c in c0..c1 {
            dx[c] = u - lanes.x[c];
            col_term[c] = neg_half_a * dx[c] * dx[c];
            col_slope[c] = neg_b * dx[c];
        }
        Self { dx, col_term, col_slope, neg_half_c: s.splat(-0.5 * sp.conic[2]), v: s.splat(sp.mean[1]) }
    }

    /// `dy` and the row term of the tile's row of blocks `r`.
    #[inline(always)]
    fn row(&self, s: S, lanes: &TileLanes<S>, r: usize) -> (S::V, S::V) {
        let dy = self.v - lanes.row_y(s, r);
        (dy, self.neg_half_c * dy * dy)
    }

    /// The exponent at column vector `c` of a row with `(dy, row_term)`.
    #[inline(always)]
    fn power(&self, s: S, c: usize, dy: S::V, row_term: S::V) -> S::V {
        s.mul_add(self.col_slope[c], dy, self.col_term[c] + row_term)
    }
}

/// Mask of the lanes of vector `v` that are real pixels of the tile.
#[inline(always)]
fn valid_mask<S: Simd>(s: S, tile: &TileGeom, lanes: &TileLanes<S>, v: usize) -> S::M {
    let cols = s.lt(lanes.x[v % S::BLOCK_COLS], s.splat((tile.x0 + tile.cols) as f32));
    cols & s.lt(lanes.row_y(s, v / S::BLOCK_COLS), s.splat((tile.y0 + tile.rows) as f32))
}

/// How many list entries ahead the kernels prefetch a splat (tile lists are in depth order,
/// so their splats are scattered over the whole array).
const PREFETCH_AHEAD: usize = 8;

/// Starts loading `x`'s cache line (a hint: no effect on results).
#[inline(always)]
fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    // SAFETY: a prefetch reads nothing architecturally; SSE is part of baseline x86-64.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((x as *const T).cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x; // no portable prefetch on stable Rust; the hardware prefetcher does what it can
}

/// Per-tile forward results (tile-major).
pub struct TileOut<'a> {
    pub color: &'a mut [f32],   // 3 * TILE_PIXELS
    pub depth: &'a mut [f32],   // TILE_PIXELS
    pub final_t: &'a mut [f32], // TILE_PIXELS
    pub last: &'a mut [u32],    // TILE_PIXELS: number of list entries walked for the pixel
    pub visible: &'a mut [bool], // one per list entry
}

/// Rows of the pose Jacobian a tile writes per pixel: d colour (3), d expected depth, d final
/// transmittance (the host turns the last into opacity and the background's share of colour).
pub const JACOBIAN_ROWS: usize = 5;

/// Compositing state of a vector of pixels: transmittance, whether it is still compositing,
/// the count of entries walked when it last changed, composited colour and depth.
#[derive(Clone, Copy)]
struct PixelState<S: Simd> {
    t: S::V,
    alive: S::M,
    last: S::V,
    color: [S::V; 3],
    depth: S::V,
}

/// Forward-mode state of a vector of pixels: derivatives of transmittance, composited colour
/// and expected depth with respect to the six twist components.
#[derive(Clone, Copy)]
struct PixelTangents<V> {
    t: [V; 6],
    color: [[V; 6]; 3],
    depth: [V; 6],
}

/// What a tile kernel reads: the tile, its depth-ordered list (ids into `splats`), the
/// splats, their pose tangents (forward with Jacobians only) and the compositing rules.
#[derive(Clone, Copy)]
pub struct TileJob<'a> {
    pub tile: TileGeom,
    pub list: &'a [u32],
    pub splats: &'a [Splat],
    pub tangents: &'a [SplatTangent],
    pub rules: Rules,
}

/// Composites the tile's Gaussians on `isa`.
pub fn forward_tile(isa: Isa, job: &TileJob<'_>, out: TileOut<'_>) {
    dispatch_composite::<false>(isa, job, out, &mut []);
}

/// [`forward_tile`] that also carries the pose derivatives through the compositing
/// (forward mode): `d alpha = alpha d power` (zero where alpha is clamped), `d w = d alpha T +
/// alpha d T`, `d T' = d T (1 - alpha) - T d alpha`. The outputs in `out` are bit-identical
/// to [`forward_tile`]'s on the same path; `jac` gets [`JACOBIAN_ROWS`] rows per pixel
/// (tile-major).
pub fn forward_tile_jacobian(isa: Isa, job: &TileJob<'_>, out: TileOut<'_>, jac: &mut [[f32; 6]]) {
    dispatch_composite::<true>(isa, job, out, jac);
}

#[inline(always)]
#[allow(unsafe_code)] // calls the `#[target_feature]` entry points (see `simd`)
fn dispatch_composite<const JACOBIANS: bool>(isa: Isa, job: &TileJob<'_>, out: TileOut<'_>, jac: &mut [[f32; 6]]) {
    match isa {
        Isa::Portable => composite::<Portable, JACOBIANS>(Portable, job, out, jac),
        // SAFETY: an `Isa` holds a token only where the CPU has its instruction set.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2(s) => unsafe { x86_entry::composite_avx2::<JACOBIANS>(s, job, out, jac) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512(s) => unsafe { x86_entry::composite_avx512::<JACOBIANS>(s, job, out, jac) },
    }
}

/// Back-propagates through the tile on `isa`; writes each list entry's screen-space gradient
/// (summed over the tile's pixels) to `entry_grads[k * SplatGrad::LEN ..]` (zeroed by the
/// caller).
#[allow(unsafe_code)] // calls the `#[target_feature]` entry points (see `simd`)
pub fn backward_tile(isa: Isa, job: &TileJob<'_>, gin: &TileGradIn<'_>, entry_grads: &mut [f32]) {
    match isa {
        Isa::Portable => backward::<Portable>(Portable, job, gin, entry_grads),
        // SAFETY: as in `dispatch_composite`.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2(s) => unsafe { x86_entry::backward_avx2(s, job, gin, entry_grads) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512(s) => unsafe { x86_entry::backward_avx512(s, job, gin, entry_grads) },
    }
}

/// The `#[target_feature]` entry points: the generic kernels inlined for each instruction set.
#[cfg(target_arch = "x86_64")]
mod x86_entry {
    use super::*;
    use crate::simd::{Avx2, Avx512};

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn composite_avx2<const J: bool>(s: Avx2, job: &TileJob<'_>, out: TileOut<'_>, jac: &mut [[f32; 6]]) {
        composite::<Avx2, J>(s, job, out, jac);
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn composite_avx512<const J: bool>(s: Avx512, job: &TileJob<'_>, out: TileOut<'_>, jac: &mut [[f32; 6]]) {
        composite::<Avx512, J>(s, job, out, jac);
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn backward_avx2(s: Avx2, job: &TileJob<'_>, gin: &TileGradIn<'_>, entry_grads: &mut [f32]) {
        backward::<Avx2>(s, job, gin, entry_grads);
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn backward_avx512(s: Avx512, job: &TileJob<'_>, gin: &TileGradIn<'_>, entry_grads: &mut [f32]) {
        backward::<Avx512>(s, job, gin, entry_grads);
    }
}

/// The compositing of both forward kernels; `JACOBIANS` adds the forward-mode pose derivatives
/// (one body, so that the outputs cannot differ).
#[inline(always)]
fn composite<S: Simd, const JACOBIANS: bool>(s: S, job: &TileJob<'_>, out: TileOut<'_>, jac: &mut [[f32; 6]]) {
    let (tile, rules) = (&job.tile, &job.rules);
    let vecs = S::TILE_VECS;
    let zero = s.splat(0.0);
    let one = s.splat(1.0);
    // One struct a vector of pixels: the inner loop walks one array (one pointer).
    let mut px = [PixelState::<S> { t: one, alive: s.mask_all(false), last: zero, color: [zero; 3], depth: zero }; MAX_TILE_VECS];
    let lanes = TileLanes::new(s, tile);
    for (v, p) in px[..vecs].iter_mut().enumerate() {
        p.alive = valid_mask(s, tile, &lanes, v);
    }
    let mut tan = [PixelTangents { t: [zero; 6], color: [[zero; 6]; 3], depth: [zero; 6] }; MAX_TILE_VECS];
    let mut n_alive: u32 = px[..vecs].iter().map(|p| s.count(p.alive)).sum();
    let (amax, amin, tmin) = (s.splat(rules.alpha_max), s.splat(rules.alpha_min), s.splat(rules.t_min));
    let visibility_t = s.splat(rules.visibility_t);
    let neg_half = s.splat(-0.5);
    for (k, &gid) in job.list.iter().enumerate() {
        if n_alive == 0 {
            break;
        }
        let sp = &job.splats[gid as usize];
        let (r0, r1, c0, c1) = tile_span::<S>(sp, tile, rules);
        let fp = Footprint::new(s, sp, &lanes, c0, c1);
        let (opacity, depth) = (s.splat(sp.opacity), s.splat(sp.depth));
        let (sr, sg, sb) = (s.splat(sp.color[0]), s.splat(sp.color[1]), s.splat(sp.color[2]));
        let mut rows = [[zero; 6]; 9];
        let tg = if JACOBIANS {
            let tg = &job.tangents[gid as usize];
            for (row, src) in rows.iter_mut().zip(&tg.rows) {
                for (x, &v) in row.iter_mut().zip(src) {
                    *x = s.splat(v);
                }
            }
            Some(tg)
        } else {
            None
        };
        let kk = s.splat((k + 1) as f32);
        let floor = s.splat(if rules.use_box { sp.power_floor } else { f32::NEG_INFINITY });
        if let Some(&ahead) = job.list.get(k + PREFETCH_AHEAD) {
            prefetch(&job.splats[ahead as usize]);
        }
        let mut vis = s.mask_all(false);
        for r in r0..r1 {
            let (dy, row_term) = fp.row(s, &lanes, r);
            let row = r * S::BLOCK_COLS;
            for (col, p) in (c0..c1).zip(&mut px[row + c0..row + c1]) {
                let vi = row + col;
                if !s.any(p.alive) {
                    continue;
                }
                let power = fp.power(s, col, dy, row_term);
                let candidates = s.le(power, zero) & p.alive;
                if !s.any(s.ge(power, floor) & candidates) {
                    continue; // alpha < 1/255 (or outside) in every lane: skip the exp
                }
                let raw_alpha = opacity * exp_neg_v(s, power);
                let alpha = s.min(raw_alpha, amax);
                let passes = candidates & s.ge(alpha, amin);
                let t_old = p.t;
                let t_new = t_old * (one - alpha);
                let stops = passes & s.lt(t_new, tmin);
                let contributes = passes & !stops;
                let w = s.keep(contributes, alpha * t_old);
                p.color[0] = s.mul_add(w, sr, p.color[0]);
                p.color[1] = s.mul_add(w, sg, p.color[1]);
                p.color[2] = s.mul_add(w, sb, p.color[2]);
                p.depth = s.mul_add(w, depth, p.depth);
                p.t = s.select(contributes, t_new, t_old);
                p.last = s.select(contributes, kk, p.last);
                if s.any(stops) {
                    // Rare (a pixel saturates once): the count stays off the common path.
                    p.alive &= !stops;
                    n_alive -= s.count(stops);
                }
                vis |= contributes & s.gt(t_old, visibility_t);
                if !JACOBIANS || !s.any(contributes) {
                    continue;
                }
                // Forward mode: lanes that do not contribute see alpha = 0 (no change).
                let a_eff = s.keep(contributes, alpha);
                let one_minus_a = one - a_eff;
                let slope = s.keep(contributes & s.le(raw_alpha, amax), raw_alpha); // d alpha / d power
                let dx = fp.dx[col];
                let (a, b, c) = (s.splat(sp.conic[0]), s.splat(sp.conic[1]), s.splat(sp.conic[2]));
                let (pu, pv) = (-s.mul_add(a, dx, b * dy), -s.mul_add(c, dy, b * dx));
                let (pa, pb, pc) = (neg_half * dx * dx, -(dx * dy), neg_half * dy * dy);
                let st = &mut tan[vi];
                for j in 0..6 {
                    let d_power = s.mul_add(
                        pc,
                        rows[SplatTangent::CONIC_C][j],
                        s.mul_add(
                            pb,
                            rows[SplatTangent::CONIC_B][j],
                            s.mul_add(
                                pa,
                                rows[SplatTangent::CONIC_A][j],
                                s.mul_add(pv, rows[SplatTangent::MEAN_V][j], pu * rows[SplatTangent::MEAN_U][j]),
                            ),
                        ),
                    );
                    let d_alpha = slope * d_power;
                    let d_w = s.mul_add(a_eff, st.t[j], d_alpha * t_old);
                    st.color[0][j] = s.mul_add(d_w, sr, st.color[0][j]);
                    st.color[1][j] = s.mul_add(d_w, sg, st.color[1][j]);
                    st.color[2][j] = s.mul_add(d_w, sb, st.color[2][j]);
                    st.depth[j] += s.mul_add(w, rows[SplatTangent::DEPTH][j], d_w * depth);
                    st.t[j] = s.mul_add(st.t[j], one_minus_a, -(t_old * d_alpha));
                }
                if tg.is_some_and(|tg| tg.color_moves) {
                    for ch in 0..3 {
                        for j in 0..6 {
                            st.color[ch][j] = s.mul_add(w, rows[SplatTangent::COLOR + ch][j], st.color[ch][j]);
                        }
                    }
                }
            }
        }
        out.visible[k] = s.any(vis);
    }
    let mut buf = [[0.0f32; MAX_LANES]; 6];
    for vi in 0..vecs {
        let p = &px[vi];
        for (arr, x) in buf.iter_mut().zip([p.color[0], p.color[1], p.color[2], p.depth, p.t, p.last]) {
            s.store(x, arr);
        }
        let [r, g, bl, d, tt, l] = &buf;
        // Each row of the block is a run of `BLOCK_W` pixels of the tile.
        for block_row in 0..S::BLOCK_H {
            let first_lane = block_row * S::BLOCK_W;
            let (lanes, first) = (first_lane..first_lane + S::BLOCK_W, pixel_of::<S>(vi, first_lane));
            out.depth[first..first + S::BLOCK_W].copy_from_slice(&d[lanes.clone()]);
            out.final_t[first..first + S::BLOCK_W].copy_from_slice(&tt[lanes.clone()]);
            for (i, lane) in (first..).zip(lanes) {
                out.color[3 * i..3 * i + 3].copy_from_slice(&[r[lane], g[lane], bl[lane]]);
                out.last[i] = l[lane] as u32;
            }
        }
        if JACOBIANS {
            let st = &tan[vi];
            let mut lanes = [[0.0f32; MAX_LANES]; 6];
            for (row, src) in [&st.color[0], &st.color[1], &st.color[2], &st.depth, &st.t].into_iter().enumerate() {
                for j in 0..6 {
                    s.store(src[j], &mut lanes[j]);
                }
                for lane in 0..S::LANES {
                    jac[JACOBIAN_ROWS * pixel_of::<S>(vi, lane) + row] = std::array::from_fn(|j| lanes[j][lane]);
                }
            }
        }
    }
}

/// Loss gradients at the tile's pixels (tile-major), gathered by the caller.
pub struct TileGradIn<'a> {
    pub color: &'a [f32; 3 * TILE_PIXELS],
    pub depth: &'a [f32; TILE_PIXELS],
    pub opacity: &'a [f32; TILE_PIXELS],
    pub final_t: &'a [f32],
    pub last: &'a [u32],
    pub background: [f32; 3],
}

/// The backward of [`composite`], back to front over each pixel's walked entries.
#[inline(always)]
fn backward<S: Simd>(s: S, job: &TileJob<'_>, gin: &TileGradIn<'_>, entry_grads: &mut [f32]) {
    let max_last = gin.last.iter().copied().max().unwrap_or(0) as usize;
    if max_last == 0 {
        return;
    }
    let (tile, rules) = (&job.tile, &job.rules);
    let vecs = S::TILE_VECS;
    let zero = s.splat(0.0);
    let one = s.splat(1.0);
    // Per-pixel inputs as vectors (plain loops: closures would not inline into the
    // `#[target_feature]` entry points). `behind` is, per pixel and accumulated back to front,
    // P = g . (colour and depth composited behind the current entry) less the terms of dL/dalpha
    // that do not depend on the Gaussian, T_final (dL/dO - bg . dL/dC), which start it.
    let (mut t, mut last_i, mut behind) = ([zero; MAX_TILE_VECS], [zero; MAX_TILE_VECS], [zero; MAX_TILE_VECS]);
    let (mut gcr, mut gcg, mut gcb, mut gdep) = ([zero; MAX_TILE_VECS], [zero; MAX_TILE_VECS], [zero; MAX_TILE_VECS], [zero; MAX_TILE_VECS]);
    let (bg_r, bg_g, bg_b) = (s.splat(gin.background[0]), s.splat(gin.background[1]), s.splat(gin.background[2]));
    let mut lanes = [[0.0f32; MAX_LANES]; 7];
    for vi in 0..vecs {
        for l in 0..S::LANES {
            let i = pixel_of::<S>(vi, l);
            lanes[0][l] = gin.last[i] as f32;
            lanes[1][l] = gin.color[3 * i];
            lanes[2][l] = gin.color[3 * i + 1];
            lanes[3][l] = gin.color[3 * i + 2];
            lanes[4][l] = gin.depth[i];
            lanes[5][l] = gin.final_t[i];
            lanes[6][l] = gin.opacity[i];
        }
        last_i[vi] = s.load(&lanes[0]);
        (gcr[vi], gcg[vi], gcb[vi]) = (s.load(&lanes[1]), s.load(&lanes[2]), s.load(&lanes[3]));
        gdep[vi] = s.load(&lanes[4]);
        t[vi] = s.load(&lanes[5]);
        let bg_dot = gcr[vi] * bg_r + gcg[vi] * bg_g + gcb[vi] * bg_b;
        behind[vi] = -(t[vi] * (s.load(&lanes[6]) - bg_dot));
    }
    let tile_lanes = TileLanes::new(s, tile);
    let (amax, amin) = (s.splat(rules.alpha_max), s.splat(rules.alpha_min));
    for k in (0..max_last).rev() {
        let gid = job.list[k] as usize;
        let sp = &job.splats[gid];
        let (r0, r1, c0, c1) = tile_span::<S>(sp, tile, rules);
        let fp = Footprint::new(s, sp, &tile_lanes, c0, c1);
        let (opacity, depth) = (s.splat(sp.opacity), s.splat(sp.depth));
        let (sr, sg, sb) = (s.splat(sp.color[0]), s.splat(sp.color[1]), s.splat(sp.color[2]));
        let kf = s.splat(k as f32);
        let floor = s.splat(if rules.use_box { sp.power_floor } else { f32::NEG_INFINITY });
        if let Some(ahead) = k.checked_sub(PREFETCH_AHEAD) {
            prefetch(&job.splats[job.list[ahead] as usize]);
        }
        let mut g = [zero; SplatGrad::LEN];
        let mut touched = false;
        for r in r0..r1 {
            let (dy, row_term) = fp.row(s, &tile_lanes, r);
            for col in c0..c1 {
                let vi = r * S::BLOCK_COLS + col;
                let walked = s.lt(kf, last_i[vi]);
                if !s.any(walked) {
                    continue;
                }
                let dx = fp.dx[col];
                let power = fp.power(s, col, dy, row_term);
                let candidates = s.le(power, zero) & walked;
                if !s.any(s.ge(power, floor) & candidates) {
                    continue; // alpha < 1/255 (or outside) in every lane: nothing was composited
                }
                let gauss = exp_neg_v(s, power);
                let raw_alpha = opacity * gauss;
                let not_clamped = s.le(raw_alpha, amax);
                let alpha = s.min(raw_alpha, amax);
                let included = candidates & s.ge(alpha, amin);
                if !s.any(included) {
                    continue; // no pixel of the vector composited it: every update below is masked out
                }
                touched = true;
                // One division a vector step (a reciprocal, used twice): the divider's
                // throughput, not its latency, bounds this loop.
                let inv_one_minus = one / (one - alpha);
                let t_before = s.select(included, t[vi] * inv_one_minus, t[vi]);
                let w = s.keep(included, alpha * t_before);
                // dC/d alpha_k = c_k T_k - S_k / (1 - alpha_k), with S_k = sum_{j > k} w_j c_j the
                // colour (and depth) composited behind; only its product with the pixel's output
                // gradient is needed, P_k = g . S_k, which `behind` carries (less the constant).
                let g_dot_c = s.mul_add(depth, gdep[vi], s.mul_add(sb, gcb[vi], s.mul_add(sg, gcg[vi], sr * gcr[vi])));
                let d_alpha = s.mul_add(t_before, g_dot_c, -(behind[vi] * inv_one_minus));
                let d_alpha = s.keep(included & not_clamped, d_alpha);
                g[6] = s.mul_add(w, gcr[vi], g[6]);
                g[7] = s.mul_add(w, gcg[vi], g[7]);
                g[8] = s.mul_add(w, gcb[vi], g[8]);
                g[9] = s.mul_add(w, gdep[vi], g[9]);
                g[5] = s.mul_add(gauss, d_alpha, g[5]);
                // Moments of d_power over the pixels; the conic and mean gradients are linear in
                // them (combined once per entry, below).
                let d_power = gauss * opacity * d_alpha;
                let (px, py) = (d_power * dx, d_power * dy);
                g[0] += px;
                g[1] += py;
                g[2] = s.mul_add(px, dx, g[2]);
                g[3] = s.mul_add(px, dy, g[3]);
                g[4] = s.mul_add(py, dy, g[4]);
                behind[vi] = s.mul_add(w, g_dot_c, behind[vi]); // w = 0 where not included
                t[vi] = t_before;
            }
        }
        if !touched {
            continue; // no pixel composited the entry: its gradient stays the caller's zeros
        }
        let dst = &mut entry_grads[k * SplatGrad::LEN..(k + 1) * SplatGrad::LEN];
        for j in 0..SplatGrad::LEN {
            dst[j] = s.reduce_add(g[j]);
        }
        // d power / d mean = -(A dx + B dy, C dy + B dx); d power / d conic = -(dx^2 / 2, dx dy,
        // dy^2 / 2): from the moments sum(d_power dx), sum(d_power dy), sum(d_power dx^2), ...
        let [conic_a, conic_b, conic_c] = sp.conic;
        let [sx, sy, sxx, sxy, syy] = [dst[0], dst[1], dst[2], dst[3], dst[4]];
        dst[0] = -(conic_a * sx + conic_b * sy);
        dst[1] = -(conic_c * sy + conic_b * sx);
        dst[2] = -0.5 * sxx;
        dst[3] = -sxy;
        dst[4] = -0.5 * syy;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every lane of every vector covers one pixel of the tile, and every pixel is covered once.
    fn blocks_tile_the_tile<S: Simd>() -> Vec<String> {
        let mut failures = Vec::new();
        let mut seen = [0u32; TILE_PIXELS];
        for v in 0..S::TILE_VECS {
            for lane in 0..S::LANES {
                match seen.get_mut(pixel_of::<S>(v, lane)) {
                    Some(n) => *n += 1,
                    None => failures.push(format!("{}: vector {v} lane {lane} lies outside the tile", std::any::type_name::<S>())),
                }
            }
        }
        if S::BLOCK_W * S::BLOCK_H != S::LANES || !TILE.is_multiple_of(S::BLOCK_W) || !TILE.is_multiple_of(S::BLOCK_H) {
            failures.push(format!("{}: block {}x{} does not fit {} lanes and the tile", std::any::type_name::<S>(), S::BLOCK_W, S::BLOCK_H, S::LANES));
        }
        if let Some(i) = seen.iter().position(|&n| n != 1) {
            failures.push(format!("{}: pixel {i} covered {} times", std::any::type_name::<S>(), seen[i]));
        }
        failures
    }

    /// The coordinates the kernels compute a lane's exponent at are those of the pixel its
    /// output is written to (portable path; the others share the generic code).
    #[test]
    fn lane_coordinates_are_the_pixels_written() {
        let s = Portable;
        let tile = TileGeom { x0: 32, y0: 48, cols: TILE as u32, rows: TILE as u32 };
        let lanes = TileLanes::new(s, &tile);
        let (mut xs, mut ys) = ([0.0f32; MAX_LANES], [0.0f32; MAX_LANES]);
        let mut failures = Vec::new();
        for v in 0..Portable::TILE_VECS {
            s.store(lanes.x[v % Portable::BLOCK_COLS], &mut xs);
            s.store(lanes.row_y(s, v / Portable::BLOCK_COLS), &mut ys);
            for lane in 0..Portable::LANES {
                let i = pixel_of::<Portable>(v, lane);
                let written = ((tile.x0 as usize + i % TILE) as f32, (tile.y0 as usize + i / TILE) as f32);
                if (xs[lane], ys[lane]) != written {
                    failures.push(format!("vector {v} lane {lane}: evaluated at {:?}, written to {written:?}", (xs[lane], ys[lane])));
                }
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    #[test]
    fn every_path_covers_each_tile_pixel_once() {
        let mut failures = blocks_tile_the_tile::<Portable>();
        #[cfg(target_arch = "x86_64")]
        {
            failures.extend(blocks_tile_the_tile::<crate::simd::Avx2>());
            failures.extend(blocks_tile_the_tile::<crate::simd::Avx512>());
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }
}
