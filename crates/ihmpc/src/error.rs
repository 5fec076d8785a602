//! The library's error type.

use thiserror::Error;

/// Everything that can go wrong in the library, each variant naming what was wrong.
#[derive(Debug, Error)]
pub enum Error {
    /// A user-supplied value is out of range or malformed; `field` names it.
    #[error("invalid value for `{field}`: {reason}")]
    InvalidInput {
        /// The offending field, as the user wrote it (for example `time_step`).
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A vector or matrix has the wrong length.
    #[error("wrong dimension for `{field}`: expected {expected}, got {got}")]
    Dimension {
        /// The offending field.
        field: String,
        /// The length the model needs.
        expected: usize,
        /// The length that was given.
        got: usize,
    },
    /// A computation produced a non-finite number where a finite one was needed.
    #[error("non-finite value in {0}")]
    NonFinite(String),
    /// A numerical solver failed; the message says which and why.
    #[error("{solver} failed: {reason}")]
    Solver {
        /// The solver's name.
        solver: &'static str,
        /// Why it failed.
        reason: String,
    },
    /// An input/output failure, with the path involved.
    #[error("cannot access {path}")]
    Io {
        /// The file that could not be read or written.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

/// The library's result type.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::InvalidInput`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidInput {
            field: field.into(),
            reason: reason.into(),
        }
    }
}
