//! # motiongs-raster-gpu
//!
//! The [`motiongs_core::Rasterizer`] contract on WGSL compute shaders through wgpu (Vulkan,
//! Metal, DX12; headless, no window or surface). It follows `motiongs-raster-cpu` rule for rule
//! (EWA projection with the 0.3 low-pass, opacity-aware support, 16x16 tiles, depth order, alpha
//! clamp 0.99, skip below 1/255, stop below transmittance 1e-4, `Cutoff::Smooth` for gradient
//! tests, integer pixel centres, the left-perturbation twist `(rho, theta)`), and the parity
//! tests of the workspace (`tests/gpu_parity.rs`) hold it to the CPU results.
//!
//! ## Pipeline (one entry point per file under `src/shaders`)
//! Forward: `project` (per Gaussian: splat, tile rectangle, tile count, depth key) -> stable
//! radix sort by depth (`radix_count`, prefix sum `scan_block`/`scan_sums`/`scan_add`,
//! `radix_scatter`; 8-bit digits) -> `gather_counts` + prefix sum (each Gaussian's first
//! entry) -> `emit_entries` (key = tile) -> stable radix sort by tile -> `tile_ranges` ->
//! `raster_forward` (workgroup per tile). Ties in depth keep the index order, so every tile's
//! list is in the CPU's order. Backward: `raster_backward` (each entry's gradient summed over
//! the tile in workgroup memory: float adds by compare-and-swap on u32 per tile row, then the
//! 16 row sums in order; stored per entry, no global atomics) -> `project_backward` (per
//! Gaussian: its entries summed in order, then every parameter and its twist share) ->
//! `twist_reduce` (one workgroup, tree). Only u32 atomics are used (the CAS adds, `atomicMax`
//! on visibility flags), so any adapter works without the float-atomic feature. The order of
//! the CAS adds within a row varies, so gradients may differ from run to run in the last bits.
//!
//! ## Residency and traffic
//! One device, pipelines created once; the cloud stays on the device and is uploaded only when
//! its [`GaussianCloud::revision`] changes. The host reads back, per forward, 4 bytes (the entry
//! count) and the outputs the trait returns (5 floats a pixel, 8 bytes a Gaussian); per
//! backward it uploads 5 floats a pixel and reads back the parameter gradients and the twist.
//! [`GpuRasterizer::transfers`] reports the bytes of the last forward and backward.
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

mod shaders;

pub use shaders::{KERNELS, kernel_source};

use motiongs_core::{Cutoff, GaussianCloud, GaussianGrads, OutputGrads, Rasterizer, RenderOutput, View};
use std::collections::HashMap;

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
    /// Read back by the last backward.
    pub backward_down: u64,
}

/// Which adapters to consider.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterChoice {
    /// Vulkan, Metal or DX12 (honours `WGPU_BACKEND`).
    Primary,
    /// Vulkan only.
    Vulkan,
    /// Metal only.
    Metal,
    /// DX12 only.
    Dx12,
}

/// 3DGS compositing rules of the hard cutoff (the values of `motiongs-raster-cpu`).
const ALPHA_MAX: f32 = 0.99;
const ALPHA_MIN: f32 = 1.0 / 255.0;
const T_MIN: f32 = 1e-4;
const WG: u32 = 256;
const SLOT: u64 = 256;
const SLOTS: u64 = 512;
const SPLAT: u64 = 16;
const SGRAD: u64 = 10;

struct Buf {
    buf: wgpu::Buffer,
    cap: u64,
}

/// Device buffers by name, grown on demand.
struct Buffers {
    map: HashMap<&'static str, Buf>,
}

/// Dispatches queued for one compute pass.
#[derive(Default)]
struct Recorder {
    list: Vec<(&'static str, wgpu::BindGroup, u32)>,
}

struct Pipes {
    map: HashMap<&'static str, wgpu::ComputePipeline>,
}

struct FrameState {
    revision: u64,
    view: View,
    n: usize,
    entries: u64,
    tiles: u32,
    tile_vals: &'static str,
}

/// The wgpu rasterizer. See the crate docs.
pub struct GpuRasterizer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter: String,
    max_binding: u64,
    max_groups: u32,
    pipes: Pipes,
    globals: wgpu::Buffer,
    slots: wgpu::Buffer,
    slot_data: Vec<u8>,
    bufs: Buffers,
    uploaded: Option<u64>,
    state: Option<FrameState>,
    transfers: Transfers,
    read: Option<Buf>,
    staging: Vec<u8>,
    host: Vec<f32>,
}

impl std::fmt::Debug for GpuRasterizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuRasterizer").field("adapter", &self.adapter).finish()
    }
}

fn usage_storage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC
}

impl GpuRasterizer {
    /// On the first primary adapter (Vulkan, Metal, DX12).
    pub fn new() -> Result<Self, GpuError> {
        Self::with_adapter(AdapterChoice::Primary)
    }

    /// On the first adapter of `choice`.
    pub fn with_adapter(choice: AdapterChoice) -> Result<Self, GpuError> {
        let backends = match choice {
            AdapterChoice::Primary => wgpu::Backends::PRIMARY.with_env(),
            AdapterChoice::Vulkan => wgpu::Backends::VULKAN,
            AdapterChoice::Metal => wgpu::Backends::METAL,
            AdapterChoice::Dx12 => wgpu::Backends::DX12,
        };
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            apply_limit_buckets: false,
        }))
        .map_err(|_| GpuError::NoAdapter { backends: format!("{backends:?}") })?;
        let info = adapter.get_info();
        let name = format!("{} ({:?})", info.name, info.backend);
        let alimits = adapter.limits();
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: alimits.max_storage_buffer_binding_size,
            max_buffer_size: alimits.max_buffer_size,
            max_storage_buffers_per_shader_stage: alimits.max_storage_buffers_per_shader_stage.min(16),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("motiongs"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device { adapter: name.clone(), message: e.to_string() })?;
        let mut pipes = Pipes { map: HashMap::new() };
        for (kernel, _, _) in KERNELS {
            let src = kernel_source(kernel).expect("listed kernel");
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(kernel),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            });
            let pipe = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(kernel),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            });
            pipes.map.insert(kernel, pipe);
        }
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("globals"),
            size: 160,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let slots = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: SLOT * SLOTS,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Self {
            device,
            queue,
            adapter: name,
            max_binding: limits.max_storage_buffer_binding_size.min(limits.max_buffer_size),
            max_groups: limits.max_compute_workgroups_per_dimension,
            pipes,
            globals,
            slots,
            slot_data: Vec::new(),
            bufs: Buffers { map: HashMap::new() },
            uploaded: None,
            state: None,
            transfers: Transfers::default(),
            read: None,
            staging: Vec::new(),
            host: Vec::new(),
        })
    }

    /// The adapter's name and backend.
    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    /// Bytes moved by the last forward and backward.
    pub fn transfers(&self) -> Transfers {
        self.transfers
    }

    /// Lowers the per-buffer limit (to test the too-large path without a huge map).
    pub fn limit_buffer_bytes(&mut self, bytes: u64) {
        self.max_binding = self.max_binding.min(bytes);
    }

    fn ensure(&mut self, name: &'static str, bytes: u64) -> Result<(), GpuError> {
        let bytes = bytes.max(16).next_multiple_of(16);
        if bytes > self.max_binding {
            return Err(GpuError::TooLarge { what: name, needed: bytes, limit: self.max_binding, adapter: self.adapter.clone() });
        }
        let grow = self.bufs.map.get(name).is_none_or(|b| b.cap < bytes);
        if grow {
            let cap = (bytes + bytes / 4).next_multiple_of(16).min(self.max_binding);
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor { label: Some(name), size: cap, usage: usage_storage(), mapped_at_creation: false });
            self.bufs.map.insert(name, Buf { buf, cap });
            if name == "params" {
                self.uploaded = None;
            }
        }
        Ok(())
    }

    fn buf(&self, name: &str) -> &wgpu::Buffer {
        &self.bufs.map.get(name).unwrap_or_else(|| panic!("buffer {name} allocated")).buf
    }

    fn groups(&self, what: &'static str, n: u64, per: u64) -> Result<u32, GpuError> {
        let g = n.div_ceil(per).max(1);
        if g > self.max_groups as u64 {
            return Err(GpuError::TooLarge { what, needed: g, limit: self.max_groups as u64, adapter: self.adapter.clone() });
        }
        Ok(g as u32)
    }

    /// A new dispatch-parameter slot; its byte offset.
    fn slot(&mut self, p: [u32; 4]) -> u64 {
        let off = self.slot_data.len() as u64;
        assert!(off / SLOT < SLOTS, "parameter slots of one submission");
        self.slot_data.extend(bytemuck::cast_slice(&p));
        self.slot_data.resize((off + SLOT) as usize, 0);
        off
    }

    /// Queues `kernel` with binding 0 = the globals (`slot` None) or a parameter slot, then
    /// `buffers` at bindings 1...; [`Self::flush`] records the queue as one compute pass.
    fn dispatch(&self, enc: &mut Recorder, kernel: &'static str, slot: Option<u64>, buffers: &[&str], groups: u32) {
        let pipe = &self.pipes.map[kernel];
        let first = match slot {
            None => self.globals.as_entire_binding(),
            Some(off) => wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: &self.slots, offset: off, size: wgpu::BufferSize::new(16) }),
        };
        let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: first }];
        for (k, b) in buffers.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry { binding: k as u32 + 1, resource: self.buf(b).as_entire_binding() });
        }
        let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(kernel), layout: &pipe.get_bind_group_layout(0), entries: &entries });
        enc.list.push((kernel, bg, groups));
    }

    /// Records the queued dispatches into `enc` as one compute pass (wgpu orders them).
    fn flush(&self, enc: &mut wgpu::CommandEncoder, rec: Recorder) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("motiongs"), timestamp_writes: None });
        for (kernel, bg, groups) in &rec.list {
            pass.set_pipeline(&self.pipes.map[kernel]);
            pass.set_bind_group(0, bg, &[]);
            pass.dispatch_workgroups(*groups, 1, 1);
        }
    }

    /// Exclusive prefix sum of `len` u32 of `data` in place; the total lands in `total[idx]`.
    fn scan(&mut self, enc: &mut Recorder, data: &'static str, len: u64, idx: u32) -> Result<(), GpuError> {
        let blocks = self.groups("prefix sum", len, WG as u64)?;
        self.ensure("sums", blocks as u64 * 4)?;
        let s1 = self.slot([len as u32, 0, 0, 0]);
        let s2 = self.slot([blocks, idx, 0, 0]);
        self.dispatch(enc, "scan_block", Some(s1), &[data, "sums"], blocks);
        self.dispatch(enc, "scan_sums", Some(s2), &["sums", "total"], 1);
        self.dispatch(enc, "scan_add", Some(s1), &[data, "sums"], blocks);
        Ok(())
    }

    /// Stable radix sort of `n` keys (and values) on their low `bits` bits, between the buffer
    /// pairs `keys[0]/keys[1]`, `vals[0]/vals[1]`; returns the index of the pair with the result.
    fn radix_sort(&mut self, enc: &mut Recorder, keys: [&'static str; 2], vals: [&'static str; 2], n: u64, bits: u32) -> Result<usize, GpuError> {
        let blocks = n.div_ceil(256).max(1);
        self.ensure("hist", 256 * blocks * 4)?;
        let groups = self.groups("radix sort", blocks, 64)?;
        let mut cur = 0;
        for pass in 0..bits.div_ceil(8) {
            let s = self.slot([n as u32, 8 * pass, blocks as u32, 0]);
            self.dispatch(enc, "radix_count", Some(s), &[keys[cur], "hist"], groups);
            self.scan(enc, "hist", 256 * blocks, 1)?;
            self.dispatch(enc, "radix_scatter", Some(s), &[keys[cur], vals[cur], "hist", keys[1 - cur], vals[1 - cur]], groups);
            cur = 1 - cur;
        }
        Ok(cur)
    }

    fn submit(&mut self, enc: wgpu::CommandEncoder) -> u64 {
        let up = self.slot_data.len() as u64;
        if !self.slot_data.is_empty() {
            self.queue.write_buffer(&self.slots, 0, &self.slot_data);
            self.slot_data.clear();
        }
        self.queue.submit([enc.finish()]);
        up
    }

    /// Copies `(buffer, bytes)` to a mappable buffer and reads them into `self.staging`
    /// (concatenated).
    fn read_back(&mut self, parts: &[(&str, u64)]) -> Result<u64, GpuError> {
        let total: u64 = parts.iter().map(|(_, b)| b.next_multiple_of(4)).sum::<u64>().max(4);
        if self.read.as_ref().is_none_or(|b| b.cap < total) {
            let cap = total + total / 4;
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("read back"),
                size: cap.next_multiple_of(4),
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.read = Some(Buf { buf, cap });
        }
        let read = &self.read.as_ref().expect("allocated").buf;
        let mut enc = self.device.create_command_encoder(&Default::default());
        let mut off = 0;
        for (name, bytes) in parts {
            if *bytes > 0 {
                enc.copy_buffer_to_buffer(&self.bufs.map[name].buf, 0, read, off, *bytes);
            }
            off += bytes.next_multiple_of(4);
        }
        self.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        read.slice(..total).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Runtime(e.to_string()))?;
        rx.recv().map_err(|e| GpuError::Runtime(e.to_string()))?.map_err(|e| GpuError::Runtime(e.to_string()))?;
        {
            let view = read.slice(..total).get_mapped_range().map_err(|e| GpuError::Runtime(e.to_string()))?;
            self.staging.clear();
            self.staging.extend_from_slice(&view);
        }
        read.unmap();
        Ok(total)
    }

    fn f32_at(&self, byte: usize) -> f32 {
        f32::from_le_bytes(self.staging[byte..byte + 4].try_into().expect("4 bytes"))
    }

    fn u32_at(&self, byte: usize) -> u32 {
        u32::from_le_bytes(self.staging[byte..byte + 4].try_into().expect("4 bytes"))
    }

    fn write_globals(&self, view: &View, cloud: &GaussianCloud) -> u64 {
        let k = &view.intrinsics;
        let w = view.camera_from_world.rotation.matrix();
        let t = view.camera_from_world.translation;
        let c = view.camera_from_world.inverse().translation;
        let (wd, ht) = (k.width as f64, k.height as f64);
        let lims = [
            -(k.cx + 0.15 * wd) / k.fx,
            (wd - 1.0 - k.cx + 0.15 * wd) / k.fx,
            -(k.cy + 0.15 * ht) / k.fy,
            (ht - 1.0 - k.cy + 0.15 * ht) / k.fy,
        ];
        let smooth = view.options.cutoff == Cutoff::Smooth;
        let rules = if smooth { [3.0e38, 0.0, 0.0] } else { [ALPHA_MAX, ALPHA_MIN, T_MIN] };
        let mut f = [0.0f32; 32];
        for r in 0..3 {
            let row = w.row(r);
            f[4 * r..4 * r + 4].copy_from_slice(&[row.x as f32, row.y as f32, row.z as f32, t[r] as f32]);
        }
        f[12..16].copy_from_slice(&[c.x as f32, c.y as f32, c.z as f32, view.options.near_plane]);
        f[16..20].copy_from_slice(&[k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32]);
        f[20..24].copy_from_slice(&lims.map(|v| v as f32));
        f[24..28].copy_from_slice(&[rules[0], rules[1], rules[2], view.options.visibility_transmittance]);
        f[28..32].copy_from_slice(&[view.background[0], view.background[1], view.background[2], view.options.mask_threshold]);
        let tiles_x = k.width.div_ceil(16);
        let tiles_y = k.height.div_ceil(16);
        let u = [
            k.width,
            k.height,
            tiles_x,
            tiles_y,
            cloud.len() as u32,
            cloud.coeffs() as u32,
            cloud.mask_logits().is_some() as u32,
            smooth as u32,
        ];
        let mut bytes: Vec<u8> = bytemuck::cast_slice(&f).to_vec();
        bytes.extend_from_slice(bytemuck::cast_slice(&u));
        self.queue.write_buffer(&self.globals, 0, &bytes);
        bytes.len() as u64
    }

    fn upload_cloud(&mut self, cloud: &GaussianCloud) -> Result<u64, GpuError> {
        let n = cloud.len();
        let stride = 12 + 3 * cloud.coeffs();
        self.ensure("params", (n * stride * 4) as u64)?;
        if self.uploaded == Some(cloud.revision()) {
            return Ok(0);
        }
        let mut data = std::mem::take(&mut self.host);
        data.clear();
        let masks = cloud.mask_logits();
        for i in 0..n {
            data.extend_from_slice(&cloud.means()[i]);
            data.extend_from_slice(&cloud.log_scales()[i]);
            data.extend_from_slice(&cloud.rotations()[i]);
            data.push(cloud.opacity_logits()[i]);
            data.push(masks.map_or(0.0, |m| m[i]));
            for c in cloud.sh_of(i) {
                data.extend_from_slice(c);
            }
        }
        let bytes = (data.len() * 4) as u64;
        self.queue.write_buffer(self.buf("params"), 0, bytemuck::cast_slice(&data));
        self.host = data;
        self.uploaded = Some(cloud.revision());
        Ok(bytes)
    }
}

fn validate_view(view: &View) -> Result<(), GpuError> {
    view.check().map_err(GpuError::InvalidView)
}

impl Rasterizer for GpuRasterizer {
    type Error = GpuError;

    fn name(&self) -> String {
        format!("wgpu:{}", self.adapter)
    }

    fn forward(&mut self, view: &View, cloud: &GaussianCloud, out: &mut RenderOutput) -> Result<(), GpuError> {
        validate_view(view)?;
        self.state = None;
        let n = cloud.len();
        let (w, h) = (view.intrinsics.width as u64, view.intrinsics.height as u64);
        let npix = w * h;
        let tiles = (w.div_ceil(16) * h.div_ceil(16)) as u32;
        let tile_groups = self.groups("tiles of the image", tiles as u64, 1)?;
        let mut up = self.write_globals(view, cloud);
        for (name, bytes) in [
            ("splats", n as u64 * SPLAT * 4),
            ("counts", n as u64 * 4),
            ("rects", n as u64 * 16),
            ("depth_keys0", n as u64 * 4),
            ("depth_keys1", n as u64 * 4),
            ("depth_vals0", n as u64 * 4),
            ("depth_vals1", n as u64 * 4),
            ("offsets", n as u64 * 4),
            ("rank", n as u64 * 4),
            ("radii", n as u64 * 4),
            ("visible", n as u64 * 4),
            ("total", 16),
            ("ranges", tiles as u64 * 8),
            ("out_pix", npix * 20),
            ("final_t", npix * 4),
            ("last", npix * 4),
        ] {
            self.ensure(name, bytes)?;
        }
        up += self.upload_cloud(cloud)?;
        let gauss_groups = self.groups("gaussians", n as u64, WG as u64)?;

        // Phase 1: projection, depth order, each Gaussian's first entry.
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.clear_buffer(self.buf("total"), 0, None);
        let mut rec = Recorder::default();
        let mut order = "depth_vals0";
        if n > 0 {
            self.dispatch(&mut rec, "project", None, &["params", "splats", "counts", "rects", "depth_keys0", "depth_vals0", "radii"], gauss_groups);
            let r = self.radix_sort(&mut rec, ["depth_keys0", "depth_keys1"], ["depth_vals0", "depth_vals1"], n as u64, 32)?;
            order = ["depth_vals0", "depth_vals1"][r];
            let s = self.slot([n as u32, 0, 0, 0]);
            self.dispatch(&mut rec, "gather_counts", Some(s), &[order, "counts", "offsets", "rank"], gauss_groups);
            self.scan(&mut rec, "offsets", n as u64, 0)?;
        }
        self.flush(&mut enc, rec);
        up += self.submit(enc);
        let mut down = self.read_back(&[("total", 4)])?;
        let entries = self.u32_at(0) as u64;

        // Phase 2: tile lists, compositing.
        for name in ["tile_keys0", "tile_keys1", "tile_vals0", "tile_vals1", "entry_gauss"] {
            self.ensure(name, entries * 4)?;
        }
        self.ensure("entry_grads", entries * SGRAD * 4)?;
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.clear_buffer(self.buf("ranges"), 0, None);
        enc.clear_buffer(self.buf("visible"), 0, None);
        let mut rec = Recorder::default();
        let mut tile_vals = "tile_vals0";
        if entries > 0 {
            let s = self.slot([n as u32, w.div_ceil(16) as u32, 0, 0]);
            self.dispatch(&mut rec, "emit_entries", Some(s), &[order, "offsets", "rects", "tile_keys0", "tile_vals0", "entry_gauss"], gauss_groups);
            let bits = 32 - (tiles.max(2) - 1).leading_zeros();
            let r = self.radix_sort(&mut rec, ["tile_keys0", "tile_keys1"], ["tile_vals0", "tile_vals1"], entries, bits)?;
            tile_vals = ["tile_vals0", "tile_vals1"][r];
            let keys = ["tile_keys0", "tile_keys1"][r];
            let s = self.slot([entries as u32, 0, 0, 0]);
            let eg = self.groups("tile entries", entries, WG as u64)?;
            self.dispatch(&mut rec, "tile_ranges", Some(s), &[keys, "ranges"], eg);
        }
        self.dispatch(&mut rec, "raster_forward", None, &["splats", "ranges", tile_vals, "entry_gauss", "out_pix", "final_t", "last", "visible"], tile_groups);
        self.flush(&mut enc, rec);
        up += self.submit(enc);
        down += self.read_back(&[("out_pix", npix * 20), ("visible", n as u64 * 4), ("radii", n as u64 * 4)])?;

        out.width = w as u32;
        out.height = h as u32;
        let npix = npix as usize;
        out.color.resize(3 * npix, 0.0);
        out.depth.resize(npix, 0.0);
        out.opacity.resize(npix, 0.0);
        for p in 0..npix {
            for c in 0..3 {
                out.color[3 * p + c] = self.f32_at(4 * (5 * p + c));
            }
            out.depth[p] = self.f32_at(4 * (5 * p + 3));
            out.opacity[p] = self.f32_at(4 * (5 * p + 4));
        }
        let base = 20 * npix;
        out.visible.clear();
        out.visible.extend((0..n).map(|i| self.u32_at(base + 4 * i) != 0));
        out.radii.clear();
        out.radii.extend((0..n).map(|i| self.f32_at(base + 4 * n + 4 * i)));
        self.transfers.forward_up = up;
        self.transfers.forward_down = down;
        self.state = Some(FrameState { revision: cloud.revision(), view: *view, n, entries, tiles, tile_vals });
        Ok(())
    }

    fn backward(&mut self, view: &View, cloud: &GaussianCloud, d_out: &OutputGrads<'_>, grads: &mut GaussianGrads) -> Result<[f64; 6], GpuError> {
        let (n, entries, tiles, tile_vals) = match &self.state {
            Some(s) if s.revision == cloud.revision() && s.view == *view && s.n == cloud.len() => (s.n, s.entries, s.tiles, s.tile_vals),
            _ => return Err(GpuError::StaleForward),
        };
        let npix = view.intrinsics.width as usize * view.intrinsics.height as usize;
        d_out.check(npix).map_err(|(name, got, expected)| GpuError::GradientShape { name, got, expected })?;
        grads.reset_for(cloud);
        if n == 0 {
            return Ok([0.0; 6]);
        }
        let gs = 12 + 3 * cloud.coeffs() as u64;
        self.ensure("d_pix", npix as u64 * 20)?;
        self.ensure("grads", n as u64 * gs * 4)?;
        self.ensure("twists", n as u64 * 24)?;
        self.ensure("twist_out", 32)?;
        let mut d = std::mem::take(&mut self.host);
        d.clear();
        for p in 0..npix {
            d.extend_from_slice(&d_out.color[3 * p..3 * p + 3]);
            d.push(d_out.depth.map_or(0.0, |v| v[p]));
            d.push(d_out.opacity.map_or(0.0, |v| v[p]));
        }
        let mut up = self.write_globals(view, cloud);
        self.queue.write_buffer(self.buf("d_pix"), 0, bytemuck::cast_slice(&d));
        up += d.len() as u64 * 4;
        self.host = d;
        let mut enc = self.device.create_command_encoder(&Default::default());
        if entries > 0 {
            enc.clear_buffer(self.buf("entry_grads"), 0, Some(entries * SGRAD * 4));
        }
        let tile_groups = self.groups("tiles of the image", tiles as u64, 1)?;
        let mut rec = Recorder::default();
        self.dispatch(&mut rec, "raster_backward", None, &["splats", "ranges", tile_vals, "entry_gauss", "final_t", "last", "d_pix", "entry_grads"], tile_groups);
        let gauss_groups = self.groups("gaussians", n as u64, WG as u64)?;
        self.dispatch(&mut rec, "project_backward", None, &["params", "splats", "counts", "offsets", "rank", "entry_grads", "grads", "twists"], gauss_groups);
        let s = self.slot([n as u32, 0, 0, 0]);
        self.dispatch(&mut rec, "twist_reduce", Some(s), &["twists", "twist_out"], 1);
        self.flush(&mut enc, rec);
        up += self.submit(enc);
        let down = self.read_back(&[("grads", n as u64 * gs * 4), ("twist_out", 24)])?;
        let coeffs = cloud.coeffs();
        let gs = gs as usize;
        for i in 0..n {
            let o = 4 * i * gs;
            let f = |k: usize| self.f32_at(o + 4 * k);
            grads.means[i] = [f(0), f(1), f(2)];
            grads.log_scales[i] = [f(3), f(4), f(5)];
            grads.rotations[i] = [f(6), f(7), f(8), f(9)];
            grads.opacity_logits[i] = f(10);
            grads.mask_logits[i] = f(11);
            for k in 0..coeffs {
                grads.sh[i * coeffs + k] = [f(12 + 3 * k), f(13 + 3 * k), f(14 + 3 * k)];
            }
        }
        let t0 = 4 * n * gs;
        let twist = std::array::from_fn(|k| self.f32_at(t0 + 4 * k) as f64);
        self.transfers.backward_up = up;
        self.transfers.backward_down = down;
        Ok(twist)
    }
}
