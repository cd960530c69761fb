//! File-level safety shared by every reader and writer of this crate: atomic writes and the
//! limits that sizes read from files are checked against before anything is allocated.
//!
//! ## Atomic writes
//! [`write_atomically`] writes into a temporary file in the destination's own folder (so the
//! final rename never crosses a filesystem), flushes it to disk, then renames it over the
//! destination. A reader sees either the old complete file or the new complete one, never a
//! torn or empty file; a failed write leaves the destination as it was and removes the
//! temporary file (a process killed mid-write leaves at most a hidden `.motiongs-*.tmp` file).
//!
//! ## Limits
//! Sizes read from files (image sizes in a calibration, vertex counts in a PLY header) are
//! checked against these bounds and against the bytes the file really holds, with checked
//! arithmetic, before any buffer is allocated.

use crate::CoreError;
use std::io::Write;
use std::path::Path;

/// Largest image side accepted from a camera description (pixels).
pub const MAX_IMAGE_SIDE: u32 = 16_384;
/// Largest image area accepted from a camera description (pixels): 4096 x 4096, twice 4K UHD.
/// The memory budget it keeps: a render holds about 60 bytes a pixel (colour, depth, opacity,
/// the blending state, the encoded PNG; measured 1.04 GB peak at this size with a 156k-Gaussian
/// map), so the largest camera renders inside a 2 GB address space (`ulimit -v`).
pub const MAX_IMAGE_PIXELS: u64 = 4096 * 4096;
/// Largest vertex count accepted from a PLY header (a 3DGS map of 100 million Gaussians).
pub const MAX_PLY_VERTICES: u64 = 100_000_000;
/// Most properties of a PLY vertex (3DGS degree 3 has 62; masks and extras fit easily).
pub const MAX_PLY_PROPERTIES: usize = 256;
/// Longest PLY header line, bytes.
pub const MAX_PLY_HEADER_LINE: usize = 1024;
/// Most PLY header lines (comments included).
pub const MAX_PLY_HEADER_LINES: usize = 4096;

/// Largest coordinate accepted in a trajectory file (metres): far beyond any scene, small
/// enough that sums of squared errors stay finite.
pub const MAX_POSITION_M: f64 = 1e9;

/// The kinds of file this program reads, each with the largest size read
/// ([`FileKind::limit`]); every read goes through [`open_regular`], [`read_bounded`] or
/// [`read_text`], which refuse anything but a regular file and anything larger.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// A configuration, calibration, camera, manifest or other small text file: 16 MiB.
    Config,
    /// A trajectory or a TUM/Replica list: 256 MiB (millions of poses).
    List,
    /// Network weights (safetensors): 1 GiB.
    Weights,
    /// An image: 512 MiB (a 16-bit 16384 x 16384 PNG stored raw).
    Image,
    /// A map (PLY): 32 GiB; its header's counts are checked against the file's size.
    Map,
}

impl FileKind {
    /// Largest file read, bytes.
    pub const fn limit(self) -> u64 {
        const MIB: u64 = 1 << 20;
        match self {
            FileKind::Config => 16 * MIB,
            FileKind::List => 256 * MIB,
            FileKind::Weights => 1024 * MIB,
            FileKind::Image => 512 * MIB,
            FileKind::Map => 32 * 1024 * MIB,
        }
    }

    fn noun(self) -> &'static str {
        match self {
            FileKind::Config => "a configuration or calibration file",
            FileKind::List => "a trajectory or file list",
            FileKind::Weights => "a weights file",
            FileKind::Image => "an image",
            FileKind::Map => "a map",
        }
    }
}

/// Opens `path` for reading after checking that it is a regular file (symbolic links
/// followed) of at most `kind`'s limit; returns the file and its size.
pub fn open_regular(path: &Path, kind: FileKind) -> Result<(std::fs::File, u64), CoreError> {
    let meta = std::fs::metadata(path).map_err(|e| CoreError::io(path, e))?;
    if !meta.is_file() {
        let ft = meta.file_type();
        let what = if ft.is_dir() { "a folder" } else { special_kind(&ft) };
        return Err(CoreError::NotAFile { path: path.to_path_buf(), kind: format!("{what}; expected {}", kind.noun()) });
    }
    let size = meta.len();
    if size > kind.limit() {
        return Err(CoreError::TooLarge {
            path: path.to_path_buf(),
            message: format!("{size} bytes, more than {} allows ({} bytes)", kind.noun(), kind.limit()),
        });
    }
    let file = std::fs::File::open(path).map_err(|e| CoreError::io(path, e))?;
    Ok((file, size))
}

#[cfg(unix)]
fn special_kind(ft: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_fifo() {
        "a pipe"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "a special file"
    }
}

#[cfg(not(unix))]
fn special_kind(_ft: &std::fs::FileType) -> &'static str {
    "a special file"
}

/// The bytes of `path` (see [`open_regular`]); a file that grows past the limit while being
/// read is refused too.
pub fn read_bounded(path: &Path, kind: FileKind) -> Result<Vec<u8>, CoreError> {
    use std::io::Read;
    let (file, size) = open_regular(path, kind)?;
    let mut bytes = Vec::with_capacity(size as usize);
    file.take(kind.limit() + 1).read_to_end(&mut bytes).map_err(|e| CoreError::io(path, e))?;
    if bytes.len() as u64 > kind.limit() {
        return Err(CoreError::TooLarge { path: path.to_path_buf(), message: format!("grew past {} bytes while being read", kind.limit()) });
    }
    Ok(bytes)
}

/// The text of `path` (see [`read_bounded`]), UTF-8, without a leading byte-order mark.
pub fn read_text(path: &Path, kind: FileKind) -> Result<String, CoreError> {
    let bytes = read_bounded(path, kind)?;
    let text = String::from_utf8(bytes).map_err(|e| {
        CoreError::parse(path, 0, format!("not UTF-8 text (invalid byte at offset {})", e.utf8_error().valid_up_to()))
    })?;
    Ok(match text.strip_prefix('\u{feff}') {
        Some(rest) => rest.to_string(),
        None => text,
    })
}

/// Prefix of the temporary files of [`write_atomically`], so that leftovers of a killed
/// process are recognisable.
pub const TEMP_PREFIX: &str = ".motiongs-";
/// Suffix of the temporary files of [`write_atomically`].
pub const TEMP_SUFFIX: &str = ".tmp";

/// Writes `path` atomically: `write` fills a temporary file beside it, which is synced and
/// renamed over `path` only when `write` succeeded. Errors name `path`.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), CoreError> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let io = |e: std::io::Error| CoreError::io(path, e);
    let mut tmp = temp_file_in(dir).map_err(io)?;
    {
        let mut buffered = std::io::BufWriter::new(tmp.as_file_mut());
        write(&mut buffered).map_err(io)?;
        buffered.flush().map_err(io)?;
    }
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

/// Permissions of the files written: what `umask 022` gives a new file (the temporary files of
/// `tempfile` are private, `0600`, which would make results unreadable to others).
#[cfg(unix)]
const FILE_MODE: u32 = 0o644;

/// A new temporary file in `dir`, named [`TEMP_PREFIX`]`*`[`TEMP_SUFFIX`], with the permissions
/// of an ordinary new file; removed when dropped unless persisted.
pub fn temp_file_in(dir: &Path) -> std::io::Result<tempfile::NamedTempFile> {
    temp_file_tagged(dir, "")
}

/// [`temp_file_in`] whose name carries `tag` after the prefix (`.motiongs-TAG*.tmp`), so that
/// the writer that made it can tell its own temporary files from anyone else's.
pub fn temp_file_tagged(dir: &Path, tag: &str) -> std::io::Result<tempfile::NamedTempFile> {
    let prefix = format!("{TEMP_PREFIX}{tag}");
    let mut b = tempfile::Builder::new();
    b.prefix(&prefix).suffix(TEMP_SUFFIX);
    #[cfg(unix)]
    b.permissions(std::os::unix::fs::PermissionsExt::from_mode(FILE_MODE));
    b.tempfile_in(dir)
}

/// [`write_atomically`] of a byte buffer.
pub fn write_bytes_atomically(path: &Path, bytes: &[u8]) -> Result<(), CoreError> {
    write_atomically(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_keeps_the_old_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_bytes_atomically(&p, b"old").unwrap();
        let e = write_atomically(&p, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("disk on fire"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("a.txt") && e.to_string().contains("disk on fire"), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "temporary file left behind");
        write_bytes_atomically(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, FILE_MODE, "{mode:o}");
        }
    }

    #[test]
    fn reads_refuse_devices_folders_and_oversized_files_and_drop_a_bom() {
        let dir = tempfile::tempdir().unwrap();
        #[cfg(unix)]
        {
            let e = read_bounded(Path::new("/dev/zero"), FileKind::Config).unwrap_err().to_string();
            assert!(e.contains("/dev/zero") && e.contains("character device"), "{e}");
            let link = dir.path().join("zero.json");
            std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
            let e = read_text(&link, FileKind::Config).unwrap_err().to_string();
            assert!(e.contains("zero.json") && e.contains("not a regular file"), "{e}");
        }
        let e = read_bounded(dir.path(), FileKind::List).unwrap_err().to_string();
        assert!(e.contains("a folder"), "{e}");
        let big = dir.path().join("big.toml");
        let f = std::fs::File::create(&big).unwrap();
        f.set_len(FileKind::Config.limit() + 1).unwrap();
        let e = read_text(&big, FileKind::Config).unwrap_err().to_string();
        assert!(e.contains("big.toml") && e.contains("more than"), "{e}");
        let bom = dir.path().join("bom.json");
        std::fs::write(&bom, "\u{feff}{\"a\": 1}").unwrap();
        assert_eq!(read_text(&bom, FileKind::Config).unwrap(), "{\"a\": 1}");
        std::fs::write(&bom, [0xff, 0xfe, 0x00]).unwrap();
        assert!(read_text(&bom, FileKind::Config).unwrap_err().to_string().contains("not UTF-8"));
    }

    #[test]
    fn a_missing_folder_is_named() {
        let e = write_bytes_atomically(Path::new("/nonexistent/dir/x.bin"), b"x").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dir/x.bin"), "{e}");
    }
}
