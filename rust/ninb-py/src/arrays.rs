//! Array arguments of the bindings: the dtype of an argument, borrowed input
//! (read in place when C-contiguous, else copied into a C-ordered buffer), the
//! NaN scan, GIL release and numpy output.
//!
//! Soundness of reading in place with the GIL released: the slice handed to
//! the kernel is borrowed (by the type system) from a `PyReadonlyArray`
//! guard that lives in the calling frame for the whole `py.detach` call, so
//! (1) the guard's strong reference keeps the array object — and with it
//! the buffer — alive; (2) the guard holds numpy's shared borrow flag, so no
//! Rust code (ours or another extension built on the `numpy` crate) can take
//! a `PyReadwriteArray` to the same memory until we return, and the array
//! cannot be resized in place while we hold a reference to it. What a guard
//! cannot stop is *Python* code in another thread writing to the same array
//! while the GIL is released; that is the same contract numpy's own
//! GIL-releasing loops have, and all the kernel does with the memory is
//! read plain floats (every bit pattern is a valid value).

use ndarray::{ArrayD, IxDyn};
use ninb_core::rotation::Real;
use ninb_core::{threads, CoreError};
use numpy::{Element, IntoPyArray, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::{shape_error, value_error, NativeError};

/// The float dtype of an array argument.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Dt {
    F32,
    F64,
}

pub(crate) fn dtype_of(arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<Dt> {
    if obj.cast::<PyArrayDyn<f64>>().is_ok() {
        Ok(Dt::F64)
    } else if obj.cast::<PyArrayDyn<f32>>().is_ok() {
        Ok(Dt::F32)
    } else {
        let what = match obj.getattr("dtype") {
            Ok(d) => format!("dtype {}", d.str().map(|s| s.to_string()).unwrap_or_default()),
            Err(_) => format!("type {}", obj.get_type().name().map(|s| s.to_string()).unwrap_or_default()),
        };
        Err(shape_error(arg, format!("expected a float32 or float64 numpy array, got {what}")))
    }
}

/// An owned, C-ordered copy of an array argument.
pub(crate) struct Owned<T> {
    pub data: Vec<T>,
    pub shape: Vec<usize>,
}

pub(crate) fn owned<T: Element + Copy>(arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<Owned<T>> {
    let arr = obj
        .cast::<PyArrayDyn<T>>()
        .map_err(|_| shape_error(arg, "dtype must match the other float arguments (all float32 or all float64)"))?;
    let ro = arr.try_readonly().map_err(|e| value_error(arg, format!("cannot borrow array: {e}")))?;
    let shape = ro.shape().to_vec();
    // `as_slice` also accepts Fortran-contiguous arrays (memory order), so only take
    // the fast path for C order; `iter()` walks logical (C) order for anything else.
    let data = match ro.as_slice() {
        Ok(s) if ro.is_c_contiguous() => s.to_vec(),
        _ => ro.as_array().iter().copied().collect(),
    };
    Ok(Owned { data, shape })
}

/// Any float array as an owned `f64` copy (used for offsets).
pub(crate) fn owned_f64(arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<Owned<f64>> {
    match dtype_of(arg, obj)? {
        Dt::F64 => owned::<f64>(arg, obj),
        Dt::F32 => {
            let o = owned::<f32>(arg, obj)?;
            Ok(Owned { data: o.data.iter().map(|&v| v as f64).collect(), shape: o.shape })
        }
    }
}

pub(crate) fn check_finite<T: Real>(arg: &str, data: &[T]) -> Result<(), CoreError> {
    use rayon::prelude::*;
    let min_len = threads::min_len(data.len(), 1);
    if data.par_chunks(1 << 15).with_min_len(min_len).any(|c| c.iter().any(|v| !v.to_f64().is_finite())) {
        return Err(CoreError::Value(arg.into(), "contains NaN or infinite values".into()));
    }
    Ok(())
}

pub(crate) fn fmt_shape(s: &[usize]) -> String {
    let inner: Vec<String> = s.iter().map(|d| d.to_string()).collect();
    if inner.len() == 1 {
        format!("({},)", inner[0])
    } else {
        format!("({})", inner.join(", "))
    }
}

/// Releases the GIL, runs `f`, maps its error. A panic unwinds through
/// `detach` (which takes the GIL back) to pyo3's function boundary.
pub(crate) fn run<R: Send>(py: Python<'_>, f: impl FnOnce() -> Result<R, CoreError> + Send) -> PyResult<R> {
    Ok(py.detach(f).map_err(NativeError::from)?)
}

pub(crate) fn to_numpy<T: Element>(py: Python<'_>, data: Vec<T>, shape: &[usize]) -> PyResult<Py<PyAny>> {
    let a = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| value_error("output", format!("internal shape error: {e}")))?;
    Ok(a.into_pyarray(py).into_any().unbind())
}

/// A borrowed numpy array: read in place, or copied when not C-contiguous.
pub(crate) struct In<'py, T: Element> {
    ro: PyReadonlyArrayDyn<'py, T>,
    copy: Option<Vec<T>>,
}

impl<'py, T: Element + Copy> In<'py, T> {
    pub(crate) fn new(arg: &str, obj: &Bound<'py, PyAny>) -> PyResult<Self> {
        let arr = obj
            .cast::<PyArrayDyn<T>>()
            .map_err(|_| shape_error(arg, "dtype must match the other float arguments (all float32 or all float64)"))?;
        let ro = arr.try_readonly().map_err(|e| value_error(arg, format!("cannot borrow array: {e}")))?;
        // `as_slice` accepts Fortran order too: only C order is read in place
        let in_place = ro.is_c_contiguous() && ro.as_slice().is_ok();
        let copy = if in_place { None } else { Some(ro.as_array().iter().copied().collect()) };
        Ok(In { ro, copy })
    }

    pub(crate) fn shape(&self) -> &[usize] {
        self.ro.shape()
    }

    pub(crate) fn data(&self) -> &[T] {
        match &self.copy {
            Some(v) => v,
            // checked in `new`
            None => self.ro.as_slice().unwrap_or(&[]),
        }
    }
}

