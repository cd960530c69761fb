//! Ctrl-C (and SIGTERM): this program's temporary folders are removed before it exits with
//! status 130. Results folders need nothing here: they are written so that a kill at any point
//! leaves the old or the new complete result (see `results`).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

static TEMP_DIRS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Exit status after an interrupt (128 + SIGINT, as shells report it).
pub const INTERRUPTED_EXIT: i32 = 130;

/// Installs the handler once, at start-up.
pub fn install() -> anyhow::Result<()> {
    ctrlc::set_handler(|| {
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
