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
//! - **One writer at a time.** Before anything is staged, the run takes an advisory lock
//!   (`flock`, through `std::fs::File::try_lock`) on [`LOCK`] in the folder and writes its pid
//!   and a token unique to the run there; a second run on the same folder fails at once naming
//!   the holder's pid. Every temporary file a run makes in the folder is named
//!   `.motiongs-TOKEN-*.tmp`, and a commit removes only its own such files and those of the
//!   killed run whose token the lock file still holds: never another live run's, never a
//!   user's `.motiongs-notes.tmp`. The lock file is removed when the run ends; a killed run
//!   leaves it behind, naming the staged files to clear.
//! - **Checked up front**: the folder is created, locked and probed for writing before the run
//!   starts.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The manifest of a complete result, written last.
pub const MANIFEST: &str = "motiongs-results.json";
/// Present while a result is being renamed into place.
pub const JOURNAL: &str = ".motiongs-writing.json";
/// The advisory lock of the run writing the folder: holds `PID TOKEN`.
pub const LOCK: &str = ".motiongs-lock";
/// Longest lock file read back (a pid and a token).
const MAX_LOCK_BYTES: u64 = 256;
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
        let text = motiongs_core::io::read_text(&dir.join(MANIFEST), motiongs_core::io::FileKind::Config).ok()?;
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
    let text = motiongs_core::io::read_text(&dir.join(JOURNAL), motiongs_core::io::FileKind::Config).ok()?;
    serde_json::from_str(&text).ok()
}

/// Whether `name` is a temporary file of the run with `token` (`.motiongs-TOKEN-*.tmp`).
fn is_temporary_of(name: &str, token: &str) -> bool {
    name.strip_prefix(motiongs_core::io::TEMP_PREFIX)
        .and_then(|rest| rest.strip_prefix(token))
        .is_some_and(|rest| rest.starts_with('-') && rest.ends_with(motiongs_core::io::TEMP_SUFFIX))
}

/// A token no other run shares: the pid and the time, hashed with a random key.
fn new_token() -> String {
    use std::hash::BuildHasher;
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    format!("{:016x}", std::collections::hash_map::RandomState::new().hash_one((std::process::id(), now)))
}

/// What a lock file says: `(pid, token)`.
fn parse_lock(text: &str) -> Option<(u32, String)> {
    let mut it = text.split_whitespace();
    let pid = it.next()?.parse().ok()?;
    let token = it.next()?;
    (token.len() == 16 && token.bytes().all(|b| b.is_ascii_hexdigit())).then(|| (pid, token.to_string()))
}

fn read_lock_text(file: &mut std::fs::File) -> String {
    use std::io::Read;
    let mut text = String::new();
    // A lock file that cannot be read names no holder; the caller says so.
    if let Err(e) = file.take(MAX_LOCK_BYTES).read_to_string(&mut text) {
        tracing::debug!(error = %e, "could not read the lock file");
        text.clear();
    }
    text
}

/// Takes the folder's lock: `(the open lock file, the token a killed run left in it)`.
fn take_lock(dir: &Path, token: &str) -> Result<(std::fs::File, Option<String>)> {
    use std::io::{Seek, Write};
    let path = dir.join(LOCK);
    loop {
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("--out {}: cannot create the lock file {LOCK}", dir.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = parse_lock(&read_lock_text(&mut file)).map_or_else(|| "pid unknown".to_string(), |(pid, _)| format!("pid {pid}"));
                bail!(
                    "--out {}: another motiongs run ({holder}) is writing this folder; wait for it to finish or choose another --out",
                    dir.display()
                );
            }
            Err(std::fs::TryLockError::Error(e)) => bail!("--out {}: cannot lock {LOCK}: {e}", dir.display()),
        }
        // The holder before us may have removed the file between our open and our lock: then
        // we hold the lock of a name that no longer exists; open it again.
        if !same_file(&file, &path) {
            continue;
        }
        let stale = parse_lock(&read_lock_text(&mut file)).map(|(_, t)| t);
        let io = |e: std::io::Error| anyhow::anyhow!("--out {}: cannot write the lock file {LOCK}: {e}", dir.display());
        file.set_len(0).map_err(io)?;
        file.rewind().map_err(io)?;
        writeln!(file, "{} {token}", std::process::id()).map_err(io)?;
        file.sync_all().map_err(io)?;
        return Ok((file, stale));
    }
}

/// Whether the open `file` is the one `path` names now.
#[cfg(unix)]
fn same_file(file: &std::fs::File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Windows cannot remove an open file: the name is the file.
#[cfg(not(unix))]
fn same_file(_file: &std::fs::File, _path: &Path) -> bool {
    true
}

fn test_pause(what: &str) {
    let Some(ms) = std::env::var(PAUSE_ENV).ok().and_then(|v| v.parse::<u64>().ok()) else { return };
    eprintln!("test-hook: paused after {what}");
    std::thread::sleep(std::time::Duration::from_millis(ms));
}

/// A results folder checked and locked before the run and written after it; dropping it
/// releases the lock.
pub struct ResultsDir {
    dir: PathBuf,
    /// Names the previous result (manifest or interrupted journal) owns.
    previous: Vec<String>,
    /// This run's token: its temporary files are `.motiongs-TOKEN-*.tmp`.
    token: String,
    /// The token of a killed run found in the lock file: its staged files are removed.
    stale_token: Option<String>,
    /// The open, locked [`LOCK`] file.
    lock: Option<std::fs::File>,
}

impl Drop for ResultsDir {
    fn drop(&mut self) {
        if let Some(lock) = self.lock.take() {
            // Removed while still held, so a run that opens it afterwards gets a new file (see
            // `take_lock`). A failure leaves a lock file naming this run's token, which the
            // next run reads as a killed run's: nothing is lost, so it is only logged.
            if let Err(e) = std::fs::remove_file(self.dir.join(LOCK)) {
                tracing::debug!(dir = %self.dir.display(), error = %e, "could not remove the lock file");
            }
            drop(lock);
        }
    }
}

impl ResultsDir {
    /// Creates the folder if needed, refuses a foreign non-empty one unless `overwrite` is
    /// [`Overwrite::Force`], and checks that it is writable.
    pub fn prepare(dir: &Path, overwrite: Overwrite) -> Result<Self> {
        if dir.exists() && !dir.is_dir() {
            bail!("--out {}: exists and is not a folder", dir.display());
        }
        if !dir.exists()
            && let Ok(target) = std::fs::read_link(dir)
        {
            bail!("--out {}: a symbolic link to {}, which does not exist; create the folder or choose another --out", dir.display(), target.display());
        }
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create the results folder {}", dir.display()))?;
        let token = new_token();
        let (lock, stale_token) = take_lock(dir, &token)?;
        // The killed run that left its token is gone (its lock was released): its staged files
        // go now, before this run can be killed in turn and the token be forgotten.
        if let Some(stale) = &stale_token {
            remove_temporaries_of(dir, stale)?;
        }
        let mut results = Self { dir: dir.to_path_buf(), previous: Vec::new(), token, stale_token, lock: Some(lock) };
        let manifest = Manifest::read(dir);
        let journal = read_journal(dir);
        let ours = manifest.is_some() || journal.is_some() || results.stale_token.is_some();
        if !ours && overwrite == Overwrite::Refuse {
            let foreign: Vec<String> = std::fs::read_dir(dir)
                .with_context(|| format!("cannot list {}", dir.display()))?
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n != LOCK && !is_temporary_of(n, &results.token))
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
        let probe = results.temp_file().with_context(|| format!("--out {}: the folder is not writable", dir.display()))?;
        probe.close().with_context(|| format!("--out {}: cannot remove a probe file", dir.display()))?;
        results.previous = manifest.map(|m| m.files.into_iter().map(|f| f.name).collect()).unwrap_or_default();
        results.previous.extend(journal.map(|j| j.names).unwrap_or_default());
        Ok(results)
    }

    /// A new temporary file of this run in the folder.
    fn temp_file(&self) -> std::io::Result<tempfile::NamedTempFile> {
        motiongs_core::io::temp_file_tagged(&self.dir, &format!("{}-", self.token))
    }

    /// Writes `name` in the folder atomically, through a temporary file of this run.
    fn write_atomically(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let target = self.dir.join(name);
        let io = |e: std::io::Error| anyhow::anyhow!("{}: {e}", target.display());
        let mut tmp = self.temp_file().map_err(io)?;
        std::io::Write::write_all(tmp.as_file_mut(), bytes).map_err(io)?;
        tmp.as_file().sync_all().map_err(io)?;
        tmp.persist(&target).map_err(|e| io(e.error))?;
        Ok(())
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
            let mut tmp = self.temp_file().with_context(|| format!("cannot write into {}", dir.display()))?;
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
        self.write_atomically(JOURNAL, &journal)?;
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
        self.write_atomically(MANIFEST, &serde_json::to_vec_pretty(&manifest)?)?;
        remove_if_present(&dir.join(JOURNAL))?;
        // Leftovers of this run (a killed run's went in `prepare`); nothing else, whatever its
        // name.
        remove_temporaries_of(dir, &self.token)?;
        sync_dir(dir);
        Ok(())
    }
}

/// A name inside the folder (no separators, not `..`): a manifest is read from disk and must
/// not make this program remove files elsewhere.
fn is_plain_name(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\'])
}

/// Removes the temporary files of the run with `token` from `dir`.
fn remove_temporaries_of(dir: &Path, token: &str) -> Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?.flatten() {
        if is_temporary_of(&entry.file_name().to_string_lossy(), token) {
            remove_if_present(&entry.path())?;
        }
    }
    Ok(())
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
    fn one_writer_at_a_time_and_only_its_own_temporary_files_go() {
        let d = tempfile::tempdir().unwrap();
        let first = ResultsDir::prepare(d.path(), Overwrite::Refuse).unwrap();
        let e = ResultsDir::prepare(d.path(), Overwrite::Force).err().unwrap().to_string();
        assert!(e.contains(&format!("pid {}", std::process::id())) && e.contains("another motiongs run"), "{e}");
        // Another writer's staged file and a user's file named like ours both survive.
        let other = d.path().join(".motiongs-0123456789abcdef-x.tmp");
        std::fs::write(&other, "another run's").unwrap();
        std::fs::write(d.path().join(".motiongs-notes.tmp"), "mine").unwrap();
        first.commit(vec![("a.txt", b"1".to_vec())]).unwrap();
        assert!(other.exists());
        assert_eq!(std::fs::read(d.path().join(".motiongs-notes.tmp")).unwrap(), b"mine");
        assert!(!d.path().join(LOCK).exists(), "the lock file outlived its run");
        // The lock is free again once the run is over, also for a run that fails before writing.
        drop(ResultsDir::prepare(d.path(), Overwrite::Refuse).unwrap());
        assert!(!d.path().join(LOCK).exists());

        // A killed run leaves its lock file and staged files: the next run clears exactly those.
        let killed = "fedcba9876543210";
        std::fs::write(d.path().join(LOCK), format!("4242 {killed}\n")).unwrap();
        let staged = d.path().join(format!(".motiongs-{killed}-abc.tmp"));
        std::fs::write(&staged, "torn").unwrap();
        let r = ResultsDir::prepare(d.path(), Overwrite::Refuse).unwrap();
        assert_eq!(r.stale_token.as_deref(), Some(killed));
        r.commit(vec![("a.txt", b"2".to_vec())]).unwrap();
        assert!(!staged.exists() && other.exists());
        assert_eq!(names(d.path()), vec![".motiongs-0123456789abcdef-x.tmp", ".motiongs-notes.tmp", "a.txt", MANIFEST]);
        Manifest::read(d.path()).unwrap().verify(d.path()).unwrap();
    }

    #[test]
    fn a_lock_file_says_its_holder_and_token() {
        assert_eq!(parse_lock("17 0123456789abcdef\n"), Some((17, "0123456789abcdef".into())));
        assert_eq!(parse_lock("17 ../../etc"), None);
        assert_eq!(parse_lock(""), None);
        assert!(is_temporary_of(".motiongs-0123456789abcdef-Xy1.tmp", "0123456789abcdef"));
        assert!(!is_temporary_of(".motiongs-0123456789abcdefXy1.tmp", "0123456789abcdef"));
        assert!(!is_temporary_of(".motiongs-notes.tmp", "0123456789abcdef"));
        assert_eq!(new_token().len(), 16);
        assert_ne!(new_token(), new_token());
    }

    #[test]
    fn fnv1a64_matches_its_reference_values() {
        // Published test vectors of 64-bit FNV-1a.
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }
}
