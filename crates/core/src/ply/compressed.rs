//! The compressed PLY layout of PlayCanvas (SuperSplat, splat-transform, the PlayCanvas
//! engine read it): about 16 bytes a Gaussian at SH degree 0 instead of 56-60.
//!
//! The Gaussians are ordered along a Morton curve and cut into chunks of [`CHUNK`]; a `chunk`
//! element holds each chunk's bounds (position, log-scale, colour; 18 floats) and the `vertex`
//! element four `uint` a Gaussian, quantised inside its chunk's bounds:
//! - `packed_position`, `packed_scale`: 11, 10, 11 bits (x, y, z) of the normalised position /
//!   log-scale (log-scale bounds clamped to +-20);
//! - `packed_rotation`: the index of the largest quaternion component (2 bits, over `rot_0..3`
//!   = `w x y z`), sign-flipped so that it is positive, then the other three as 10 bits each of
//!   `c / sqrt(2) + 1/2`;
//! - `packed_color`: 8 bits each of the normalised `0.5 + SH_C0 f_dc` (r, g, b) and of
//!   `sigmoid(opacity)`.
//!
//! Higher SH bands go to an `sh` element, one `uchar` per `f_rest` (`v / 8 + 1/2` in 256
//! steps). Mask logits are not stored (prune masked-off Gaussians first): a decoded cloud is
//! unmasked.

use super::{Element, Scalar, read_rows};
use crate::{CoreError, Gaussian, GaussianCloud, MaskMode, SH_C0, logit, sh_coeffs_for_degree, sigmoid};
use std::io::BufRead;
use std::path::Path;

/// Gaussians a chunk.
pub const CHUNK: usize = 256;
/// Log-scale bounds are clamped to this magnitude (as splat-transform does).
const LOG_SCALE_LIMIT: f32 = 20.0;
/// Chunk extents below this quantise everything to the minimum.
const MIN_EXTENT: f32 = 1e-5;
/// Opacity bytes decode to at least half a step above 0 and below 1 (a finite logit).
const OPACITY_FLOOR: f32 = 0.5 / 255.0;
/// Bits a Morton axis.
const MORTON_BITS: u32 = 10;

const CHUNK_PROPS: [&str; 18] = [
    "min_x",
    "min_y",
    "min_z",
    "max_x",
    "max_y",
    "max_z",
    "min_scale_x",
    "min_scale_y",
    "min_scale_z",
    "max_scale_x",
    "max_scale_y",
    "max_scale_z",
    "min_r",
    "min_g",
    "min_b",
    "max_r",
    "max_g",
    "max_b",
];
const VERTEX_PROPS: [&str; 4] = ["packed_position", "packed_rotation", "packed_scale", "packed_color"];

fn normalise(x: f32, min: f32, max: f32) -> f32 {
    if x <= min {
        0.0
    } else if x >= max {
        1.0
    } else if max - min < MIN_EXTENT {
        0.0
    } else {
        (x - min) / (max - min)
    }
}

fn pack_unorm(v: f32, bits: u32) -> u32 {
    let top = ((1u32 << bits) - 1) as f32;
    (v * top + 0.5).floor().clamp(0.0, top) as u32
}

fn unpack_unorm(v: u32, bits: u32) -> f32 {
    v as f32 / ((1u32 << bits) - 1) as f32
}

fn pack_11_10_11(v: [f32; 3]) -> u32 {
    (pack_unorm(v[0], 11) << 21) | (pack_unorm(v[1], 10) << 11) | pack_unorm(v[2], 11)
}

fn unpack_11_10_11(p: u32) -> [f32; 3] {
    [unpack_unorm(p >> 21, 11), unpack_unorm((p >> 11) & 0x3ff, 10), unpack_unorm(p & 0x7ff, 11)]
}

fn pack_rotation(q: [f32; 4]) -> u32 {
    let norm = q.iter().map(|c| c * c).sum::<f32>().sqrt();
    let mut a = if norm > 0.0 { q.map(|c| c / norm) } else { [1.0, 0.0, 0.0, 0.0] };
    let largest = (1..4).fold(0, |best, i| if a[i].abs() > a[best].abs() { i } else { best });
    if a[largest] < 0.0 {
        a = a.map(|c| -c);
    }
    let mut packed = largest as u32;
    for (i, c) in a.iter().enumerate() {
        if i != largest {
            packed = (packed << 10) | pack_unorm(c * std::f32::consts::FRAC_1_SQRT_2 + 0.5, 10);
        }
    }
    packed
}

fn unpack_rotation(p: u32) -> [f32; 4] {
    let largest = (p >> 30) as usize;
    let mut q = [0.0f32; 4];
    let mut shift = 20;
    let mut sum = 0.0;
    for (i, c) in q.iter_mut().enumerate() {
        if i != largest {
            *c = (unpack_unorm((p >> shift) & 0x3ff, 10) - 0.5) * std::f32::consts::SQRT_2;
            sum += *c * *c;
            shift -= 10;
        }
    }
    q[largest] = (1.0 - sum).max(0.0).sqrt();
    q
}

fn sh_byte(v: f32) -> u8 {
    ((v / 8.0 + 0.5) * 256.0).trunc().clamp(0.0, 255.0) as u8
}

fn sh_value(b: u8) -> f32 {
    ((b as f32 + 0.5) / 256.0 - 0.5) * 8.0
}

/// Spreads the low 10 bits of `v` to every third bit.
fn spread3(v: u32) -> u32 {
    let mut x = v & 0x3ff;
    x = (x | (x << 16)) & 0x030000ff;
    x = (x | (x << 8)) & 0x0300f00f;
    x = (x | (x << 4)) & 0x030c30c3;
    (x | (x << 2)) & 0x09249249
}

/// The order of the Gaussians along a Morton curve over the cloud's bounds (stable: ties keep
/// the index order), so that a chunk's Gaussians are close and its bounds tight.
pub(crate) fn morton_order(cloud: &GaussianCloud) -> Vec<usize> {
    let means = cloud.means();
    let (lo, hi) = bounds(means.iter().copied());
    let cells = ((1u32 << MORTON_BITS) - 1) as f32;
    let code = |m: &[f32; 3]| {
        let q = |a: usize| (normalise(m[a], lo[a], hi[a]) * cells) as u32;
        (spread3(q(0)) << 2) | (spread3(q(1)) << 1) | spread3(q(2))
    };
    let mut order: Vec<usize> = (0..means.len()).collect();
    order.sort_by_key(|&i| code(&means[i]));
    order
}

fn bounds(values: impl Iterator<Item = [f32; 3]>) -> ([f32; 3], [f32; 3]) {
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for v in values {
        for a in 0..3 {
            lo[a] = lo[a].min(v[a]);
            hi[a] = hi[a].max(v[a]);
        }
    }
    (lo, hi)
}

fn dc_color(sh0: [f32; 3]) -> [f32; 3] {
    sh0.map(|c| 0.5 + SH_C0 * c)
}

/// Encodes a cloud in the compressed layout (see the module docs; lossy; mask logits dropped).
pub fn encode_compressed_ply(cloud: &GaussianCloud) -> Vec<u8> {
    let n = cloud.len();
    let chunks = n.div_ceil(CHUNK);
    let rest = 3 * (cloud.coeffs() - 1);
    let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment Generated by MotionGS-rs (PlayCanvas compressed PLY)\n");
    header.push_str(&format!("element chunk {chunks}\n"));
    for p in CHUNK_PROPS {
        header.push_str(&format!("property float {p}\n"));
    }
    header.push_str(&format!("element vertex {n}\n"));
    for p in VERTEX_PROPS {
        header.push_str(&format!("property uint {p}\n"));
    }
    if rest > 0 {
        header.push_str(&format!("element sh {n}\n"));
        for i in 0..rest {
            header.push_str(&format!("property uchar f_rest_{i}\n"));
        }
    }
    header.push_str("end_header\n");
    let mut chunk_data = Vec::with_capacity(chunks * 18 * 4);
    let mut vertex_data = Vec::with_capacity(n * 16);
    let mut sh_data = Vec::with_capacity(n * rest);
    let order = morton_order(cloud);
    let k = cloud.coeffs();
    for members in order.chunks(CHUNK) {
        let (p_lo, p_hi) = bounds(members.iter().map(|&i| cloud.means()[i]));
        let (mut s_lo, mut s_hi) = bounds(members.iter().map(|&i| cloud.log_scales()[i]));
        for a in 0..3 {
            s_lo[a] = s_lo[a].clamp(-LOG_SCALE_LIMIT, LOG_SCALE_LIMIT);
            s_hi[a] = s_hi[a].clamp(-LOG_SCALE_LIMIT, LOG_SCALE_LIMIT);
        }
        let (c_lo, c_hi) = bounds(members.iter().map(|&i| dc_color(cloud.sh_of(i)[0])));
        for v in [p_lo, p_hi, s_lo, s_hi, c_lo, c_hi].iter().flatten() {
            chunk_data.extend_from_slice(&v.to_le_bytes());
        }
        for &i in members {
            let m = cloud.means()[i];
            let s = cloud.log_scales()[i];
            let c = dc_color(cloud.sh_of(i)[0]);
            let position = pack_11_10_11(std::array::from_fn(|a| normalise(m[a], p_lo[a], p_hi[a])));
            let scale = pack_11_10_11(std::array::from_fn(|a| normalise(s[a], s_lo[a], s_hi[a])));
            let rgb: [u32; 3] = std::array::from_fn(|a| pack_unorm(normalise(c[a], c_lo[a], c_hi[a]), 8));
            let alpha = pack_unorm(sigmoid(cloud.opacity_logits()[i]), 8);
            let color = (rgb[0] << 24) | (rgb[1] << 16) | (rgb[2] << 8) | alpha;
            for word in [position, pack_rotation(cloud.rotations()[i]), scale, color] {
                vertex_data.extend_from_slice(&word.to_le_bytes());
            }
            let sh = cloud.sh_of(i);
            for ch in 0..3 {
                for coeff in &sh[1..k] {
                    sh_data.push(sh_byte(coeff[ch]));
                }
            }
        }
    }
    let mut out = header.into_bytes();
    out.extend_from_slice(&chunk_data);
    out.extend_from_slice(&vertex_data);
    out.extend_from_slice(&sh_data);
    out
}

/// Offsets of `names` (all required, of type `want`) in the rows of `el`.
fn offsets(el: &Element, names: &[&str], want: Scalar, path: &Path) -> Result<Vec<usize>, CoreError> {
    let err = |m: String| CoreError::Ply { path: path.to_path_buf(), message: m };
    let mut at = Vec::with_capacity(names.len());
    for name in names {
        let mut offset = 0;
        let mut found = None;
        for (n, s) in &el.props {
            if n == name {
                if *s != want {
                    return Err(err(format!("{} property '{name}' is {s:?}, the compressed layout has {want:?}", el.name)));
                }
                found = Some(offset);
            }
            offset += s.size();
        }
        at.push(found.ok_or_else(|| err(format!("{} element lacks property '{name}'", el.name)))?);
    }
    if el.props.len() != names.len() {
        return Err(err(format!("{} element has {} properties, the compressed layout {}", el.name, el.props.len(), names.len())));
    }
    Ok(at)
}

/// Decodes the compressed layout (elements `chunk`, `vertex`, optionally `sh`).
pub(super) fn decode(mut reader: impl BufRead, path: &Path, elements: &[Element]) -> Result<GaussianCloud, CoreError> {
    let err = |m: String| CoreError::Ply { path: path.to_path_buf(), message: m };
    let (chunk_el, vertex_el) = (&elements[0], &elements[1]);
    let n = vertex_el.count;
    if chunk_el.count != n.div_ceil(CHUNK as u64) {
        return Err(err(format!("{} chunks for {n} vertices (one chunk a {CHUNK})", chunk_el.count)));
    }
    let chunk_at = offsets(chunk_el, &CHUNK_PROPS, Scalar::F32, path)?;
    let vertex_at = offsets(vertex_el, &VERTEX_PROPS, Scalar::U32, path)?;
    let (degree, sh_at) = match elements.get(2) {
        None => (0, Vec::new()),
        Some(sh_el) => {
            if sh_el.count != n {
                return Err(err(format!("{} sh rows for {n} vertices", sh_el.count)));
            }
            let rest = sh_el.props.len();
            let degree = (1..=3u32)
                .find(|&d| 3 * (sh_coeffs_for_degree(d) - 1) == rest)
                .ok_or_else(|| err(format!("{rest} f_rest properties match no SH degree 1-3")))?;
            let names: Vec<String> = (0..rest).map(|i| format!("f_rest_{i}")).collect();
            let refs: Vec<&str> = names.iter().map(String::as_str).collect();
            (degree, offsets(sh_el, &refs, Scalar::U8, path)?)
        }
    };
    let chunk_rows = read_rows(&mut reader, path, chunk_el)?;
    let vertex_rows = read_rows(&mut reader, path, vertex_el)?;
    let sh_rows = match elements.get(2) {
        Some(sh_el) => read_rows(&mut reader, path, sh_el)?,
        None => Vec::new(),
    };
    let f32_at = |row: &[u8], o: usize| f32::from_le_bytes(row[o..o + 4].try_into().expect("4 bytes"));
    let u32_at = |row: &[u8], o: usize| u32::from_le_bytes(row[o..o + 4].try_into().expect("4 bytes"));
    let chunk_stride = chunk_el.stride();
    let mut bounds = Vec::with_capacity(chunk_el.count as usize);
    for (c, row) in chunk_rows.chunks_exact(chunk_stride).enumerate() {
        let b: [f32; 18] = std::array::from_fn(|k| f32_at(row, chunk_at[k]));
        if let Some(k) = b.iter().position(|v| !v.is_finite()) {
            return Err(err(format!("chunk {c}: property '{}' is not finite", CHUNK_PROPS[k])));
        }
        bounds.push(b);
    }
    let k = sh_coeffs_for_degree(degree);
    let mut cloud = GaussianCloud::new(degree, MaskMode::Unmasked);
    let mut g = Gaussian::isotropic([0.0; 3], 1.0, 0.5, [0.5; 3]);
    g.sh = vec![[0.0; 3]; k];
    let lerp = |lo: f32, hi: f32, t: f32| lo + t * (hi - lo);
    let sh_stride = 3 * (k - 1);
    for (v, row) in vertex_rows.chunks_exact(vertex_el.stride()).enumerate() {
        let b = &bounds[v / CHUNK];
        let p = unpack_11_10_11(u32_at(row, vertex_at[0]));
        let s = unpack_11_10_11(u32_at(row, vertex_at[2]));
        let color = u32_at(row, vertex_at[3]);
        g.mean = std::array::from_fn(|a| lerp(b[a], b[3 + a], p[a]));
        g.log_scale = std::array::from_fn(|a| lerp(b[6 + a], b[9 + a], s[a]));
        g.rotation = unpack_rotation(u32_at(row, vertex_at[1]));
        let rgb = [color >> 24, (color >> 16) & 0xff, (color >> 8) & 0xff].map(|x| unpack_unorm(x, 8));
        g.sh[0] = std::array::from_fn(|a| (lerp(b[12 + a], b[15 + a], rgb[a]) - 0.5) / SH_C0);
        g.opacity_logit = logit(unpack_unorm(color & 0xff, 8).clamp(OPACITY_FLOOR, 1.0 - OPACITY_FLOOR));
        if k > 1 {
            let sh_row = &sh_rows[v * sh_stride..(v + 1) * sh_stride];
            for ch in 0..3 {
                for j in 1..k {
                    g.sh[j][ch] = sh_value(sh_row[sh_at[ch * (k - 1) + j - 1]]);
                }
            }
        }
        // Finite bounds can still decode to infinities (`lo + t * (hi - lo)` with bounds of
        // +-3e38): checked like a standard PLY's values.
        let decoded = [("x", g.mean[0]), ("y", g.mean[1]), ("z", g.mean[2])]
            .into_iter()
            .chain([("scale_0", g.log_scale[0]), ("scale_1", g.log_scale[1]), ("scale_2", g.log_scale[2])])
            .chain([("f_dc_0", g.sh[0][0]), ("f_dc_1", g.sh[0][1]), ("f_dc_2", g.sh[0][2])]);
        for (name, value) in decoded {
            if !value.is_finite() {
                return Err(err(format!("vertex {v}: '{name}' decodes to {value} from the bounds of chunk {}", v / CHUNK)));
            }
        }
        cloud.push(&g)?;
    }
    Ok(cloud)
}

/// Writes a cloud in the compressed layout, atomically.
pub fn write_compressed_ply(cloud: &GaussianCloud, path: &Path) -> Result<(), CoreError> {
    crate::io::write_bytes_atomically(path, &encode_compressed_ply(cloud))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SplitMix64;

    fn random_cloud(n: usize, degree: u32, seed: u64) -> GaussianCloud {
        let mut rng = SplitMix64::new(seed);
        let mut cloud = GaussianCloud::new(degree, MaskMode::Unmasked);
        for _ in 0..n {
            let mut g = Gaussian::isotropic(
                [rng.range(-2.0, 2.0) as f32, rng.range(-1.0, 1.0) as f32, rng.range(0.5, 4.0) as f32],
                0.05,
                rng.range(0.02, 0.98) as f32,
                [rng.uniform(), rng.uniform(), rng.uniform()],
            );
            g.log_scale = [0, 1, 2].map(|_| rng.range(-5.0, -1.0) as f32);
            g.rotation = [0, 1, 2, 3].map(|_| rng.range(-1.0, 1.0) as f32);
            g.sh.resize(sh_coeffs_for_degree(degree), [0.0; 3]);
            for c in g.sh.iter_mut().skip(1) {
                *c = [0, 1, 2].map(|_| rng.range(-0.5, 0.5) as f32);
            }
            cloud.push(&g).unwrap();
        }
        cloud
    }

    fn decode_bytes(bytes: &[u8]) -> Result<GaussianCloud, CoreError> {
        super::super::decode_ply(std::io::Cursor::new(bytes), Path::new("map.compressed.ply"))
    }

    #[test]
    fn round_trip_within_the_quantisation_steps() {
        // 600 Gaussians: two full chunks and a partial one; SH degree 1 exercises the sh element.
        let cloud = random_cloud(600, 1, 3);
        let bytes = encode_compressed_ply(&cloud);
        assert!(bytes.len() < 600 * (16 + 9) + 3 * 72 + 2048, "{} bytes", bytes.len());
        let back = decode_bytes(&bytes).unwrap();
        assert_eq!(back.len(), 600);
        assert_eq!(back.sh_degree(), 1);
        let order = morton_order(&cloud);
        let mut failures = Vec::new();
        for (chunk_index, members) in order.chunks(CHUNK).enumerate() {
            let (p_lo, p_hi) = bounds(members.iter().map(|&i| cloud.means()[i]));
            let (s_lo, s_hi) = bounds(members.iter().map(|&i| cloud.log_scales()[i]));
            let (c_lo, c_hi) = bounds(members.iter().map(|&i| dc_color(cloud.sh_of(i)[0])));
            for (j, &i) in members.iter().enumerate() {
                let d = chunk_index * CHUNK + j;
                // Half a step of 11 (x, z) or 10 (y) bits, plus float rounding.
                let steps = [2047.0f32, 1023.0, 2047.0];
                for a in 0..3 {
                    let tol_p = (p_hi[a] - p_lo[a]) / (2.0 * steps[a]) + 1e-5;
                    let tol_s = (s_hi[a] - s_lo[a]) / (2.0 * steps[a]) + 1e-5;
                    let tol_c = (c_hi[a] - c_lo[a]) / (2.0 * 255.0) / SH_C0 + 1e-4;
                    if !((back.means()[d][a] - cloud.means()[i][a]).abs() <= tol_p) {
                        failures.push(format!("gaussian {i} mean {a}: {} vs {}", back.means()[d][a], cloud.means()[i][a]));
                    }
                    if !((back.log_scales()[d][a] - cloud.log_scales()[i][a]).abs() <= tol_s) {
                        failures.push(format!("gaussian {i} log-scale {a}"));
                    }
                    if !((back.sh_of(d)[0][a] - cloud.sh_of(i)[0][a]).abs() <= tol_c) {
                        failures.push(format!("gaussian {i} f_dc {a}"));
                    }
                    // f_rest: 8 / 256 steps, half a step off at most (bin centres).
                    if !((back.sh_of(d)[1][a] - cloud.sh_of(i)[1][a]).abs() <= 8.0 / 512.0 + 1e-6) {
                        failures.push(format!("gaussian {i} f_rest {a}"));
                    }
                }
                let (o, o_back) = (sigmoid(cloud.opacity_logits()[i]), sigmoid(back.opacity_logits()[d]));
                if !((o - o_back).abs() <= 0.5 / 255.0 + 1e-5) {
                    failures.push(format!("gaussian {i} opacity {o} vs {o_back}"));
                }
                // The same rotation up to sign: |<q, q'>| close to 1 (angle below 0.01 rad).
                let q = cloud.rotations()[i];
                let qn = q.iter().map(|c| c * c).sum::<f32>().sqrt();
                let dot: f32 = q.iter().zip(&back.rotations()[d]).map(|(a, b)| a * b).sum::<f32>() / qn;
                if !(dot.abs() >= (0.005f32).cos()) {
                    failures.push(format!("gaussian {i} rotation: |<q, q'>| = {}", dot.abs()));
                }
            }
        }
        assert!(failures.is_empty(), "{} failures: {}", failures.len(), failures[..failures.len().min(10)].join("; "));
    }

    #[test]
    fn header_is_the_playcanvas_layout() {
        let bytes = encode_compressed_ply(&random_cloud(300, 0, 5));
        let text = String::from_utf8_lossy(&bytes[..bytes.windows(11).position(|w| w == b"end_header\n").unwrap()]).to_string();
        let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with("comment")).collect();
        let mut expected = vec!["ply".to_string(), "format binary_little_endian 1.0".into(), "element chunk 2".into()];
        expected.extend(CHUNK_PROPS.iter().map(|p| format!("property float {p}")));
        expected.push("element vertex 300".into());
        expected.extend(VERTEX_PROPS.iter().map(|p| format!("property uint {p}")));
        assert_eq!(lines, expected);
        // Data: 2 chunks of 18 floats, 300 x 4 uints, no sh element at degree 0.
        assert_eq!(bytes.len(), text.len() + 11 + 2 * 72 + 300 * 16);
    }

    #[test]
    fn packing_matches_worked_values() {
        // Identity rotation: largest index 0 (w), the rest at mid-scale 512 (0.5 * 1023 + 0.5).
        assert_eq!(pack_rotation([1.0, 0.0, 0.0, 0.0]), 512 << 20 | 512 << 10 | 512);
        // A negative largest component flips the sign: the same rotation.
        assert_eq!(pack_rotation([-1.0, 0.0, 0.0, 0.0]), pack_rotation([1.0, 0.0, 0.0, 0.0]));
        // z largest (index 3).
        assert_eq!(pack_rotation([0.0, 0.0, 0.0, 2.0]) >> 30, 3);
        let q = unpack_rotation(pack_rotation([0.0, 0.0, 0.0, 2.0]));
        assert!(q[..3].iter().all(|c| c.abs() < 1e-3) && (q[3] - 1.0).abs() < 1e-6, "{q:?}");
        assert_eq!(pack_11_10_11([1.0, 0.0, 1.0]), 0x7ff << 21 | 0x7ff);
        assert_eq!(pack_11_10_11([0.0, 1.0, 0.0]), 0x3ff << 11);
        assert_eq!(sh_byte(0.0), 128);
        assert_eq!(sh_byte(-10.0), 0);
        assert_eq!(sh_byte(10.0), 255);
        // Morton interleaving: x in the highest of each 3-bit group.
        assert_eq!(spread3(0b11), 0b1001);
    }

    #[test]
    fn empty_and_bad_files() {
        let empty = GaussianCloud::new(0, MaskMode::Unmasked);
        assert_eq!(decode_bytes(&encode_compressed_ply(&empty)).unwrap().len(), 0);
        let mut bytes = encode_compressed_ply(&random_cloud(10, 0, 1));
        bytes.truncate(bytes.len() - 5);
        let e = decode_bytes(&bytes).unwrap_err().to_string();
        assert!(e.contains("fewer than the 10 vertices") && e.contains("map.compressed.ply"), "{e}");
        // A chunk count that does not fit the vertex count.
        let bytes = encode_compressed_ply(&random_cloud(10, 0, 1));
        let text = String::from_utf8_lossy(&bytes).replacen("element chunk 1", "element chunk 2", 1);
        let e = decode_bytes(text.as_bytes()).unwrap_err().to_string();
        assert!(e.contains("2 chunks for 10 vertices"), "{e}");
        // Finite chunk bounds of +-3e38 decode to infinite means: refused, not rendered.
        let mut bytes = encode_compressed_ply(&random_cloud(10, 0, 1));
        let data = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        bytes[data..data + 4].copy_from_slice(&(-3e38f32).to_le_bytes()); // min_x
        bytes[data + 12..data + 16].copy_from_slice(&3e38f32.to_le_bytes()); // max_x
        let e = decode_bytes(&bytes).unwrap_err().to_string();
        assert!(e.contains("'x' decodes to") && e.contains("chunk 0"), "{e}");
    }
}
