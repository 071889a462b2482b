//! The one error type of the core. With the `python` feature (the binding
//! crate turns it on) it converts into the matching `ninb.errors` exception;
//! the conversion lives here because Rust allows `From<CoreError> for PyErr`
//! only in the crate that defines one of the two types.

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

#[cfg(feature = "python")]
mod python {
    use super::CoreError;
    use pyo3::PyErr;

    // The classes of `python/ninb/errors.py`, imported when first raised.
    pyo3::import_exception!(ninb.errors, ShapeError);
    pyo3::import_exception!(ninb.errors, NinbValueError);
    pyo3::import_exception!(ninb.errors, BvhError);

    impl From<CoreError> for PyErr {
        fn from(err: CoreError) -> PyErr {
            match err {
                CoreError::Shape(arg, msg) => ShapeError::new_err(format!("{arg}: {msg}")),
                CoreError::Value(arg, msg) => NinbValueError::new_err(format!("{arg}: {msg}")),
                CoreError::Bvh { file, line, message } => BvhError::new_err((message, file, line)),
            }
        }
    }
}
