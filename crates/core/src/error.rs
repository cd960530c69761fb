//! The error type of `motiongs-core`.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in `motiongs-core`. Errors about files name the file and,
/// for text formats, the 1-based line.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// An image buffer whose length does not match its size, or a zero size.
    #[error("image of {width}x{height}x{channels} cannot hold {len} values")]
    ImageSize {
        /// Width given.
        width: u32,
        /// Height given.
        height: u32,
        /// Channels expected.
        channels: usize,
        /// Length of the data.
        len: usize,
    },
    /// An image file that could not be read or written.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What the decoder or encoder said.
        message: String,
    },
    /// A depth image that is not 16-bit single channel.
    #[error("{path}: depth must be a 16-bit single-channel PNG, found {found}")]
    DepthFormat {
        /// The file.
        path: PathBuf,
        /// The colour type found.
        found: String,
    },
    /// Intrinsics with a zero size or a non-positive or non-finite focal length.
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    /// A file that could not be opened, read or written. The OS error is part of the message
    /// and deliberately not a `source()`, so that error-chain printers (anyhow's `{:#}`) do not
    /// print it twice.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        error: std::io::Error,
    },
    /// A malformed line of a text file.
    #[error("{}{}: {message}", path.display(), line_suffix(*line))]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number (0 when the problem is not on one line).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A dataset that is structurally wrong (missing lists, nothing associated, sizes).
    #[error("dataset {path}: {message}")]
    Dataset {
        /// The dataset folder or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A PLY file that is not a 3DGS point cloud this crate can read.
    #[error("{path}: PLY: {message}")]
    Ply {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Metric inputs that cannot be evaluated (too few poses, size mismatch).
    #[error("metric: {0}")]
    Metric(String),
    /// A size read from a file (or given) beyond what the file holds or a sane limit
    /// (see [`crate::io`]); checked before anything is allocated.
    #[error("{path}: {message}")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Which size, its value and the bound.
        message: String,
    },
    /// A path given as a file that is not a regular file (a folder, a device such as
    /// `/dev/zero`, a pipe), checked before reading.
    #[error("{path}: not a regular file ({kind})")]
    NotAFile {
        /// The path.
        path: PathBuf,
        /// What it is instead.
        kind: String,
    },
    /// A function argument outside its documented domain.
    #[error("invalid input: {0}")]
    InvalidInput(String),
}

/// `:LINE` for a known line, nothing for 0 (a problem of the whole file).
fn line_suffix(line: usize) -> String {
    if line == 0 { String::new() } else { format!(":{line}") }
}

impl CoreError {
    pub(crate) fn image(path: &Path, e: impl std::fmt::Display) -> Self {
        CoreError::Image { path: path.to_path_buf(), message: e.to_string() }
    }
    pub(crate) fn io(path: &Path, error: std::io::Error) -> Self {
        CoreError::Io { path: path.to_path_buf(), error }
    }
    pub(crate) fn parse(path: &Path, line: usize, message: impl Into<String>) -> Self {
        CoreError::Parse { path: path.to_path_buf(), line, message: message.into() }
    }
    pub(crate) fn dataset(path: &Path, message: impl Into<String>) -> Self {
        CoreError::Dataset { path: path.to_path_buf(), message: message.into() }
    }
}
