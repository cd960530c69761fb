//! The results folder of `run` and `demo`: what may be written where, and how.
//!
//! - **Nothing of the user's is touched.** A folder that is neither empty nor a previous result
//!   of this program (it has no [`MANIFEST`] and no [`JOURNAL`]) is refused unless `--force`;
//!   even then only the files of a result are written. Files this program did not write are
//!   never removed: only the names an earlier manifest or journal lists, and this program's own
//!   temporary files, are.
//! - **A folder is the old complete result or the new complete one.** Every file is first
//!   written to a temporary file in the folder and synced; then a journal naming the files is
//!   written, the old manifest removed, each file renamed into place, stale files of the old
//!   result removed, and the new manifest written last. The manifest lists each file with its
//!   size and FNV-1a hash, so a reader can check the folder against it. A kill before the
//!   renames leaves the old result with its manifest; a kill during them (a few renames) leaves
//!   a folder with a journal and no manifest, which the next run recognises as its own.
//! - **Checked up front**: the folder is created and probed for writing before the run starts.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The manifest of a complete result, written last.
pub const MANIFEST: &str = "motiongs-results.json";
/// Present while a result is being renamed into place.
pub const JOURNAL: &str = ".motiongs-writing.json";
/// Test hook: milliseconds to pause after each file is staged and after each is renamed into
/// place, announced on stderr (`test-hook: paused after staging NAME`), so that a test can kill
/// the process at a known point.
pub const PAUSE_ENV: &str = "MOTIONGS_TEST_PAUSE_MS";

/// Whether an existing folder that is not a result of this program may be written into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overwrite {
    /// Refuse such a folder.
    Refuse,
    /// Write the result's files into it (`--force`); other files stay untouched.
    Force,
}

impl From<bool> for Overwrite {
    fn from(force: bool) -> Self {
        if force { Overwrite::Force } else { Overwrite::Refuse }
    }
}

/// One file of a result, as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileEntry {
    /// File name inside the folder.
    pub name: String,
    /// Size in bytes.
    pub bytes: u64,
    /// FNV-1a 64-bit hash of the contents, hex.
    pub fnv1a64: String,
}

/// The manifest: which program wrote which files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `motiongs`.
    pub program: String,
    /// Version of the program.
    pub version: String,
    /// The files of the result.
    pub files: Vec<FileEntry>,
}

/// The journal: the names being placed and those of the result they replace.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Journal {
    names: Vec<String>,
}

/// FNV-1a, 64 bits: a checksum to tell a torn or foreign file from the one written (not a
/// cryptographic hash; nothing here needs one).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

impl Manifest {
    /// Reads a folder's manifest, if it has one that this program wrote.
    pub fn read(dir: &Path) -> Option<Manifest> {
        let text = std::fs::read_to_string(dir.join(MANIFEST)).ok()?;
        serde_json::from_str::<Manifest>(&text).ok().filter(|m| m.program == "motiongs")
    }

    /// Checks every listed file against its size and hash; the error names the first mismatch.
    #[cfg(test)]
    pub fn verify(&self, dir: &Path) -> Result<()> {
        for f in &self.files {
            let p = dir.join(&f.name);
            let bytes = std::fs::read(&p).with_context(|| format!("{}: listed in the manifest", p.display()))?;
            if bytes.len() as u64 != f.bytes || format!("{:016x}", fnv1a64(&bytes)) != f.fnv1a64 {
                bail!("{}: does not match the manifest", p.display());
            }
        }
        Ok(())
    }
}

fn read_journal(dir: &Path) -> Option<Journal> {
    let text = std::fs::read_to_string(dir.join(JOURNAL)).ok()?;
    serde_json::from_str(&text).ok()
}

fn is_own_temporary(name: &str) -> bool {
    name.starts_with(motiongs_core::io::TEMP_PREFIX) && name.ends_with(motiongs_core::io::TEMP_SUFFIX)
}

fn test_pause(what: &str) {
    let Some(ms) = std::env::var(PAUSE_ENV).ok().and_then(|v| v.parse::<u64>().ok()) else { return };
    eprintln!("test-hook: paused after {what}");
    std::thread::sleep(std::time::Duration::from_millis(ms));
}

/// A results folder checked before the run and written after it.
pub struct ResultsDir {
    dir: PathBuf,
    /// Names the previous result (manifest or interrupted journal) owns.
    previous: Vec<String>,
}

impl ResultsDir {
    /// Creates the folder if needed, refuses a foreign non-empty one unless `overwrite` is
    /// [`Overwrite::Force`], and checks that it is writable.
    pub fn prepare(dir: &Path, overwrite: Overwrite) -> Result<Self> {
        if dir.exists() && !dir.is_dir() {
            bail!("--out {}: exists and is not a folder", dir.display());
        }
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create the results folder {}", dir.display()))?;
        let manifest = Manifest::read(dir);
        let journal = read_journal(dir);
        let ours = manifest.is_some() || journal.is_some();
        if !ours && overwrite == Overwrite::Refuse {
            let foreign: Vec<String> = std::fs::read_dir(dir)
                .with_context(|| format!("cannot list {}", dir.display()))?
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| !is_own_temporary(n))
                .collect();
            if !foreign.is_empty() {
                let mut shown = foreign.clone();
                shown.sort();
                shown.truncate(3);
                bail!(
                    "--out {}: the folder holds files this program did not write ({}{}); choose another folder or pass --force to write the results beside them",
                    dir.display(),
                    shown.join(", "),
                    if foreign.len() > 3 { ", ..." } else { "" }
                );
            }
        }
        let probe = motiongs_core::io::temp_file_in(dir)
            .with_context(|| format!("--out {}: the folder is not writable", dir.display()))?;
        probe.close().with_context(|| format!("--out {}: cannot remove a probe file", dir.display()))?;
        let mut previous: Vec<String> = manifest.map(|m| m.files.into_iter().map(|f| f.name).collect()).unwrap_or_default();
        previous.extend(journal.map(|j| j.names).unwrap_or_default());
        Ok(Self { dir: dir.to_path_buf(), previous })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Writes the result: `files` as `(name, contents)`, then the manifest (see the module docs).
    pub fn commit(self, files: Vec<(&'static str, Vec<u8>)>) -> Result<()> {
        let dir = &self.dir;
        let mut staged = Vec::with_capacity(files.len());
        let mut entries = Vec::with_capacity(files.len());
        for (name, bytes) in &files {
            let mut tmp = motiongs_core::io::temp_file_in(dir)
                .with_context(|| format!("cannot write into {}", dir.display()))?;
            let target = dir.join(name);
            let io = |e: std::io::Error| anyhow::anyhow!("{}: {e}", target.display());
            std::io::Write::write_all(tmp.as_file_mut(), bytes).map_err(io)?;
            tmp.as_file().sync_all().map_err(io)?;
            entries.push(FileEntry { name: name.to_string(), bytes: bytes.len() as u64, fnv1a64: format!("{:016x}", fnv1a64(bytes)) });
            staged.push((tmp, target));
            test_pause(&format!("staging {name}"));
        }
        // From here the folder is in transition: the journal says so and names what it holds.
        let mut names: Vec<String> = entries.iter().map(|e| e.name.clone()).collect();
        names.extend(self.previous.iter().cloned());
        names.sort();
        names.dedup();
        let journal = serde_json::to_vec_pretty(&Journal { names })?;
        motiongs_core::io::write_bytes_atomically(&dir.join(JOURNAL), &journal)?;
        remove_if_present(&dir.join(MANIFEST))?;
        for (tmp, target) in staged {
            tmp.persist(&target).map_err(|e| anyhow::anyhow!("{}: {}", target.display(), e.error))?;
            test_pause(&format!("placing {}", target.file_name().unwrap_or_default().to_string_lossy()));
        }
        for old in &self.previous {
            if !entries.iter().any(|e| &e.name == old) && is_plain_name(old) {
                remove_if_present(&dir.join(old))?;
            }
        }
        let manifest = Manifest { program: "motiongs".into(), version: env!("CARGO_PKG_VERSION").into(), files: entries };
        motiongs_core::io::write_bytes_atomically(&dir.join(MANIFEST), &serde_json::to_vec_pretty(&manifest)?)?;
        remove_if_present(&dir.join(JOURNAL))?;
        // Leftovers of an earlier killed run (its staged files) are this program's own.
        for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?.flatten() {
            if is_own_temporary(&entry.file_name().to_string_lossy()) {
                remove_if_present(&entry.path())?;
            }
        }
        sync_dir(dir);
        Ok(())
    }
}

/// A name inside the folder (no separators, not `..`): a manifest is read from disk and must
/// not make this program remove files elsewhere.
fn is_plain_name(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\'])
}

fn remove_if_present(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(anyhow::anyhow!("cannot remove {}: {e}", path.display())),
    }
}

/// Flushes the folder's entries (the renames) to disk where the platform allows; a failure
/// only weakens durability after a power loss, not the result, so it is logged, not fatal.
fn sync_dir(dir: &Path) {
    if let Err(e) = std::fs::File::open(dir).and_then(|f| f.sync_all()) {
        tracing::debug!(dir = %dir.display(), error = %e, "could not sync the results folder");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    }

    #[test]
    fn a_foreign_folder_is_refused_and_forced_writes_touch_only_results() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("config.toml"), "mine").unwrap();
        let e = ResultsDir::prepare(d.path(), Overwrite::Refuse).err().unwrap().to_string();
        assert!(e.contains("config.toml") && e.contains("--force"), "{e}");
        std::fs::write(d.path().join("notes.txt"), "keep me").unwrap();
        let r = ResultsDir::prepare(d.path(), Overwrite::Force).unwrap();
        r.commit(vec![("map.ply", b"new map".to_vec())]).unwrap();
        assert_eq!(std::fs::read(d.path().join("notes.txt")).unwrap(), b"keep me");
        assert_eq!(std::fs::read(d.path().join("config.toml")).unwrap(), b"mine");
        Manifest::read(d.path()).unwrap().verify(d.path()).unwrap();
    }

    #[test]
    fn a_previous_result_is_replaced_and_its_stale_files_removed() {
        let d = tempfile::tempdir().unwrap();
        ResultsDir::prepare(d.path(), Overwrite::Refuse).unwrap().commit(vec![("a.txt", b"1".to_vec()), ("views.png", b"2".to_vec())]).unwrap();
        std::fs::write(d.path().join("user.txt"), "keep").unwrap();
        // A previous result is ours: no --force needed; views.png is not in the new result.
        ResultsDir::prepare(d.path(), Overwrite::Refuse).unwrap().commit(vec![("a.txt", b"3".to_vec())]).unwrap();
        assert_eq!(names(d.path()), vec!["a.txt", MANIFEST, "user.txt"]);
        assert_eq!(std::fs::read(d.path().join("a.txt")).unwrap(), b"3");
        // A manifest edited to point outside the folder removes nothing there.
        let outside = d.path().join("user.txt");
        let mut m = Manifest::read(d.path()).unwrap();
        m.files.push(FileEntry { name: "../escape".into(), bytes: 0, fnv1a64: String::new() });
        std::fs::write(d.path().join(MANIFEST), serde_json::to_vec(&m).unwrap()).unwrap();
        ResultsDir::prepare(d.path(), Overwrite::Refuse).unwrap().commit(vec![("a.txt", b"4".to_vec())]).unwrap();
        assert!(outside.exists());
        // A tampered file fails verification.
        std::fs::write(d.path().join("a.txt"), "torn").unwrap();
        assert!(Manifest::read(d.path()).unwrap().verify(d.path()).is_err());
    }

    #[test]
    fn fnv1a64_matches_its_reference_values() {
        // Published test vectors of 64-bit FNV-1a.
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }
}
