//! The one error type of the core; the binding crate maps each variant to a
//! Python exception class of `ninb.errors`.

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
