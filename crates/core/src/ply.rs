//! The standard 3DGS PLY layout, so that common splat viewers open our maps.
//!
//! Binary little endian, one `vertex` element with float properties
//! `x y z nx ny nz f_dc_0..2 f_rest_0.. opacity scale_0..2 rot_0..3` (opacity as logit, scales
//! as logs, quaternion `w x y z`). `f_rest` is channel-major as in 3DGS: `f_rest[c * (K-1) + k-1]`
//! holds coefficient `k` of channel `c`. A masked cloud adds a `mask_logit` property, which
//! viewers ignore.
//!
//! [`decode_ply`] also reads PlayCanvas's compressed layout (elements `chunk`, `vertex`, `sh`),
//! which [`encode_compressed_ply`] writes (see the `compressed` module: 16 bytes a Gaussian at
//! SH degree 0, lossy).

use crate::{CoreError, GaussianCloud, MaskMode, sh_coeffs_for_degree};
use std::collections::HashMap;
use crate::io::{MAX_PLY_HEADER_LINE, MAX_PLY_HEADER_LINES, MAX_PLY_PROPERTIES, MAX_PLY_VERTICES};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

mod compressed;
pub use compressed::{CHUNK as COMPRESSED_CHUNK, encode_compressed_ply, write_compressed_ply};

/// Property names in file order for a cloud of SH degree `degree`.
fn property_names(degree: u32, masked: bool) -> Vec<String> {
    let rest = 3 * (sh_coeffs_for_degree(degree) - 1);
    let mut names: Vec<String> = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).into();
    names.extend((0..rest).map(|i| format!("f_rest_{i}")));
    names.push("opacity".into());
    names.extend((0..3).map(|i| format!("scale_{i}")));
    names.extend((0..4).map(|i| format!("rot_{i}")));
    if masked {
        names.push("mask_logit".into());
    }
    names
}

/// Encodes a cloud as 3DGS PLY bytes.
pub fn encode_ply(cloud: &GaussianCloud) -> Vec<u8> {
    let names = property_names(cloud.sh_degree(), cloud.mask_logits().is_some());
    let mut out = Vec::with_capacity(200 + cloud.len() * names.len() * 4);
    let _ = write!(out, "ply\nformat binary_little_endian 1.0\nelement vertex {}\n", cloud.len());
    for n in &names {
        let _ = writeln!(out, "property float {n}");
    }
    out.extend_from_slice(b"end_header\n");
    let k = cloud.coeffs();
    for i in 0..cloud.len() {
        let mut put = |x: f32| out.extend_from_slice(&x.to_le_bytes());
        cloud.means()[i].iter().for_each(|&x| put(x));
        (0..3).for_each(|_| put(0.0));
        let sh = cloud.sh_of(i);
        sh[0].iter().for_each(|&x| put(x));
        for c in 0..3 {
            for coeff in sh.iter().skip(1) {
                put(coeff[c]);
            }
        }
        put(cloud.opacity_logits()[i]);
        cloud.log_scales()[i].iter().for_each(|&x| put(x));
        cloud.rotations()[i].iter().for_each(|&x| put(x));
        if let Some(m) = cloud.mask_logits() {
            put(m[i]);
        }
    }
    debug_assert!(k >= 1);
    out
}

/// Writes a cloud as a 3DGS PLY file, atomically (see [`crate::io::write_atomically`]).
pub fn write_ply(cloud: &GaussianCloud, path: &Path) -> Result<(), CoreError> {
    crate::io::write_bytes_atomically(path, &encode_ply(cloud))
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Scalar {
    F32,
    F64,
    U8,
    U32,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        match s {
            "float" | "float32" => Some(Scalar::F32),
            "double" | "float64" => Some(Scalar::F64),
            "uchar" | "uint8" => Some(Scalar::U8),
            "uint" | "uint32" => Some(Scalar::U32),
            _ => None,
        }
    }
    fn size(self) -> usize {
        match self {
            Scalar::F32 => 4,
            Scalar::F64 => 8,
            Scalar::U8 => 1,
            Scalar::U32 => 4,
        }
    }
    fn read(self, b: &[u8]) -> f32 {
        match self {
            Scalar::F32 => f32::from_le_bytes(b[..4].try_into().expect("4 bytes")),
            Scalar::F64 => f64::from_le_bytes(b[..8].try_into().expect("8 bytes")) as f32,
            Scalar::U8 => b[0] as f32,
            Scalar::U32 => u32::from_le_bytes(b[..4].try_into().expect("4 bytes")) as f32,
        }
    }
}

/// The values of one vertex row in property order.
fn row_values<'a>(row: &'a [u8], props: &'a [(String, Scalar)]) -> impl Iterator<Item = f32> + 'a {
    let mut offset = 0;
    props.iter().map(move |(_, s)| {
        let x = s.read(&row[offset..]);
        offset += s.size();
        x
    })
}

/// Reads up to `len` bytes, growing the buffer in bounded chunks as data arrives (a length
/// that a header claims is never allocated up front).
fn read_at_most(reader: &mut impl Read, len: usize) -> std::io::Result<Vec<u8>> {
    const CHUNK: usize = 1 << 20;
    let mut data = Vec::new();
    while data.len() < len {
        let want = (len - data.len()).min(CHUNK);
        let start = data.len();
        data.resize(start + want, 0);
        let got = read_full(reader, &mut data[start..])?;
        data.truncate(start + got);
        if got < want {
            break;
        }
    }
    Ok(data)
}

/// Fills `buf` as far as the reader has data; returns the bytes read.
fn read_full(reader: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut done = 0;
    while done < buf.len() {
        match reader.read(&mut buf[done..]) {
            Ok(0) => break,
            Ok(k) => done += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(done)
}

/// Reads a 3DGS PLY file (binary little endian; float, double or uchar properties in any order).
pub fn read_ply(path: &Path) -> Result<GaussianCloud, CoreError> {
    let (file, _) = crate::io::open_regular(path, crate::io::FileKind::Map)?;
    decode_ply(BufReader::new(file), path)
}

/// Decodes 3DGS PLY from a reader; `path` names the source in errors.
///
/// Hostile input is an error, never an abort: header lines, their number and the properties are
/// bounded ([`crate::io`]), the vertex count is bounded by [`MAX_PLY_VERTICES`] and the data
/// size computed with checked arithmetic, and the vertex data is read in bounded chunks, so
/// memory grows only with the bytes the file really holds.
pub fn decode_ply(mut reader: impl BufRead, path: &Path) -> Result<GaussianCloud, CoreError> {
    let err = |m: String| CoreError::Ply { path: path.to_path_buf(), message: m };
    let elements = parse_header(&mut reader, path)?;
    let names: Vec<&str> = elements.iter().map(|e| e.name.as_str()).collect();
    match names.as_slice() {
        ["vertex"] => decode_standard(reader, path, &elements[0]),
        ["chunk", "vertex"] | ["chunk", "vertex", "sh"] => compressed::decode(reader, path, &elements),
        [] => Err(err("no vertex element".into())),
        other => Err(err(format!("elements {other:?} are neither the 3DGS layout (vertex) nor the compressed one (chunk, vertex[, sh])"))),
    }
}

/// An element of a PLY header: its name, count and scalar properties.
struct Element {
    name: String,
    count: u64,
    props: Vec<(String, Scalar)>,
}

impl Element {
    /// Bytes of one row.
    fn stride(&self) -> usize {
        self.props.iter().map(|(_, s)| s.size()).sum()
    }
}

/// The elements of a binary little-endian PLY header, the reader left at the data. Bounded
/// as [`decode_ply`] says.
fn parse_header(reader: &mut impl BufRead, path: &Path) -> Result<Vec<Element>, CoreError> {
    let err = |m: String| CoreError::Ply { path: path.to_path_buf(), message: m };
    let mut line = String::new();
    let mut lines_read = 0usize;
    let mut read_line = |line: &mut String| -> Result<(), CoreError> {
        line.clear();
        lines_read += 1;
        if lines_read > MAX_PLY_HEADER_LINES {
            return Err(err(format!("header has more than {MAX_PLY_HEADER_LINES} lines")));
        }
        let limit = MAX_PLY_HEADER_LINE as u64 + 1;
        let n = reader.take(limit).read_line(line).map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidData => err(format!("header line {lines_read} is not UTF-8 text")),
            _ => CoreError::io(path, e),
        })?;
        if n == 0 {
            return Err(err("header ends before end_header".into()));
        }
        if n as u64 == limit && !line.ends_with('\n') {
            return Err(err(format!("header line {lines_read} is longer than {MAX_PLY_HEADER_LINE} bytes")));
        }
        Ok(())
    };
    read_line(&mut line)?;
    if line.trim() != "ply" {
        return Err(err("not a PLY file (no 'ply' magic)".into()));
    }
    let mut elements: Vec<Element> = Vec::new();
    let mut format_seen = false;
    loop {
        read_line(&mut line)?;
        let toks: Vec<&str> = line.split_whitespace().collect();
        match toks.as_slice() {
            ["end_header"] => break,
            ["format", fmt, _] => {
                if *fmt != "binary_little_endian" {
                    return Err(err(format!("format '{fmt}' is not supported (binary_little_endian only)")));
                }
                format_seen = true;
            }
            ["element", name, n] => {
                if elements.len() == 3 {
                    return Err(err(format!("element '{name}': more than three elements")));
                }
                if elements.iter().any(|e| e.name == *name) {
                    return Err(err(format!("element '{name}' is declared twice")));
                }
                let c: u64 = n.parse().map_err(|_| err(format!("bad {name} count '{n}'")))?;
                if c > MAX_PLY_VERTICES {
                    return Err(CoreError::TooLarge {
                        path: path.to_path_buf(),
                        message: format!("PLY header declares {c} {name} rows, more than the limit of {MAX_PLY_VERTICES}"),
                    });
                }
                elements.push(Element { name: name.to_string(), count: c, props: Vec::new() });
            }
            ["property", "list", ..] => return Err(err("list properties are not supported".into())),
            ["property", ty, name] => {
                let Some(el) = elements.last_mut() else {
                    return Err(err(format!("property '{name}' before any element")));
                };
                let s = Scalar::parse(ty).ok_or_else(|| err(format!("property '{name}' has unsupported type '{ty}'")))?;
                if el.props.iter().any(|(n, _)| n == name) {
                    return Err(err(format!("property '{name}' is declared twice")));
                }
                if el.props.len() == MAX_PLY_PROPERTIES {
                    return Err(err(format!("more than {MAX_PLY_PROPERTIES} {} properties", el.name)));
                }
                el.props.push((name.to_string(), s));
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            other => return Err(err(format!("unexpected header line '{}'", other.join(" ")))),
        }
    }
    if !format_seen {
        return Err(err("no 'format' line".into()));
    }
    Ok(elements)
}

/// Reads the rows of `el` (all of them, or an error naming what is missing).
fn read_rows(reader: &mut impl Read, path: &Path, el: &Element) -> Result<Vec<u8>, CoreError> {
    let stride = el.stride();
    let too_large = || CoreError::TooLarge {
        path: path.to_path_buf(),
        message: format!("{} {} rows of {stride} bytes overflow the address space", el.count, el.name),
    };
    let bytes = el.count.checked_mul(stride as u64).ok_or_else(too_large)?;
    let bytes = usize::try_from(bytes).map_err(|_| too_large())?;
    let data = read_at_most(reader, bytes).map_err(|e| CoreError::io(path, e))?;
    if data.len() < bytes {
        let what = if el.name == "vertex" { "vertices".to_string() } else { format!("{} rows", el.name) };
        return Err(CoreError::Ply {
            path: path.to_path_buf(),
            message: format!("file holds fewer than the {} {what} its header declares ({} of {bytes} data bytes)", el.count, data.len()),
        });
    }
    Ok(data)
}

/// The standard layout: one `vertex` element.
fn decode_standard(mut reader: impl BufRead, path: &Path, el: &Element) -> Result<GaussianCloud, CoreError> {
    let err = |m: String| CoreError::Ply { path: path.to_path_buf(), message: m };
    let props = &el.props;

    let mut offsets: HashMap<&str, (usize, Scalar)> = HashMap::new();
    let mut stride = 0;
    for (name, s) in props {
        offsets.insert(name.as_str(), (stride, *s));
        stride += s.size();
    }
    let rest = props.iter().filter(|(n, _)| n.starts_with("f_rest_")).count();
    let degree = (0..=3u32)
        .find(|&d| 3 * (sh_coeffs_for_degree(d) - 1) == rest)
        .ok_or_else(|| err(format!("{rest} f_rest properties match no SH degree 0-3")))?;
    let k = sh_coeffs_for_degree(degree);
    let get = |name: &str| offsets.get(name).copied().ok_or_else(|| err(format!("missing property '{name}'")));
    let req = |names: &[&str]| names.iter().map(|n| get(n)).collect::<Result<Vec<_>, _>>();
    let pos = req(&["x", "y", "z"])?;
    let dc = req(&["f_dc_0", "f_dc_1", "f_dc_2"])?;
    let rest_names: Vec<String> = (0..rest).map(|i| format!("f_rest_{i}")).collect();
    let rest_offs = rest_names.iter().map(|n| get(n)).collect::<Result<Vec<_>, _>>()?;
    let opacity = get("opacity")?;
    let scale = req(&["scale_0", "scale_1", "scale_2"])?;
    let rot = req(&["rot_0", "rot_1", "rot_2", "rot_3"])?;
    let mask = offsets.get("mask_logit").copied();

    let data = read_rows(&mut reader, path, el)?;
    let mut cloud = GaussianCloud::new(degree, if mask.is_some() { MaskMode::Masked } else { MaskMode::Unmasked });
    let mut g = crate::Gaussian::isotropic([0.0; 3], 1.0, 0.5, [0.5; 3]);
    g.sh = vec![[0.0; 3]; k];
    let rd = |row: &[u8], (o, s): (usize, Scalar)| s.read(&row[o..]);
    for (v, row) in data.chunks_exact(stride).enumerate() {
        if let Some(((name, _), _)) = props.iter().zip(row_values(row, props)).find(|(_, x)| !x.is_finite()) {
            return Err(err(format!("vertex {v}: property '{name}' is not finite")));
        }
        g.mean = [rd(row, pos[0]), rd(row, pos[1]), rd(row, pos[2])];
        g.sh[0] = [rd(row, dc[0]), rd(row, dc[1]), rd(row, dc[2])];
        for c in 0..3 {
            for j in 1..k {
                g.sh[j][c] = rd(row, rest_offs[c * (k - 1) + j - 1]);
            }
        }
        g.opacity_logit = rd(row, opacity);
        g.log_scale = [rd(row, scale[0]), rd(row, scale[1]), rd(row, scale[2])];
        g.rotation = [rd(row, rot[0]), rd(row, rot[1]), rd(row, rot[2]), rd(row, rot[3])];
        if let Some(m) = mask {
            g.mask_logit = rd(row, m);
        }
        cloud.push(&g)?;
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Gaussian;

    #[test]
    fn roundtrip_degree_3_with_mask() {
        let mut cloud = GaussianCloud::new(3, MaskMode::Masked);
        for i in 0..5 {
            let mut g = Gaussian::isotropic([i as f32, 2.0, -1.0], 0.2, 0.3, [0.1, 0.2, 0.3]);
            g.sh = (0..16).map(|k| [k as f32, 100.0 + k as f32, 200.0 + k as f32 + i as f32]).collect();
            g.rotation = [0.5, 0.5, -0.5, 0.5];
            g.mask_logit = -i as f32;
            cloud.push(&g).unwrap();
        }
        let bytes = encode_ply(&cloud);
        let back = decode_ply(std::io::Cursor::new(&bytes), Path::new("m.ply")).unwrap();
        assert_eq!(back.means(), cloud.means());
        assert_eq!(back.sh(), cloud.sh());
        assert_eq!(back.rotations(), cloud.rotations());
        assert_eq!(back.mask_logits(), cloud.mask_logits());
        // Channel-major f_rest: f_rest_0 is coefficient 1 of red, f_rest_15 coefficient 1 of green.
        let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let f = |idx: usize| f32::from_le_bytes(bytes[header_end + 4 * idx..header_end + 4 * idx + 4].try_into().unwrap());
        assert_eq!(f(9), 1.0); // f_rest_0
        assert_eq!(f(9 + 15), 101.0); // f_rest_15
    }

    #[test]
    fn errors_name_the_problem() {
        let p = Path::new("bad.ply");
        let e = decode_ply(std::io::Cursor::new(b"plx\n"), p).unwrap_err();
        assert!(e.to_string().contains("bad.ply"));
        let e = decode_ply(std::io::Cursor::new(b"ply\nformat ascii 1.0\nend_header\n"), p).unwrap_err();
        assert!(e.to_string().contains("ascii"));
        let cloud = GaussianCloud::from_gaussians(&[Gaussian::isotropic([0.0; 3], 0.1, 0.5, [0.5; 3])], MaskMode::Unmasked).unwrap();
        let mut bytes = encode_ply(&cloud);
        bytes.truncate(bytes.len() - 3);
        let e = decode_ply(std::io::Cursor::new(bytes), p).unwrap_err();
        assert!(e.to_string().contains("fewer"), "{e}");
    }

    /// A header over the given body.
    fn with_header(count: &str, props: &[&str], body: &[u8]) -> Vec<u8> {
        let mut b = format!("ply\nformat binary_little_endian 1.0\nelement vertex {count}\n").into_bytes();
        for p in props {
            b.extend_from_slice(format!("property float {p}\n").as_bytes());
        }
        b.extend_from_slice(b"end_header\n");
        b.extend_from_slice(body);
        b
    }

    #[test]
    fn hostile_headers_are_errors_before_any_allocation() {
        let p = Path::new("hostile.ply");
        let names = property_names(0, false);
        let props: Vec<&str> = names.iter().map(String::as_str).collect();
        let decode = |b: Vec<u8>| decode_ply(std::io::Cursor::new(b), p).unwrap_err().to_string();
        // A count far beyond the data (and beyond the limit), and one whose byte size wraps u64.
        let e = decode(with_header("50000000", &props, &[0u8; 100]));
        assert!(e.contains("fewer than the 50000000 vertices") && e.contains("hostile.ply"), "{e}");
        let e = decode(with_header("18446744073709551615", &props, &[]));
        assert!(e.contains("more than the limit"), "{e}");
        let e = decode(with_header("99999999999999999999999", &props, &[]));
        assert!(e.contains("bad vertex count"), "{e}");
        // A header line without end, duplicate properties, a non-finite value.
        let mut long = b"ply\ncomment ".to_vec();
        long.extend(std::iter::repeat_n(b'x', 1 << 20));
        let e = decode(long);
        assert!(e.contains("longer than"), "{e}");
        let mut dup = props.clone();
        dup.push("x");
        let e = decode(with_header("0", &dup, &[]));
        assert!(e.contains("declared twice"), "{e}");
        let mut body = vec![0u8; 4 * props.len()];
        body[4 * 7..4 * 8].copy_from_slice(&f32::NAN.to_le_bytes());
        let e = decode(with_header("1", &props, &body));
        assert!(e.contains("vertex 0") && e.contains("f_dc_1") && e.contains("not finite"), "{e}");
    }
}
