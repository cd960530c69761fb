//! # motiongs-raster-gpu
//!
//! Will own the wgpu (WGSL compute) implementation of the `motiongs_core::Rasterizer` contract:
//! projection, tile binning with a prefix sum, a radix sort, forward compositing and the
//! backward pass with the pose-twist gradient reduced on the device, with the map resident
//! between calls. Not implemented yet (see the issue tracker); nothing here is usable.
