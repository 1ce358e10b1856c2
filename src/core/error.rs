//! The one error type of the Vulkan-free core.

use std::path::PathBuf;

/// Errors from loading, validating and preparing volumes and colormaps.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written. The OS error is part of the message and
    /// deliberately not a `source`: a chain printer (`{:#}`) would print it twice.
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// A file's content does not match what its header or flags promise.
    #[error("{path}: {field}: {message}")]
    Format {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// A planned allocation does not fit the memory available (see
    /// [`crate::core::budget`]); refused before allocating.
    #[error("not enough memory: {0}")]
    Memory(String),
    /// A parameter given by the caller is out of its valid range.
    #[error("invalid {field}: {message}")]
    Invalid { field: String, message: String },
}

impl Error {
    /// An `Invalid` error for `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Invalid {
            field: escape_controls(&field.into()),
            message: escape_controls(&message.into()),
        }
    }

    /// A `Format` error for `field` of the file at `path`.
    pub fn format(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Format {
            path: path.into(),
            field: escape_controls(&field.into()),
            message: escape_controls(&message.into()),
        }
    }

    /// An `Io` error for the file at `path`.
    pub fn io(path: impl Into<PathBuf>, error: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            error,
        }
    }
}

/// `s` with control characters (newlines, escape sequences, NUL, ...) written as
/// Rust escapes (`\u{1b}`), so that header text echoed in a message cannot reach the
/// terminal as control bytes; the text itself is kept.
pub fn escape_controls(s: &str) -> String {
    if !s.chars().any(char::is_control) {
        return s.to_string();
    }
    s.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// Result with the core [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
