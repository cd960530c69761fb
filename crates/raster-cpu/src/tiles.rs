//! Tile kernels: front-to-back compositing of one 16x16 tile and its backward.
//!
//! Both kernels walk the tile's depth-ordered Gaussians and, for each, the tile rows inside the
//! Gaussian's 3-sigma bounding box (all rows with the smooth cutoff), 16 pixels a row, written
//! branch-free so that the compiler vectorises them.

use crate::math::exp_neg;
use crate::project::{SplatGrad, Splat};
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

/// Rows of the tile a splat can touch, `[first, last)`.
#[inline]
fn row_range(s: &Splat, tile: &TileGeom, rules: &Rules) -> (usize, usize) {
    if !rules.use_box {
        return (0, tile.rows as usize);
    }
    let lo = (s.mean[1] - s.radius - tile.y0 as f32).ceil().max(0.0);
    let hi = (s.mean[1] + s.radius - tile.y0 as f32).floor() + 1.0;
    let hi = hi.min(tile.rows as f32);
    if !(hi > lo) {
        return (0, 0);
    }
    (lo as usize, hi as usize)
}

/// Per-tile forward results (tile-major).
pub struct TileOut<'a> {
    pub color: &'a mut [f32],   // 3 * TILE_PIXELS
    pub depth: &'a mut [f32],   // TILE_PIXELS
    pub final_t: &'a mut [f32], // TILE_PIXELS
    pub last: &'a mut [u32],    // TILE_PIXELS: number of list entries walked for the pixel
    pub visible: &'a mut [bool], // one per list entry
}

/// Composites the tile's Gaussians (`list`, depth-ordered ids into `splats`).
pub fn forward_tile(tile: &TileGeom, list: &[u32], splats: &[Splat], rules: &Rules, out: TileOut<'_>) {
    let mut t = [1.0f32; TILE_PIXELS];
    let mut alive = [0.0f32; TILE_PIXELS];
    let mut last = [0u32; TILE_PIXELS];
    let (mut cr, mut cg, mut cb, mut dd) =
        ([0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS]);
    let mut n_alive = 0u32;
    for r in 0..tile.rows as usize {
        for c in 0..tile.cols as usize {
            alive[r * TILE + c] = 1.0;
            n_alive += 1;
        }
    }
    let col_x: [f32; TILE] = std::array::from_fn(|c| (tile.x0 + c as u32) as f32);
    for (k, &gid) in list.iter().enumerate() {
        if n_alive == 0 {
            break;
        }
        let s = &splats[gid as usize];
        let (r0, r1) = row_range(s, tile, rules);
        let [a, b, cc] = s.conic;
        let (u, v) = (s.mean[0], s.mean[1]);
        let mut any_vis = 0.0f32;
        let mut terminated = 0.0f32;
        let kk = (k + 1) as u32;
        for row in r0..r1 {
            let dy = v - (tile.y0 as usize + row) as f32;
            let base = row * TILE;
            for col in 0..TILE {
                let i = base + col;
                let dx = u - col_x[col];
                let power = -0.5 * (a * dx * dx + cc * dy * dy) - b * dx * dy;
                let alpha = (s.opacity * exp_neg(power)).min(rules.alpha_max);
                let in_box = !rules.use_box || dx.abs() <= s.radius;
                let passes = in_box && power <= 0.0 && alpha >= rules.alpha_min && alive[i] > 0.0;
                let t_old = t[i];
                let t_new = t_old * (1.0 - alpha);
                let stops = passes && t_new < rules.t_min;
                let contributes = passes && !stops;
                let w = if contributes { alpha * t_old } else { 0.0 };
                cr[i] += w * s.color[0];
                cg[i] += w * s.color[1];
                cb[i] += w * s.color[2];
                dd[i] += w * s.depth;
                t[i] = if contributes { t_new } else { t_old };
                last[i] = if contributes { kk } else { last[i] };
                alive[i] = if stops { 0.0 } else { alive[i] };
                terminated += if stops { 1.0 } else { 0.0 };
                any_vis += if contributes && t_old > 0.5 { 1.0 } else { 0.0 };
            }
        }
        n_alive -= terminated as u32;
        out.visible[k] = any_vis > 0.0;
    }
    for i in 0..TILE_PIXELS {
        out.color[3 * i] = cr[i];
        out.color[3 * i + 1] = cg[i];
        out.color[3 * i + 2] = cb[i];
    }
    out.depth.copy_from_slice(&dd);
    out.final_t.copy_from_slice(&t);
    out.last.copy_from_slice(&last);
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

/// Back-propagates through the tile; adds each Gaussian's screen-space gradient (summed over
/// the tile's pixels) into `acc[gid * SplatGrad::LEN ..]`.
pub fn backward_tile(tile: &TileGeom, list: &[u32], splats: &[Splat], rules: &Rules, gin: &TileGradIn<'_>, acc: &mut [f32]) {
    let max_last = gin.last.iter().copied().max().unwrap_or(0) as usize;
    if max_last == 0 {
        return;
    }
    let mut t = [0.0f32; TILE_PIXELS];
    t.copy_from_slice(gin.final_t);
    let mut last_i = [0.0f32; TILE_PIXELS];
    for i in 0..TILE_PIXELS {
        last_i[i] = gin.last[i] as f32;
    }
    let (mut acc_r, mut acc_g, mut acc_b, mut acc_d) =
        ([0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS]);
    let mut last_alpha = [0.0f32; TILE_PIXELS];
    let (mut lr, mut lg, mut lb, mut ld) =
        ([0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS]);
    // Terms of dL/dalpha that do not depend on the Gaussian: T_final * (dL/dO - bg . dL/dC).
    let mut extra = [0.0f32; TILE_PIXELS];
    let (mut gcr, mut gcg, mut gcb) = ([0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS], [0.0f32; TILE_PIXELS]);
    let bg = gin.background;
    for i in 0..TILE_PIXELS {
        gcr[i] = gin.color[3 * i];
        gcg[i] = gin.color[3 * i + 1];
        gcb[i] = gin.color[3 * i + 2];
        extra[i] = gin.final_t[i] * (gin.opacity[i] - (bg[0] * gcr[i] + bg[1] * gcg[i] + bg[2] * gcb[i]));
    }
    let col_x: [f32; TILE] = std::array::from_fn(|c| (tile.x0 + c as u32) as f32);
    for k in (0..max_last).rev() {
        let gid = list[k] as usize;
        let s = &splats[gid];
        let (r0, r1) = row_range(s, tile, rules);
        let [a, b, cc] = s.conic;
        let (u, v) = (s.mean[0], s.mean[1]);
        let kf = k as f32;
        let mut g = [0.0f32; SplatGrad::LEN];
        for row in r0..r1 {
            let dy = v - (tile.y0 as usize + row) as f32;
            let base = row * TILE;
            for col in 0..TILE {
                let i = base + col;
                let dx = u - col_x[col];
                let power = -0.5 * (a * dx * dx + cc * dy * dy) - b * dx * dy;
                let gauss = exp_neg(power);
                let raw_alpha = s.opacity * gauss;
                let clamped = raw_alpha > rules.alpha_max;
                let alpha = raw_alpha.min(rules.alpha_max);
                let in_box = !rules.use_box || dx.abs() <= s.radius;
                let included = kf < last_i[i] && in_box && power <= 0.0 && alpha >= rules.alpha_min;
                let one_minus = 1.0 - alpha;
                let t_before = if included { t[i] / one_minus } else { t[i] };
                let w = if included { alpha * t_before } else { 0.0 };
                // Colour behind this Gaussian (normalised to the transmittance after it).
                let ar = if included { last_alpha[i] * lr[i] + (1.0 - last_alpha[i]) * acc_r[i] } else { acc_r[i] };
                let ag = if included { last_alpha[i] * lg[i] + (1.0 - last_alpha[i]) * acc_g[i] } else { acc_g[i] };
                let ab = if included { last_alpha[i] * lb[i] + (1.0 - last_alpha[i]) * acc_b[i] } else { acc_b[i] };
                let ad = if included { last_alpha[i] * ld[i] + (1.0 - last_alpha[i]) * acc_d[i] } else { acc_d[i] };
                let gd = gin.depth[i];
                let d_alpha = t_before
                    * ((s.color[0] - ar) * gcr[i] + (s.color[1] - ag) * gcg[i] + (s.color[2] - ab) * gcb[i]
                        + (s.depth - ad) * gd)
                    + extra[i] / one_minus;
                let d_alpha = if included && !clamped { d_alpha } else { 0.0 };
                g[6] += w * gcr[i];
                g[7] += w * gcg[i];
                g[8] += w * gcb[i];
                g[9] += w * gd;
                g[5] += gauss * d_alpha;
                let d_power = gauss * s.opacity * d_alpha;
                g[0] += d_power * -(a * dx + b * dy);
                g[1] += d_power * -(cc * dy + b * dx);
                g[2] += -0.5 * dx * dx * d_power;
                g[3] += -dx * dy * d_power;
                g[4] += -0.5 * dy * dy * d_power;
                acc_r[i] = ar;
                acc_g[i] = ag;
                acc_b[i] = ab;
                acc_d[i] = ad;
                lr[i] = if included { s.color[0] } else { lr[i] };
                lg[i] = if included { s.color[1] } else { lg[i] };
                lb[i] = if included { s.color[2] } else { lb[i] };
                ld[i] = if included { s.depth } else { ld[i] };
                last_alpha[i] = if included { alpha } else { last_alpha[i] };
                t[i] = t_before;
            }
        }
        let dst = &mut acc[gid * SplatGrad::LEN..(gid + 1) * SplatGrad::LEN];
        for j in 0..SplatGrad::LEN {
            dst[j] += g[j];
        }
    }
}
