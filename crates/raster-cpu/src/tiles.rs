//! Tile kernels: front-to-back compositing of one 16x16 tile and its backward.
//!
//! Both kernels walk the tile's depth-ordered Gaussians and, for each, the vectors of the tile
//! that meet the Gaussian's opacity-aware box (everything with the smooth cutoff), eight
//! pixels at a time with `wide::f32x8` (portable SIMD: SSE2 on baseline x86-64, NEON on
//! aarch64, AVX when the build enables it). Lanes of a vector are independent pixels; masks
//! replace branches.

use crate::math::exp_neg8;
use wide::{CmpGe, CmpGt, CmpLe, CmpLt, f32x8};
use crate::project::{Splat, SplatGrad, SplatTangent};
use motiongs_core::Cutoff;

/// Tile side, pixels.
pub const TILE: usize = 16;
/// Pixels per tile.
pub const TILE_PIXELS: usize = TILE * TILE;
/// Alpha clamp of the hard cutoff.
pub const ALPHA_MAX: f32 = 0.99;
/// Alpha below which a Gaussian is skipped (hard cutoff).
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
/// Transmittance below which a pixel stops (hard cutoff).
pub const T_MIN: f32 = 1e-4;

/// Rules of the compositing derived from [`Cutoff`].
#[derive(Debug, Clone, Copy)]
pub struct Rules {
    pub alpha_max: f32,
    pub alpha_min: f32,
    pub t_min: f32,
    pub use_box: bool,
}

impl Rules {
    pub fn new(cutoff: Cutoff) -> Self {
        match cutoff {
            Cutoff::Hard => Self { alpha_max: ALPHA_MAX, alpha_min: ALPHA_MIN, t_min: T_MIN, use_box: true },
            Cutoff::Smooth => Self { alpha_max: f32::INFINITY, alpha_min: 0.0, t_min: 0.0, use_box: false },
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

/// Rows `[first, last)` and column vectors `[first, last)` of the tile a splat can touch.
#[inline]
fn tile_span(s: &Splat, tile: &TileGeom, rules: &Rules) -> (usize, usize, usize, usize) {
    if !rules.use_box {
        return (0, tile.rows as usize, 0, ROW_VECS);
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
    (r0 as usize, r1 as usize, c0 as usize / 8, c1 as usize / 8 + 1)
}

/// Vectors per tile row and per tile.
const ROW_VECS: usize = TILE / 8;
const TILE_VECS: usize = TILE_PIXELS / 8;

/// Pixel-centre coordinates of the tile's pixels, tile-major, eight to a vector.
fn pixel_coords(tile: &TileGeom) -> ([f32x8; TILE_VECS], [f32x8; TILE_VECS]) {
    let xs = std::array::from_fn(|v| {
        let c0 = (v % ROW_VECS) * 8;
        f32x8::from(std::array::from_fn::<f32, 8, _>(|l| (tile.x0 as usize + c0 + l) as f32))
    });
    let ys = std::array::from_fn(|v| f32x8::splat((tile.y0 as usize + v / ROW_VECS) as f32));
    (xs, ys)
}

/// Mask (all bits set) of the lanes that are real pixels of the tile.
fn valid_mask(tile: &TileGeom, v: usize) -> f32x8 {
    let (row, c0) = (v / ROW_VECS, (v % ROW_VECS) * 8);
    let on = |l: usize| (row < tile.rows as usize && c0 + l < tile.cols as usize) as u32 * u32::MAX;
    bytemuck::cast(wide::u32x8::from(std::array::from_fn::<u32, 8, _>(on)))
}

fn lanes(x: f32x8) -> u32 {
    (x.move_mask() as u32).count_ones()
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

/// Forward-mode state of eight pixels: derivatives of transmittance, composited colour and
/// expected depth with respect to the six twist components.
#[derive(Clone, Copy)]
struct PixelTangents {
    t: [f32x8; 6],
    color: [[f32x8; 6]; 3],
    depth: [f32x8; 6],
}

/// [`forward_tile`] that also carries the pose derivatives through the compositing
/// (forward mode): `d alpha = alpha d power` (zero where alpha is clamped), `d w = d alpha T +
/// alpha d T`, `d T' = d T (1 - alpha) - T d alpha`. The outputs in `out` are bit-identical
/// to [`forward_tile`]'s; `jac` gets [`JACOBIAN_ROWS`] rows per pixel (tile-major).
pub fn forward_tile_jacobian(
    tile: &TileGeom,
    list: &[u32],
    splats: &[Splat],
    tangents: &[SplatTangent],
    rules: &Rules,
    out: TileOut<'_>,
    jac: &mut [[f32; 6]],
) {
    composite::<true>(tile, list, splats, tangents, rules, out, jac);
}

/// Composites the tile's Gaussians (`list`, depth-ordered ids into `splats`).
pub fn forward_tile(tile: &TileGeom, list: &[u32], splats: &[Splat], rules: &Rules, out: TileOut<'_>) {
    composite::<false>(tile, list, splats, &[], rules, out, &mut []);
}

/// The compositing of both kernels; `JACOBIANS` adds the forward-mode pose derivatives (one
/// body, so that the outputs cannot differ).
#[inline(always)]
fn composite<const JACOBIANS: bool>(
    tile: &TileGeom,
    list: &[u32],
    splats: &[Splat],
    tangents: &[SplatTangent],
    rules: &Rules,
    out: TileOut<'_>,
    jac: &mut [[f32; 6]],
) {
    let zero = f32x8::ZERO;
    let one = f32x8::ONE;
    let mut t = [f32x8::ONE; TILE_VECS];
    let mut alive: [f32x8; TILE_VECS] = std::array::from_fn(|v| valid_mask(tile, v));
    let mut last = [zero; TILE_VECS];
    let (mut cr, mut cg, mut cb, mut dd) = ([zero; TILE_VECS], [zero; TILE_VECS], [zero; TILE_VECS], [zero; TILE_VECS]);
    let mut tan = [PixelTangents { t: [zero; 6], color: [[zero; 6]; 3], depth: [zero; 6] }; TILE_VECS];
    let mut n_alive: u32 = alive.iter().map(|&m| lanes(m)).sum();
    let (xs, ys) = pixel_coords(tile);
    let (amax, amin, tmin) = (f32x8::splat(rules.alpha_max), f32x8::splat(rules.alpha_min), f32x8::splat(rules.t_min));
    let half = f32x8::splat(0.5);
    for (k, &gid) in list.iter().enumerate() {
        if n_alive == 0 {
            break;
        }
        let s = &splats[gid as usize];
        let (r0, r1, c0, c1) = tile_span(s, tile, rules);
        let (a, b, c) = (f32x8::splat(s.conic[0]), f32x8::splat(s.conic[1]), f32x8::splat(s.conic[2]));
        let (u, v) = (f32x8::splat(s.mean[0]), f32x8::splat(s.mean[1]));
        let (opacity, depth) = (f32x8::splat(s.opacity), f32x8::splat(s.depth));
        let (sr, sg, sb) = (f32x8::splat(s.color[0]), f32x8::splat(s.color[1]), f32x8::splat(s.color[2]));
        let (tg, rows) = if JACOBIANS {
            let tg = &tangents[gid as usize];
            (Some(tg), std::array::from_fn(|r| std::array::from_fn(|j| f32x8::splat(tg.rows[r][j]))))
        } else {
            (None, [[zero; 6]; 9])
        };
        let rows: [[f32x8; 6]; 9] = rows;
        let kk = f32x8::splat((k + 1) as f32);
        let mut vis = zero;
        for vi in (r0..r1).flat_map(|r| (c0..c1).map(move |c| r * ROW_VECS + c)) {
            if alive[vi].none() {
                continue;
            }
            let dx = u - xs[vi];
            let dy = v - ys[vi];
            let power = -half * (a * dx * dx + c * dy * dy) - b * dx * dy;
            let raw_alpha = opacity * exp_neg8(power);
            let alpha = raw_alpha.fast_min(amax);
            let passes = power.cmp_le(zero) & alpha.cmp_ge(amin) & alive[vi];
            if passes.none() {
                continue; // outside the ellipse in all eight pixels: nothing changes
            }
            let t_old = t[vi];
            let t_new = t_old * (one - alpha);
            let stops = passes & t_new.cmp_lt(tmin);
            let contributes = passes & !stops;
            let w = (alpha * t_old) & contributes;
            cr[vi] += w * sr;
            cg[vi] += w * sg;
            cb[vi] += w * sb;
            dd[vi] += w * depth;
            t[vi] = contributes.blend(t_new, t_old);
            last[vi] = contributes.blend(kk, last[vi]);
            alive[vi] &= !stops;
            n_alive -= lanes(stops);
            vis |= contributes & t_old.cmp_gt(half);
            if !JACOBIANS || contributes.none() {
                continue;
            }
            // Forward mode: lanes that do not contribute see alpha = 0 (no change).
            let a_eff = alpha & contributes;
            let slope = (raw_alpha & raw_alpha.cmp_le(amax)) & contributes; // d alpha / d power
            let (pu, pv) = (-(a * dx + b * dy), -(c * dy + b * dx));
            let (pa, pb, pc) = (-half * dx * dx, -(dx * dy), -half * dy * dy);
            let st = &mut tan[vi];
            for j in 0..6 {
                let d_power = pu * rows[SplatTangent::MEAN_U][j]
                    + pv * rows[SplatTangent::MEAN_V][j]
                    + pa * rows[SplatTangent::CONIC_A][j]
                    + pb * rows[SplatTangent::CONIC_B][j]
                    + pc * rows[SplatTangent::CONIC_C][j];
                let d_alpha = slope * d_power;
                let d_w = d_alpha * t_old + a_eff * st.t[j];
                st.color[0][j] += d_w * sr;
                st.color[1][j] += d_w * sg;
                st.color[2][j] += d_w * sb;
                st.depth[j] += d_w * depth + w * rows[SplatTangent::DEPTH][j];
                st.t[j] = st.t[j] * (one - a_eff) - t_old * d_alpha;
            }
            if tg.is_some_and(|tg| tg.color_moves) {
                for ch in 0..3 {
                    for j in 0..6 {
                        st.color[ch][j] += w * rows[SplatTangent::COLOR + ch][j];
                    }
                }
            }
        }
        out.visible[k] = vis.any();
    }
    for vi in 0..TILE_VECS {
        let (r, g, bl) = (cr[vi].to_array(), cg[vi].to_array(), cb[vi].to_array());
        let (d, tt, l) = (dd[vi].to_array(), t[vi].to_array(), last[vi].to_array());
        for lane in 0..8 {
            let i = vi * 8 + lane;
            out.color[3 * i] = r[lane];
            out.color[3 * i + 1] = g[lane];
            out.color[3 * i + 2] = bl[lane];
            out.depth[i] = d[lane];
            out.final_t[i] = tt[lane];
            out.last[i] = l[lane] as u32;
        }
        if JACOBIANS {
            let st = &tan[vi];
            let lanes6 = |x: &[f32x8; 6]| -> [[f32; 8]; 6] { std::array::from_fn(|j| x[j].to_array()) };
            let (jc, jd, jt) = ([lanes6(&st.color[0]), lanes6(&st.color[1]), lanes6(&st.color[2])], lanes6(&st.depth), lanes6(&st.t));
            for lane in 0..8 {
                let i = vi * 8 + lane;
                let rows = &mut jac[JACOBIAN_ROWS * i..JACOBIAN_ROWS * (i + 1)];
                for ch in 0..3 {
                    rows[ch] = std::array::from_fn(|j| jc[ch][j][lane]);
                }
                rows[3] = std::array::from_fn(|j| jd[j][lane]);
                rows[4] = std::array::from_fn(|j| jt[j][lane]);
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

fn load(x: &[f32], vi: usize) -> f32x8 {
    f32x8::from(<[f32; 8]>::try_from(&x[vi * 8..vi * 8 + 8]).expect("8 lanes"))
}

/// Back-propagates through the tile; writes each list entry's screen-space gradient (summed
/// over the tile's pixels) to `entry_grads[k * SplatGrad::LEN ..]` (zeroed by the caller).
pub fn backward_tile(tile: &TileGeom, list: &[u32], splats: &[Splat], rules: &Rules, gin: &TileGradIn<'_>, entry_grads: &mut [f32]) {
    let max_last = gin.last.iter().copied().max().unwrap_or(0) as usize;
    if max_last == 0 {
        return;
    }
    let zero = f32x8::ZERO;
    let one = f32x8::ONE;
    let mut t: [f32x8; TILE_VECS] = std::array::from_fn(|vi| load(gin.final_t, vi));
    let last_i: [f32x8; TILE_VECS] =
        std::array::from_fn(|vi| f32x8::from(std::array::from_fn::<f32, 8, _>(|l| gin.last[vi * 8 + l] as f32)));
    let deinterleave = |c: usize| -> [f32x8; TILE_VECS] {
        std::array::from_fn(|vi| f32x8::from(std::array::from_fn::<f32, 8, _>(|l| gin.color[3 * (vi * 8 + l) + c])))
    };
    let (gcr, gcg, gcb) = (deinterleave(0), deinterleave(1), deinterleave(2));
    let gdep: [f32x8; TILE_VECS] = std::array::from_fn(|vi| load(gin.depth, vi));
    let bg = gin.background;
    // Terms of dL/dalpha that do not depend on the Gaussian: T_final * (dL/dO - bg . dL/dC).
    let extra: [f32x8; TILE_VECS] = std::array::from_fn(|vi| {
        let bg_dot = gcr[vi] * f32x8::splat(bg[0]) + gcg[vi] * f32x8::splat(bg[1]) + gcb[vi] * f32x8::splat(bg[2]);
        t[vi] * (load(gin.opacity, vi) - bg_dot)
    });
    let (mut acc_r, mut acc_g, mut acc_b, mut acc_d) = ([zero; TILE_VECS], [zero; TILE_VECS], [zero; TILE_VECS], [zero; TILE_VECS]);
    let mut last_alpha = [zero; TILE_VECS];
    let (mut lr, mut lg, mut lb, mut ld) = ([zero; TILE_VECS], [zero; TILE_VECS], [zero; TILE_VECS], [zero; TILE_VECS]);
    let (xs, ys) = pixel_coords(tile);
    let (amax, amin) = (f32x8::splat(rules.alpha_max), f32x8::splat(rules.alpha_min));
    let half = f32x8::splat(0.5);
    for k in (0..max_last).rev() {
        let gid = list[k] as usize;
        let s = &splats[gid];
        let (r0, r1, c0, c1) = tile_span(s, tile, rules);
        let (a, b, c) = (f32x8::splat(s.conic[0]), f32x8::splat(s.conic[1]), f32x8::splat(s.conic[2]));
        let (u, v) = (f32x8::splat(s.mean[0]), f32x8::splat(s.mean[1]));
        let (opacity, depth) = (f32x8::splat(s.opacity), f32x8::splat(s.depth));
        let (sr, sg, sb) = (f32x8::splat(s.color[0]), f32x8::splat(s.color[1]), f32x8::splat(s.color[2]));
        let kf = f32x8::splat(k as f32);
        let mut g = [zero; SplatGrad::LEN];
        for vi in (r0..r1).flat_map(|r| (c0..c1).map(move |c| r * ROW_VECS + c)) {
            let walked = kf.cmp_lt(last_i[vi]);
            if walked.none() {
                continue;
            }
            let dx = u - xs[vi];
            let dy = v - ys[vi];
            let power = -half * (a * dx * dx + c * dy * dy) - b * dx * dy;
            let gauss = exp_neg8(power);
            let raw_alpha = opacity * gauss;
            let not_clamped = raw_alpha.cmp_le(amax);
            let alpha = raw_alpha.fast_min(amax);
            let included = walked & power.cmp_le(zero) & alpha.cmp_ge(amin);
            if included.none() {
                continue; // no pixel of the eight composited it: every update below is masked out
            }
            let one_minus = one - alpha;
            let t_before = included.blend(t[vi] / one_minus, t[vi]);
            let w = (alpha * t_before) & included;
            // Colour and depth behind this Gaussian (normalised to the transmittance after it).
            let la = last_alpha[vi];
            let ar = included.blend(la * lr[vi] + (one - la) * acc_r[vi], acc_r[vi]);
            let ag = included.blend(la * lg[vi] + (one - la) * acc_g[vi], acc_g[vi]);
            let ab = included.blend(la * lb[vi] + (one - la) * acc_b[vi], acc_b[vi]);
            let ad = included.blend(la * ld[vi] + (one - la) * acc_d[vi], acc_d[vi]);
            let d_alpha = t_before * ((sr - ar) * gcr[vi] + (sg - ag) * gcg[vi] + (sb - ab) * gcb[vi] + (depth - ad) * gdep[vi])
                + extra[vi] / one_minus;
            let d_alpha = d_alpha & (included & not_clamped);
            g[6] += w * gcr[vi];
            g[7] += w * gcg[vi];
            g[8] += w * gcb[vi];
            g[9] += w * gdep[vi];
            g[5] += gauss * d_alpha;
            let d_power = gauss * opacity * d_alpha;
            g[0] -= d_power * (a * dx + b * dy);
            g[1] -= d_power * (c * dy + b * dx);
            g[2] -= half * dx * dx * d_power;
            g[3] -= dx * dy * d_power;
            g[4] -= half * dy * dy * d_power;
            acc_r[vi] = ar;
            acc_g[vi] = ag;
            acc_b[vi] = ab;
            acc_d[vi] = ad;
            lr[vi] = included.blend(sr, lr[vi]);
            lg[vi] = included.blend(sg, lg[vi]);
            lb[vi] = included.blend(sb, lb[vi]);
            ld[vi] = included.blend(depth, ld[vi]);
            last_alpha[vi] = included.blend(alpha, la);
            t[vi] = t_before;
        }
        let dst = &mut entry_grads[k * SplatGrad::LEN..(k + 1) * SplatGrad::LEN];
        for j in 0..SplatGrad::LEN {
            dst[j] = g[j].reduce_add();
        }
    }
}
