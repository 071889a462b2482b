//! Errors raised from binding code. Core errors become the classes of
//! `ninb/errors.py` through `From<CoreError> for PyErr` (in `ninb_core::error`,
//! with `pyo3::import_exception!`), so there is one set of classes whether an
//! error starts in Rust or Python. A panic is never caught here: pyo3 turns it
//! into `pyo3_runtime.PanicException` at the function boundary, so it neither
//! aborts the process nor poses as an input error.

use ninb_core::CoreError;
use pyo3::prelude::*;

/// A `ShapeError` naming the argument `arg`.
pub fn shape_error(_py: Python<'_>, arg: &str, msg: impl Into<String>) -> PyErr {
    CoreError::Shape(arg.to_string(), msg.into()).into()
}

/// A `NinbValueError` naming the argument `arg`.
pub fn value_error(_py: Python<'_>, arg: &str, msg: impl Into<String>) -> PyErr {
    CoreError::Value(arg.to_string(), msg.into()).into()
}

/// `PyErr::from(err)`, for `map_err` (kept for the call sites that pass `py`).
pub fn to_py_err(_py: Python<'_>, err: CoreError) -> PyErr {
    err.into()
}
