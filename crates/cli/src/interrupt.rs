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

/// Exit status after an interrupt (128 + SIGINT, as shells report it).
pub const INTERRUPTED_EXIT: i32 = 130;

/// Installs the handler once, at start-up.
pub fn install() -> anyhow::Result<()> {
    ctrlc::set_handler(|| {
        if GRACEFUL.load(Ordering::SeqCst) && !STOP.swap(true, Ordering::SeqCst) {
            eprintln!("interrupted: finishing with the frames processed so far and writing the results (Ctrl-C again to quit now)");
            return;
        }
        for d in lock().clone() {
            if let Err(e) = std::fs::remove_dir_all(&d) {
                eprintln!("interrupted: could not remove the temporary folder {}: {e}", d.display());
            }
        }
        eprintln!("interrupted");
        std::process::exit(INTERRUPTED_EXIT);
    })
    .map_err(|e| anyhow::anyhow!("cannot install the Ctrl-C handler: {e}"))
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
