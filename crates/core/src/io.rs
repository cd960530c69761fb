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
/// Largest image area accepted from a camera description (pixels): 8K UHD and some margin.
pub const MAX_IMAGE_PIXELS: u64 = 40_000_000;
/// Largest vertex count accepted from a PLY header (a 3DGS map of 100 million Gaussians).
pub const MAX_PLY_VERTICES: u64 = 100_000_000;
/// Most properties of a PLY vertex (3DGS degree 3 has 62; masks and extras fit easily).
pub const MAX_PLY_PROPERTIES: usize = 256;
/// Longest PLY header line, bytes.
pub const MAX_PLY_HEADER_LINE: usize = 1024;
/// Most PLY header lines (comments included).
pub const MAX_PLY_HEADER_LINES: usize = 4096;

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
    fn a_missing_folder_is_named() {
        let e = write_bytes_atomically(Path::new("/nonexistent/dir/x.bin"), b"x").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dir/x.bin"), "{e}");
    }
}
