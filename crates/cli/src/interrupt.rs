//! Ctrl-C (and SIGTERM).
//!
//! While a SLAM run is under way ([`Graceful`] is alive), the first interrupt asks it to stop:
//! it finishes with the frames processed so far and writes their results, then the program
//! exits with status 130. Any other interrupt (a second one, or one outside a run) exits at
//! once, after removing this program's temporary folders. Results folders need nothing here:
//! they are written so that a kill at any point leaves the old or the new complete result (see
//! `results`).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

static TEMP_DIRS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());
/// A run that polls [`stop_requested`] is under way.
static GRACEFUL: AtomicBool = AtomicBool::new(false);
/// The run was asked to stop.
static STOP: AtomicBool = AtomicBool::new(false);
/// The handler is removing the temporary folders and will exit the process.
static EXITING: AtomicBool = AtomicBool::new(false);
/// Longest wait of [`wait_if_exiting`] (the handler's removal takes milliseconds).
const EXIT_WAIT: std::time::Duration = std::time::Duration::from_secs(30);

/// Exit status after an interrupt (128 + SIGINT, as shells report it).
pub const INTERRUPTED_EXIT: i32 = 130;

/// Installs the handler once, at start-up.
pub fn install() -> anyhow::Result<()> {
    ctrlc::set_handler(|| {
        if GRACEFUL.load(Ordering::SeqCst) && !STOP.swap(true, Ordering::SeqCst) {
            eprintln!("interrupted: finishing with the frames processed so far and writing the results (Ctrl-C again to quit now)");
            return;
        }
        EXITING.store(true, Ordering::SeqCst);
        for d in lock().clone() {
            if let Err(e) = remove_while_written(&d) {
                eprintln!("interrupted: could not remove the temporary folder {}: {e}", d.display());
            }
        }
        eprintln!("interrupted");
        std::process::exit(INTERRUPTED_EXIT);
    })
    .map_err(|e| anyhow::anyhow!("cannot install the Ctrl-C handler: {e}"))
}

/// Attempts at removing a temporary folder on interrupt, [`REMOVE_RETRY`] apart.
const REMOVE_ATTEMPTS: usize = 50;
const REMOVE_RETRY: std::time::Duration = std::time::Duration::from_millis(10);

/// Removes `dir` while other threads may still be writing into it: it is first renamed out
/// of the way (so no new file can appear under its name), then removed, again while a file
/// created just before the rename lands in it ("Directory not empty").
fn remove_while_written(dir: &Path) -> std::io::Result<()> {
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let doomed = parent.join(format!("{name}.removing"));
    let target = match std::fs::rename(dir, &doomed) {
        Ok(()) => doomed,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        // Not movable (another file system's mount point): removed where it is.
        Err(_) => dir.to_path_buf(),
    };
    let mut result = Ok(());
    for _ in 0..REMOVE_ATTEMPTS {
        result = match std::fs::remove_dir_all(&target) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            r => r,
        };
        if result.is_ok() {
            break;
        }
        std::thread::sleep(REMOVE_RETRY);
    }
    result
}

/// Called before the program ends on an error: while the handler removes the temporary
/// folders (whose removal may be what made the main thread fail), waits for it to exit the
/// process, so that the folders are gone before the program is.
pub fn wait_if_exiting() {
    let start = std::time::Instant::now();
    while EXITING.load(Ordering::SeqCst) && start.elapsed() < EXIT_WAIT {
        std::thread::sleep(REMOVE_RETRY);
    }
}

/// Whether the run was asked to stop (polled between frames).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// Marks a run that stops gracefully on the first interrupt, while this value lives.
pub struct Graceful(());

impl Graceful {
    pub fn new() -> Self {
        GRACEFUL.store(true, Ordering::SeqCst);
        Graceful(())
    }
}

impl Drop for Graceful {
    fn drop(&mut self) {
        GRACEFUL.store(false, Ordering::SeqCst);
    }
}

/// Registers a temporary folder for removal on interrupt while this value lives.
pub struct RemoveOnInterrupt(PathBuf);

impl RemoveOnInterrupt {
    pub fn new(dir: &Path) -> Self {
        lock().push(dir.to_path_buf());
        Self(dir.to_path_buf())
    }
}

impl Drop for RemoveOnInterrupt {
    fn drop(&mut self) {
        lock().retain(|d| d != &self.0);
    }
}

fn lock() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    // A panic while the list was held leaves it usable: it is a plain list of paths.
    TEMP_DIRS.lock().unwrap_or_else(|p| p.into_inner())
}
