//! Typed errors of the format layer: what was wrong, where, and what to do about it.

use std::path::PathBuf;

/// A problem inside a file's bytes, independent of where the bytes came from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FormatError {
    #[error("the file is empty")]
    Empty,
    #[error("bad header: {0}")]
    Header(String),
    #[error("truncated data: {what} needs {needed} bytes but only {available} are left")]
    Truncated { what: String, needed: usize, available: usize },
    #[error("line {line}: cannot read {text:?} as a number")]
    Number { line: usize, text: String },
    #[error("line {line}: expected at least {expected} values, found {found}")]
    Columns { line: usize, expected: usize, found: usize },
    #[error("unsupported: {0}")]
    Unsupported(String),
    #[error("{0}")]
    Invalid(String),
    #[error("the cloud holds no points")]
    NoPoints,
    #[error(
        "{count} point(s) have NaN or infinite coordinates (first at index {first}); remove them, \
         or read with `drop_non_finite` (CLI: --drop-invalid) to skip them"
    )]
    NonFinite { count: usize, first: usize },
}

impl FormatError {
    pub(crate) fn truncated(what: impl Into<String>, needed: usize, available: usize) -> Self {
        FormatError::Truncated { what: what.into(), needed, available }
    }
}

/// Errors of the file-level functions.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{}: unknown point cloud format; use one of .ply .pcd .npy .pth/.pt .bin (KITTI) .xyz .txt .csv",
        path.display()
    )]
    UnknownFormat { path: PathBuf },
    #[error("{}: not a valid {format} file: {source}", path.display())]
    Format {
        path: PathBuf,
        format: &'static str,
        #[source]
        source: FormatError,
    },
}
