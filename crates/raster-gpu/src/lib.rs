//! # motiongs-raster-gpu
//!
//! The [`motiongs_core::Rasterizer`] contract on WGSL compute shaders through wgpu (Vulkan,
//! Metal, DX12; headless, no window or surface). It follows `motiongs-raster-cpu` rule for rule
//! (EWA projection with the low-pass, opacity-aware support, 16x16 tiles, depth order, alpha
//! clamp 0.99, skip below 1/255, stop below transmittance 1e-4, `Cutoff::Smooth` for gradient
//! tests, integer pixel centres, the left-perturbation twist `(rho, theta)`), and the parity
//! tests of the workspace (`tests/gpu_parity.rs`) hold it to the CPU results.
//!
//! ## Pipeline (one entry point per file under `src/shaders`)
//! Forward: `project` (per Gaussian: splat, tile rectangle, tile count, depth key) -> stable
//! radix sort by depth ([`sort`]: `radix_count`, prefix sum `scan_block`/`scan_sums`/
//! `scan_add`, `radix_scatter`; 8-bit digits) -> `gather_counts` + prefix sum (each Gaussian's
//! first entry) -> `emit_entries` (key = tile) -> stable radix sort by tile -> `tile_ranges` ->
//! `raster_forward` (workgroup per tile). Ties in depth keep the index order, so every tile's
//! list is in the CPU's order. The compositing stages 32 splats at a time as vec4s, folds their
//! boxes into row and column bit masks (`tile.wgsl`), and each pixel walks only the splats
//! whose box holds it; a tile stops once all its pixels are saturated. Forward and backward
//! give each invocation several pixels of a tile column ([`Kernel::pixel_rows`]), so that a staged
//! splat read once serves that many pixels: adapters that run invocations as SIMD lanes on a
//! CPU (llvmpipe) emulate workgroup-memory reads lane by lane, and there the reads and the
//! per-invocation control flow are most of a kernel's time. With pose Jacobians,
//! `project_tangent` (per Gaussian: the splat's 9x6 tangent) and the same compositing kernel
//! with the `POSE_JACOBIANS` override carry them per pixel (forward mode).
//! Backward: `raster_backward` (each entry's screen-space gradient summed over the tile, stored
//! per entry: no global atomics) -> `project_backward` (per Gaussian: its entries summed in
//! order, then every parameter and its twist share; the twist alone for a pose-only backward)
//! -> `twist_reduce` (one workgroup, tree).
//!
//! ## Three kernel variants ([`Variant`])
//! Where the adapter has subgroup operations (`Features::SUBGROUP`, subgroups of at least
//! [`contract::MIN_SUBGROUP_SIZE`]), a subgroup walks the union of its pixels' splats with a
//! uniform index, and the backward sums each splat's gradient with `subgroupAdd` into a slot
//! per subgroup, added in order: no atomics, deterministic. On a CPU adapter whose subgroups
//! are always [`contract::CPU_SUBGROUP_LANES`] lanes (llvmpipe), those sums are trees of
//! broadcasts instead ([`Variant::CpuSubgroups`]): there `subgroupAdd` is a serial loop over
//! the lanes, a broadcast a vector extract. Elsewhere (or with [`Subgroups::Off`]) the
//! portable kernels walk every staged splat and add gradients per band of tile rows by
//! compare-and-swap on u32 bit patterns (no float-atomic feature needed; the order of those
//! adds varies, so gradients may differ between runs in the last bits). The parity tests run
//! every variant the adapter can ([`Subgroups::Generic`] picks the `subgroupAdd` kernels on a
//! CPU adapter).

//! ## The host-kernel contract ([`contract`])
//! Uniform blocks are `#[repr(C)]` Pod structs whose WGSL declarations are generated into a
//! prelude together with the shared constants (the rules of `motiongs_core::raster::rules`,
//! buffer strides); per-dispatch blocks are typed ([`contract::RadixParams`], ...) and bound at
//! a dynamic offset; buffers are named by [`BufferId`]. Each [`Kernel`]'s storage buffers are
//! a typed struct ([`contract::KernelBuffers`]: a field per binding, declared once with its
//! access and WGSL element type): the host builds the layouts from its table, a dispatch takes
//! the struct, and the kernel's WGSL bind-group lines are generated from it. The records the
//! kernels read from flat arrays ([`contract::ParamHead`], [`contract::SplatRecord`],
//! [`contract::SplatGradRecord`]) are Pod structs too, their word offsets generated into the
//! prelude and the host packing and unpacking the struct. `tests/naga.rs` holds the
//! generated structs to naga's layout and the table to naga's reflection of every kernel, with
//! no adapter. The prefix sum and radix sort are their own module ([`sort`], [`GpuSorter`]).
//!
//! ## Residency and traffic
//! One device, pipelines and bind-group layouts created once, bind groups cached until a
//! buffer they name is reallocated; the cloud stays on the device and is uploaded only when
//! its [`GaussianCloud::revision`] changes. The host reads back, per forward, 4 bytes (the entry
//! count) and the outputs the trait returns (5 floats a pixel, 8 bytes a Gaussian); per
//! backward it uploads 5 floats a pixel and reads back the parameter gradients and the twist,
//! or the twist alone (24 bytes) for [`Rasterizer::backward_pose`], where the device also skips
//! the parameter gradients. [`GpuRasterizer::transfers`] reports the bytes of the last forward
//! and backward; [`Profiling::Timestamps`] times every dispatch where the adapter can.
//!
//! ## Example
//! ```no_run
//! use motiongs_core::{Gaussian, GaussianCloud, Intrinsics, MaskMode, Rasterizer, RenderOutput, Se3, View};
//! use motiongs_raster_gpu::GpuRasterizer;
//!
//! let cloud = GaussianCloud::from_gaussians(
//!     &[Gaussian::isotropic([0.0, 0.0, 2.0], 0.1, 0.8, [0.9, 0.2, 0.1])], MaskMode::Unmasked)?;
//! let k = Intrinsics { width: 32, height: 32, fx: 40.0, fy: 40.0, cx: 15.5, cy: 15.5 };
//! let mut raster = GpuRasterizer::new()?; // Err(NoAdapter) without a GPU driver
//! let mut out = RenderOutput::default();
//! raster.forward(&View::new(Se3::IDENTITY, k), &cloud, &mut out)?;
//! println!("{}: opacity {}", raster.name(), out.opacity[16 * 32 + 16]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod contract;
mod gpu;
pub mod sort;

pub use contract::{BufferId, Kernel};
pub use contract::Variant;
pub use gpu::{AdapterChoice, GpuOptions, KernelTime, Profiling, Subgroups};
pub use sort::GpuSorter;

use contract::{
    EmitEntriesBuffers, EntryParams, ParamHead, Flag, GatherCountsBuffers, GaussianParams, Globals, JACOBIAN_FLOATS, PARAM_HEAD, PIXEL, ProjectBackwardBuffers, ProjectBuffers,
    ProjectTangentBuffers, RasterBackwardBuffers, RasterForwardBuffers, SGRAD, SPLAT, TANGENT_VECS, TWIST, TileRangesBuffers, TwistReduceBuffers, WORKGROUP,
};
use gpu::{Gpu, Recorder};
use motiongs_core::raster::rules;
use motiongs_core::{Capabilities, Cutoff, GaussianCloud, GaussianGrads, OutputGrads, PoseJacobians, Rasterizer, RenderOutput, View};

/// Errors of the wgpu rasterizer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter for the requested backends.
    #[error("no GPU adapter for backends {backends}: install a Vulkan driver (Debian: mesa-vulkan-drivers) or use the CPU backend")]
    NoAdapter {
        /// The backends asked for.
        backends: String,
    },
    /// The adapter refused a device.
    #[error("adapter '{adapter}' gave no device: {message}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// Why.
        message: String,
    },
    /// A view that cannot be rendered.
    #[error("invalid view: {0}")]
    InvalidView(String),
    /// `backward` without a matching `forward`.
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
    /// A map or image too large for the adapter's limits.
    #[error("{what} needs {needed} but adapter '{adapter}' allows {limit}; use fewer Gaussians, a smaller image, or the CPU backend")]
    TooLarge {
        /// Which buffer or dispatch.
        what: &'static str,
        /// What was needed (bytes or workgroups).
        needed: u64,
        /// The limit.
        limit: u64,
        /// Adapter name.
        adapter: String,
    },
    /// A failure reported by the device while reading results back.
    #[error("device error: {0}")]
    Runtime(String),
}

/// Bytes moved between host and device.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Transfers {
    /// Uploaded by the last forward (parameters when the revision changed, uniforms).
    pub forward_up: u64,
    /// Read back by the last forward.
    pub forward_down: u64,
    /// Uploaded by the last backward (output gradients, uniforms).
    pub backward_up: u64,
    /// Read back by the last backward (parameter gradients and the twist; the twist alone
    /// for [`Rasterizer::backward_pose`]).
    pub backward_down: u64,
}

/// What the last forward left on the device for the backward.
struct FrameState {
    revision: u64,
    view: View,
    n: usize,
    entries: u64,
    tiles: u32,
    tile_vals: BufferId,
}

/// What a backward computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wanted {
    /// Parameter gradients and the twist.
    All,
    /// The twist only.
    Pose,
}

/// The wgpu rasterizer. See the crate docs.
pub struct GpuRasterizer {
    gpu: Gpu,
    uploaded: Option<u64>,
    state: Option<FrameState>,
    transfers: Transfers,
    host: Vec<f32>,
}

impl std::fmt::Debug for GpuRasterizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuRasterizer").field("adapter", &self.gpu.adapter).finish()
    }
}

impl GpuRasterizer {
    /// On the first primary adapter (Vulkan, Metal, DX12).
    pub fn new() -> Result<Self, GpuError> {
        Self::with_adapter(AdapterChoice::Primary)
    }

    /// On the first adapter of `choice`.
    pub fn with_adapter(choice: AdapterChoice) -> Result<Self, GpuError> {
        Self::with_options(GpuOptions { adapter: choice, ..Default::default() })
    }

    /// With `options`: the adapter, per-dispatch timing (see [`GpuRasterizer::take_timings`]),
    /// subgroup operations.
    pub fn with_options(options: GpuOptions) -> Result<Self, GpuError> {
        Ok(Self { gpu: Gpu::new(options)?, uploaded: None, state: None, transfers: Transfers::default(), host: Vec::new() })
    }

    /// The adapter's name and backend.
    pub fn adapter(&self) -> &str {
        &self.gpu.adapter
    }

    /// The kernels in use (subgroup operations or the portable ones).
    pub fn variant(&self) -> Variant {
        self.gpu.variant
    }

    /// Bytes moved by the last forward and backward.
    pub fn transfers(&self) -> Transfers {
        self.transfers
    }

    /// Per-kernel device time since the last call, from timestamp queries; empty unless built
    /// with [`Profiling::Timestamps`] on an adapter that has them.
    pub fn take_timings(&mut self) -> Vec<KernelTime> {
        self.gpu.take_timings()
    }

    /// Lowers the per-buffer limit (to test the too-large path without a huge map).
    pub fn limit_buffer_bytes(&mut self, bytes: u64) {
        self.gpu.limit_buffer_bytes(bytes);
    }

    fn ensure(&mut self, id: BufferId, bytes: u64) -> Result<(), GpuError> {
        if self.gpu.ensure(id, bytes)? && id == BufferId::Params {
            self.uploaded = None;
        }
        Ok(())
    }

    fn write_globals(&self, view: &View, cloud: &GaussianCloud, wanted: Wanted) -> u64 {
        let k = &view.intrinsics;
        let w = view.camera_from_world.rotation.matrix();
        let t = view.camera_from_world.translation;
        let c = view.camera_from_world.inverse().translation;
        let smooth = view.options.cutoff == Cutoff::Smooth;
        let row = |r: usize| {
            let v = w.row(r);
            [v.x as f32, v.y as f32, v.z as f32, t[r] as f32]
        };
        let (alpha_max, alpha_min, t_min) =
            if smooth { (rules::SMOOTH_ALPHA_MAX, 0.0, 0.0) } else { (rules::ALPHA_MAX, rules::ALPHA_MIN, rules::T_MIN) };
        let globals = Globals {
            camera_from_world_row0: row(0),
            camera_from_world_row1: row(1),
            camera_from_world_row2: row(2),
            camera_centre: [c.x as f32, c.y as f32, c.z as f32],
            near_plane: view.options.near_plane,
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            jacobian_limits: rules::jacobian_limits(k).map(|v| v as f32),
            alpha_max,
            alpha_min,
            t_min,
            visibility_transmittance: view.options.visibility_transmittance,
            background: view.background,
            mask_threshold: view.options.mask_threshold,
            width: k.width,
            height: k.height,
            tiles_x: k.width.div_ceil(rules::TILE),
            tiles_y: k.height.div_ceil(rules::TILE),
            gaussians: cloud.len() as u32,
            sh_coeffs: cloud.coeffs() as u32,
            has_mask: Flag::from_bool(cloud.mask_logits().is_some()),
            smooth_cutoff: Flag::from_bool(smooth),
            pose_only: Flag::from_bool(wanted == Wanted::Pose),
            ..Default::default()
        };
        self.gpu.write_globals(&globals)
    }

    fn upload_cloud(&mut self, cloud: &GaussianCloud) -> Result<u64, GpuError> {
        let n = cloud.len();
        let stride = PARAM_HEAD as usize + 3 * cloud.coeffs();
        self.ensure(BufferId::Params, (n * stride * 4) as u64)?;
        if self.uploaded == Some(cloud.revision()) {
            return Ok(0);
        }
        let mut data = std::mem::take(&mut self.host);
        data.clear();
        let masks = cloud.mask_logits();
        for i in 0..n {
            let head = ParamHead {
                mean: cloud.means()[i],
                log_scales: cloud.log_scales()[i],
                rotation: cloud.rotations()[i],
                opacity_logit: cloud.opacity_logits()[i],
                mask_logit: masks.map_or(0.0, |m| m[i]),
            };
            data.extend_from_slice(bytemuck::cast_slice(std::slice::from_ref(&head)));
            for c in cloud.sh_of(i) {
                data.extend_from_slice(c);
            }
        }
        let bytes = (data.len() * 4) as u64;
        self.gpu.queue.write_buffer(self.gpu.buf(BufferId::Params), 0, bytemuck::cast_slice(&data));
        self.host = data;
        self.uploaded = Some(cloud.revision());
        Ok(bytes)
    }

    /// The forward of [`Rasterizer::forward`] and, with `jacobians`, of
    /// [`Rasterizer::forward_with_pose_jacobians`] (the same kernels' arithmetic for the
    /// outputs).
    fn forward_on_device(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput, jacobians: Option<&mut PoseJacobians>) -> Result<(), GpuError> {
        use BufferId as B;
        validate_view(view)?;
        self.state = None;
        let n = cloud.len();
        let (w, h) = (u64::from(view.intrinsics.width), u64::from(view.intrinsics.height));
        let npix = w * h;
        let tile = u64::from(rules::TILE);
        let tiles_x = w.div_ceil(tile);
        let tiles = (tiles_x * h.div_ceil(tile)) as u32;
        let tile_groups = self.gpu.groups("tiles of the image", u64::from(tiles), 1)?;
        let mut up = self.write_globals(view, cloud, Wanted::All);
        let per_gaussian = [
            (B::Splats, u64::from(SPLAT) * 4),
            (B::Counts, 4),
            (B::Rects, 16),
            (B::DepthKeys0, 4),
            (B::DepthKeys1, 4),
            (B::DepthVals0, 4),
            (B::DepthVals1, 4),
            (B::Offsets, 4),
            (B::Rank, 4),
            (B::Radii, 4),
            (B::Visible, 4),
        ];
        for (id, bytes) in per_gaussian {
            self.ensure(id, n as u64 * bytes)?;
        }
        self.ensure(B::Total, 16)?;
        self.ensure(B::Ranges, u64::from(tiles) * 8)?;
        self.ensure(B::OutPix, npix * u64::from(PIXEL) * 4)?;
        self.ensure(B::FinalT, npix * 4)?;
        self.ensure(B::Last, npix * 4)?;
        // Bound by the compositing kernel either way (unused without Jacobians).
        let with_jac = jacobians.is_some();
        self.ensure(B::Tangents, if with_jac { n as u64 * u64::from(TANGENT_VECS) * 16 } else { 16 })?;
        self.ensure(B::PixJac, if with_jac { npix * u64::from(JACOBIAN_FLOATS) * 4 } else { 16 })?;
        up += self.upload_cloud(cloud)?;
        let gauss_groups = self.gpu.groups("gaussians", n as u64, u64::from(WORKGROUP))?;

        // Phase 1: projection, depth order, each Gaussian's first entry.
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        enc.clear_buffer(self.gpu.buf(B::Total), 0, None);
        let mut rec = Recorder::default();
        let mut order = B::DepthVals0;
        if n > 0 {
            let project = ProjectBuffers { params: B::Params, splats: B::Splats, counts: B::Counts, rects: B::Rects, depth_keys: B::DepthKeys0, depth_vals: B::DepthVals0, radii: B::Radii };
            self.gpu.dispatch(&mut rec, Kernel::Project, &project, gauss_groups);
            if with_jac {
                self.gpu.dispatch(&mut rec, Kernel::ProjectTangent, &ProjectTangentBuffers { params: B::Params, tangents: B::Tangents }, gauss_groups);
            }
            let r = sort::radix_sort(&mut self.gpu, &mut rec, [B::DepthKeys0, B::DepthKeys1], [B::DepthVals0, B::DepthVals1], n as u64, 32)?;
            order = [B::DepthVals0, B::DepthVals1][r];
            let p = GaussianParams { gaussians: n as u32, ..Default::default() };
            self.gpu.dispatch_with(&mut rec, Kernel::GatherCounts, &p, &GatherCountsBuffers { order, counts: B::Counts, offsets: B::Offsets, rank: B::Rank }, gauss_groups);
            sort::scan(&mut self.gpu, &mut rec, B::Offsets, n as u64, 0)?;
        }
        self.gpu.flush(&mut enc, rec);
        up += self.gpu.submit(enc)?;
        let mut down = self.gpu.read_back(&[(B::Total, 4)])?;
        let entries = u64::from(self.gpu.u32_at(0));

        // Phase 2: tile lists, compositing.
        for id in [B::TileKeys0, B::TileKeys1, B::TileVals0, B::TileVals1, B::EntryGauss] {
            self.ensure(id, entries * 4)?;
        }
        self.ensure(B::EntryGrads, entries * u64::from(SGRAD) * 4)?;
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        enc.clear_buffer(self.gpu.buf(B::Ranges), 0, None);
        enc.clear_buffer(self.gpu.buf(B::Visible), 0, None);
        let mut rec = Recorder::default();
        let mut tile_vals = B::TileVals0;
        if entries > 0 {
            let p = GaussianParams { gaussians: n as u32, tiles_x: tiles_x as u32, ..Default::default() };
            let emit = EmitEntriesBuffers { order, offsets: B::Offsets, rects: B::Rects, tile_keys: B::TileKeys0, tile_vals: B::TileVals0, entry_gauss: B::EntryGauss };
            self.gpu.dispatch_with(&mut rec, Kernel::EmitEntries, &p, &emit, gauss_groups);
            let bits = 32 - (tiles.max(2) - 1).leading_zeros();
            let r = sort::radix_sort(&mut self.gpu, &mut rec, [B::TileKeys0, B::TileKeys1], [B::TileVals0, B::TileVals1], entries, bits)?;
            tile_vals = [B::TileVals0, B::TileVals1][r];
            let keys = [B::TileKeys0, B::TileKeys1][r];
            let eg = self.gpu.groups("tile entries", entries, u64::from(WORKGROUP))?;
            let p = EntryParams { entries: entries as u32, ..Default::default() };
            self.gpu.dispatch_with(&mut rec, Kernel::TileRanges, &p, &TileRangesBuffers { keys, ranges: B::Ranges }, eg);
        }
        let composite = if with_jac { Kernel::RasterForwardJacobian } else { Kernel::RasterForward };
        let buffers = RasterForwardBuffers {
            splats: B::Splats,
            ranges: B::Ranges,
            tile_vals,
            entry_gauss: B::EntryGauss,
            out_pix: B::OutPix,
            final_t: B::FinalT,
            last_entry: B::Last,
            visible: B::Visible,
            tangents: B::Tangents,
            pix_jac: B::PixJac,
        };
        self.gpu.dispatch(&mut rec, composite, &buffers, tile_groups);
        self.gpu.flush(&mut enc, rec);
        up += self.gpu.submit(enc)?;
        let jac_bytes = if with_jac { npix * u64::from(JACOBIAN_FLOATS) * 4 } else { 0 };
        down += self.gpu.read_back(&[
            (B::OutPix, npix * u64::from(PIXEL) * 4),
            (B::Visible, n as u64 * 4),
            (B::Radii, n as u64 * 4),
            (B::PixJac, jac_bytes),
        ])?;

        out.width = w as u32;
        out.height = h as u32;
        let npix = npix as usize;
        out.color.resize(3 * npix, 0.0);
        out.depth.resize(npix, 0.0);
        out.opacity.resize(npix, 0.0);
        let px = PIXEL as usize;
        for p in 0..npix {
            for c in 0..3 {
                out.color[3 * p + c] = self.gpu.f32_at(4 * (px * p + c));
            }
            out.depth[p] = self.gpu.f32_at(4 * (px * p + 3));
            out.opacity[p] = self.gpu.f32_at(4 * (px * p + 4));
        }
        let base = 4 * px * npix;
        out.visible.clear();
        out.visible.extend((0..n).map(|i| self.gpu.u32_at(base + 4 * i) != 0));
        out.radii.clear();
        out.radii.extend((0..n).map(|i| self.gpu.f32_at(base + 4 * n + 4 * i)));
        if let Some(jac) = jacobians {
            // Rows per pixel: d colour r g b, d depth, d T_final; colour = C + T_final bg and
            // opacity = 1 - T_final.
            jac.resize(w as u32, h as u32);
            let j0 = base + 8 * n;
            let bg = view.background;
            for p in 0..npix {
                let at = |row: usize, j: usize| self.gpu.f32_at(j0 + 4 * (JACOBIAN_FLOATS as usize * p + 6 * row + j));
                let d_t: [f32; 6] = std::array::from_fn(|j| at(4, j));
                for c in 0..3 {
                    jac.color[3 * p + c] = std::array::from_fn(|j| at(c, j) + d_t[j] * bg[c]);
                }
                jac.depth[p] = std::array::from_fn(|j| at(3, j));
                jac.opacity[p] = d_t.map(|v| -v);
            }
        }
        self.transfers.forward_up = up;
        self.transfers.forward_down = down;
        self.state = Some(FrameState { revision: cloud.revision(), view: *view, n, entries, tiles, tile_vals });
        Ok(())
    }

    /// The backward shared by [`Rasterizer::backward`] and [`Rasterizer::backward_pose`]:
    /// uploads `d_out`, runs the kernels, reads back what `wanted` needs into the staging
    /// buffer (parameter gradients, then the twist); returns the twist.
    fn backward_on_device(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, wanted: Wanted) -> Result<Option<[f64; 6]>, GpuError> {
        let (n, entries, tiles, tile_vals) = match &self.state {
            Some(s) if s.revision == cloud.revision() && s.view == *view && s.n == cloud.len() => (s.n, s.entries, s.tiles, s.tile_vals),
            _ => return Err(GpuError::StaleForward),
        };
        let npix = view.intrinsics.width as usize * view.intrinsics.height as usize;
        d_out.check(npix).map_err(|(name, got, expected)| GpuError::GradientShape { name, got, expected })?;
        if n == 0 {
            return Ok(None);
        }
        let gs = u64::from(PARAM_HEAD) + 3 * cloud.coeffs() as u64;
        self.ensure(BufferId::DPix, npix as u64 * u64::from(PIXEL) * 4)?;
        self.ensure(BufferId::Grads, n as u64 * gs * 4)?;
        self.ensure(BufferId::Twists, n as u64 * u64::from(TWIST) * 4)?;
        self.ensure(BufferId::TwistOut, u64::from(TWIST) * 4)?;
        let mut d = std::mem::take(&mut self.host);
        d.clear();
        for p in 0..npix {
            d.extend_from_slice(&d_out.color[3 * p..3 * p + 3]);
            d.push(d_out.depth.map_or(0.0, |v| v[p]));
            d.push(d_out.opacity.map_or(0.0, |v| v[p]));
        }
        let mut up = self.write_globals(view, cloud, wanted);
        self.gpu.queue.write_buffer(self.gpu.buf(BufferId::DPix), 0, bytemuck::cast_slice(&d));
        up += d.len() as u64 * 4;
        self.host = d;
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        if entries > 0 {
            enc.clear_buffer(self.gpu.buf(BufferId::EntryGrads), 0, Some(entries * u64::from(SGRAD) * 4));
        }
        // Zeros for the Gaussians project_backward does not project (it writes every value of
        // the others): a memset, not a per-invocation loop of stores.
        if n > 0 {
            if wanted == Wanted::All {
                enc.clear_buffer(self.gpu.buf(BufferId::Grads), 0, Some(n as u64 * gs * 4));
            }
            enc.clear_buffer(self.gpu.buf(BufferId::Twists), 0, Some(n as u64 * u64::from(TWIST) * 4));
        }
        let tile_groups = self.gpu.groups("tiles of the image", u64::from(tiles), 1)?;
        let gauss_groups = self.gpu.groups("gaussians", n as u64, u64::from(WORKGROUP))?;
        let mut rec = Recorder::default();
        use BufferId as B;
        let raster = RasterBackwardBuffers {
            splats: B::Splats,
            ranges: B::Ranges,
            tile_vals,
            entry_gauss: B::EntryGauss,
            final_t: B::FinalT,
            last_entry: B::Last,
            d_pix: B::DPix,
            entry_grads: B::EntryGrads,
        };
        self.gpu.dispatch(&mut rec, Kernel::RasterBackward, &raster, tile_groups);
        let project = ProjectBackwardBuffers {
            params: B::Params,
            splats: B::Splats,
            counts: B::Counts,
            offsets: B::Offsets,
            rank: B::Rank,
            entry_grads: B::EntryGrads,
            grads: B::Grads,
            twists: B::Twists,
        };
        self.gpu.dispatch(&mut rec, Kernel::ProjectBackward, &project, gauss_groups);
        let p = GaussianParams { gaussians: n as u32, ..Default::default() };
        self.gpu.dispatch_with(&mut rec, Kernel::TwistReduce, &p, &TwistReduceBuffers { twists: B::Twists, twist_out: B::TwistOut }, 1);
        self.gpu.flush(&mut enc, rec);
        up += self.gpu.submit(enc)?;
        let grads_bytes = match wanted {
            Wanted::All => n as u64 * gs * 4,
            Wanted::Pose => 0,
        };
        let down = self.gpu.read_back(&[(B::Grads, grads_bytes), (B::TwistOut, u64::from(TWIST) * 4)])?;
        let t0 = grads_bytes as usize;
        let twist = std::array::from_fn(|k| f64::from(self.gpu.f32_at(t0 + 4 * k)));
        self.transfers.backward_up = up;
        self.transfers.backward_down = down;
        Ok(Some(twist))
    }
}

fn validate_view(view: &View) -> Result<(), GpuError> {
    view.check().map_err(GpuError::InvalidView)
}

impl Rasterizer for GpuRasterizer {
    type Error = GpuError;

    fn name(&self) -> String {
        match self.gpu.variant {
            Variant::Subgroups | Variant::CpuSubgroups => format!("wgpu:{}", self.gpu.adapter),
            Variant::Portable => format!("wgpu:{} portable", self.gpu.adapter),
        }
    }

    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), GpuError> {
        self.forward_on_device(view, cloud, out, None)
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
    ) -> Option<Result<(), GpuError>> {
        Some(self.forward_on_device(view, cloud, out, Some(jacobians)))
    }

    fn backward(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, grads: &mut GaussianGrads) -> Result<[f64; 6], GpuError> {
        let twist = self.backward_on_device(view, cloud, d_out, Wanted::All)?;
        grads.reset_for(cloud);
        let Some(twist) = twist else { return Ok([0.0; 6]) };
        let coeffs = cloud.coeffs();
        let gs = PARAM_HEAD as usize + 3 * coeffs;
        for i in 0..cloud.len() {
            let o = 4 * i * gs;
            let f = |k: usize| self.gpu.f32_at(o + 4 * k);
            let head: ParamHead = self.gpu.record_at(o);
            grads.means[i] = head.mean;
            grads.log_scales[i] = head.log_scales;
            grads.rotations[i] = head.rotation;
            grads.opacity_logits[i] = head.opacity_logit;
            grads.mask_logits[i] = head.mask_logit;
            for k in 0..coeffs {
                let b = PARAM_HEAD as usize + 3 * k;
                grads.sh[i * coeffs + k] = [f(b), f(b + 1), f(b + 2)];
            }
        }
        Ok(twist)
    }

    /// The twist alone: the device skips the parameter gradients and the host reads back
    /// 24 bytes ([`Transfers::backward_down`]). `scratch` is left untouched.
    fn backward_pose(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, _scratch: &mut GaussianGrads) -> Result<[f64; 6], GpuError> {
        Ok(self.backward_on_device(view, cloud, d_out, Wanted::Pose)?.unwrap_or([0.0; 6]))
    }
}
