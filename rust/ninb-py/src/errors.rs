//! Errors raised from binding code. `ninb-core` knows nothing of Python: its
//! `CoreError` is wrapped in [`NativeError`] here (a local type, so the orphan
//! rule allows `From<NativeError> for PyErr`), which becomes the class of
//! `ninb/errors.py` imported with `pyo3::import_exception!`, so there is one
//! set of classes whether an error starts in Rust or Python. Bindings write
//! `.map_err(NativeError::from)?`. A panic is never caught here: pyo3 turns it
//! into `pyo3_runtime.PanicException` at the function boundary, so it neither
//! aborts the process nor poses as an input error.

use ninb_core::CoreError;
use pyo3::PyErr;

// The classes of `python/ninb/errors.py`, imported when first raised.
pyo3::import_exception!(ninb.errors, ShapeError);
pyo3::import_exception!(ninb.errors, NinbValueError);
pyo3::import_exception!(ninb.errors, BvhError);

/// A core error on its way to Python.
#[derive(Debug)]
pub struct NativeError(pub CoreError);

impl From<CoreError> for NativeError {
    fn from(err: CoreError) -> Self {
        NativeError(err)
    }
}

impl From<NativeError> for PyErr {
    fn from(NativeError(err): NativeError) -> PyErr {
        match err {
            CoreError::Shape(arg, msg) => ShapeError::new_err(format!("{arg}: {msg}")),
            CoreError::Value(arg, msg) => NinbValueError::new_err(format!("{arg}: {msg}")),
            // BvhError(message, file, line): the file and line stay attributes
            CoreError::Bvh { file, line, message } => BvhError::new_err((message, file, line)),
        }
    }
}

/// A `ShapeError` naming the argument `arg`.
pub fn shape_error(arg: &str, msg: impl Into<String>) -> PyErr {
    NativeError(CoreError::Shape(arg.to_string(), msg.into())).into()
}

/// A `NinbValueError` naming the argument `arg`.
pub fn value_error(arg: &str, msg: impl Into<String>) -> PyErr {
    NativeError(CoreError::Value(arg.to_string(), msg.into())).into()
}
