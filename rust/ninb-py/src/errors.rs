//! Maps `CoreError` to the exception classes defined in `ninb/errors.py`,
//! so there is one set of classes whether an error starts in Rust or Python.

use ninb_core::CoreError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;

fn raise(py: Python<'_>, class: &str, args: Bound<'_, PyTuple>) -> PyErr {
    match py
        .import("ninb.errors")
        .and_then(|m| m.getattr(class))
        .and_then(|cls| cls.call1(args))
    {
        Ok(exc) => PyErr::from_value(exc),
        Err(e) => e,
    }
}

pub fn to_py_err(py: Python<'_>, err: CoreError) -> PyErr {
    match err {
        CoreError::Shape(arg, msg) => raise(py, "ShapeError", PyTuple::new(py, [format!("{arg}: {msg}")]).unwrap()),
        CoreError::Value(arg, msg) => raise(py, "NinbValueError", PyTuple::new(py, [format!("{arg}: {msg}")]).unwrap()),
        CoreError::Bvh { file, line, message } => {
            let args = (message, file, line).into_pyobject(py).unwrap();
            raise(py, "BvhError", args)
        }
    }
}

/// Convenience: a `ShapeError` raised from binding code.
pub fn shape_error(py: Python<'_>, arg: &str, msg: impl Into<String>) -> PyErr {
    to_py_err(py, CoreError::Shape(arg.to_string(), msg.into()))
}

/// Convenience: a value error (`ninb.errors.NinbValueError`) raised from binding code.
pub fn value_error(py: Python<'_>, arg: &str, msg: impl Into<String>) -> PyErr {
    to_py_err(py, CoreError::Value(arg.to_string(), msg.into()))
}
