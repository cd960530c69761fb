//! Runtime-dispatched SIMD for the tile kernels and the projection.
//!
//! The kernels (tile compositing and its backward, the forward's projection) are written once,
//! generic over [`Simd`], and built for three instruction sets:
//!
//! | [`SimdPath`] | lanes | built with | where |
//! | --- | --- | --- | --- |
//! | `Portable` | 8 | `wide::f32x8` for the build target (SSE2 on baseline x86-64, NEON on aarch64) | every CPU |
//! | `Avx2` | 8 | `core::arch` AVX2 + FMA intrinsics, `#[target_feature]` entry points | x86-64 with AVX2 and FMA |
//! | `Avx512` | 16 | `core::arch` AVX-512F intrinsics (mask registers), `#[target_feature]` entry points | x86-64 with AVX-512F |
//!
//! The binary is built for the baseline target (no `target-cpu=native`); the path is picked at
//! run time ([`SimdPath::best`]) or forced ([`crate::CpuRasterizer::with_simd`]).
//!
//! **Why not a crate**: `pulp` (used by faer) offers only AVX2 / AVX-512 / a one-lane scalar
//! fallback on x86-64, so the baseline path would be slower than today's SSE2 `wide` kernels;
//! `multiversion` clones functions for other targets, but `wide` picks its implementation by
//! `cfg` when it is compiled, so a clone would still run SSE2 halves and no FMA. The layer here
//! is the operations the kernels use and nothing more: about forty one-line wrappers.
//!
//! **Soundness**: the vector and mask types of the `Avx2` and `Avx512` implementations can only
//! be made through their token ([`Avx2`], [`Avx512`]), and a token only by `Avx2::new` /
//! `Avx512::new` (through [`Isa::new`]), which check the CPU first. Their operations are safe
//! functions that call the intrinsics; they are `#[inline(always)]` so that they inline into
//! the `#[target_feature]` entry points of [`crate::tiles`] and [`crate::project_batch`].
//!
//! **Rounding**: `Portable` computes `mul_add(a, b, c)` as `a * b + c` (two roundings), the
//! float operations the kernels had before this module (its forward still gives their bits);
//! the FMA paths round once, and agree with it to about 1e-6 relative.

use motiongs_core::raster::rules;
use std::ops::{Add, AddAssign, BitAnd, BitAndAssign, BitOr, BitOrAssign, Div, Mul, Neg, Not, Sub, SubAssign};

/// Pixels of a tile (the rasterization rules' tile, as `tiles` composites it).
const TILE_PIXELS: usize = (rules::TILE * rules::TILE) as usize;

/// The most lanes a vector has (AVX-512): the size of scratch arrays of one vector's lanes.
pub const MAX_LANES: usize = 16;

/// Vectors a tile needs at the smallest lane count (8): array sizes of the kernels' state.
pub const MAX_TILE_VECS: usize = TILE_PIXELS / 8;

/// The vector operations the tile kernels use. `V` is a vector of `LANES` f32, `M` a lane mask
/// (from comparisons; NaN compares false).
pub trait Simd: Copy + Send + Sync {
    /// Lanes of a vector: 8 or 16.
    const LANES: usize;
    /// Columns of the pixel block a vector of the tile kernels covers (a divisor of the tile
    /// side and of `LANES`): lane `l` is the pixel at column `l % BLOCK_W`, row `l / BLOCK_W`
    /// of the block. Square-ish blocks fit the small footprints of SLAM maps with fewer idle
    /// lanes than a tile row's run of `LANES` pixels.
    const BLOCK_W: usize;
    /// Rows of the pixel block.
    const BLOCK_H: usize = Self::LANES / Self::BLOCK_W;
    /// Blocks across a tile.
    const BLOCK_COLS: usize = rules::TILE as usize / Self::BLOCK_W;
    /// Vectors per tile.
    const TILE_VECS: usize = TILE_PIXELS / Self::LANES;
    /// A vector of `LANES` f32.
    type V: Copy
        + Add<Output = Self::V>
        + Sub<Output = Self::V>
        + Mul<Output = Self::V>
        + Div<Output = Self::V>
        + Neg<Output = Self::V>
        + AddAssign
        + SubAssign;
    /// A mask of `LANES` lanes.
    type M: Copy + BitAnd<Output = Self::M> + BitOr<Output = Self::M> + Not<Output = Self::M> + BitAndAssign + BitOrAssign;

    /// Every lane `x`.
    fn splat(self, x: f32) -> Self::V;
    /// The first `LANES` values of `x` (panics when shorter: an invariant of the callers).
    fn load(self, x: &[f32]) -> Self::V;
    /// Writes the lanes to the first `LANES` values of `out`.
    fn store(self, v: Self::V, out: &mut [f32]);
    /// `(0, 1, .., LANES - 1)`.
    fn iota(self) -> Self::V;
    /// `a * b + c`: fused (one rounding) on the FMA paths, two roundings on `Portable`.
    fn mul_add(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// Lane-wise minimum; `b` where either is NaN (`minps`).
    fn min(self, a: Self::V, b: Self::V) -> Self::V;
    /// Lane-wise maximum; `b` where either is NaN (`maxps`).
    fn max(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a <= b`.
    fn le(self, a: Self::V, b: Self::V) -> Self::M;
    /// `a >= b`.
    fn ge(self, a: Self::V, b: Self::V) -> Self::M;
    /// `a < b`.
    fn lt(self, a: Self::V, b: Self::V) -> Self::M;
    /// `a > b`.
    fn gt(self, a: Self::V, b: Self::V) -> Self::M;
    /// `t` where `m`, else `f`.
    fn select(self, m: Self::M, t: Self::V, f: Self::V) -> Self::V;
    /// `v` where `m`, else 0.
    fn keep(self, m: Self::M, v: Self::V) -> Self::V;
    /// Whether any lane of `m` is set.
    fn any(self, m: Self::M) -> bool;
    /// Set lanes of `m`.
    fn count(self, m: Self::M) -> u32;
    /// Every lane set (`on`) or none.
    fn mask_all(self, on: bool) -> Self::M;
    /// Sum of the lanes (a fixed order per path).
    fn reduce_add(self, v: Self::V) -> f32;
    /// `2^n` for integer-valued `n` in `[-126, 127]`, from the exponent bits.
    fn pow2i(self, n: Self::V) -> Self::V;
    /// Square root (IEEE, correctly rounded on every path).
    fn sqrt(self, v: Self::V) -> Self::V;
    /// `(m, e)` with `x = m * 2^e`, `m` in `[1, 2)` and `e` an integer, for positive normal
    /// `x` (from the exponent and mantissa bits; other inputs give meaningless lanes).
    fn frexp(self, x: Self::V) -> (Self::V, Self::V);
    /// `x` truncated toward zero (through a conversion to i32 and back), for `|x| < 2^31`;
    /// other lanes (NaN included) are meaningless.
    fn trunc(self, x: Self::V) -> Self::V;
}

/// Which instruction set the tile kernels run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SimdPath {
    /// `wide::f32x8` for the build target: SSE2 on x86-64, NEON on aarch64. Runs everywhere.
    Portable,
    /// AVX2 + FMA, 8 lanes (x86-64).
    Avx2,
    /// AVX-512F, 16 lanes (x86-64).
    Avx512,
}

impl SimdPath {
    /// Every path, in the order [`SimdPath::best`] prefers them: AVX-512 before AVX2 + FMA,
    /// because on the Xeon measured (BENCHMARKS.md, 2026-12-17) its 4x4-pixel blocks were the
    /// fastest in every pass. (While a 16-lane vector covered a whole tile row, most of its
    /// lanes lay outside a splat a few pixels wide, and AVX2 came first.)
    pub const ALL: [SimdPath; 3] = [SimdPath::Avx512, SimdPath::Avx2, SimdPath::Portable];

    /// The name used by the CLI and in logs.
    pub fn name(self) -> &'static str {
        match self {
            SimdPath::Portable => "portable",
            SimdPath::Avx2 => "avx2",
            SimdPath::Avx512 => "avx512",
        }
    }

    /// Whether this CPU can run the path.
    pub fn is_available(self) -> bool {
        match self {
            SimdPath::Portable => true,
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx2 => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => false,
        }
    }

    /// The paths this CPU can run, in the order of [`SimdPath::ALL`].
    pub fn available() -> Vec<SimdPath> {
        Self::ALL.into_iter().filter(|p| p.is_available()).collect()
    }

    /// The preferred path this CPU can run: AVX-512, else AVX2 + FMA, else portable.
    pub fn best() -> SimdPath {
        Self::ALL.into_iter().find(|p| p.is_available()).unwrap_or(SimdPath::Portable)
    }
}

impl std::fmt::Display for SimdPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for SimdPath {
    type Err = crate::RasterError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| crate::RasterError::UnknownSimd(s.to_string()))
    }
}

/// A [`SimdPath`] checked against the CPU: holds the token the kernels need.
#[derive(Debug, Clone, Copy)]
pub enum Isa {
    /// [`SimdPath::Portable`].
    Portable,
    /// [`SimdPath::Avx2`].
    #[cfg(target_arch = "x86_64")]
    Avx2(Avx2),
    /// [`SimdPath::Avx512`].
    #[cfg(target_arch = "x86_64")]
    Avx512(Avx512),
}

impl Isa {
    /// The path's token, or `None` where the CPU cannot run it.
    pub fn new(path: SimdPath) -> Option<Isa> {
        match path {
            SimdPath::Portable => Some(Isa::Portable),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx2 => Avx2::new().map(Isa::Avx2),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx512 => Avx512::new().map(Isa::Avx512),
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => None,
        }
    }

    /// Which path this is.
    pub fn path(self) -> SimdPath {
        match self {
            Isa::Portable => SimdPath::Portable,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2(_) => SimdPath::Avx2,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512(_) => SimdPath::Avx512,
        }
    }
}

/// The baseline path: `wide::f32x8`.
#[derive(Debug, Clone, Copy)]
pub struct Portable;

impl Simd for Portable {
    const LANES: usize = 8;
    const BLOCK_W: usize = 4;
    type V = wide::f32x8;
    type M = wide::f32x8;

    #[inline(always)]
    fn splat(self, x: f32) -> Self::V {
        wide::f32x8::splat(x)
    }
    #[inline(always)]
    fn load(self, x: &[f32]) -> Self::V {
        wide::f32x8::from(<[f32; 8]>::try_from(&x[..8]).expect("8 lanes"))
    }
    #[inline(always)]
    fn store(self, v: Self::V, out: &mut [f32]) {
        out[..8].copy_from_slice(&v.to_array());
    }
    #[inline(always)]
    fn iota(self) -> Self::V {
        wide::f32x8::from([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    }
    #[inline(always)]
    fn mul_add(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        a * b + c
    }
    #[inline(always)]
    fn min(self, a: Self::V, b: Self::V) -> Self::V {
        a.fast_min(b)
    }
    #[inline(always)]
    fn max(self, a: Self::V, b: Self::V) -> Self::V {
        a.fast_max(b)
    }
    #[inline(always)]
    fn le(self, a: Self::V, b: Self::V) -> Self::M {
        wide::CmpLe::cmp_le(a, b)
    }
    #[inline(always)]
    fn ge(self, a: Self::V, b: Self::V) -> Self::M {
        wide::CmpGe::cmp_ge(a, b)
    }
    #[inline(always)]
    fn lt(self, a: Self::V, b: Self::V) -> Self::M {
        wide::CmpLt::cmp_lt(a, b)
    }
    #[inline(always)]
    fn gt(self, a: Self::V, b: Self::V) -> Self::M {
        wide::CmpGt::cmp_gt(a, b)
    }
    #[inline(always)]
    fn select(self, m: Self::M, t: Self::V, f: Self::V) -> Self::V {
        m.blend(t, f)
    }
    #[inline(always)]
    fn keep(self, m: Self::M, v: Self::V) -> Self::V {
        v & m
    }
    #[inline(always)]
    fn any(self, m: Self::M) -> bool {
        m.any()
    }
    #[inline(always)]
    fn count(self, m: Self::M) -> u32 {
        (m.move_mask() as u32).count_ones()
    }
    #[inline(always)]
    fn mask_all(self, on: bool) -> Self::M {
        bytemuck::cast(wide::u32x8::splat(if on { u32::MAX } else { 0 }))
    }
    #[inline(always)]
    fn reduce_add(self, v: Self::V) -> f32 {
        v.reduce_add()
    }
    #[inline(always)]
    fn pow2i(self, n: Self::V) -> Self::V {
        // Biased exponent n + 127 in [1, 127]: adding 2^23 puts it in the mantissa bits.
        let biased: wide::u32x8 = bytemuck::cast((n + wide::f32x8::splat(127.0)) + wide::f32x8::splat(8_388_608.0));
        bytemuck::cast((biased & wide::u32x8::splat(0x007F_FFFF)) << 23)
    }
    #[inline(always)]
    fn sqrt(self, v: Self::V) -> Self::V {
        v.sqrt()
    }
    #[inline(always)]
    fn frexp(self, x: Self::V) -> (Self::V, Self::V) {
        let bits: wide::i32x8 = bytemuck::cast(x);
        let m: wide::f32x8 = bytemuck::cast((bits & wide::i32x8::splat(0x007F_FFFF)) | wide::i32x8::splat(0x3F80_0000));
        let e: wide::i32x8 = ((bits >> 23_i32) & wide::i32x8::splat(0xFF)) - wide::i32x8::splat(127);
        (m, e.round_float())
    }
    #[inline(always)]
    fn trunc(self, x: Self::V) -> Self::V {
        x.fast_trunc_int().round_float()
    }
}

#[cfg(target_arch = "x86_64")]
pub use x86::{Avx2, Avx512};

// The one place (with the entry points in `tiles::x86_entry` and `project_batch::x86_entry`, and
// the tests in `math`) where the crate uses `unsafe`: intrinsics behind tokens that prove the
// CPU has them.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    use super::*;
    use std::arch::x86_64::*;

    /// Implements the arithmetic operators of a vector newtype with intrinsics.
    macro_rules! vector_ops {
        ($ty:ident, $add:ident, $sub:ident, $mul:ident, $div:ident, $xor:ident, $set1:ident) => {
            impl Add for $ty {
                type Output = $ty;
                #[inline(always)]
                fn add(self, o: $ty) -> $ty {
                    // SAFETY: a value of this type exists only where its token was made, i.e.
                    // where the CPU has the instruction set (module docs).
                    $ty(unsafe { $add(self.0, o.0) })
                }
            }
            impl Sub for $ty {
                type Output = $ty;
                #[inline(always)]
                fn sub(self, o: $ty) -> $ty {
                    // SAFETY: as for `add`.
                    $ty(unsafe { $sub(self.0, o.0) })
                }
            }
            impl Mul for $ty {
                type Output = $ty;
                #[inline(always)]
                fn mul(self, o: $ty) -> $ty {
                    // SAFETY: as for `add`.
                    $ty(unsafe { $mul(self.0, o.0) })
                }
            }
            impl Div for $ty {
                type Output = $ty;
                #[inline(always)]
                fn div(self, o: $ty) -> $ty {
                    // SAFETY: as for `add`.
                    $ty(unsafe { $div(self.0, o.0) })
                }
            }
            impl Neg for $ty {
                type Output = $ty;
                #[inline(always)]
                fn neg(self) -> $ty {
                    // SAFETY: as for `add`. Flips the sign bit (like `-x`, also for 0 and NaN).
                    $ty(unsafe { $xor(self.0, $set1(-0.0)) })
                }
            }
            impl AddAssign for $ty {
                #[inline(always)]
                fn add_assign(&mut self, o: $ty) {
                    *self = *self + o;
                }
            }
            impl SubAssign for $ty {
                #[inline(always)]
                fn sub_assign(&mut self, o: $ty) {
                    *self = *self - o;
                }
            }
        };
    }

    /// Token of the AVX2 + FMA path; [`Avx2::new`] checks the CPU.
    #[derive(Debug, Clone, Copy)]
    pub struct Avx2(());

    impl Avx2 {
        /// The token, where the CPU has AVX2 and FMA.
        pub fn new() -> Option<Self> {
            SimdPath::Avx2.is_available().then_some(Avx2(()))
        }
    }

    /// Eight f32 lanes (AVX).
    #[derive(Clone, Copy)]
    pub struct F8(__m256);
    /// Eight lane masks (all bits set or clear).
    #[derive(Clone, Copy)]
    pub struct M8(__m256);

    vector_ops!(F8, _mm256_add_ps, _mm256_sub_ps, _mm256_mul_ps, _mm256_div_ps, _mm256_xor_ps, _mm256_set1_ps);

    impl BitAnd for M8 {
        type Output = M8;
        #[inline(always)]
        fn bitand(self, o: M8) -> M8 {
            // SAFETY: as for `F8::add`.
            M8(unsafe { _mm256_and_ps(self.0, o.0) })
        }
    }
    impl BitOr for M8 {
        type Output = M8;
        #[inline(always)]
        fn bitor(self, o: M8) -> M8 {
            // SAFETY: as for `F8::add`.
            M8(unsafe { _mm256_or_ps(self.0, o.0) })
        }
    }
    impl Not for M8 {
        type Output = M8;
        #[inline(always)]
        fn not(self) -> M8 {
            // SAFETY: as for `F8::add`.
            M8(unsafe { _mm256_xor_ps(self.0, _mm256_castsi256_ps(_mm256_set1_epi32(-1))) })
        }
    }
    impl BitAndAssign for M8 {
        #[inline(always)]
        fn bitand_assign(&mut self, o: M8) {
            *self = *self & o;
        }
    }
    impl BitOrAssign for M8 {
        #[inline(always)]
        fn bitor_assign(&mut self, o: M8) {
            *self = *self | o;
        }
    }

    // SAFETY (every method): `self` is the token, which exists only where the CPU has AVX2
    // and FMA; slices are checked for length before the unaligned loads and stores.
    impl Simd for Avx2 {
        const LANES: usize = 8;
        const BLOCK_W: usize = 4;
        type V = F8;
        type M = M8;

        #[inline(always)]
        fn splat(self, x: f32) -> F8 {
            F8(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        fn load(self, x: &[f32]) -> F8 {
            let x = &x[..8];
            F8(unsafe { _mm256_loadu_ps(x.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, v: F8, out: &mut [f32]) {
            let out = &mut out[..8];
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v.0) }
        }
        #[inline(always)]
        fn iota(self) -> F8 {
            F8(unsafe { _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0) })
        }
        #[inline(always)]
        fn mul_add(self, a: F8, b: F8, c: F8) -> F8 {
            F8(unsafe { _mm256_fmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        fn min(self, a: F8, b: F8) -> F8 {
            F8(unsafe { _mm256_min_ps(a.0, b.0) })
        }
        #[inline(always)]
        fn max(self, a: F8, b: F8) -> F8 {
            F8(unsafe { _mm256_max_ps(a.0, b.0) })
        }
        #[inline(always)]
        fn le(self, a: F8, b: F8) -> M8 {
            M8(unsafe { _mm256_cmp_ps::<_CMP_LE_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn ge(self, a: F8, b: F8) -> M8 {
            M8(unsafe { _mm256_cmp_ps::<_CMP_GE_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn lt(self, a: F8, b: F8) -> M8 {
            M8(unsafe { _mm256_cmp_ps::<_CMP_LT_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn gt(self, a: F8, b: F8) -> M8 {
            M8(unsafe { _mm256_cmp_ps::<_CMP_GT_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn select(self, m: M8, t: F8, f: F8) -> F8 {
            F8(unsafe { _mm256_blendv_ps(f.0, t.0, m.0) })
        }
        #[inline(always)]
        fn keep(self, m: M8, v: F8) -> F8 {
            F8(unsafe { _mm256_and_ps(v.0, m.0) })
        }
        #[inline(always)]
        fn any(self, m: M8) -> bool {
            unsafe { _mm256_movemask_ps(m.0) != 0 }
        }
        #[inline(always)]
        fn count(self, m: M8) -> u32 {
            unsafe { _mm256_movemask_ps(m.0) as u32 }.count_ones()
        }
        #[inline(always)]
        fn mask_all(self, on: bool) -> M8 {
            M8(unsafe { _mm256_castsi256_ps(_mm256_set1_epi32(if on { -1 } else { 0 })) })
        }
        #[inline(always)]
        fn reduce_add(self, v: F8) -> f32 {
            unsafe {
                let s = _mm_add_ps(_mm256_castps256_ps128(v.0), _mm256_extractf128_ps::<1>(v.0));
                let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
                let s = _mm_add_ss(s, _mm_shuffle_ps::<0b01>(s, s));
                _mm_cvtss_f32(s)
            }
        }
        #[inline(always)]
        fn pow2i(self, n: F8) -> F8 {
            unsafe {
                let biased = _mm256_castps_si256(_mm256_add_ps(
                    _mm256_add_ps(n.0, _mm256_set1_ps(127.0)),
                    _mm256_set1_ps(8_388_608.0),
                ));
                let bits = _mm256_slli_epi32::<23>(_mm256_and_si256(biased, _mm256_set1_epi32(0x007F_FFFF)));
                F8(_mm256_castsi256_ps(bits))
            }
        }
        #[inline(always)]
        fn sqrt(self, v: F8) -> F8 {
            F8(unsafe { _mm256_sqrt_ps(v.0) })
        }
        #[inline(always)]
        fn frexp(self, x: F8) -> (F8, F8) {
            unsafe {
                let bits = _mm256_castps_si256(x.0);
                let m = _mm256_or_si256(_mm256_and_si256(bits, _mm256_set1_epi32(0x007F_FFFF)), _mm256_set1_epi32(0x3F80_0000));
                let e = _mm256_sub_epi32(_mm256_and_si256(_mm256_srli_epi32::<23>(bits), _mm256_set1_epi32(0xFF)), _mm256_set1_epi32(127));
                (F8(_mm256_castsi256_ps(m)), F8(_mm256_cvtepi32_ps(e)))
            }
        }
        #[inline(always)]
        fn trunc(self, x: F8) -> F8 {
            F8(unsafe { _mm256_cvtepi32_ps(_mm256_cvttps_epi32(x.0)) })
        }
    }

    /// Token of the AVX-512F path; [`Avx512::new`] checks the CPU.
    #[derive(Debug, Clone, Copy)]
    pub struct Avx512(());

    impl Avx512 {
        /// The token, where the CPU has AVX-512F.
        pub fn new() -> Option<Self> {
            SimdPath::Avx512.is_available().then_some(Avx512(()))
        }
    }

    /// Sixteen f32 lanes (AVX-512).
    #[derive(Clone, Copy)]
    pub struct F16(__m512);
    /// A 16-lane mask register.
    #[derive(Clone, Copy)]
    pub struct M16(__mmask16);

    vector_ops!(F16, _mm512_add_ps, _mm512_sub_ps, _mm512_mul_ps, _mm512_div_ps, xor512, _mm512_set1_ps);

    /// `a ^ b` on the bits (AVX-512F has no float xor; the integer one is the same bits).
    #[inline(always)]
    unsafe fn xor512(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(a), _mm512_castps_si512(b))) }
    }

    impl BitAnd for M16 {
        type Output = M16;
        #[inline(always)]
        fn bitand(self, o: M16) -> M16 {
            M16(self.0 & o.0)
        }
    }
    impl BitOr for M16 {
        type Output = M16;
        #[inline(always)]
        fn bitor(self, o: M16) -> M16 {
            M16(self.0 | o.0)
        }
    }
    impl Not for M16 {
        type Output = M16;
        #[inline(always)]
        fn not(self) -> M16 {
            M16(!self.0)
        }
    }
    impl BitAndAssign for M16 {
        #[inline(always)]
        fn bitand_assign(&mut self, o: M16) {
            self.0 &= o.0;
        }
    }
    impl BitOrAssign for M16 {
        #[inline(always)]
        fn bitor_assign(&mut self, o: M16) {
            self.0 |= o.0;
        }
    }

    // SAFETY (every method): `self` is the token, which exists only where the CPU has
    // AVX-512F; slices are checked for length before the unaligned loads and stores.
    impl Simd for Avx512 {
        const LANES: usize = 16;
        const BLOCK_W: usize = 4;
        type V = F16;
        type M = M16;

        #[inline(always)]
        fn splat(self, x: f32) -> F16 {
            F16(unsafe { _mm512_set1_ps(x) })
        }
        #[inline(always)]
        fn load(self, x: &[f32]) -> F16 {
            let x = &x[..16];
            F16(unsafe { _mm512_loadu_ps(x.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, v: F16, out: &mut [f32]) {
            let out = &mut out[..16];
            unsafe { _mm512_storeu_ps(out.as_mut_ptr(), v.0) }
        }
        #[inline(always)]
        fn iota(self) -> F16 {
            F16(unsafe {
                _mm512_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0)
            })
        }
        #[inline(always)]
        fn mul_add(self, a: F16, b: F16, c: F16) -> F16 {
            F16(unsafe { _mm512_fmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        fn min(self, a: F16, b: F16) -> F16 {
            F16(unsafe { _mm512_min_ps(a.0, b.0) })
        }
        #[inline(always)]
        fn max(self, a: F16, b: F16) -> F16 {
            F16(unsafe { _mm512_max_ps(a.0, b.0) })
        }
        #[inline(always)]
        fn le(self, a: F16, b: F16) -> M16 {
            M16(unsafe { _mm512_cmp_ps_mask::<_CMP_LE_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn ge(self, a: F16, b: F16) -> M16 {
            M16(unsafe { _mm512_cmp_ps_mask::<_CMP_GE_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn lt(self, a: F16, b: F16) -> M16 {
            M16(unsafe { _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn gt(self, a: F16, b: F16) -> M16 {
            M16(unsafe { _mm512_cmp_ps_mask::<_CMP_GT_OQ>(a.0, b.0) })
        }
        #[inline(always)]
        fn select(self, m: M16, t: F16, f: F16) -> F16 {
            F16(unsafe { _mm512_mask_blend_ps(m.0, f.0, t.0) })
        }
        #[inline(always)]
        fn keep(self, m: M16, v: F16) -> F16 {
            F16(unsafe { _mm512_maskz_mov_ps(m.0, v.0) })
        }
        #[inline(always)]
        fn any(self, m: M16) -> bool {
            m.0 != 0
        }
        #[inline(always)]
        fn count(self, m: M16) -> u32 {
            m.0.count_ones()
        }
        #[inline(always)]
        fn mask_all(self, on: bool) -> M16 {
            M16(if on { u16::MAX } else { 0 })
        }
        #[inline(always)]
        fn reduce_add(self, v: F16) -> f32 {
            unsafe { _mm512_reduce_add_ps(v.0) }
        }
        #[inline(always)]
        fn pow2i(self, n: F16) -> F16 {
            unsafe {
                let biased = _mm512_castps_si512(_mm512_add_ps(
                    _mm512_add_ps(n.0, _mm512_set1_ps(127.0)),
                    _mm512_set1_ps(8_388_608.0),
                ));
                let bits = _mm512_slli_epi32::<23>(_mm512_and_si512(biased, _mm512_set1_epi32(0x007F_FFFF)));
                F16(_mm512_castsi512_ps(bits))
            }
        }
        #[inline(always)]
        fn sqrt(self, v: F16) -> F16 {
            F16(unsafe { _mm512_sqrt_ps(v.0) })
        }
        #[inline(always)]
        fn frexp(self, x: F16) -> (F16, F16) {
            unsafe {
                let bits = _mm512_castps_si512(x.0);
                let m = _mm512_or_si512(_mm512_and_si512(bits, _mm512_set1_epi32(0x007F_FFFF)), _mm512_set1_epi32(0x3F80_0000));
                let e = _mm512_sub_epi32(_mm512_and_si512(_mm512_srli_epi32::<23>(bits), _mm512_set1_epi32(0xFF)), _mm512_set1_epi32(127));
                (F16(_mm512_castsi512_ps(m)), F16(_mm512_cvtepi32_ps(e)))
            }
        }
        #[inline(always)]
        fn trunc(self, x: F16) -> F16 {
            F16(unsafe { _mm512_cvtepi32_ps(_mm512_cvttps_epi32(x.0)) })
        }
    }
}
