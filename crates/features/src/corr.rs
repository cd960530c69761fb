//! Correlation pyramid (DROID-SLAM / RAFT) and coarse-to-fine flow by soft-argmax.
//!
//! [`CorrPyramid`] materialises the all-pairs volume `C(p, q) = <f1(p), f2(q)> / sqrt(D)` with a
//! matrix product and average-pools the target dimensions into [`CORR_LEVELS`] levels.
//! [`LocalCorr`] computes the same lookups on demand from average-pooled *target features*
//! (pooling is linear, so `pool(C)(p, q) = <f1(p), pool(f2)(q)> / sqrt(D)`), which costs
//! `O(N * 196 * D)` instead of `O(N^2 D)` and is what the motion filter uses.
//!
//! Lookups sample a `(2r + 1)^2` window (`r =` [`CORR_RADIUS`]) bilinearly around a level-0
//! target coordinate, zero outside the map; channel `l * 49 + (dy + 3) * 7 + (dx + 3)`.

use motiongs_core::metrics::upper_median;
use crate::{FeatureError, FeatureMap};
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Pyramid levels.
pub const CORR_LEVELS: usize = 4;
/// Lookup radius (7x7 window, 49 samples a level, 196 channels).
pub const CORR_RADIUS: i32 = 3;
const WIN: usize = ((2 * CORR_RADIUS + 1) * (2 * CORR_RADIUS + 1)) as usize;

/// Level-`l` coordinate of a level-0 target coordinate (this crate's convention).
#[inline]
fn to_level(x: f32, level: usize) -> f32 {
    let s = (1usize << level) as f32;
    (x - (s - 1.0) * 0.5) / s
}

/// How a level-0 target coordinate maps to a pooled level `l`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LevelCoords {
    /// `(x - (2^l - 1) / 2) / 2^l`: pooled cells centred on their children (this crate's).
    Centred,
    /// `x / 2^l`: DROID-SLAM's and RAFT's convention (what trained DROID weights expect).
    Divided,
}

impl LevelCoords {
    #[inline]
    fn map(self, x: f32, level: usize) -> f32 {
        match self {
            LevelCoords::Centred => to_level(x, level),
            LevelCoords::Divided => x / (1usize << level) as f32,
        }
    }
}

/// Something that can look up correlation windows.
pub trait CorrLookup: Sync {
    /// Source cells across and down.
    fn source_size(&self) -> (usize, usize);
    /// Feature channels (for the `1 / sqrt(D)` scale).
    fn dim(&self) -> usize;
    /// The 49 samples of level `level` around level-0 target coordinate `(x, y)` for source
    /// cell `src` (row-major index), in `(dy, dx)` row-major order.
    fn window(&self, src: usize, level: usize, x: f32, y: f32, out: &mut [f32; WIN]);

    /// All 196 channels for every source cell at level-0 target coordinates `coords`
    /// (one per source cell), into `out` (`N * 196`).
    fn lookup(&self, coords: &[[f32; 2]], out: &mut Vec<f32>) {
        let (w, h) = self.source_size();
        assert_eq!(coords.len(), w * h, "one coordinate per source cell");
        out.resize(w * h * CORR_LEVELS * WIN, 0.0);
        out.par_chunks_mut(CORR_LEVELS * WIN).enumerate().for_each(|(src, o)| {
            let mut win = [0.0f32; WIN];
            for l in 0..CORR_LEVELS {
                self.window(src, l, coords[src][0], coords[src][1], &mut win);
                o[l * WIN..(l + 1) * WIN].copy_from_slice(&win);
            }
        });
    }
}

/// Bilinear sample with zero padding of a `w x h` grid given by `get`.
#[inline]
fn bilinear(w: usize, h: usize, x: f32, y: f32, get: impl Fn(usize, usize) -> f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let mut acc = 0.0;
    for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
        for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
            let (xx, yy) = (x0 as i64 + dx, y0 as i64 + dy);
            // Skipping zero weights makes lattice-aligned lookups one sample, not four.
            if wx * wy != 0.0 && xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                acc += wx * wy * get(xx as usize, yy as usize);
            }
        }
    }
    acc
}

struct Level {
    w: usize,
    h: usize,
    /// `sources x (w * h)`, row-major.
    data: Vec<f32>,
}

/// The all-pairs correlation pyramid.
pub struct CorrPyramid {
    src: (usize, usize),
    dim: usize,
    coords: LevelCoords,
    levels: Vec<Level>,
}

fn check_shapes(f1: &FeatureMap, f2: &FeatureMap) -> Result<(), FeatureError> {
    if f1.shape() != f2.shape() {
        return Err(FeatureError::ShapeMismatch { a: f1.shape(), b: f2.shape() });
    }
    Ok(())
}

impl CorrPyramid {
    /// Builds the pyramid of `f1` (source) against `f2` (target), scaled by `1 / sqrt(D)`,
    /// with [`LevelCoords::Centred`].
    pub fn new(f1: &FeatureMap, f2: &FeatureMap) -> Result<Self, FeatureError> {
        Self::with_options(f1, f2, 1.0 / (f1.dim as f32).sqrt(), LevelCoords::Centred)
    }

    /// Builds the pyramid with the correlation scaled by `scale` and the given level
    /// coordinates (DROID-SLAM: `1 / 16` and [`LevelCoords::Divided`]).
    pub fn with_options(f1: &FeatureMap, f2: &FeatureMap, scale: f32, coords: LevelCoords) -> Result<Self, FeatureError> {
        check_shapes(f1, f2)?;
        let (w, h, d) = f1.shape();
        let n = w * h;
        let mut c0 = vec![0.0f32; n * n];
        {
            let a = MatRef::from_row_major_slice(&f1.data, n, d);
            let b = MatRef::from_row_major_slice(&f2.data, n, d);
            let dst = MatMut::from_row_major_slice_mut(&mut c0, n, n);
            faer::linalg::matmul::matmul(dst, Accum::Replace, a, b.transpose(), scale, Par::rayon(0));
        }
        let mut levels = vec![Level { w, h, data: c0 }];
        for _ in 1..CORR_LEVELS {
            let prev = levels.last().expect("level 0 exists");
            let (pw, ph) = (prev.w, prev.h);
            let (lw, lh) = (pw / 2, ph / 2);
            let mut data = vec![0.0f32; n * lw * lh];
            data.par_chunks_mut((lw * lh).max(1)).enumerate().for_each(|(s, row)| {
                if lw * lh == 0 {
                    return;
                }
                let p = &prev.data[s * pw * ph..(s + 1) * pw * ph];
                for y in 0..lh {
                    for x in 0..lw {
                        row[y * lw + x] = 0.25
                            * (p[2 * y * pw + 2 * x] + p[2 * y * pw + 2 * x + 1] + p[(2 * y + 1) * pw + 2 * x] + p[(2 * y + 1) * pw + 2 * x + 1]);
                    }
                }
            });
            levels.push(Level { w: lw, h: lh, data });
        }
        Ok(Self { src: (w, h), dim: d, coords, levels })
    }

    /// Raw volume entry at level `l` (for tests).
    pub fn at(&self, level: usize, src: usize, x: usize, y: usize) -> f32 {
        let l = &self.levels[level];
        l.data[src * l.w * l.h + y * l.w + x]
    }
}

impl CorrLookup for CorrPyramid {
    fn source_size(&self) -> (usize, usize) {
        self.src
    }
    fn dim(&self) -> usize {
        self.dim
    }
    fn window(&self, src: usize, level: usize, x: f32, y: f32, out: &mut [f32; WIN]) {
        let l = &self.levels[level];
        let row = &l.data[src * l.w * l.h..(src + 1) * l.w * l.h];
        let (cx, cy) = (self.coords.map(x, level), self.coords.map(y, level));
        let r = CORR_RADIUS;
        for dy in -r..=r {
            for dx in -r..=r {
                let k = ((dy + r) * (2 * r + 1) + dx + r) as usize;
                out[k] = bilinear(l.w, l.h, cx + dx as f32, cy + dy as f32, |xx, yy| row[yy * l.w + xx]);
            }
        }
    }
}

/// On-demand lookups from pooled target features (see the module docs).
pub struct LocalCorr<'a> {
    f1: &'a FeatureMap,
    pooled: Vec<FeatureMap>,
}

impl<'a> LocalCorr<'a> {
    /// Prepares lookups of `f1` against `f2`.
    pub fn new(f1: &'a FeatureMap, f2: &FeatureMap) -> Result<Self, FeatureError> {
        check_shapes(f1, f2)?;
        let mut pooled = vec![f2.clone()];
        for _ in 1..CORR_LEVELS {
            let p = pooled.last().expect("level 0 exists");
            let (w, h, d) = (p.width / 2, p.height / 2, p.dim);
            let mut q = FeatureMap::default();
            q.reset(w, h, d);
            for y in 0..h {
                for x in 0..w {
                    let o = &mut q.data[(y * w + x) * d..(y * w + x + 1) * d];
                    for (oy, ox) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        for (a, b) in o.iter_mut().zip(p.cell(2 * x + ox, 2 * y + oy)) {
                            *a += 0.25 * b;
                        }
                    }
                }
            }
            pooled.push(q);
        }
        Ok(Self { f1, pooled })
    }
}

impl CorrLookup for LocalCorr<'_> {
    fn source_size(&self) -> (usize, usize) {
        (self.f1.width, self.f1.height)
    }
    fn dim(&self) -> usize {
        self.f1.dim
    }
    fn window(&self, src: usize, level: usize, x: f32, y: f32, out: &mut [f32; WIN]) {
        let p = &self.pooled[level];
        let d = p.dim;
        let f = &self.f1.data[src * d..(src + 1) * d];
        let scale = 1.0 / (d as f32).sqrt();
        let (cx, cy) = (to_level(x, level), to_level(y, level));
        let r = CORR_RADIUS;
        for dy in -r..=r {
            for dx in -r..=r {
                let k = ((dy + r) * (2 * r + 1) + dx + r) as usize;
                out[k] = scale
                    * bilinear(p.width, p.height, cx + dx as f32, cy + dy as f32, |xx, yy| {
                        p.cell(xx, yy).iter().zip(f).map(|(a, b)| a * b).sum::<f32>()
                    });
            }
        }
    }
}

/// Flow of every source cell, in cells, from the pyramid: finest level first, coarser only
/// when needed.
///
/// The level-0 window around the cell is searched first; a best match strictly inside the
/// window settles it. A best match on the window border means the motion may exceed the
/// window (3 cells), so the search moves up a level (6, 12, 24 cells of reach) until a level's
/// best match is inside its window, then comes back down, moving to each finer level's best
/// match. Level 0 finally refines its best match to sub-cell accuracy with a parabola through
/// the peak and its neighbours in x and in y. Fine-first avoids what pooled correlations do to
/// a coarse-first search: where a coarse level is ambiguous, its flat window drags the
/// estimate. A level-0 match below `min_confidence` also sends the search up.
pub fn estimate_flow(corr: &impl CorrLookup, min_confidence: f32, flow: &mut Vec<CellFlow>) {
    let (w, h) = corr.source_size();
    flow.clear();
    flow.resize(w * h, CellFlow::default());
    let norm = (corr.dim() as f32).sqrt();
    let r = CORR_RADIUS;
    let side = (2 * r + 1) as usize;
    let offset = |k: usize| ((k % side) as f32 - r as f32, (k / side) as f32 - r as f32);
    let on_border = |k: usize| {
        let (kx, ky) = (k % side, k / side);
        kx == 0 || ky == 0 || kx + 1 == side || ky + 1 == side
    };
    flow.par_iter_mut().enumerate().for_each(|(src, fl)| {
        let (px, py) = ((src % w) as f32, (src / w) as f32);
        let mut win = [0.0f32; WIN];
        let best = |l: usize, x: f32, y: f32, win: &mut [f32; WIN]| {
            corr.window(src, l, x, y, win);
            (0..WIN).max_by(|&a, &b| win[a].total_cmp(&win[b])).unwrap_or(WIN / 2)
        };
        // Up: the finest level whose best match (around zero motion) is inside its window.
        let mut start = 0;
        for l in 0..CORR_LEVELS {
            start = l;
            let k = best(l, px, py, &mut win);
            // Level 0 must also be confident; pooled levels only need an inside peak.
            if !on_border(k) && (l > 0 || win[k] * norm >= min_confidence) {
                break;
            }
        }
        // Down: follow the best match through the finer levels.
        let (mut x, mut y) = (px, py);
        for l in (1..=start).rev() {
            let k = best(l, x, y, &mut win);
            let (dx, dy) = offset(k);
            let s = (1usize << l) as f32;
            x += dx * s;
            y += dy * s;
        }
        // Level 0 on the integer lattice, sub-cell parabola.
        let parabola = |a: f32, b: f32, c: f32| {
            let den = a - 2.0 * b + c;
            if den < 0.0 { (0.5 * (a - c) / den).clamp(-0.5, 0.5) } else { 0.0 }
        };
        let (cx, cy) = (x.round(), y.round());
        let k = best(0, cx, cy, &mut win);
        let (kx, ky) = (k % side, k / side);
        let ox = if kx > 0 && kx + 1 < side { parabola(win[k - 1], win[k], win[k + 1]) } else { 0.0 };
        let oy = if ky > 0 && ky + 1 < side { parabola(win[k - side], win[k], win[k + side]) } else { 0.0 };
        let (dx, dy) = offset(k);
        // Runner-up outside the peak's 3x3 neighbourhood: how distinct the match is.
        let second = (0..WIN)
            .filter(|&j| (j % side).abs_diff(kx) > 1 || (j / side).abs_diff(ky) > 1)
            .map(|j| win[j])
            .fold(f32::NEG_INFINITY, f32::max);
        *fl = CellFlow {
            dx: cx + dx + ox - px,
            dy: cy + dy + oy - py,
            confidence: win[k] * norm,
            distinctiveness: (win[k] - second) * norm,
        };
    });
}

/// The flow of one cell, in cells, with the cosine similarity of its match.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CellFlow {
    /// Motion along x.
    pub dx: f32,
    /// Motion along y.
    pub dy: f32,
    /// Cosine similarity of the match (1 for a perfect one).
    pub confidence: f32,
    /// Cosine similarity of the match minus that of the best other candidate of the level-0
    /// window outside the match's 3x3 neighbourhood (small on repetitive or flat texture).
    pub distinctiveness: f32,
}

impl CellFlow {
    /// Norm of the motion.
    pub fn norm(&self) -> f32 {
        (self.dx * self.dx + self.dy * self.dy).sqrt()
    }
}

/// Cosine-similarity margin a match needs over its runner-up to count in [`mean_motion`].
pub const MIN_DISTINCTIVENESS: f32 = 0.05;

/// Mean motion norm over the cells whose flow is trusted: the match reaches
/// `min_confidence`, is distinct (see [`CellFlow::distinctiveness`] and
/// `MIN_DISTINCTIVENESS`), lands inside the `w x h` map, and agrees with the median flow
/// vector of those cells to within `1.5 + 0.5 |median|` cells (a repetitive texture's wrong
/// match does not). 0 when no cell is trusted.
pub fn mean_motion(flow: &[CellFlow], w: usize, h: usize, min_confidence: f32) -> f32 {
    let trusted: Vec<&CellFlow> = flow
        .iter()
        .enumerate()
        .filter(|(i, f)| {
            let (x, y) = ((i % w) as f32 + f.dx, (i / w) as f32 + f.dy);
            let inside = x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32;
            inside && f.confidence >= min_confidence && f.distinctiveness >= MIN_DISTINCTIVENESS
        })
        .map(|(_, f)| f)
        .collect();
    if trusted.is_empty() {
        return 0.0;
    }
    let median = |mut v: Vec<f32>| upper_median(&mut v, f32::total_cmp).expect("trusted flows are not empty");
    let mx = median(trusted.iter().map(|f| f.dx).collect());
    let my = median(trusted.iter().map(|f| f.dy).collect());
    let tol = 1.5 + 0.5 * (mx * mx + my * my).sqrt();
    let (mut s, mut n) = (0.0f64, 0usize);
    for f in trusted {
        if ((f.dx - mx).powi(2) + (f.dy - my).powi(2)).sqrt() <= tol {
            s += f.norm() as f64;
            n += 1;
        }
    }
    if n == 0 { 0.0 } else { (s / n as f64) as f32 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_map(w: usize, h: usize, d: usize, seed: u64) -> FeatureMap {
        let mut f = FeatureMap::default();
        f.reset(w, h, d);
        let mut s = seed;
        for x in &mut f.data {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            *x = ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5;
        }
        f
    }

    /// Brute force: pooled correlation at integer level-l cells, then bilinear sampling.
    fn brute(f1: &FeatureMap, f2: &FeatureMap, src: usize, level: usize, x: f32, y: f32, dx: i32, dy: i32) -> f32 {
        let s = 1usize << level;
        let (lw, lh) = (f2.width / s, f2.height / s);
        let corr_at = |qx: usize, qy: usize| {
            let mut acc = 0.0f64;
            for yy in qy * s..(qy + 1) * s {
                for xx in qx * s..(qx + 1) * s {
                    let dot: f64 = f1.data[src * f1.dim..(src + 1) * f1.dim].iter().zip(f2.cell(xx, yy)).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
                    acc += dot;
                }
            }
            (acc / (s * s) as f64 / (f1.dim as f64).sqrt()) as f32
        };
        bilinear(lw, lh, to_level(x, level) + dx as f32, to_level(y, level) + dy as f32, corr_at)
    }

    #[test]
    fn pyramid_and_local_lookups_match_brute_force() {
        let (f1, f2) = (random_map(13, 10, 8, 1), random_map(13, 10, 8, 2));
        let all = CorrPyramid::new(&f1, &f2).unwrap();
        let local = LocalCorr::new(&f1, &f2).unwrap();
        let mut worst = 0.0f32;
        for (src, x, y) in [(0usize, 0.0f32, 0.0f32), (17, 4.3, 2.7), (64, 12.9, 9.5), (129, -1.5, 3.25)] {
            for l in 0..CORR_LEVELS {
                let (mut wa, mut wl) = ([0.0; WIN], [0.0; WIN]);
                all.window(src, l, x, y, &mut wa);
                local.window(src, l, x, y, &mut wl);
                for dy in -3..=3 {
                    for dx in -3..=3 {
                        let k = ((dy + 3) * 7 + dx + 3) as usize;
                        let b = brute(&f1, &f2, src, l, x, y, dx, dy);
                        worst = worst.max((wa[k] - b).abs()).max((wl[k] - b).abs());
                    }
                }
            }
        }
        assert!(worst < 1e-5, "worst {worst}");
        let mut out = Vec::new();
        all.lookup(&vec![[1.0, 1.0]; 130], &mut out);
        assert_eq!(out.len(), 130 * 196);
        assert!(CorrPyramid::new(&f1, &random_map(12, 10, 8, 3)).is_err());
    }

    #[test]
    fn soft_argmax_recovers_a_shift() {
        // Target = source shifted by (+2, -1) cells: every interior cell finds it.
        let f1 = random_map(24, 20, 16, 5);
        let mut f2 = f1.clone();
        for y in 0..20 {
            for x in 0..24 {
                let (sx, sy) = (x as i64 - 2, y as i64 + 1);
                let src: Vec<f32> = if sx >= 0 && sy < 20 { f1.cell(sx as usize, sy as usize).to_vec() } else { vec![0.0; 16] };
                f2.data[(y * 24 + x) * 16..(y * 24 + x + 1) * 16].copy_from_slice(&src);
            }
        }
        let local = LocalCorr::new(&f1, &f2).unwrap();
        let mut flow = Vec::new();
        estimate_flow(&local, 0.5, &mut flow);
        let i = 10 * 24 + 12;
        assert!((flow[i].dx - 2.0).abs() < 0.3 && (flow[i].dy + 1.0).abs() < 0.3, "{:?}", flow[i]);
    }
}
