//! The host-kernel contract, stated once on the Rust side.
//!
//! - **Blocks**: every uniform block is a `#[repr(C)]` [`Pod`] struct declared with
//!   `wgsl_struct!`, which also records each member's WGSL type and Rust offset; the WGSL
//!   declaration is generated from that list ([`prelude`]) and a test (`tests/contract.rs`)
//!   holds naga's layout of the generated struct (member offsets, size) to the Rust one.
//! - **Constants**: the rasterization rules of `motiongs_core::raster::rules` and the buffer
//!   layouts below (floats per splat, per screen-space gradient, per Gaussian before its SH)
//!   are written into the generated prelude: no number is restated in WGSL.
//! - **Kernels and bindings**: [`Kernel`] lists the entry points; [`Kernel::bindings`] is the
//!   one declarative table of each kernel's bind group (binding 0 a uniform block, then storage
//!   buffers with their access). The host builds the bind-group layouts from it, dispatches
//!   check the buffer count against it, and the contract test compares it with naga's
//!   reflection of the kernel.
//! - **Buffers**: device buffers are named by [`BufferId`], not strings.

use bytemuck::{Pod, Zeroable};
use motiongs_core::raster::rules;
use std::fmt::Write as _;

/// One member of a WGSL-facing struct: its name, WGSL type and byte offset on the Rust side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Member {
    /// Field name (the same on both sides).
    pub name: &'static str,
    /// WGSL type, for example `vec4<f32>`.
    pub wgsl: &'static str,
    /// `offset_of!` in the Rust struct.
    pub offset: usize,
}

/// A `#[repr(C)]` block that kernels read as a WGSL struct of the same name.
pub trait WgslStruct: Pod {
    /// Struct name on both sides.
    const NAME: &'static str;
    /// Members in declaration order.
    const MEMBERS: &'static [Member];
}

macro_rules! wgsl_struct {
    ($(#[$meta:meta])* $name:ident { $($(#[$fmeta:meta])* $field:ident : $rty:ty => $wty:literal),* $(,)? }) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: $rty,)*
        }
        impl WgslStruct for $name {
            const NAME: &'static str = stringify!($name);
            const MEMBERS: &'static [Member] =
                &[$(Member { name: stringify!($field), wgsl: $wty, offset: std::mem::offset_of!($name, $field) }),*];
        }
    };
}

wgsl_struct! {
    /// View, camera and compositing rules of the current render (one uniform for every kernel,
    /// `var<uniform> g: Globals`).
    Globals {
        /// Row 0 of the rotation of `camera_from_world`; `w`: its translation x.
        camera_from_world_row0: [f32; 4] => "vec4<f32>",
        /// Row 1; `w`: translation y.
        camera_from_world_row1: [f32; 4] => "vec4<f32>",
        /// Row 2; `w`: translation z.
        camera_from_world_row2: [f32; 4] => "vec4<f32>",
        /// The camera centre in the world, metres.
        camera_centre: [f32; 3] => "vec3<f32>",
        /// Gaussians nearer than this (camera z, metres) are culled.
        near_plane: f32 => "f32",
        /// Focal length x, pixels.
        fx: f32 => "f32",
        /// Focal length y, pixels.
        fy: f32 => "f32",
        /// Principal point x, pixels.
        cx: f32 => "f32",
        /// Principal point y, pixels.
        cy: f32 => "f32",
        /// `rules::jacobian_limits`: `x_lo, x_hi, y_lo, y_hi` of `x/z`, `y/z`.
        jacobian_limits: [f32; 4] => "vec4<f32>",
        /// Alpha clamp (`rules::ALPHA_MAX`, or `rules::SMOOTH_ALPHA_MAX` for the smooth cutoff).
        alpha_max: f32 => "f32",
        /// Alpha skip threshold (0 for the smooth cutoff).
        alpha_min: f32 => "f32",
        /// Transmittance stop (0 for the smooth cutoff).
        t_min: f32 => "f32",
        /// Transmittance above which a contribution makes a Gaussian visible.
        visibility_transmittance: f32 => "f32",
        /// Background colour composited behind the splats.
        background: [f32; 3] => "vec3<f32>",
        /// The compact mask's threshold on `sigmoid(mask_logit)`.
        mask_threshold: f32 => "f32",
        /// Image width, pixels.
        width: u32 => "u32",
        /// Image height, pixels.
        height: u32 => "u32",
        /// Tiles across.
        tiles_x: u32 => "u32",
        /// Tiles down.
        tiles_y: u32 => "u32",
        /// Gaussians of the cloud.
        gaussians: u32 => "u32",
        /// SH coefficients per colour channel.
        sh_coeffs: u32 => "u32",
        /// [`Flag`]: the cloud has mask logits.
        has_mask: u32 => "u32",
        /// [`Flag`]: the smooth cutoff (no box, clamp, skip or stop).
        smooth_cutoff: u32 => "u32",
        /// [`Flag`]: the backward computes the pose twist only (no parameter gradients).
        pose_only: u32 => "u32",
        /// Padding to the uniform alignment.
        pad0: u32 => "u32",
        /// Padding.
        pad1: u32 => "u32",
        /// Padding.
        pad2: u32 => "u32",
    }
}

/// A yes/no of a uniform block (`u32` on the device).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Flag {
    /// 0.
    Off = 0,
    /// 1.
    On = 1,
}

impl Flag {
    /// `On` when `on`.
    pub fn from_bool(on: bool) -> u32 {
        if on { Flag::On as u32 } else { Flag::Off as u32 }
    }
}

wgsl_struct! {
    /// One pass of the radix sort (`radix_count`, `radix_scatter`).
    RadixParams {
        /// Keys to sort.
        keys: u32 => "u32",
        /// Bit shift of this pass's digit.
        shift: u32 => "u32",
        /// Blocks of [`RADIX_BLOCK`] keys.
        blocks: u32 => "u32",
        /// Padding.
        pad0: u32 => "u32",
    }
}

wgsl_struct! {
    /// The exclusive prefix sum (`scan_block`, `scan_sums`, `scan_add`).
    ScanParams {
        /// Values to scan (`scan_block`, `scan_add`) or block totals (`scan_sums`).
        len: u32 => "u32",
        /// Where `scan_sums` writes the grand total in its `total` buffer.
        total_index: u32 => "u32",
        /// Padding.
        pad0: u32 => "u32",
        /// Padding.
        pad1: u32 => "u32",
    }
}

wgsl_struct! {
    /// Kernels over the Gaussians in depth order (`gather_counts`, `emit_entries`) and the
    /// twist reduction.
    GaussianParams {
        /// Gaussians.
        gaussians: u32 => "u32",
        /// Tiles across (`emit_entries`).
        tiles_x: u32 => "u32",
        /// Padding.
        pad0: u32 => "u32",
        /// Padding.
        pad1: u32 => "u32",
    }
}

wgsl_struct! {
    /// Kernels over the tile-list entries (`tile_ranges`).
    EntryParams {
        /// Tile-list entries.
        entries: u32 => "u32",
        /// Padding.
        pad0: u32 => "u32",
        /// Padding.
        pad1: u32 => "u32",
        /// Padding.
        pad2: u32 => "u32",
    }
}

/// Pixels of a tile column each invocation of the compositing forward carries
/// ([`Kernel::pixel_rows`]): a tile is `TILE * TILE / rows` invocations, and a staged splat
/// read once serves `rows` pixels. Chosen per kernel on llvmpipe (BENCHMARKS.md, "wgpu on
/// llvmpipe: four to eight pixels per invocation"): the forward is fastest at 8, the backward
/// at 4, the forward with pose Jacobians (ten vec4 of state a pixel) at 1.
pub const PIXEL_ROWS_FORWARD: u32 = 8;
/// Pixels per invocation of the compositing backward (see [`PIXEL_ROWS_FORWARD`]).
pub const PIXEL_ROWS_BACKWARD: u32 = 4;
/// Pixels per invocation of the forward with pose Jacobians (see [`PIXEL_ROWS_FORWARD`]).
pub const PIXEL_ROWS_JACOBIAN: u32 = 1;

// A tile's invocations must still cover the staging of a forward batch (32 splats, one each)
// and the fold of the row and column masks (2 x TILE).
const fn pixel_rows_fit(rows: u32) -> bool {
    rules::TILE.is_multiple_of(rows) && rules::TILE * rules::TILE / rows >= 32 && rules::TILE * rules::TILE / rows >= 2 * rules::TILE
}
const _: () = assert!(pixel_rows_fit(PIXEL_ROWS_FORWARD) && pixel_rows_fit(PIXEL_ROWS_BACKWARD) && pixel_rows_fit(PIXEL_ROWS_JACOBIAN));

/// Invocations of the 1-D kernels (one per Gaussian, entry or value).
pub const WORKGROUP: u32 = 256;
/// Consecutive values each invocation of the prefix sum's `scan_block` and `scan_add` takes.
pub const SCAN_ITEMS: u32 = 4;
/// Values per block of the prefix sum (one workgroup of `scan_block`).
pub const SCAN_BLOCK: u32 = WORKGROUP * SCAN_ITEMS;
/// Keys per block of the radix sort (one invocation counts and scatters one block).
pub const RADIX_BLOCK: u32 = 1024;
/// Invocations of the radix kernels' workgroups.
pub const RADIX_WORKGROUP: u32 = 64;
/// The smallest subgroup the [`Variant::Subgroups`] kernels work with (their workgroup memory
/// has a slot per subgroup of a tile).
pub const MIN_SUBGROUP_SIZE: u32 = 8;
/// Bits of a radix digit.
pub const RADIX_BITS: u32 = 8;
/// A record the kernels read from and write to a flat `f32` array at fixed word offsets (flat
/// arrays give them vector loads and stores; see `common.wgsl`): a `#[repr(C)]` [`Pod`] struct
/// of 4-byte scalars and arrays of them, declared once with `wgsl_record!`. The generated
/// prelude holds its length in words and each field's word offset, `PREFIX_FIELD`, so no
/// kernel restates a position; the host packs and unpacks the struct itself.
pub trait WgslRecord: Pod {
    /// The prefix of the field constants (`SPLAT` gives `SPLAT_RADIUS`, ...).
    const PREFIX: &'static str;
    /// The constant of the length in words.
    const LENGTH_NAME: &'static str;
    /// Fields in declaration order: name (upper case) and word offset.
    const FIELDS: &'static [(&'static str, u32)];
    /// Words of the record.
    const WORDS: u32 = (size_of::<Self>() / 4) as u32;
}

macro_rules! wgsl_record {
    ($(#[$meta:meta])* $name:ident as $prefix:literal, length $length:literal { $($(#[$fmeta:meta])* $field:ident : $rty:ty => $upper:literal),* $(,)? }) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: $rty,)*
        }
        impl WgslRecord for $name {
            const PREFIX: &'static str = $prefix;
            const LENGTH_NAME: &'static str = $length;
            const FIELDS: &'static [(&'static str, u32)] = &[$(($upper, (std::mem::offset_of!($name, $field) / 4) as u32)),*];
        }
        const _: () = assert!(align_of::<$name>() == 4 && size_of::<$name>().is_multiple_of(4), "a record of 4-byte words");
    };
}

wgsl_record! {
    /// A Gaussian's parameters before its SH coefficients (its gradient record has the same
    /// head), as `upload_cloud` packs them and `gaussian.wgsl` reads them.
    ParamHead as "PARAM", length "PARAM_HEAD" {
        /// World position.
        mean: [f32; 3] => "MEAN",
        /// Log standard deviations.
        log_scales: [f32; 3] => "LOG_SCALES",
        /// Quaternion `w x y z`, unnormalised.
        rotation: [f32; 4] => "ROTATION",
        /// Opacity before its sigmoid.
        opacity_logit: f32 => "OPACITY_LOGIT",
        /// Compact-mask logit (0 without a mask).
        mask_logit: f32 => "MASK_LOGIT",
    }
}

wgsl_record! {
    /// A projected splat (`project.wgsl` stores it as four vec4 in this order; the box is the
    /// last, as i32 bit patterns).
    SplatRecord as "SPLAT", length "SPLAT" {
        /// Pixel position.
        uv: [f32; 2] => "UV",
        /// Conic `A B C` of the inverse 2-D covariance.
        conic: [f32; 3] => "CONIC",
        /// Opacity (mask applied).
        opacity: f32 => "OPACITY",
        /// Colour.
        color: [f32; 3] => "COLOR",
        /// Camera depth, metres.
        depth: f32 => "DEPTH",
        /// Screen radius, pixels.
        radius: f32 => "RADIUS",
        /// 1.0 when projected.
        valid: f32 => "VALID",
        /// Pixel box `x_min x_max y_min y_max`.
        bbox: [i32; 4] => "BOX",
    }
}
// project.wgsl stores the box as one vec4, the compositing kernels load it as one.
const _: () = assert!(std::mem::offset_of!(SplatRecord, bbox).is_multiple_of(16) && size_of::<SplatRecord>().is_multiple_of(16));

wgsl_record! {
    /// A splat's screen-space gradient (the compositing backward stores it as vec2s).
    SplatGradRecord as "SGRAD", length "SGRAD" {
        /// d / d pixel position.
        d_uv: [f32; 2] => "UV",
        /// d / d conic `A B C`.
        d_conic: [f32; 3] => "CONIC",
        /// d / d opacity.
        d_opacity: f32 => "OPACITY",
        /// d / d colour.
        d_color: [f32; 3] => "COLOR",
        /// d / d depth.
        d_depth: f32 => "DEPTH",
    }
}
const _: () = assert!(SGRAD.is_multiple_of(2));

/// Floats per projected splat ([`SplatRecord`]).
pub const SPLAT: u32 = SplatRecord::WORDS;
/// Floats of a splat's screen-space gradient ([`SplatGradRecord`]).
pub const SGRAD: u32 = SplatGradRecord::WORDS;
/// Floats of a Gaussian before its SH coefficients, parameters and gradients ([`ParamHead`]).
pub const PARAM_HEAD: u32 = ParamHead::WORDS;
/// Floats per pixel of the composited outputs and their gradients: r g b, depth, opacity.
pub const PIXEL: u32 = 5;
/// Rows of a splat's pose tangent (d / d tau of u, v, conic A B C, r g b, depth).
pub const TANGENT_ROWS: u32 = 9;
/// Rows of the tangent: mean u.
pub const TANGENT_MEAN_U: u32 = 0;
/// Mean v.
pub const TANGENT_MEAN_V: u32 = 1;
/// Conic A.
pub const TANGENT_CONIC_A: u32 = 2;
/// Conic B.
pub const TANGENT_CONIC_B: u32 = 3;
/// Conic C.
pub const TANGENT_CONIC_C: u32 = 4;
/// Colour r (g, b follow).
pub const TANGENT_COLOR: u32 = 5;
/// Depth.
pub const TANGENT_DEPTH: u32 = 8;
/// vec4s of a splat's tangent: two a row (twist components 0..3, then 4, 5 and two unused).
pub const TANGENT_VECS: u32 = 2 * TANGENT_ROWS;
/// Unused component of row 0 that flags a tangent with non-zero colour rows (1.0).
pub const TANGENT_COLOR_FLAG_SLOT: u32 = 6;
/// Floats per pixel of the pose Jacobian: d colour r, g, b, d depth, d final transmittance,
/// 6 twist components each.
pub const JACOBIAN_FLOATS: u32 = 5 * TWIST;
/// Floats of the pose twist `(rho, theta)`.
pub const TWIST: u32 = 6;

/// Device buffers. Sizes are set per call (grown, never shrunk).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum BufferId {
    /// Gaussian parameters, [`PARAM_HEAD`] `+ 3 * sh_coeffs` floats each.
    Params,
    /// Projected splats, [`SPLAT`] floats each.
    Splats,
    /// Tiles each Gaussian touches.
    Counts,
    /// Tile rectangle of each Gaussian.
    Rects,
    /// Depth keys (ping).
    DepthKeys0,
    /// Depth keys (pong).
    DepthKeys1,
    /// Gaussian indices in depth order (ping).
    DepthVals0,
    /// Gaussian indices in depth order (pong).
    DepthVals1,
    /// First entry of each Gaussian in depth order.
    Offsets,
    /// Depth rank of each Gaussian.
    Rank,
    /// Screen radius of each Gaussian.
    Radii,
    /// Visibility flag of each Gaussian.
    Visible,
    /// Totals of the prefix sums.
    Total,
    /// Entry range of each tile.
    Ranges,
    /// Composited pixels, [`PIXEL`] floats each.
    OutPix,
    /// Final transmittance of each pixel.
    FinalT,
    /// Entries each pixel composited.
    Last,
    /// Tile keys of the entries (ping).
    TileKeys0,
    /// Tile keys (pong).
    TileKeys1,
    /// Emission positions in tile order (ping).
    TileVals0,
    /// Emission positions in tile order (pong).
    TileVals1,
    /// Gaussian of each emission position.
    EntryGauss,
    /// Screen-space gradient of each entry, [`SGRAD`] floats.
    EntryGrads,
    /// Block totals of a prefix sum.
    Sums,
    /// Digit histograms of the radix sort.
    Hist,
    /// Gradients of the loss with respect to the pixels, [`PIXEL`] floats each.
    DPix,
    /// Parameter gradients, laid out like [`BufferId::Params`].
    Grads,
    /// Twist contribution of each Gaussian, [`TWIST`] floats.
    Twists,
    /// The reduced twist.
    TwistOut,
    /// Pose tangents of the splats, [`TANGENT_VECS`] vec4 each.
    Tangents,
    /// Per-pixel pose Jacobians, [`JACOBIAN_FLOATS`] each.
    PixJac,
}

impl BufferId {
    /// How many there are.
    pub const COUNT: usize = BufferId::PixJac as usize + 1;

    /// Debug label.
    pub fn label(self) -> &'static str {
        match self {
            BufferId::Params => "params",
            BufferId::Splats => "splats",
            BufferId::Counts => "counts",
            BufferId::Rects => "rects",
            BufferId::DepthKeys0 => "depth_keys0",
            BufferId::DepthKeys1 => "depth_keys1",
            BufferId::DepthVals0 => "depth_vals0",
            BufferId::DepthVals1 => "depth_vals1",
            BufferId::Offsets => "offsets",
            BufferId::Rank => "rank",
            BufferId::Radii => "radii",
            BufferId::Visible => "visible",
            BufferId::Total => "total",
            BufferId::Ranges => "ranges",
            BufferId::OutPix => "out_pix",
            BufferId::FinalT => "final_t",
            BufferId::Last => "last",
            BufferId::TileKeys0 => "tile_keys0",
            BufferId::TileKeys1 => "tile_keys1",
            BufferId::TileVals0 => "tile_vals0",
            BufferId::TileVals1 => "tile_vals1",
            BufferId::EntryGauss => "entry_gauss",
            BufferId::EntryGrads => "entry_grads",
            BufferId::Sums => "sums",
            BufferId::Hist => "hist",
            BufferId::DPix => "d_pix",
            BufferId::Grads => "grads",
            BufferId::Twists => "twists",
            BufferId::TwistOut => "twist_out",
            BufferId::Tangents => "tangents",
            BufferId::PixJac => "pix_jac",
        }
    }
}

/// The uniform block at binding 0 of a kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UniformBlock {
    /// [`Globals`], `var<uniform> g`.
    Globals,
    /// A per-dispatch block `var<uniform> prm` (a dynamic-offset slot).
    Radix,
    /// [`ScanParams`].
    Scan,
    /// [`GaussianParams`].
    Gaussians,
    /// [`EntryParams`].
    Entries,
}

impl UniformBlock {
    /// The WGSL struct name.
    pub fn struct_name(self) -> &'static str {
        match self {
            UniformBlock::Globals => Globals::NAME,
            UniformBlock::Radix => RadixParams::NAME,
            UniformBlock::Scan => ScanParams::NAME,
            UniformBlock::Gaussians => GaussianParams::NAME,
            UniformBlock::Entries => EntryParams::NAME,
        }
    }

    /// The WGSL variable name.
    pub fn var_name(self) -> &'static str {
        match self {
            UniformBlock::Globals => "g",
            _ => "prm",
        }
    }

    /// Bytes of the block.
    pub fn size(self) -> u64 {
        (match self {
            UniformBlock::Globals => size_of::<Globals>(),
            UniformBlock::Radix => size_of::<RadixParams>(),
            UniformBlock::Scan => size_of::<ScanParams>(),
            UniformBlock::Gaussians => size_of::<GaussianParams>(),
            UniformBlock::Entries => size_of::<EntryParams>(),
        }) as u64
    }
}

/// A per-dispatch parameter block and which [`UniformBlock`] it is.
pub trait ParamBlock: WgslStruct {
    /// Its uniform block.
    const BLOCK: UniformBlock;
}

impl ParamBlock for RadixParams {
    const BLOCK: UniformBlock = UniformBlock::Radix;
}
impl ParamBlock for ScanParams {
    const BLOCK: UniformBlock = UniformBlock::Scan;
}
impl ParamBlock for GaussianParams {
    const BLOCK: UniformBlock = UniformBlock::Gaussians;
}
impl ParamBlock for EntryParams {
    const BLOCK: UniformBlock = UniformBlock::Entries;
}

/// Access of a storage binding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// `var<storage, read>`.
    Read,
    /// `var<storage, read_write>`.
    ReadWrite,
}

/// A kernel's bind group: the uniform at binding 0, then storage buffers at 1, 2, ...
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bindings {
    /// Binding 0.
    pub uniform: UniformBlock,
    /// Bindings 1.., in order.
    pub storage: &'static [Storage],
}

/// One storage binding: its WGSL variable, access and element type (`array<wgsl>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Storage {
    /// The WGSL variable, and the field of the kernel's [`KernelBuffers`] struct.
    pub name: &'static str,
    /// Its access.
    pub access: Access,
    /// Its array's element type, for example `vec4<f32>`.
    pub wgsl: &'static str,
}

impl Bindings {
    /// The WGSL declarations of the bind group, generated into every kernel's source (no
    /// kernel file declares a binding).
    pub fn wgsl(&self) -> String {
        let mut s = String::from("// Generated by contract.rs: the kernel's bind group.\n");
        // Infallible: writing to a String.
        writeln!(s, "@group(0) @binding(0) var<uniform> {}: {};", self.uniform.var_name(), self.uniform.struct_name()).expect("string write");
        for (k, b) in self.storage.iter().enumerate() {
            let access = match b.access {
                Access::Read => "read",
                Access::ReadWrite => "read_write",
            };
            writeln!(s, "@group(0) @binding({}) var<storage, {access}> {}: array<{}>;", k + 1, b.name, b.wgsl).expect("string write");
        }
        s
    }
}

/// A kernel's storage buffers as a struct with a field per binding, declared once with
/// `kernel_buffers!` together with the binding table and the WGSL declarations generated from
/// it: a dispatch takes the struct, so a buffer left out does not compile and each is bound
/// by its name, not by its place in a list.
pub trait KernelBuffers {
    /// The kernels with this bind group.
    const KERNELS: &'static [Kernel];
    /// The bind group.
    const BINDINGS: Bindings;
    /// The buffers in binding order.
    type Ids: AsRef<[BufferId]>;
    /// The buffers in binding order.
    fn ids(&self) -> Self::Ids;
}

macro_rules! kernel_buffers {
    ($(
        $(#[$meta:meta])*
        $name:ident for [$($kernel:ident),+], $uniform:ident {
            $($(#[$fmeta:meta])* $field:ident: $access:ident $wgsl:literal),* $(,)?
        }
    )*) => {
        $(
            $(#[$meta])*
            #[derive(Debug, Clone, Copy, PartialEq, Eq)]
            pub struct $name {
                $($(#[$fmeta])* pub $field: BufferId,)*
            }
            impl KernelBuffers for $name {
                const KERNELS: &'static [Kernel] = &[$(Kernel::$kernel),+];
                const BINDINGS: Bindings = Bindings {
                    uniform: UniformBlock::$uniform,
                    storage: &[$(Storage { name: stringify!($field), access: Access::$access, wgsl: $wgsl }),*],
                };
                type Ids = [BufferId; [$(stringify!($field)),*].len()];
                fn ids(&self) -> Self::Ids {
                    [$(self.$field),*]
                }
            }
        )*
    };
}

kernel_buffers! {
    /// [`Kernel::Project`]'s buffers.
    ProjectBuffers for [Project], Globals {
        /// [`PARAM_HEAD`] `+ 3 * sh_coeffs` floats per Gaussian.
        params: Read "f32",
        /// [`SPLAT`] `/ 4` vec4 per Gaussian (the box last, as i32 bit patterns).
        splats: ReadWrite "vec4<f32>",
        /// Tiles each Gaussian touches.
        counts: ReadWrite "u32",
        /// Tile rectangle of each Gaussian.
        rects: ReadWrite "vec4<u32>",
        /// Depth keys.
        depth_keys: ReadWrite "u32",
        /// Gaussian indices (the values the depth sort carries).
        depth_vals: ReadWrite "u32",
        /// Screen radius of each Gaussian.
        radii: ReadWrite "f32",
    }
    /// [`Kernel::ScanBlock`]'s buffers.
    ScanBlockBuffers for [ScanBlock], Scan {
        /// The values, scanned in place per block.
        data: ReadWrite "u32",
        /// Each block's total.
        sums: ReadWrite "u32",
    }
    /// [`Kernel::ScanSums`]'s buffers.
    ScanSumsBuffers for [ScanSums], Scan {
        /// The block totals, scanned in place.
        sums: ReadWrite "u32",
        /// The grand total.
        total: ReadWrite "u32",
    }
    /// [`Kernel::ScanAdd`]'s buffers.
    ScanAddBuffers for [ScanAdd], Scan {
        /// The values, each block's offset added.
        data: ReadWrite "u32",
        /// The scanned block totals.
        sums: Read "u32",
    }
    /// [`Kernel::RadixCount`]'s buffers.
    RadixCountBuffers for [RadixCount], Radix {
        /// The keys.
        keys: Read "u32",
        /// Digit histograms per block.
        hist: ReadWrite "u32",
    }
    /// [`Kernel::RadixScatter`]'s buffers.
    RadixScatterBuffers for [RadixScatter], Radix {
        /// Keys before the pass.
        keys_in: Read "u32",
        /// Values before the pass.
        vals_in: Read "u32",
        /// The scanned digit histograms.
        hist: Read "u32",
        /// Keys after the pass.
        keys_out: ReadWrite "u32",
        /// Values after the pass.
        vals_out: ReadWrite "u32",
    }
    /// [`Kernel::GatherCounts`]'s buffers.
    GatherCountsBuffers for [GatherCounts], Gaussians {
        /// Gaussian indices in depth order.
        order: Read "u32",
        /// Tiles each Gaussian touches.
        counts: Read "u32",
        /// The counts in depth order (scanned afterwards into first entries).
        offsets: ReadWrite "u32",
        /// Depth rank of each Gaussian.
        rank: ReadWrite "u32",
    }
    /// [`Kernel::EmitEntries`]'s buffers.
    EmitEntriesBuffers for [EmitEntries], Gaussians {
        /// Gaussian indices in depth order.
        order: Read "u32",
        /// First entry of each Gaussian in depth order.
        offsets: Read "u32",
        /// Tile rectangle of each Gaussian.
        rects: Read "vec4<u32>",
        /// Tile key of each entry.
        tile_keys: ReadWrite "u32",
        /// Emission position of each entry.
        tile_vals: ReadWrite "u32",
        /// Gaussian of each emission position.
        entry_gauss: ReadWrite "u32",
    }
    /// [`Kernel::TileRanges`]'s buffers.
    TileRangesBuffers for [TileRanges], Entries {
        /// Sorted tile keys.
        keys: Read "u32",
        /// Entry range of each tile.
        ranges: ReadWrite "u32",
    }
    /// [`Kernel::RasterForward`]'s and [`Kernel::RasterForwardJacobian`]'s buffers (without
    /// Jacobians the last two are bound and unused).
    RasterForwardBuffers for [RasterForward, RasterForwardJacobian], Globals {
        /// Splats as [`SPLAT`] `/ 4` vec4 each (the box last, as i32 bit patterns).
        splats: Read "vec4<f32>",
        /// Entry range of each tile.
        ranges: Read "u32",
        /// Emission positions in tile order.
        tile_vals: Read "u32",
        /// Gaussian of each emission position.
        entry_gauss: Read "u32",
        /// Per pixel: r, g, b (background composited), expected depth, accumulated opacity.
        out_pix: ReadWrite "f32",
        /// Final transmittance of each pixel.
        final_t: ReadWrite "f32",
        /// Entries each pixel composited.
        last_entry: ReadWrite "u32",
        /// Visibility flag of each Gaussian.
        visible: ReadWrite "atomic<u32>",
        /// [`TANGENT_VECS`] per Gaussian (`project_tangent`).
        tangents: Read "vec4<f32>",
        /// [`JACOBIAN_FLOATS`] per pixel: d colour r, g, b, d depth, d final transmittance.
        pix_jac: ReadWrite "f32",
    }
    /// [`Kernel::RasterBackward`]'s buffers.
    RasterBackwardBuffers for [RasterBackward], Globals {
        /// Splats as [`SPLAT`] `/ 4` vec4 each.
        splats: Read "vec4<f32>",
        /// Entry range of each tile.
        ranges: Read "u32",
        /// Emission positions in tile order.
        tile_vals: Read "u32",
        /// Gaussian of each emission position.
        entry_gauss: Read "u32",
        /// Final transmittance of each pixel.
        final_t: Read "f32",
        /// Entries each pixel composited.
        last_entry: Read "u32",
        /// Gradients of the loss with respect to the pixels, [`PIXEL`] floats each.
        d_pix: Read "f32",
        /// Screen-space gradient of each entry, [`SGRAD`] `/ 2` vec2.
        entry_grads: ReadWrite "vec2<f32>",
    }
    /// [`Kernel::ProjectBackward`]'s buffers.
    ProjectBackwardBuffers for [ProjectBackward], Globals {
        /// The parameters.
        params: Read "f32",
        /// Splats, [`SPLAT`] floats each.
        splats: Read "f32",
        /// Tiles each Gaussian touches.
        counts: Read "u32",
        /// First entry of each Gaussian in depth order.
        offsets: Read "u32",
        /// Depth rank of each Gaussian.
        rank: Read "u32",
        /// Screen-space gradient of each entry, [`SGRAD`] `/ 2` vec2.
        entry_grads: Read "vec2<f32>",
        /// Parameter gradients, laid out like the parameters.
        grads: ReadWrite "f32",
        /// Twist contribution of each Gaussian, [`TWIST`] floats.
        twists: ReadWrite "f32",
    }
    /// [`Kernel::TwistReduce`]'s buffers.
    TwistReduceBuffers for [TwistReduce], Gaussians {
        /// Twist contribution of each Gaussian.
        twists: Read "f32",
        /// The reduced twist.
        twist_out: ReadWrite "f32",
    }
    /// [`Kernel::ProjectTangent`]'s buffers.
    ProjectTangentBuffers for [ProjectTangent], Globals {
        /// The parameters.
        params: Read "f32",
        /// [`TANGENT_VECS`] vec4 per Gaussian.
        tangents: ReadWrite "vec4<f32>",
    }
}

/// How the compositing kernels share work across invocations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Variant {
    /// Subgroup operations (`Features::SUBGROUP`): a subgroup walks the union of its pixels'
    /// splats and reduces gradients with `subgroupAdd`.
    Subgroups,
    /// [`Variant::Subgroups`] on a CPU adapter whose subgroups are always exactly
    /// [`CPU_SUBGROUP_LANES`] lanes (llvmpipe): the gradient sums over a subgroup are trees of
    /// `subgroupBroadcast` from each lane, which such an adapter runs as vector extracts,
    /// where its `subgroupAdd` is a serial loop over the lanes through memory.
    CpuSubgroups,
    /// No subgroup operations: a workgroup walks every splat of a batch and reduces gradients
    /// by compare-and-swap float adds in workgroup memory (any adapter).
    Portable,
}

impl Variant {
    /// Every variant.
    pub const ALL: [Variant; 3] = [Variant::Subgroups, Variant::CpuSubgroups, Variant::Portable];

    /// Whether the variant's kernels use subgroup operations.
    pub fn uses_subgroups(self) -> bool {
        self != Variant::Portable
    }
}

/// Lanes of the subgroups [`Variant::CpuSubgroups`] is for (llvmpipe's with 256-bit vectors).
pub const CPU_SUBGROUP_LANES: u32 = 8;

/// The subgroup sums of the compositing backward (`group_sum4`, `group_sum2`) for `variant`:
/// `subgroupAdd`, or for [`Variant::CpuSubgroups`] a pairwise tree of broadcasts from the
/// [`CPU_SUBGROUP_LANES`] lanes (the broadcast index must be a constant, hence generated).
fn group_sums(variant: Variant) -> String {
    let mut s = String::from("// Generated by contract.rs: sums over the subgroup.\n");
    for (name, ty) in [("group_sum4", "vec4<f32>"), ("group_sum2", "vec2<f32>")] {
        let body = if variant == Variant::CpuSubgroups {
            let mut terms: Vec<String> = (0..CPU_SUBGROUP_LANES).map(|l| format!("subgroupBroadcast(x, {l}u)")).collect();
            while terms.len() > 1 {
                terms = terms.chunks(2).map(|c| if c.len() == 2 { format!("({} + {})", c[0], c[1]) } else { c[0].clone() }).collect();
            }
            terms.remove(0)
        } else {
            "subgroupAdd(x)".to_string()
        };
        // Infallible: writing to a String.
        writeln!(s, "fn {name}(x: {ty}) -> {ty} {{\n    return {body};\n}}").expect("string write");
    }
    s
}

/// Shared WGSL sources a kernel includes after the generated prelude and `common.wgsl`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Include {
    /// The projection of one Gaussian (`gaussian.wgsl`).
    Gaussian,
    /// The workgroup prefix sum (`scan.wgsl`).
    Scan,
    /// The group operations of the forward compositing (`group_subgroup.wgsl` or
    /// `group_portable.wgsl`, by [`Variant`]).
    Group,
    /// Which staged splats reach which pixels of a tile (`tile.wgsl`).
    Tile,
    /// Bindings, staging and the per-pixel step of the compositing backward (`backward.wgsl`).
    Backward,
}

impl Include {
    fn source(self, variant: Variant) -> &'static str {
        match (self, variant) {
            (Include::Gaussian, _) => include_str!("shaders/gaussian.wgsl"),
            (Include::Scan, _) => include_str!("shaders/scan.wgsl"),
            (Include::Group, Variant::Subgroups | Variant::CpuSubgroups) => include_str!("shaders/group_subgroup.wgsl"),
            (Include::Group, Variant::Portable) => include_str!("shaders/group_portable.wgsl"),
            (Include::Tile, _) => include_str!("shaders/tile.wgsl"),
            (Include::Backward, _) => include_str!("shaders/backward.wgsl"),
        }
    }
}

/// The compute kernels: one entry point (`main`) per file under `src/shaders` (the compositing
/// backward has a file per [`Variant`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Kernel {
    /// Per Gaussian: splat, tile rectangle and count, depth key.
    Project,
    /// Prefix sum 1/3: per-block scan.
    ScanBlock,
    /// Prefix sum 2/3: scan of the block totals.
    ScanSums,
    /// Prefix sum 3/3: block offsets added.
    ScanAdd,
    /// Radix sort 1/3: digit histograms.
    RadixCount,
    /// Radix sort 3/3: stable scatter.
    RadixScatter,
    /// Tile counts in depth order and depth ranks.
    GatherCounts,
    /// Tile-list entries.
    EmitEntries,
    /// Each tile's run of entries.
    TileRanges,
    /// Front-to-back compositing, a workgroup per tile.
    RasterForward,
    /// Backward of the compositing.
    RasterBackward,
    /// Backward of the projection, per Gaussian.
    ProjectBackward,
    /// Sum of the per-Gaussian twists.
    TwistReduce,
    /// Per Gaussian: the pose tangent of its splat.
    ProjectTangent,
    /// [`Kernel::RasterForward`]'s source with `POSE_JACOBIANS`: the per-pixel pose Jacobians.
    RasterForwardJacobian,
}

impl Kernel {
    /// Every kernel.
    pub const ALL: [Kernel; 15] = [
        Kernel::Project,
        Kernel::ScanBlock,
        Kernel::ScanSums,
        Kernel::ScanAdd,
        Kernel::RadixCount,
        Kernel::RadixScatter,
        Kernel::GatherCounts,
        Kernel::EmitEntries,
        Kernel::TileRanges,
        Kernel::RasterForward,
        Kernel::RasterBackward,
        Kernel::ProjectBackward,
        Kernel::TwistReduce,
        Kernel::ProjectTangent,
        Kernel::RasterForwardJacobian,
    ];

    /// The file name without `.wgsl`.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Project => "project",
            Kernel::ScanBlock => "scan_block",
            Kernel::ScanSums => "scan_sums",
            Kernel::ScanAdd => "scan_add",
            Kernel::RadixCount => "radix_count",
            Kernel::RadixScatter => "radix_scatter",
            Kernel::GatherCounts => "gather_counts",
            Kernel::EmitEntries => "emit_entries",
            Kernel::TileRanges => "tile_ranges",
            Kernel::RasterForward => "raster_forward",
            Kernel::RasterBackward => "raster_backward",
            Kernel::ProjectBackward => "project_backward",
            Kernel::TwistReduce => "twist_reduce",
            Kernel::ProjectTangent => "project_tangent",
            Kernel::RasterForwardJacobian => "raster_forward_jacobian",
        }
    }

    fn body(self, variant: Variant) -> &'static str {
        match self {
            Kernel::RasterBackward if variant.uses_subgroups() => include_str!("shaders/raster_backward_subgroup.wgsl"),
            Kernel::Project => include_str!("shaders/project.wgsl"),
            Kernel::ScanBlock => include_str!("shaders/scan_block.wgsl"),
            Kernel::ScanSums => include_str!("shaders/scan_sums.wgsl"),
            Kernel::ScanAdd => include_str!("shaders/scan_add.wgsl"),
            Kernel::RadixCount => include_str!("shaders/radix_count.wgsl"),
            Kernel::RadixScatter => include_str!("shaders/radix_scatter.wgsl"),
            Kernel::GatherCounts => include_str!("shaders/gather_counts.wgsl"),
            Kernel::EmitEntries => include_str!("shaders/emit_entries.wgsl"),
            Kernel::TileRanges => include_str!("shaders/tile_ranges.wgsl"),
            Kernel::RasterForward | Kernel::RasterForwardJacobian => include_str!("shaders/raster_forward.wgsl"),
            Kernel::RasterBackward => include_str!("shaders/raster_backward.wgsl"),
            Kernel::ProjectBackward => include_str!("shaders/project_backward.wgsl"),
            Kernel::TwistReduce => include_str!("shaders/twist_reduce.wgsl"),
            Kernel::ProjectTangent => include_str!("shaders/project_tangent.wgsl"),
        }
    }

    fn includes(self) -> &'static [Include] {
        match self {
            Kernel::Project | Kernel::ProjectBackward | Kernel::ProjectTangent => &[Include::Gaussian],
            Kernel::ScanBlock | Kernel::ScanSums => &[Include::Scan],
            Kernel::RasterForward | Kernel::RasterForwardJacobian => &[Include::Tile, Include::Group],
            Kernel::RasterBackward => &[Include::Tile, Include::Backward],
            _ => &[],
        }
    }

    /// The kernel's bind group (its [`KernelBuffers`] struct's: the one table the host, the
    /// generated WGSL and the contract test use).
    pub fn bindings(self) -> Bindings {
        match self {
            Kernel::Project => ProjectBuffers::BINDINGS,
            Kernel::ScanBlock => ScanBlockBuffers::BINDINGS,
            Kernel::ScanSums => ScanSumsBuffers::BINDINGS,
            Kernel::ScanAdd => ScanAddBuffers::BINDINGS,
            Kernel::RadixCount => RadixCountBuffers::BINDINGS,
            Kernel::RadixScatter => RadixScatterBuffers::BINDINGS,
            Kernel::GatherCounts => GatherCountsBuffers::BINDINGS,
            Kernel::EmitEntries => EmitEntriesBuffers::BINDINGS,
            Kernel::TileRanges => TileRangesBuffers::BINDINGS,
            Kernel::RasterForward | Kernel::RasterForwardJacobian => RasterForwardBuffers::BINDINGS,
            Kernel::RasterBackward => RasterBackwardBuffers::BINDINGS,
            Kernel::ProjectBackward => ProjectBackwardBuffers::BINDINGS,
            Kernel::TwistReduce => TwistReduceBuffers::BINDINGS,
            Kernel::ProjectTangent => ProjectTangentBuffers::BINDINGS,
        }
    }

    /// Pixels of a tile column per invocation of a compositing kernel (its WGSL
    /// `PIXEL_ROWS`); 1 for the others, which do not read it.
    pub fn pixel_rows(self) -> u32 {
        match self {
            Kernel::RasterForward => PIXEL_ROWS_FORWARD,
            Kernel::RasterForwardJacobian => PIXEL_ROWS_JACOBIAN,
            Kernel::RasterBackward => PIXEL_ROWS_BACKWARD,
            _ => 1,
        }
    }

    /// Values of the kernel's pipeline-overridable constants.
    pub fn overrides(self) -> &'static [(&'static str, f64)] {
        match self {
            Kernel::RasterForward => &[("POSE_JACOBIANS", 0.0)],
            Kernel::RasterForwardJacobian => &[("POSE_JACOBIANS", 1.0)],
            _ => &[],
        }
    }

    /// The full WGSL source of `variant` as compiled: the generated [`prelude`] and bind group
    /// ([`Bindings::wgsl`]), `common.wgsl`, the includes, the kernel's file.
    pub fn source(self, variant: Variant) -> String {
        let mut s = prelude(variant);
        s.push_str(&self.bindings().wgsl());
        if self.includes().contains(&Include::Tile) {
            // Infallible: writing to a String.
            writeln!(s, "const PIXEL_ROWS: u32 = {}u;", self.pixel_rows()).expect("string write");
        }
        s.push_str(include_str!("shaders/common.wgsl"));
        for inc in self.includes() {
            s.push_str(inc.source(variant));
        }
        if self == Kernel::RasterBackward && variant.uses_subgroups() {
            s.push_str(&group_sums(variant));
        }
        s.push_str(self.body(variant));
        s
    }
}

fn wgsl_f32(v: f32) -> String {
    // `{:?}` is the shortest representation that round-trips (`0.3`, `3.4028235e38`).
    let s = format!("{v:?}");
    if s.contains(['.', 'e']) { s } else { format!("{s}.0") }
}

fn struct_decl<S: WgslStruct>(out: &mut String) {
    // Infallible: writing to a String.
    writeln!(out, "struct {} {{", S::NAME).expect("string write");
    for m in S::MEMBERS {
        writeln!(out, "    {}: {},", m.name, m.wgsl).expect("string write");
    }
    out.push_str("}\n");
}

/// A record's length and field offsets as WGSL constants.
fn record_consts<R: WgslRecord>(out: &mut String) {
    // Infallible: writing to a String.
    writeln!(out, "const {}: u32 = {}u;", R::LENGTH_NAME, R::WORDS).expect("string write");
    for (field, offset) in R::FIELDS {
        writeln!(out, "const {}_{field}: u32 = {offset}u;", R::PREFIX).expect("string write");
    }
}

/// The generated start of every kernel of `variant`: constants and uniform
/// structs of this module and of `motiongs_core::raster::rules`.
pub fn prelude(variant: Variant) -> String {
    // wgpu takes subgroup operations as a native feature, without `enable subgroups;`.
    let mut s = format!("// Generated by motiongs-raster-gpu's contract.rs for the {variant:?} kernels: constants and blocks defined once in Rust.\n");
    let u32s = [
        ("TILE", rules::TILE),
        ("TILE_PIXELS", rules::TILE * rules::TILE),
        ("WORKGROUP", WORKGROUP),
        ("SCAN_ITEMS", SCAN_ITEMS),
        ("SCAN_BLOCK", SCAN_BLOCK),
        ("RADIX_BLOCK", RADIX_BLOCK),
        ("RADIX_WORKGROUP", RADIX_WORKGROUP),
        ("RADIX_BITS", RADIX_BITS),
        ("MIN_SUBGROUP_SIZE", MIN_SUBGROUP_SIZE),
        ("RADIX_DIGITS", 1 << RADIX_BITS),
        ("PIXEL", PIXEL),
        ("TANGENT_ROWS", TANGENT_ROWS),
        ("TANGENT_MEAN_U", TANGENT_MEAN_U),
        ("TANGENT_MEAN_V", TANGENT_MEAN_V),
        ("TANGENT_CONIC_A", TANGENT_CONIC_A),
        ("TANGENT_CONIC_B", TANGENT_CONIC_B),
        ("TANGENT_CONIC_C", TANGENT_CONIC_C),
        ("TANGENT_COLOR", TANGENT_COLOR),
        ("TANGENT_DEPTH", TANGENT_DEPTH),
        ("TANGENT_VECS", TANGENT_VECS),
        ("TANGENT_COLOR_FLAG_SLOT", TANGENT_COLOR_FLAG_SLOT),
        ("JACOBIAN_FLOATS", JACOBIAN_FLOATS),
        ("TWIST", TWIST),
        ("FLAG_ON", Flag::On as u32),
    ];
    for (name, v) in u32s {
        writeln!(s, "const {name}: u32 = {v}u;").expect("string write");
    }
    let f32s = [
        ("LOW_PASS", rules::LOW_PASS),
        ("RADIUS_SIGMAS", rules::RADIUS_SIGMAS),
        ("SUPPORT_INV_ALPHA", 1.0 / rules::ALPHA_MIN),
        ("F32_MAX", f32::MAX),
        ("SH_C0", motiongs_core::gaussians::SH_C0),
    ];
    for (name, v) in f32s {
        writeln!(s, "const {name}: f32 = {};", wgsl_f32(v)).expect("string write");
    }
    record_consts::<ParamHead>(&mut s);
    record_consts::<SplatRecord>(&mut s);
    record_consts::<SplatGradRecord>(&mut s);
    struct_decl::<Globals>(&mut s);
    struct_decl::<RadixParams>(&mut s);
    struct_decl::<ScanParams>(&mut s);
    struct_decl::<GaussianParams>(&mut s);
    struct_decl::<EntryParams>(&mut s);
    s
}

/// Members of every block, by struct name (for the contract test).
pub fn blocks() -> [(&'static str, &'static [Member], usize); 5] {
    [
        (Globals::NAME, Globals::MEMBERS, size_of::<Globals>()),
        (RadixParams::NAME, RadixParams::MEMBERS, size_of::<RadixParams>()),
        (ScanParams::NAME, ScanParams::MEMBERS, size_of::<ScanParams>()),
        (GaussianParams::NAME, GaussianParams::MEMBERS, size_of::<GaussianParams>()),
        (EntryParams::NAME, EntryParams::MEMBERS, size_of::<EntryParams>()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kernel takes exactly one buffer struct, the one whose table [`Kernel::bindings`]
    /// gives it (a struct listing the wrong kernel would pass the dispatch's check and bind a
    /// layout the pipeline does not have).
    #[test]
    fn each_kernel_has_one_buffer_struct_and_its_table() {
        fn of<B: KernelBuffers>() -> (&'static [Kernel], Bindings) {
            (B::KERNELS, B::BINDINGS)
        }
        let structs = [
            of::<ProjectBuffers>(),
            of::<ScanBlockBuffers>(),
            of::<ScanSumsBuffers>(),
            of::<ScanAddBuffers>(),
            of::<RadixCountBuffers>(),
            of::<RadixScatterBuffers>(),
            of::<GatherCountsBuffers>(),
            of::<EmitEntriesBuffers>(),
            of::<TileRangesBuffers>(),
            of::<RasterForwardBuffers>(),
            of::<RasterBackwardBuffers>(),
            of::<ProjectBackwardBuffers>(),
            of::<TwistReduceBuffers>(),
            of::<ProjectTangentBuffers>(),
        ];
        let mut failures = Vec::new();
        for kernel in Kernel::ALL {
            let owners: Vec<&Bindings> = structs.iter().filter(|(ks, _)| ks.contains(&kernel)).map(|(_, b)| b).collect();
            if owners.len() != 1 || *owners[0] != kernel.bindings() {
                failures.push(format!("{}: {} buffer structs, or another table", kernel.name(), owners.len()));
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
    }

    /// The records' word offsets reach the prelude (the kernels' only source of them), and the
    /// host's packing of a record is its declaration order.
    #[test]
    fn records_give_the_prelude_their_offsets() {
        let p = prelude(Variant::Portable);
        let expected = [
            "const PARAM_HEAD: u32 = 12u;",
            "const PARAM_ROTATION: u32 = 6u;",
            "const PARAM_MASK_LOGIT: u32 = 11u;",
            "const SPLAT: u32 = 16u;",
            "const SPLAT_VALID: u32 = 11u;",
            "const SPLAT_BOX: u32 = 12u;",
            "const SGRAD: u32 = 10u;",
            "const SGRAD_OPACITY: u32 = 5u;",
            "const SGRAD_DEPTH: u32 = 9u;",
        ];
        let missing: Vec<&str> = expected.into_iter().filter(|line| !p.lines().any(|l| l == *line)).collect();
        assert!(missing.is_empty(), "{missing:?}");
        let head = ParamHead { mean: [1.0, 2.0, 3.0], log_scales: [4.0, 5.0, 6.0], rotation: [7.0, 8.0, 9.0, 10.0], opacity_logit: 11.0, mask_logit: 12.0 };
        assert_eq!(bytemuck::cast::<ParamHead, [f32; 12]>(head), std::array::from_fn(|k| (k + 1) as f32));
    }

    #[test]
    fn a_bind_group_is_declared_in_binding_order() {
        let wgsl = RadixScatterBuffers::BINDINGS.wgsl();
        let lines: Vec<&str> = wgsl.lines().skip(1).collect();
        assert_eq!(lines[0], "@group(0) @binding(0) var<uniform> prm: RadixParams;");
        assert_eq!(lines[1], "@group(0) @binding(1) var<storage, read> keys_in: array<u32>;");
        assert_eq!(lines[5], "@group(0) @binding(5) var<storage, read_write> vals_out: array<u32>;");
        let ids = RadixScatterBuffers { keys_in: BufferId::DepthKeys0, vals_in: BufferId::DepthVals0, hist: BufferId::Hist, keys_out: BufferId::DepthKeys1, vals_out: BufferId::DepthVals1 }.ids();
        assert_eq!(ids, [BufferId::DepthKeys0, BufferId::DepthVals0, BufferId::Hist, BufferId::DepthKeys1, BufferId::DepthVals1]);
    }
}
