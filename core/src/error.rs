//! The one error type of the core library.
//!
//! Every variant names the thing that was wrong (a joint, a field, a file) so that a user reading
//! one line of CLI output knows what to fix without a backtrace.

use std::path::PathBuf;

/// Errors raised by the core library.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A joint value lies outside the joint's limits.
    #[error("joint {joint} = {value:.6} rad is outside its limits [{min:.6}, {max:.6}]")]
    OutOfLimit {
        joint: usize,
        value: f64,
        min: f64,
        max: f64,
    },

    /// A vector or matrix has the wrong length or shape.
    #[error("{what}: expected {expected} values, got {got}")]
    ShapeMismatch {
        what: String,
        expected: usize,
        got: usize,
    },

    /// A configuration value is invalid (e.g. alpha <= beta in the reward).
    #[error("invalid configuration `{field}`: {reason}")]
    InvalidConfig { field: String, reason: String },

    /// An arm or camera preset name is not known.
    #[error("unknown {kind} `{name}` (known: {known})")]
    UnknownPreset {
        kind: &'static str,
        name: String,
        known: String,
    },

    /// A file could not be read or parsed, or failed validation.
    #[error("{}: {reason}", path.display())]
    BadFile { path: PathBuf, reason: String },

    /// An I/O error on a named file.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A numerical procedure (e.g. inverse kinematics) did not converge.
    #[error("{what} did not converge: {reason}")]
    NoConvergence { what: String, reason: String },
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// A file-level validation failure.
    pub fn bad_file(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::BadFile {
            path: path.into(),
            reason: reason.into(),
        }
    }

    /// An invalid configuration field.
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidConfig {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Result alias of the core library.
pub type Result<T, E = Error> = std::result::Result<T, E>;
