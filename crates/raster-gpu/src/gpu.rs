//! The device context: adapter, pipelines and bind-group layouts built from the contract's
//! binding table, device buffers by [`BufferId`], a dynamic-offset slot buffer for the
//! per-dispatch blocks, cached bind groups, read-back, and optional per-dispatch timestamps.

use crate::GpuError;
use crate::contract::{Access, BufferId, Globals, Kernel, KernelBuffers, ParamBlock, Storage, UniformBlock, Variant};
use std::collections::HashMap;

/// Slots of one submission.
const SLOTS: u64 = 512;

/// The per-dispatch blocks, whose largest sets the slot stride.
const PER_DISPATCH_BLOCKS: [UniformBlock; 4] = [UniformBlock::Radix, UniformBlock::Scan, UniformBlock::Gaussians, UniformBlock::Entries];

/// Bytes between per-dispatch parameter slots: the largest block rounded up to the device's
/// dynamic uniform offset alignment (`min_uniform_buffer_offset_alignment`: 256 on most
/// adapters, less on some).
fn slot_stride(alignment: u32, largest_block: u64) -> u64 {
    let alignment = u64::from(alignment.max(1));
    largest_block.div_ceil(alignment).max(1) * alignment
}
/// Timestamp queries of one submission (two per dispatch).
const MAX_QUERIES: u32 = 512;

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

/// Whether dispatches are timed with timestamp queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Profiling {
    /// No queries (the default: one compute pass per submission).
    #[default]
    Off,
    /// One compute pass per dispatch with timestamp writes, where the adapter supports them
    /// (`Features::TIMESTAMP_QUERY`); silently off where it does not.
    Timestamps,
}

/// Whether the compositing kernels may use subgroup operations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Subgroups {
    /// Where the adapter has `Features::SUBGROUP` (the default); on a CPU adapter with fixed
    /// subgroups of [`crate::contract::CPU_SUBGROUP_LANES`] lanes, [`Variant::CpuSubgroups`].
    #[default]
    Auto,
    /// Where the adapter has them, but always [`Variant::Subgroups`] (`subgroupAdd`), also on
    /// a CPU adapter (to test those kernels there).
    Generic,
    /// Never: the portable kernels (to test them, or to work around a driver).
    Off,
}

/// How [`crate::GpuRasterizer`] sets up its device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GpuOptions {
    /// Which adapters to consider.
    pub adapter: AdapterChoice,
    /// Per-dispatch timing.
    pub profiling: Profiling,
    /// Subgroup operations.
    pub subgroups: Subgroups,
}

impl Default for GpuOptions {
    fn default() -> Self {
        Self { adapter: AdapterChoice::Primary, profiling: Profiling::Off, subgroups: Subgroups::Auto }
    }
}

/// Device time of one kernel, accumulated over its dispatches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelTime {
    /// The kernel.
    pub kernel: Kernel,
    /// Dispatches timed.
    pub dispatches: u32,
    /// Their device time, milliseconds.
    pub ms: f64,
}

struct Buf {
    buf: wgpu::Buffer,
    cap: u64,
}

/// A queued dispatch: kernel, bind group, dynamic offset of its parameter slot, workgroups.
struct Queued {
    kernel: Kernel,
    group: wgpu::BindGroup,
    offset: Option<u32>,
    groups: u32,
}

/// Dispatches queued for one submission.
#[derive(Default)]
pub(crate) struct Recorder {
    list: Vec<Queued>,
}

/// Bind-group cache key: the kernel and its storage buffers (at most 15).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
struct GroupKey {
    kernel: Kernel,
    buffers: [u8; 15],
}

struct Timing {
    set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    read: wgpu::Buffer,
    period_ns: f32,
    /// Kernels of the queries written since the last read, in order.
    pending: Vec<Kernel>,
    /// Accumulated per kernel, in order of first dispatch.
    totals: Vec<KernelTime>,
}

pub(crate) struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: String,
    pub variant: Variant,
    max_binding: u64,
    max_groups: u32,
    pipes: Vec<wgpu::ComputePipeline>,
    layouts: Vec<wgpu::BindGroupLayout>,
    globals: wgpu::Buffer,
    slots: wgpu::Buffer,
    /// Bytes between parameter slots ([`slot_stride`]).
    slot: u64,
    slot_data: Vec<u8>,
    bufs: Vec<Option<Buf>>,
    groups_cache: HashMap<GroupKey, wgpu::BindGroup>,
    read: Option<Buf>,
    pub staging: Vec<u8>,
    timing: Option<Timing>,
}

fn usage_storage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC
}

impl Gpu {
    pub fn new(options: GpuOptions) -> Result<Self, GpuError> {
        let backends = match options.adapter {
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
            // The adapter's own alignment (lower is better): the parameter slots pack tighter.
            min_uniform_buffer_offset_alignment: alimits.min_uniform_buffer_offset_alignment,
            ..Default::default()
        };
        let timed = options.profiling == Profiling::Timestamps && adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let subgroups = options.subgroups != Subgroups::Off
            && adapter.features().contains(wgpu::Features::SUBGROUP)
            && info.subgroup_min_size >= crate::contract::MIN_SUBGROUP_SIZE;
        let cpu_lanes = info.device_type == wgpu::DeviceType::Cpu
            && info.subgroup_min_size == crate::contract::CPU_SUBGROUP_LANES
            && info.subgroup_max_size == crate::contract::CPU_SUBGROUP_LANES;
        let mut features = wgpu::Features::empty();
        if timed {
            features |= wgpu::Features::TIMESTAMP_QUERY;
        }
        if subgroups {
            features |= wgpu::Features::SUBGROUP;
        }
        let variant = match (subgroups, cpu_lanes && options.subgroups == Subgroups::Auto) {
            (true, true) => Variant::CpuSubgroups,
            (true, false) => Variant::Subgroups,
            (false, _) => Variant::Portable,
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("motiongs"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device { adapter: name.clone(), message: e.to_string() })?;
        let mut pipes = Vec::with_capacity(Kernel::ALL.len());
        let mut layouts = Vec::with_capacity(Kernel::ALL.len());
        for (k, kernel) in Kernel::ALL.into_iter().enumerate() {
            assert_eq!(kernel as usize, k, "Kernel::ALL in discriminant order");
            let layout = bind_group_layout(&device, kernel);
            let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(kernel.name()),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(kernel.name()),
                source: wgpu::ShaderSource::Wgsl(kernel.source(variant).into()),
            });
            pipes.push(device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(kernel.name()),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some("main"),
                // Every kernel writes the workgroup memory it reads before reading it (the parity
                // tests run both variants this way); zeroing it costs the forward, with its 9 KB
                // of tangent staging, ~15% on llvmpipe.
                compilation_options: wgpu::PipelineCompilationOptions { constants: kernel.overrides(), zero_initialize_workgroup_memory: false },
                cache: None,
            }));
            layouts.push(layout);
        }
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("globals"),
            size: size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let largest_block = PER_DISPATCH_BLOCKS.iter().map(|b| b.size()).max().unwrap_or(0);
        let slot = slot_stride(device.limits().min_uniform_buffer_offset_alignment, largest_block);
        let slots = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dispatch parameters"),
            size: slot * SLOTS,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let timing = timed.then(|| {
            let bytes = u64::from(MAX_QUERIES) * 8;
            Timing {
                set: device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("dispatch timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count: MAX_QUERIES,
                }),
                resolve: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamps"),
                    size: bytes,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                read: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamps read"),
                    size: bytes,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                period_ns: queue.get_timestamp_period(),
                pending: Vec::new(),
                totals: Vec::new(),
            }
        });
        Ok(Self {
            device,
            queue,
            adapter: name,
            variant,
            max_binding: limits.max_storage_buffer_binding_size.min(limits.max_buffer_size),
            max_groups: limits.max_compute_workgroups_per_dimension,
            pipes,
            layouts,
            globals,
            slots,
            slot,
            slot_data: Vec::new(),
            bufs: (0..BufferId::COUNT).map(|_| None).collect(),
            groups_cache: HashMap::new(),
            read: None,
            staging: Vec::new(),
            timing,
        })
    }

    /// Lowers the per-buffer limit.
    pub fn limit_buffer_bytes(&mut self, bytes: u64) {
        self.max_binding = self.max_binding.min(bytes);
    }

    /// Makes `id` hold at least `bytes`; `true` when it was (re)allocated (contents lost).
    pub fn ensure(&mut self, id: BufferId, bytes: u64) -> Result<bool, GpuError> {
        let bytes = bytes.max(16).next_multiple_of(16);
        if bytes > self.max_binding {
            return Err(GpuError::TooLarge { what: id.label(), needed: bytes, limit: self.max_binding, adapter: self.adapter.clone() });
        }
        let slot = &mut self.bufs[id as usize];
        if slot.as_ref().is_some_and(|b| b.cap >= bytes) {
            return Ok(false);
        }
        let cap = (bytes + bytes / 4).next_multiple_of(16).min(self.max_binding);
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor { label: Some(id.label()), size: cap, usage: usage_storage(), mapped_at_creation: false });
        *slot = Some(Buf { buf, cap });
        // Bind groups naming the old buffer are stale.
        self.groups_cache.retain(|k, _| !k.buffers.contains(&(id as u8)));
        Ok(true)
    }

    pub fn buf(&self, id: BufferId) -> &wgpu::Buffer {
        match &self.bufs[id as usize] {
            Some(b) => &b.buf,
            None => panic!("buffer {} used before it was sized", id.label()),
        }
    }

    pub fn groups(&self, what: &'static str, n: u64, per: u64) -> Result<u32, GpuError> {
        let g = n.div_ceil(per).max(1);
        if g > u64::from(self.max_groups) {
            return Err(GpuError::TooLarge { what, needed: g, limit: u64::from(self.max_groups), adapter: self.adapter.clone() });
        }
        Ok(g as u32)
    }

    pub fn write_globals(&self, globals: &Globals) -> u64 {
        self.queue.write_buffer(&self.globals, 0, bytemuck::bytes_of(globals));
        size_of::<Globals>() as u64
    }

    /// A new per-dispatch parameter slot holding `p`; its byte offset.
    fn slot<P: ParamBlock>(&mut self, p: &P) -> u32 {
        let off = self.slot_data.len() as u64;
        assert!(off / self.slot < SLOTS, "parameter slots of one submission");
        assert!(size_of::<P>() as u64 <= self.slot, "{} is in PER_DISPATCH_BLOCKS", P::BLOCK.struct_name());
        self.slot_data.extend_from_slice(bytemuck::bytes_of(p));
        self.slot_data.resize((off + self.slot) as usize, 0);
        off as u32
    }

    fn group(&mut self, kernel: Kernel, buffers: &[BufferId]) -> wgpu::BindGroup {
        let table = kernel.bindings();
        assert_eq!(buffers.len(), table.storage.len(), "{}: buffers for bindings {:?}", kernel.name(), table.storage);
        let mut key = GroupKey { kernel, buffers: [u8::MAX; 15] };
        for (k, b) in buffers.iter().enumerate() {
            key.buffers[k] = *b as u8;
        }
        if let Some(g) = self.groups_cache.get(&key) {
            return g.clone();
        }
        let first = match table.uniform {
            UniformBlock::Globals => self.globals.as_entire_binding(),
            block => wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: &self.slots, offset: 0, size: wgpu::BufferSize::new(block.size()) }),
        };
        let mut entries = Vec::with_capacity(1 + buffers.len());
        entries.push(wgpu::BindGroupEntry { binding: 0, resource: first });
        for (k, b) in buffers.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry { binding: k as u32 + 1, resource: self.buf(*b).as_entire_binding() });
        }
        let group = self.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(kernel.name()), layout: &self.layouts[kernel as usize], entries: &entries });
        self.groups_cache.insert(key, group.clone());
        group
    }

    /// Queues `kernel` (whose uniform is [`Globals`]) on `buffers`.
    pub fn dispatch<B: KernelBuffers>(&mut self, rec: &mut Recorder, kernel: Kernel, buffers: &B, groups: u32) {
        assert!(B::KERNELS.contains(&kernel), "{}: not its buffers", kernel.name());
        assert_eq!(B::BINDINGS.uniform, UniformBlock::Globals, "{} takes a parameter block", kernel.name());
        let group = self.group(kernel, buffers.ids().as_ref());
        rec.list.push(Queued { kernel, group, offset: None, groups });
    }

    /// Queues `kernel` with its parameter block `params` on `buffers`.
    pub fn dispatch_with<P: ParamBlock, B: KernelBuffers>(&mut self, rec: &mut Recorder, kernel: Kernel, params: &P, buffers: &B, groups: u32) {
        assert!(B::KERNELS.contains(&kernel), "{}: not its buffers", kernel.name());
        assert_eq!(B::BINDINGS.uniform, P::BLOCK, "{}: parameter block", kernel.name());
        let offset = self.slot(params);
        let group = self.group(kernel, buffers.ids().as_ref());
        rec.list.push(Queued { kernel, group, offset: Some(offset), groups });
    }

    /// Records the queued dispatches into `enc`: one compute pass (wgpu orders the
    /// dispatches), or one timed pass each when profiling.
    pub fn flush(&mut self, enc: &mut wgpu::CommandEncoder, rec: Recorder) {
        let Some(timing) = self.timing.as_mut() else {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("motiongs"), timestamp_writes: None });
            for q in &rec.list {
                pass.set_pipeline(&self.pipes[q.kernel as usize]);
                pass.set_bind_group(0, &q.group, q.offset.as_slice());
                pass.dispatch_workgroups(q.groups, 1, 1);
            }
            return;
        };
        for q in &rec.list {
            let n = timing.pending.len() as u32 * 2;
            let writes = (n + 2 <= MAX_QUERIES).then(|| wgpu::ComputePassTimestampWrites {
                query_set: &timing.set,
                beginning_of_pass_write_index: Some(n),
                end_of_pass_write_index: Some(n + 1),
            });
            if writes.is_some() {
                timing.pending.push(q.kernel);
            }
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(q.kernel.name()), timestamp_writes: writes });
            pass.set_pipeline(&self.pipes[q.kernel as usize]);
            pass.set_bind_group(0, &q.group, q.offset.as_slice());
            pass.dispatch_workgroups(q.groups, 1, 1);
        }
    }

    /// Uploads the parameter slots and submits `enc`; the bytes uploaded.
    pub fn submit(&mut self, mut enc: wgpu::CommandEncoder) -> Result<u64, GpuError> {
        let up = self.slot_data.len() as u64;
        if !self.slot_data.is_empty() {
            self.queue.write_buffer(&self.slots, 0, &self.slot_data);
            self.slot_data.clear();
        }
        let timed = self.timing.as_ref().is_some_and(|t| !t.pending.is_empty());
        if let Some(t) = self.timing.as_ref().filter(|_| timed) {
            let n = t.pending.len() as u32 * 2;
            enc.resolve_query_set(&t.set, 0..n, &t.resolve, 0);
            enc.copy_buffer_to_buffer(&t.resolve, 0, &t.read, 0, u64::from(n) * 8);
        }
        self.queue.submit([enc.finish()]);
        if timed {
            self.collect_timestamps()?;
        }
        Ok(up)
    }

    fn collect_timestamps(&mut self) -> Result<(), GpuError> {
        let t = self.timing.as_mut().expect("profiling");
        let bytes = t.pending.len() as u64 * 16;
        let (tx, rx) = std::sync::mpsc::channel();
        t.read.slice(..bytes).map_async(wgpu::MapMode::Read, move |r| {
            // The receiver waits below; a send can only fail once it is gone, which it is not.
            tx.send(r).expect("receiver alive");
        });
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Runtime(e.to_string()))?;
        rx.recv().map_err(|e| GpuError::Runtime(e.to_string()))?.map_err(|e| GpuError::Runtime(e.to_string()))?;
        {
            let view = t.read.slice(..bytes).get_mapped_range().map_err(|e| GpuError::Runtime(e.to_string()))?;
            let stamps: &[u64] = bytemuck::cast_slice(&view);
            for (k, kernel) in t.pending.iter().enumerate() {
                let ms = stamps[2 * k + 1].saturating_sub(stamps[2 * k]) as f64 * f64::from(t.period_ns) * 1e-6;
                match t.totals.iter_mut().find(|e| e.kernel == *kernel) {
                    Some(e) => {
                        e.dispatches += 1;
                        e.ms += ms;
                    }
                    None => t.totals.push(KernelTime { kernel: *kernel, dispatches: 1, ms }),
                }
            }
        }
        t.read.unmap();
        t.pending.clear();
        Ok(())
    }

    /// Per-kernel device time accumulated since the last call (empty without profiling), and
    /// resets it.
    pub fn take_timings(&mut self) -> Vec<KernelTime> {
        match self.timing.as_mut() {
            Some(t) => std::mem::take(&mut t.totals),
            None => Vec::new(),
        }
    }

    /// Copies `(buffer, bytes)` to a mappable buffer and reads them into `self.staging`
    /// (concatenated, each part padded to 4 bytes); the bytes read.
    pub fn read_back(&mut self, parts: &[(BufferId, u64)]) -> Result<u64, GpuError> {
        let total: u64 = parts.iter().map(|(_, b)| b.next_multiple_of(4)).sum::<u64>().max(4);
        if self.read.as_ref().is_none_or(|b| b.cap < total) {
            let cap = (total + total / 4).next_multiple_of(4);
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("read back"),
                size: cap,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.read = Some(Buf { buf, cap });
        }
        let read = &self.read.as_ref().expect("allocated").buf;
        let mut enc = self.device.create_command_encoder(&Default::default());
        let mut off = 0;
        for (id, bytes) in parts {
            if *bytes > 0 {
                enc.copy_buffer_to_buffer(self.buf(*id), 0, read, off, *bytes);
            }
            off += bytes.next_multiple_of(4);
        }
        self.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        read.slice(..total).map_async(wgpu::MapMode::Read, move |r| {
            // The receiver waits below; a send can only fail once it is gone, which it is not.
            tx.send(r).expect("receiver alive");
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

    /// The `f32` at `byte` of the last read-back.
    pub fn f32_at(&self, byte: usize) -> f32 {
        f32::from_le_bytes(self.staging[byte..byte + 4].try_into().expect("4 bytes"))
    }

    /// The record (a [`crate::contract::WgslRecord`] such as `ParamHead`) at `byte` of the
    /// last read-back.
    pub fn record_at<T: bytemuck::Pod>(&self, byte: usize) -> T {
        bytemuck::pod_read_unaligned(&self.staging[byte..byte + size_of::<T>()])
    }

    /// The `u32` at `byte` of the last read-back.
    pub fn u32_at(&self, byte: usize) -> u32 {
        u32::from_le_bytes(self.staging[byte..byte + 4].try_into().expect("4 bytes"))
    }
}

/// The bind-group layout of `kernel`, from its binding table.
fn bind_group_layout(device: &wgpu::Device, kernel: Kernel) -> wgpu::BindGroupLayout {
    let table = kernel.bindings();
    let mut entries = Vec::with_capacity(1 + table.storage.len());
    entries.push(wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: table.uniform != UniformBlock::Globals,
            min_binding_size: wgpu::BufferSize::new(table.uniform.size()),
        },
        count: None,
    });
    for (k, Storage { access, .. }) in table.storage.iter().enumerate() {
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: k as u32 + 1,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: *access == Access::Read },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        });
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(kernel.name()), entries: &entries })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_slots_hold_the_largest_block_at_the_devices_alignment() {
        // (alignment, largest block, stride)
        let cases = [(256, 48, 256), (64, 48, 64), (32, 48, 64), (16, 48, 48), (256, 300, 512), (0, 20, 20), (256, 0, 256)];
        let got: Vec<(u32, u64, u64)> = cases.iter().map(|&(a, b, _)| (a, b, slot_stride(a, b))).collect();
        assert_eq!(got, cases.to_vec());
    }

    #[test]
    fn every_per_dispatch_block_sets_the_slot_stride() {
        // A new block is added here (the match is exhaustive) and to PER_DISPATCH_BLOCKS.
        let per_dispatch = |b: UniformBlock| match b {
            UniformBlock::Globals => false,
            UniformBlock::Radix | UniformBlock::Scan | UniformBlock::Gaussians | UniformBlock::Entries => true,
        };
        let all = [UniformBlock::Globals, UniformBlock::Radix, UniformBlock::Scan, UniformBlock::Gaussians, UniformBlock::Entries];
        let expected: Vec<UniformBlock> = all.into_iter().filter(|&b| per_dispatch(b)).collect();
        assert_eq!(PER_DISPATCH_BLOCKS.to_vec(), expected);
    }
}
