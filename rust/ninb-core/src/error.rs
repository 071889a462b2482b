//! The one error type of the core. The core has no Python dependency: the
//! binding crate wraps it in its own `NativeError` and maps that to the
//! matching `ninb.errors` exception.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    /// An argument has the wrong shape: `(argument, message)`.
    #[error("{0}: {1}")]
    Shape(String, String),
    /// An argument has an invalid value (NaN, out of range, unsorted...).
    #[error("{0}: {1}")]
    Value(String, String),
    /// A BVH file could not be read or written.
    #[error("{file}:{line}: {message}")]
    Bvh { file: String, line: usize, message: String },
}

pub type Result<T> = std::result::Result<T, CoreError>;

/// `Shape(arg, "expected {want} values ({what}), got {got}")` unless `got == want`.
pub fn check_len(arg: &str, got: usize, want: usize, what: &str) -> Result<()> {
    if got != want {
        return Err(CoreError::Shape(arg.into(), format!("expected {want} values ({what}), got {got}")));
    }
    Ok(())
}
