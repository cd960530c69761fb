//! Device prefix sum and stable radix sort, the two primitives of the tile binning.
//!
//! - **Exclusive prefix sum** of `u32` in place, three kernels: `scan_block` (each workgroup
//!   scans [`SCAN_BLOCK`] values and writes its total), `scan_sums` (one workgroup scans the
//!   totals with a running carry and writes the grand total), `scan_add`.
//! - **Stable LSD radix sort** of `(key, value)` pairs on the low `bits` bits of the keys,
//!   [`RADIX_BITS`] per pass: `radix_count` (per block of [`RADIX_BLOCK`] keys, a digit
//!   histogram, stored digit-major so that its prefix sum gives every block's first slot per
//!   digit), the prefix sum, `radix_scatter` (each block moves its keys in order). Equal keys
//!   keep their order, which the rasterizer relies on (ties in depth keep the index order).
//!
//! [`GpuSorter`] runs them on their own for tests and embedders.

use crate::contract::{
    BufferId, Kernel, RADIX_BITS, RADIX_BLOCK, RADIX_WORKGROUP, RadixCountBuffers, RadixParams, RadixScatterBuffers, SCAN_BLOCK, ScanAddBuffers, ScanBlockBuffers,
    ScanParams, ScanSumsBuffers,
};
use crate::gpu::{Gpu, GpuOptions, Recorder};
use crate::GpuError;

/// Queues the exclusive prefix sum of `len` u32 of `data` in place; the total lands in
/// `Total[total_index]`.
pub(crate) fn scan(gpu: &mut Gpu, rec: &mut Recorder, data: BufferId, len: u64, total_index: u32) -> Result<(), GpuError> {
    let blocks = gpu.groups("prefix sum", len, u64::from(SCAN_BLOCK))?;
    gpu.ensure(BufferId::Sums, u64::from(blocks) * 4)?;
    let len32 = u32::try_from(len).map_err(|_| too_many(gpu, "prefix sum", len))?;
    let block = ScanParams { len: len32, ..Default::default() };
    let sums = ScanParams { len: blocks, total_index, ..Default::default() };
    gpu.dispatch_with(rec, Kernel::ScanBlock, &block, &ScanBlockBuffers { data, sums: BufferId::Sums }, blocks);
    gpu.dispatch_with(rec, Kernel::ScanSums, &sums, &ScanSumsBuffers { sums: BufferId::Sums, total: BufferId::Total }, 1);
    gpu.dispatch_with(rec, Kernel::ScanAdd, &block, &ScanAddBuffers { data, sums: BufferId::Sums }, blocks);
    Ok(())
}

/// Queues the stable radix sort of `n` keys (and values) on their low `bits` bits (rounded up
/// to whole [`RADIX_BITS`] digits) between the
/// buffer pairs `keys[0]/keys[1]`, `vals[0]/vals[1]`, starting from index 0; returns the index
/// of the pair that holds the result.
pub(crate) fn radix_sort(
    gpu: &mut Gpu,
    rec: &mut Recorder,
    keys: [BufferId; 2],
    vals: [BufferId; 2],
    n: u64,
    bits: u32,
) -> Result<usize, GpuError> {
    let blocks = n.div_ceil(u64::from(RADIX_BLOCK)).max(1);
    gpu.ensure(BufferId::Hist, (1 << RADIX_BITS) * blocks * 4)?;
    let groups = gpu.groups("radix sort", blocks, u64::from(RADIX_WORKGROUP))?;
    let n32 = u32::try_from(n).map_err(|_| too_many(gpu, "radix sort", n))?;
    let mut cur = 0;
    for pass in 0..bits.div_ceil(RADIX_BITS) {
        let p = RadixParams { keys: n32, shift: RADIX_BITS * pass, blocks: blocks as u32, ..Default::default() };
        gpu.dispatch_with(rec, Kernel::RadixCount, &p, &RadixCountBuffers { keys: keys[cur], hist: BufferId::Hist }, groups);
        scan(gpu, rec, BufferId::Hist, (1 << RADIX_BITS) * blocks, 1)?;
        let scatter = RadixScatterBuffers { keys_in: keys[cur], vals_in: vals[cur], hist: BufferId::Hist, keys_out: keys[1 - cur], vals_out: vals[1 - cur] };
        gpu.dispatch_with(rec, Kernel::RadixScatter, &p, &scatter, groups);
        cur = 1 - cur;
    }
    Ok(cur)
}

fn too_many(gpu: &Gpu, what: &'static str, n: u64) -> GpuError {
    GpuError::TooLarge { what, needed: n, limit: u64::from(u32::MAX), adapter: gpu.adapter.clone() }
}

/// The device prefix sum and radix sort on their own (the rasterizer's primitives).
///
/// ```no_run
/// let mut sorter = motiongs_raster_gpu::GpuSorter::new()?;
/// let (keys, vals) = sorter.sort_pairs(&[3, 1, 2], &[0, 1, 2], 32)?;
/// assert_eq!((keys, vals), (vec![1, 2, 3], vec![1, 2, 0]));
/// # Ok::<(), motiongs_raster_gpu::GpuError>(())
/// ```
pub struct GpuSorter {
    gpu: Gpu,
}

impl std::fmt::Debug for GpuSorter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuSorter").field("adapter", &self.gpu.adapter).finish()
    }
}

impl GpuSorter {
    /// On the first primary adapter.
    pub fn new() -> Result<Self, GpuError> {
        Ok(Self { gpu: Gpu::new(GpuOptions::default())? })
    }

    /// The adapter's name and backend.
    pub fn adapter(&self) -> &str {
        &self.gpu.adapter
    }

    fn upload(&mut self, id: BufferId, data: &[u32]) -> Result<(), GpuError> {
        self.gpu.ensure(id, data.len() as u64 * 4)?;
        if !data.is_empty() {
            self.gpu.queue.write_buffer(self.gpu.buf(id), 0, bytemuck::cast_slice(data));
        }
        Ok(())
    }

    fn read_u32s(&mut self, parts: &[(BufferId, usize)]) -> Result<Vec<Vec<u32>>, GpuError> {
        let bytes: Vec<(BufferId, u64)> = parts.iter().map(|&(id, n)| (id, n as u64 * 4)).collect();
        self.gpu.read_back(&bytes)?;
        let mut at = 0;
        Ok(parts
            .iter()
            .map(|&(_, n)| {
                let v = (0..n).map(|k| self.gpu.u32_at(at + 4 * k)).collect();
                at += (n * 4).next_multiple_of(4);
                v
            })
            .collect())
    }

    /// The exclusive prefix sum of `values` and their total (wrapping on overflow, as `u32`
    /// adds on the device do).
    pub fn exclusive_scan(&mut self, values: &[u32]) -> Result<(Vec<u32>, u32), GpuError> {
        self.upload(BufferId::Offsets, values)?;
        self.gpu.ensure(BufferId::Total, 16)?;
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        enc.clear_buffer(self.gpu.buf(BufferId::Total), 0, None);
        let mut rec = Recorder::default();
        if !values.is_empty() {
            scan(&mut self.gpu, &mut rec, BufferId::Offsets, values.len() as u64, 0)?;
        }
        self.gpu.flush(&mut enc, rec);
        self.gpu.submit(enc)?;
        let mut out = self.read_u32s(&[(BufferId::Offsets, values.len()), (BufferId::Total, 1)])?;
        let total = out[1][0];
        Ok((out.swap_remove(0), total))
    }

    /// `(keys, values)` sorted stably by the low `bits` bits of the keys (1..=32), rounded up
    /// to whole [`RADIX_BITS`]-bit digits (`bits = 12` sorts on the low 16).
    pub fn sort_pairs(&mut self, keys: &[u32], values: &[u32], bits: u32) -> Result<(Vec<u32>, Vec<u32>), GpuError> {
        assert_eq!(keys.len(), values.len(), "one value per key");
        assert!((1..=32).contains(&bits), "sort bits in 1..=32, got {bits}");
        let n = keys.len();
        if n == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        let (k, v) = ([BufferId::DepthKeys0, BufferId::DepthKeys1], [BufferId::DepthVals0, BufferId::DepthVals1]);
        self.upload(k[0], keys)?;
        self.upload(v[0], values)?;
        self.gpu.ensure(k[1], n as u64 * 4)?;
        self.gpu.ensure(v[1], n as u64 * 4)?;
        self.gpu.ensure(BufferId::Total, 16)?;
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        let mut rec = Recorder::default();
        let r = radix_sort(&mut self.gpu, &mut rec, k, v, n as u64, bits)?;
        self.gpu.flush(&mut enc, rec);
        self.gpu.submit(enc)?;
        let mut out = self.read_u32s(&[(k[r], n), (v[r], n)])?;
        let vals = out.pop().expect("two parts");
        let keys = out.pop().expect("two parts");
        Ok((keys, vals))
    }
}
