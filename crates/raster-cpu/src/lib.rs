//! # motiongs-raster-cpu
//!
//! A differentiable tile rasterizer of 3D Gaussians on the CPU, implementing
//! [`motiongs_core::Rasterizer`]: forward (colour, expected depth, accumulated opacity,
//! per-Gaussian visibility and screen radius) and analytic backward for every Gaussian
//! parameter and for the camera pose twist.
//!
//! ## Conventions
//! - 3DGS / gsplat rules: `Sigma = R S S^T R^T`, screen covariance `J W Sigma W^T J^T + 0.3 I`,
//!   16x16 tiles, front-to-back by the depth of the mean, `alpha = min(0.99, o exp(-d^T Q d / 2))`,
//!   alpha below 1/255 skipped, a pixel stops when its transmittance would fall below `1e-4`.
//! - Pixel `(x, y)` is sampled at the point `(x, y)` (integer pixel centres, OpenCV convention;
//!   gsplat samples at `+0.5`).
//! - **Support**: with [`Cutoff::Hard`](motiongs_core::Cutoff::Hard) a Gaussian touches exactly
//!   the pixels where its alpha reaches 1/255; its opacity-aware box (`|dx| <= sqrt(2 ln(255 o)
//!   cov_xx)`, likewise in y) only bounds the work, it never changes a result (gsplat-style tile
//!   culling by the 3-sigma radius would drop pixels with alpha above 1/255 beyond 3 sigma when
//!   `o > 0.35`). The reported screen radius is the 3DGS one, `ceil(3 sqrt(lambda_max))`, for
//!   pruning. With [`Cutoff::Smooth`](motiongs_core::Cutoff::Smooth) a Gaussian touches every
//!   pixel, nothing is clamped, skipped or stopped, and the compact mask is the plain sigmoid,
//!   so that finite differences see the same function the analytic gradient differentiates.
//! - Pose gradient: `dL/dtau` for `T_cw <- Exp(tau) T_cw`, `tau = (rho, theta)`, flowing through
//!   the means, through `W` in the screen covariance and through the SH view direction.
//! - Pose Jacobians ([`Rasterizer::forward_with_pose_jacobians`]): forward mode of the same
//!   function. Per Gaussian, the derivatives of the screen mean, the conic (through the camera
//!   point and through `W` in `J W Sigma W^T J^T`), the SH colour (view direction) and the depth
//!   with respect to the six twist components; per pixel, `(T, dT)` carried front to back:
//!   `d alpha = alpha d power` (0 where alpha is clamped at 0.99), `dC += dc w + c (d alpha T +
//!   alpha dT)`, `dT <- dT (1 - alpha) - T d alpha`. Colour adds the background's `bg dT_final`,
//!   opacity is `-dT_final`. The outputs are bit-identical to `forward`'s.
//! - **SIMD paths** ([`SimdPath`]): the tile kernels and the forward's projection (one
//!   Gaussian per lane) are generic over a small vector trait and built for AVX2 + FMA (8
//!   lanes), AVX-512F (16 lanes) and portable `wide::f32x8` (SSE2 / NEON);
//!   [`CpuRasterizer::new`] picks AVX2 where the CPU has it (measured no slower than AVX-512,
//!   and faster on small splats), [`CpuRasterizer::with_simd`] forces one. Paths agree to about
//!   1e-6 relative (the tile kernels' FMA rounds once; the projection uses no FMA and gives
//!   the same bits on every path). Its `exp`, `ln` and sigmoid are polynomials within 2e-7
//!   relative of libm's, which the backward's scalar projection uses. Each path is
//!   deterministic for any number of threads.
//! - Culled (defined skips, never NaN): means at or behind the near plane, non-finite
//!   parameters, zero quaternions, masked-out Gaussians, degenerate covariances, splats off
//!   screen. Their gradients are zero.
//!
//! ## Example
//! ```
//! use motiongs_core::{Gaussian, GaussianCloud, GaussianGrads, Intrinsics, MaskMode, OutputGrads,
//!     Rasterizer, RenderOutput, Se3, View};
//! use motiongs_raster_cpu::CpuRasterizer;
//!
//! let cloud = GaussianCloud::from_gaussians(
//!     &[Gaussian::isotropic([0.0, 0.0, 2.0], 0.1, 0.8, [0.9, 0.2, 0.1])], MaskMode::Unmasked)?;
//! let k = Intrinsics { width: 32, height: 32, fx: 40.0, fy: 40.0, cx: 15.5, cy: 15.5 };
//! let view = View::new(Se3::IDENTITY, k);
//! let mut raster = CpuRasterizer::new();
//! let mut out = RenderOutput::default();
//! raster.forward(&view, &cloud, &mut out)?;
//! assert!(out.opacity[16 * 32 + 16] > 0.7);
//! // Gradient of the total red intensity.
//! let d_color: Vec<f32> = (0..out.color.len()).map(|i| if i % 3 == 0 { 1.0 } else { 0.0 }).collect();
//! let mut grads = GaussianGrads::default();
//! let d_pose = raster.backward(&view, &cloud, &OutputGrads { color: &d_color, depth: None, opacity: None }, &mut grads)?;
//! assert!(grads.opacity_logits[0] > 0.0); // more opacity, more red
//! # let _ = d_pose;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod math;
mod project;
mod project_batch;
mod simd;
mod tiles;

use motiongs_core::{Capabilities, GaussianCloud, GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, View};
use project::{Camera32, Splat, SplatGrad, SplatTangent};
use rayon::prelude::*;
use simd::Isa;
use tiles::{JACOBIAN_ROWS, Rules, TILE, TILE_PIXELS, TileGeom, TileJob};

pub use math::exp_neg;
pub use project::LOW_PASS;
pub use simd::SimdPath;
pub use tiles::{ALPHA_MAX, ALPHA_MIN, T_MIN};

/// Errors of the CPU rasterizer.
#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    /// A view that cannot be rendered (non-finite pose, zero-size image, bad intrinsics).
    #[error("invalid view: {0}")]
    InvalidView(String),
    /// `backward` called without a matching `forward` (other view or cloud revision).
    #[error("backward needs a forward of the same view and cloud revision first")]
    StaleForward,
    /// Output gradients whose sizes do not match the image.
    #[error("output gradient '{name}' has {got} values, the image needs {expected}")]
    GradientShape {
        /// Which output.
        name: &'static str,
        /// Length given.
        got: usize,
        /// Length expected.
        expected: usize,
    },
    /// A SIMD path name that is not one of `portable`, `avx2`, `avx512`.
    #[error("unknown SIMD path '{0}' (expected one of: portable, avx2, avx512)")]
    UnknownSimd(String),
    /// A SIMD path this CPU cannot run.
    #[error("this CPU cannot run the '{path}' SIMD path (available: {available})")]
    UnsupportedSimd {
        /// The path asked for.
        path: SimdPath,
        /// The paths this CPU runs, comma-separated.
        available: String,
    },
}

/// The CPU rasterizer. Holds the buffers of the last forward pass for the backward pass and
/// reuses them across calls, and the instruction set its tile kernels run on.
pub struct CpuRasterizer {
    isa: Isa,
    splats: Vec<Splat>,
    tangents: Vec<SplatTangent>,
    tile_jacobians: Vec<[f32; 6]>,
    sort_keys: Vec<u64>,
    /// Tile rectangle of each splat (index order) and of each sorted splat.
    splat_rects: Vec<Option<TileRect>>,
    rects: Vec<Option<TileRect>>,
    order: Vec<u32>,
    bins: Vec<Bin>,
    tile_offsets: Vec<u32>,
    tile_lists: Vec<u32>,
    tile_vis: Vec<bool>,
    tile_color: Vec<f32>,
    tile_depth: Vec<f32>,
    tile_final_t: Vec<f32>,
    tile_last: Vec<u32>,
    entry_grads: Vec<f32>,
    accum: Vec<f32>,
    twists: Vec<[f64; 6]>,
    last: Option<(u64, View)>,
}

impl std::fmt::Debug for CpuRasterizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CpuRasterizer").field("simd", &self.isa.path()).field("gaussians", &self.splats.len()).finish()
    }
}

impl Default for CpuRasterizer {
    /// [`CpuRasterizer::new`].
    fn default() -> Self {
        Self::new()
    }
}

fn validate_view(view: &View) -> Result<(), RasterError> {
    view.check().map_err(RasterError::InvalidView)
}

/// Chunks of the depth order binned in parallel (any count gives the same tile lists).
const BIN_CHUNKS: usize = 8;

/// One chunk's tile lists in the parallel binning: `list[offsets[t]..offsets[t + 1]]` holds the
/// chunk's entries of tile `t`, in depth order; `cursor` is the fill position.
#[derive(Debug, Default)]
struct Bin {
    offsets: Vec<u32>,
    cursor: Vec<u32>,
    list: Vec<u32>,
}

/// Gaussians per parallel task of the projection (a multiple of every path's lanes).
const PROJECT_CHUNK: usize = 1024;

/// Tiles `[x0, x1) x [y0, y1)` as `(x0, x1, y0, y1)`.
type TileRect = (u32, u32, u32, u32);

struct Grid {
    tiles_x: usize,
    tiles_y: usize,
}

impl Grid {
    fn new(view: &View) -> Self {
        let (w, h) = (view.intrinsics.width as usize, view.intrinsics.height as usize);
        Self { tiles_x: w.div_ceil(TILE), tiles_y: h.div_ceil(TILE) }
    }
    fn count(&self) -> usize {
        self.tiles_x * self.tiles_y
    }
    fn geom(&self, t: usize, view: &View) -> TileGeom {
        let (tx, ty) = (t % self.tiles_x, t / self.tiles_x);
        let (x0, y0) = ((tx * TILE) as u32, (ty * TILE) as u32);
        TileGeom {
            x0,
            y0,
            cols: (view.intrinsics.width - x0).min(TILE as u32),
            rows: (view.intrinsics.height - y0).min(TILE as u32),
        }
    }
    /// Index in the tile-major buffers of pixel `(x, y)`.
    fn tile_major(&self, x: usize, y: usize) -> usize {
        ((y / TILE) * self.tiles_x + x / TILE) * TILE_PIXELS + (y % TILE) * TILE + x % TILE
    }
    /// Tile rectangle `[x0, x1) x [y0, y1)` of a splat, or `None` when off screen.
    fn rect(&self, s: &Splat, view: &View, all: bool) -> Option<TileRect> {
        if all {
            return Some((0, self.tiles_x as u32, 0, self.tiles_y as u32)); // from u32 image sizes: fits
        }
        let (w, h) = (view.intrinsics.width as i32, view.intrinsics.height as i32);
        let [x_min, x_max, y_min, y_max] = s.bbox;
        let (xa, xb) = (x_min.max(0), x_max.min(w - 1));
        let (ya, yb) = (y_min.max(0), y_max.min(h - 1));
        if xa > xb || ya > yb {
            return None;
        }
        let t = TILE as i32;
        Some(((xa / t) as u32, (xb / t) as u32 + 1, (ya / t) as u32, (yb / t) as u32 + 1))
    }
}

impl CpuRasterizer {
    /// A rasterizer with empty buffers (they grow on first use), its kernels on the preferred
    /// SIMD path of this CPU ([`SimdPath::best`]: AVX2 + FMA where the CPU has it).
    pub fn new() -> Self {
        // The best path is one this CPU has; the portable one runs everywhere.
        Self::with_isa(Isa::new(SimdPath::best()).unwrap_or(Isa::Portable))
    }

    /// A rasterizer whose kernels run on `path`; an error where this CPU cannot run it.
    /// Every path gives the same images to about 1e-6 relative (FMA rounding differs).
    pub fn with_simd(path: SimdPath) -> Result<Self, RasterError> {
        let isa = Isa::new(path).ok_or_else(|| RasterError::UnsupportedSimd {
            path,
            available: SimdPath::available().iter().map(|p| p.name()).collect::<Vec<_>>().join(", "),
        })?;
        Ok(Self::with_isa(isa))
    }

    fn with_isa(isa: Isa) -> Self {
        tracing::info!(simd = isa.path().name(), "CPU rasterizer kernels");
        Self {
            isa,
            splats: Vec::new(),
            tangents: Vec::new(),
            tile_jacobians: Vec::new(),
            sort_keys: Vec::new(),
            splat_rects: Vec::new(),
            rects: Vec::new(),
            order: Vec::new(),
            bins: Vec::new(),
            tile_offsets: Vec::new(),
            tile_lists: Vec::new(),
            tile_vis: Vec::new(),
            tile_color: Vec::new(),
            tile_depth: Vec::new(),
            tile_final_t: Vec::new(),
            tile_last: Vec::new(),
            entry_grads: Vec::new(),
            accum: Vec::new(),
            twists: Vec::new(),
            last: None,
        }
    }

    /// The SIMD path the kernels run on.
    pub fn simd_path(&self) -> SimdPath {
        self.isa.path()
    }

    /// The forward pass; with `jacobians`, the pose Jacobian kernel composites instead of the
    /// plain one (same outputs) and the Jacobians are written too.
    fn forward_impl(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        out: &mut RenderOutput,
        jacobians: Option<&mut PoseJacobians>,
    ) -> Result<(), RasterError> {
        validate_view(view)?;
        self.last = None;
        let cam = Camera32::new(view);
        let n = cloud.len();
        let rules = Rules::new(&view.options);
        let all_tiles = !rules.use_box;
        let grid = Grid::new(view);
        let n_tiles = grid.count();

        // 1. Project every Gaussian (in SIMD lanes, `project_batch`), cull those off screen, and
        // find the tile rectangles of the others, in one parallel pass. Buffers that every
        // element of is written keep their old contents (`resize` without `clear`: no zeroing
        // pass in steady state).
        self.splats.resize(n, Splat::default());
        self.splat_rects.resize(n, None);
        let (isa, splats) = (self.isa, &mut self.splats);
        splats.par_chunks_mut(PROJECT_CHUNK).zip(self.splat_rects.par_chunks_mut(PROJECT_CHUNK)).enumerate().for_each(
            |(chunk, (splats, rects))| {
                project_batch::project_splats(isa, cloud, chunk * PROJECT_CHUNK, &cam, view, splats);
                for (s, rect) in splats.iter_mut().zip(rects.iter_mut()) {
                    let on_screen = s.opacity > 0.0 && s.mean[0].is_finite() && s.mean[1].is_finite();
                    *rect = if on_screen { grid.rect(s, view, all_tiles) } else { None };
                    if rect.is_none() {
                        *s = Splat::default();
                    }
                }
            },
        );
        if jacobians.is_some() {
            // The pose tangents of the splats in tile lists (only those are read), from the
            // scalar projection's intermediates.
            self.tangents.resize(n, SplatTangent::default());
            self.tangents.par_iter_mut().zip(self.splat_rects.par_iter()).enumerate().for_each(|(i, (tg, rect))| {
                if rect.is_some() {
                    *tg = project::project(cloud, i, &cam, view).map_or(SplatTangent::default(), |p| project::pose_tangent(cloud, i, &cam, &p));
                }
            });
        }

        // 2. Depth order, then bin into tiles in that order (lists come out sorted).
        // Keys: depth bits (positive floats order like their bits) above the index.
        self.sort_keys.clear();
        self.sort_keys.par_extend(
            self.splats
                .par_iter()
                .enumerate()
                .filter(|(_, s)| s.opacity > 0.0)
                .map(|(i, s)| ((s.depth.to_bits() as u64) << 32) | i as u64),
        );
        // Stable LSD radix sort on the depth bits (4 passes; keys were pushed in index order,
        // so ties keep it): the order of sorting the whole keys, at a fraction of the cost of
        // a comparison sort (rayon's took 13% of a forward's instructions).
        radsort::sort_by_key(&mut self.sort_keys, |k| (*k >> 32) as u32);
        self.order.clear();
        self.order.par_extend(self.sort_keys.par_iter().map(|k| *k as u32));
        let splats = &self.splats;
        self.rects.clear();
        let splat_rects = &self.splat_rects;
        self.rects.par_extend(self.order.par_iter().map(|&g| splat_rects[g as usize]));
        // A parallel counting sort: each chunk of the depth order bins its entries into its own
        // tile lists, then each tile row concatenates the chunks' lists in chunk order. The lists
        // are those of a serial pass over the whole order (depth-sorted within each tile), for
        // any number of chunks or threads.
        let tiles_x = grid.tiles_x;
        let chunk_len = self.rects.len().div_ceil(BIN_CHUNKS).max(1);
        self.bins.resize_with(BIN_CHUNKS, Bin::default);
        let (order, rects) = (&self.order, &self.rects);
        self.bins.par_iter_mut().enumerate().for_each(|(c, bin)| {
            let (lo, hi) = ((c * chunk_len).min(rects.len()), ((c + 1) * chunk_len).min(rects.len()));
            bin.offsets.clear();
            bin.offsets.resize(n_tiles + 1, 0);
            for &(x0, x1, y0, y1) in rects[lo..hi].iter().flatten() {
                for ty in y0 as usize..y1 as usize {
                    for tx in x0 as usize..x1 as usize {
                        bin.offsets[ty * tiles_x + tx + 1] += 1;
                    }
                }
            }
            for t in 0..n_tiles {
                bin.offsets[t + 1] += bin.offsets[t];
            }
            bin.list.clear();
            bin.list.resize(bin.offsets[n_tiles] as usize, 0);
            bin.cursor.clear();
            bin.cursor.extend_from_slice(&bin.offsets[..n_tiles]);
            for (&g, rect) in order[lo..hi].iter().zip(&rects[lo..hi]) {
                if let Some((x0, x1, y0, y1)) = *rect {
                    for ty in y0 as usize..y1 as usize {
                        for tx in x0 as usize..x1 as usize {
                            let t = ty * tiles_x + tx;
                            bin.list[bin.cursor[t] as usize] = g;
                            bin.cursor[t] += 1;
                        }
                    }
                }
            }
        });
        self.tile_offsets.clear();
        self.tile_offsets.push(0);
        let mut acc = 0u32;
        for t in 0..n_tiles {
            for bin in &self.bins {
                acc += bin.offsets[t + 1] - bin.offsets[t];
            }
            self.tile_offsets.push(acc);
        }
        self.tile_lists.clear();
        self.tile_lists.resize(acc as usize, 0);
        let mut row_lists: Vec<&mut [u32]> = Vec::with_capacity(grid.tiles_y);
        let mut rest = self.tile_lists.as_mut_slice();
        for ty in 0..grid.tiles_y {
            let len = (self.tile_offsets[(ty + 1) * tiles_x] - self.tile_offsets[ty * tiles_x]) as usize;
            let (head, tail) = rest.split_at_mut(len);
            row_lists.push(head);
            rest = tail;
        }
        let bins = &self.bins;
        row_lists.into_par_iter().enumerate().for_each(|(ty, dst)| {
            let mut pos = 0;
            for t in ty * tiles_x..(ty + 1) * tiles_x {
                for bin in bins {
                    let src = &bin.list[bin.offsets[t] as usize..bin.offsets[t + 1] as usize];
                    dst[pos..pos + src.len()].copy_from_slice(src);
                    pos += src.len();
                }
            }
        });

        // 3. Composite every tile.
        self.tile_vis.clear();
        self.tile_vis.resize(acc as usize, false);
        // Every pixel of every tile is written by the tile kernels.
        for (buf, per) in [(&mut self.tile_color, 3usize), (&mut self.tile_depth, 1), (&mut self.tile_final_t, 1)] {
            buf.resize(n_tiles * TILE_PIXELS * per, 0.0);
        }
        self.tile_last.resize(n_tiles * TILE_PIXELS, 0);
        let mut vis_slices: Vec<&mut [bool]> = Vec::with_capacity(n_tiles);
        let mut rest = self.tile_vis.as_mut_slice();
        for t in 0..n_tiles {
            let len = (self.tile_offsets[t + 1] - self.tile_offsets[t]) as usize;
            let (head, tail) = rest.split_at_mut(len);
            vis_slices.push(head);
            rest = tail;
        }
        let (isa, offsets, lists, tangents) = (self.isa, &self.tile_offsets, &self.tile_lists, &self.tangents);
        let job = |t: usize| TileJob {
            tile: grid.geom(t, view),
            list: &lists[offsets[t] as usize..offsets[t + 1] as usize],
            splats,
            tangents,
            rules,
        };
        let tiles_out = self
            .tile_color
            .par_chunks_mut(3 * TILE_PIXELS)
            .zip(self.tile_depth.par_chunks_mut(TILE_PIXELS))
            .zip(self.tile_final_t.par_chunks_mut(TILE_PIXELS))
            .zip(self.tile_last.par_chunks_mut(TILE_PIXELS))
            .zip(vis_slices.into_par_iter())
            .map(|((((color, depth), final_t), last), visible)| tiles::TileOut { color, depth, final_t, last, visible })
            .enumerate();
        if jacobians.is_some() {
            self.tile_jacobians.resize(n_tiles * TILE_PIXELS * JACOBIAN_ROWS, [0.0; 6]);
            tiles_out.zip(self.tile_jacobians.par_chunks_mut(TILE_PIXELS * JACOBIAN_ROWS)).for_each(|((t, tile_out), jac)| {
                tiles::forward_tile_jacobian(isa, &job(t), tile_out, jac);
            });
        } else {
            tiles_out.for_each(|(t, tile_out)| tiles::forward_tile(isa, &job(t), tile_out));
        }

        // 4. Scatter to row-major outputs.
        let (w, h) = (view.intrinsics.width as usize, view.intrinsics.height as usize);
        out.width = w as u32;
        out.height = h as u32;
        out.color.resize(3 * w * h, 0.0);
        out.depth.resize(w * h, 0.0);
        out.opacity.resize(w * h, 0.0);
        let bg = view.background;
        let (tc, td, tt) = (&self.tile_color, &self.tile_depth, &self.tile_final_t);
        out.color
            .par_chunks_mut(3 * w)
            .zip(out.depth.par_chunks_mut(w))
            .zip(out.opacity.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, ((crow, drow), orow))| {
                // Each tile's part of the row is contiguous in the tile-major buffers: copy
                // it as slices (loops the compiler vectorises).
                for x0 in (0..w).step_by(TILE) {
                    let (p0, len) = (grid.tile_major(x0, y), TILE.min(w - x0));
                    let tf = &tt[p0..p0 + len];
                    for ((dst, src), t) in crow[3 * x0..3 * (x0 + len)].chunks_exact_mut(3).zip(tc[3 * p0..3 * (p0 + len)].chunks_exact(3)).zip(tf) {
                        for c in 0..3 {
                            dst[c] = src[c] + t * bg[c];
                        }
                    }
                    drow[x0..x0 + len].copy_from_slice(&td[p0..p0 + len]);
                    for (o, t) in orow[x0..x0 + len].iter_mut().zip(tf) {
                        *o = 1.0 - t;
                    }
                }
            });
        if let Some(jac) = jacobians {
            jac.resize(w as u32, h as u32);
            let tj = &self.tile_jacobians;
            jac.color
                .par_chunks_mut(3 * w)
                .zip(jac.depth.par_chunks_mut(w))
                .zip(jac.opacity.par_chunks_mut(w))
                .enumerate()
                .for_each(|(y, ((crow, drow), orow))| {
                    // As the outputs: each tile's part of the row is contiguous.
                    for x0 in (0..w).step_by(TILE) {
                        let (p0, len) = (grid.tile_major(x0, y), TILE.min(w - x0));
                        let src = tj[JACOBIAN_ROWS * p0..JACOBIAN_ROWS * (p0 + len)].chunks_exact(JACOBIAN_ROWS);
                        let dst = crow[3 * x0..3 * (x0 + len)].chunks_exact_mut(3).zip(&mut drow[x0..x0 + len]).zip(&mut orow[x0..x0 + len]);
                        for (((color, depth), opacity), rows) in dst.zip(src) {
                            let d_t = rows[4];
                            // colour = C + T_final bg, opacity = 1 - T_final.
                            for c in 0..3 {
                                color[c] = std::array::from_fn(|j| rows[c][j] + d_t[j] * bg[c]);
                            }
                            *depth = rows[3];
                            *opacity = d_t.map(|v| -v);
                        }
                    }
                });
        }
        out.visible.clear();
        out.visible.resize(n, false);
        for (g, &v) in self.tile_lists.iter().zip(&self.tile_vis) {
            if v {
                out.visible[*g as usize] = true;
            }
        }
        out.radii.clear();
        out.radii.extend(self.splats.iter().map(|s| s.radius));
        self.last = Some((cloud.revision(), *view));
        Ok(())
    }

    fn check_current(&self, view: &View, cloud: &GaussianCloud) -> Result<(), RasterError> {
        match &self.last {
            Some((rev, v)) if *rev == cloud.revision() && v == view => Ok(()),
            _ => Err(RasterError::StaleForward),
        }
    }
}

impl Rasterizer for CpuRasterizer {
    type Error = RasterError;

    /// `cpu-<simd path>`, e.g. `cpu-avx2`: results files record which kernels ran.
    fn name(&self) -> String {
        format!("cpu-{}", self.isa.path())
    }

    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), RasterError> {
        self.forward_impl(view, cloud, out, None)
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities { pose_jacobians: true }
    }

    fn forward_with_pose_jacobians(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        out: &mut RenderOutput,
        jacobians: &mut PoseJacobians,
    ) -> Option<Result<(), RasterError>> {
        Some(self.forward_impl(view, cloud, out, Some(jacobians)))
    }

    fn backward(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        d_out: &OutputGrads<'_>,
        grads: &mut GaussianGrads,
    ) -> Result<[f64; 6], RasterError> {
        self.backward_impl(view, cloud, d_out, Some(grads))
    }

    /// Skips the Gaussian-parameter gradients (`scratch` is not touched).
    fn backward_pose(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        d_out: &OutputGrads<'_>,
        _scratch: &mut GaussianGrads,
    ) -> Result<[f64; 6], RasterError> {
        self.backward_impl(view, cloud, d_out, None)
    }
}

impl CpuRasterizer {
    /// The backward pass; without `grads`, only the pose gradient.
    fn backward_impl(
        &mut self,
        view: &View,
        cloud: &GaussianCloud,
        d_out: &OutputGrads<'_>,
        grads: Option<&mut GaussianGrads>,
    ) -> Result<[f64; 6], RasterError> {
        self.check_current(view, cloud)?;
        let (w, h) = (view.intrinsics.width as usize, view.intrinsics.height as usize);
        let npix = w * h;
        d_out.check(npix).map_err(|(name, got, expected)| RasterError::GradientShape { name, got, expected })?;
        let n = cloud.len();
        let rules = Rules::new(&view.options);
        let grid = Grid::new(view);
        let n_tiles = grid.count();

        // Each tile writes its entries' screen-space gradients to its own slice; a serial pass
        // then sums them per Gaussian in list order, so results do not depend on threads.
        let entries = self.tile_lists.len();
        self.entry_grads.clear();
        self.entry_grads.resize(entries * SplatGrad::LEN, 0.0);
        let mut grad_slices: Vec<&mut [f32]> = Vec::with_capacity(n_tiles);
        let mut rest = self.entry_grads.as_mut_slice();
        for t in 0..n_tiles {
            let len = (self.tile_offsets[t + 1] - self.tile_offsets[t]) as usize * SplatGrad::LEN;
            let (head, tail) = rest.split_at_mut(len);
            grad_slices.push(head);
            rest = tail;
        }
        let (isa, offsets, lists, splats) = (self.isa, &self.tile_offsets, &self.tile_lists, &self.splats);
        let (tt, tl) = (&self.tile_final_t, &self.tile_last);
        grad_slices.into_par_iter().enumerate().for_each(|(t, entry_grads)| {
            let list = &lists[offsets[t] as usize..offsets[t + 1] as usize];
            if list.is_empty() {
                return;
            }
            let geom = grid.geom(t, view);
            let mut gc = [0.0f32; 3 * TILE_PIXELS];
            let mut gd = [0.0f32; TILE_PIXELS];
            let mut go = [0.0f32; TILE_PIXELS];
            // Each row of the tile is contiguous in the row-major gradients.
            let cols = geom.cols as usize;
            for r in 0..geom.rows as usize {
                let (p, i) = ((geom.y0 as usize + r) * w + geom.x0 as usize, r * TILE);
                gc[3 * i..3 * (i + cols)].copy_from_slice(&d_out.color[3 * p..3 * (p + cols)]);
                if let Some(d) = d_out.depth {
                    gd[i..i + cols].copy_from_slice(&d[p..p + cols]);
                }
                if let Some(o) = d_out.opacity {
                    go[i..i + cols].copy_from_slice(&o[p..p + cols]);
                }
            }
            let range = t * TILE_PIXELS..(t + 1) * TILE_PIXELS;
            let gin = tiles::TileGradIn {
                color: &gc,
                depth: &gd,
                opacity: &go,
                final_t: &tt[range.clone()],
                last: &tl[range],
                background: view.background,
            };
            let job = TileJob { tile: geom, list, splats, tangents: &[], rules };
            tiles::backward_tile(isa, &job, &gin, entry_grads);
        });
        self.accum.clear();
        self.accum.resize(n * SplatGrad::LEN, 0.0);
        for (e, &g) in self.tile_lists.iter().enumerate() {
            let src = &self.entry_grads[e * SplatGrad::LEN..(e + 1) * SplatGrad::LEN];
            let dst = &mut self.accum[g as usize * SplatGrad::LEN..(g as usize + 1) * SplatGrad::LEN];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += s;
            }
        }

        // Reduce the accumulators and run the per-Gaussian backward.
        let cam = Camera32::new(view);
        let coeffs = cloud.coeffs();
        let (splats, accum) = (&self.splats, &self.accum);
        self.twists.clear();
        self.twists.resize(n, [0.0; 6]);
        if coeffs == 1 {
            // SH band 0 (what SLAM maps use): the chain rule in SIMD lanes.
            let isa = self.isa;
            let (chunk_splats, chunk_grads) = (splats.par_chunks(PROJECT_CHUNK), accum.par_chunks(PROJECT_CHUNK * SplatGrad::LEN));
            let chunks = chunk_splats.zip(chunk_grads).zip(self.twists.par_chunks_mut(PROJECT_CHUNK)).enumerate();
            match grads {
                None => chunks.for_each(|(c, ((sp, sg), tw))| {
                    let job = project_batch::BackwardJob { cloud, first: c * PROJECT_CHUNK, cam: &cam, view, splats: sp, screen_grads: sg };
                    project_batch::backward_splats(isa, &job, tw, None);
                }),
                Some(grads) => {
                    grads.reset_for(cloud);
                    let outs = grads
                        .means
                        .par_chunks_mut(PROJECT_CHUNK)
                        .zip(grads.log_scales.par_chunks_mut(PROJECT_CHUNK))
                        .zip(grads.rotations.par_chunks_mut(PROJECT_CHUNK))
                        .zip(grads.opacity_logits.par_chunks_mut(PROJECT_CHUNK))
                        .zip(grads.mask_logits.par_chunks_mut(PROJECT_CHUNK))
                        .zip(grads.sh.par_chunks_mut(PROJECT_CHUNK));
                    chunks.zip(outs).for_each(|((c, ((sp, sg), tw)), (((((means, log_scales), rotations), opacity_logits), mask_logits), sh))| {
                        let out = project_batch::GradChunk { means, log_scales, rotations, opacity_logits, mask_logits, sh };
                        let job = project_batch::BackwardJob { cloud, first: c * PROJECT_CHUNK, cam: &cam, view, splats: sp, screen_grads: sg };
                        project_batch::backward_splats(isa, &job, tw, Some(out));
                    });
                }
            }
            return Ok(self.serial_twist_sum());
        }
        let Some(grads) = grads else {
            self.twists.par_iter_mut().enumerate().for_each(|(i, tw)| {
                if !(splats[i].opacity > 0.0) {
                    return;
                }
                let g = &accum[i * SplatGrad::LEN..(i + 1) * SplatGrad::LEN];
                if project::untouched(g) {
                    return;
                }
                let sum = SplatGrad::from_slice(g);
                let Some(pr) = project::project(cloud, i, &cam, view) else { return };
                let mut d_sh = [[0.0f32; 3]; 16];
                *tw = project::project_backward(cloud, i, &cam, &pr, &sum, &mut d_sh[..coeffs]).twist;
            });
            return Ok(self.serial_twist_sum());
        };
        grads.reset_for(cloud);
        grads
            .means
            .par_iter_mut()
            .zip(grads.log_scales.par_iter_mut())
            .zip(grads.rotations.par_iter_mut())
            .zip(grads.opacity_logits.par_iter_mut())
            .zip(grads.mask_logits.par_iter_mut())
            .zip(grads.sh.par_chunks_mut(coeffs))
            .zip(self.twists.par_iter_mut())
            .enumerate()
            .for_each(|(i, ((((((dm, ds), dr), dop), dmask), dsh), tw))| {
                if !(splats[i].opacity > 0.0) {
                    return;
                }
                let g = &accum[i * SplatGrad::LEN..(i + 1) * SplatGrad::LEN];
                if project::untouched(g) {
                    return;
                }
                let sum = SplatGrad::from_slice(g);
                let Some(pr) = project::project(cloud, i, &cam, view) else { return };
                let pg = project::project_backward(cloud, i, &cam, &pr, &sum, dsh);
                *dm = pg.mean;
                *ds = pg.log_scale;
                *dr = pg.rotation;
                *dop = pg.opacity_logit;
                *dmask = pg.mask_logit;
                *tw = pg.twist;
            });
        Ok(self.serial_twist_sum())
    }

    /// Serial sum of the per-Gaussian pose gradients: it does not depend on the number of
    /// threads.
    fn serial_twist_sum(&self) -> [f64; 6] {
        let mut twist = [0.0f64; 6];
        for t in &self.twists {
            for k in 0..6 {
                twist[k] += t[k];
            }
        }
        twist
    }
}
