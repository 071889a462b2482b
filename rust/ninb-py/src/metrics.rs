//! Bindings of the metric kernels (`jerk`, `foot_skating`, `keyframe_error`
//! / `keyframe_error_idx`, `mpjpe`). Positions are (B, T, J, 3) float32/float64; outputs follow the
//! input dtype.
//!
//! C-contiguous, aligned arrays are read in place (see `arrays::In`). There
//! is no separate NaN scan: the kernels report NaN/inf in the data they read
//! (see `ninb_core::metrics`).
//!
//! GIL: calls that read fewer than [`GIL_RELEASE_MIN`] values run with the
//! GIL held (releasing and re-taking it costs more than the work); larger
//! ones release it for the kernel.

use ndarray::{ArrayView2, ArrayView4};
use ninb_core::metrics as km;
use ninb_core::rotation::Real;
use numpy::{Element, IntoPyArray, PyArrayDyn};
use pyo3::prelude::*;

use crate::arrays::{dtype_of, fmt_shape, run, Dt, In};
use crate::errors::{shape_error, NativeError};

/// Calls reading fewer values than this keep the GIL.
pub(crate) const GIL_RELEASE_MIN: usize = 1 << 16;

/// Runs the kernel with the GIL released when it reads at least
/// `GIL_RELEASE_MIN` values, else on this thread with the GIL held.
fn call<R: Send>(py: Python<'_>, values: usize, f: impl FnOnce() -> Result<R, ninb_core::CoreError> + Send) -> PyResult<R> {
    if values >= GIL_RELEASE_MIN {
        run(py, f)
    } else {
        Ok(f().map_err(NativeError::from)?)
    }
}

fn pos4<'py, T: Element + Copy>(arg: &str, obj: &Bound<'py, PyAny>) -> PyResult<(In<'py, T>, usize, usize, usize)> {
    let p = In::<T>::new(arg, obj)?;
    let s = p.shape();
    if s.len() != 4 || s[3] != 3 {
        return Err(shape_error(arg, format!("expected shape (B, T, J, 3), got {}", fmt_shape(s))));
    }
    let (b, t, j) = (s[0], s[1], s[2]);
    Ok((p, b, t, j))
}

/// (pos, gt_pos, B, T, J)
type Pair<'py, T> = (In<'py, T>, In<'py, T>, usize, usize, usize);

/// The (B, T, J, 3) view of positions read by `pos4` / `pair`.
fn view4<T>(data: &[T], b: usize, t: usize, j: usize) -> ArrayView4<'_, T> {
    ArrayView4::from_shape((b, t, j, 3), data).expect("shape checked by pos4")
}

fn pair<'py, T: Element + Copy>(pos: &Bound<'py, PyAny>, gt: &Bound<'py, PyAny>) -> PyResult<Pair<'py, T>> {
    let (p, b, t, j) = pos4::<T>("pos", pos)?;
    let g = In::<T>::new("gt_pos", gt)?;
    if g.shape() != p.shape() {
        return Err(shape_error(
            "gt_pos",
            format!("expected shape {} (same as pos), got {}", fmt_shape(p.shape()), fmt_shape(g.shape())),
        ));
    }
    Ok((p, g, b, t, j))
}

fn jerk_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (p, b, t, j) = pos4::<T>("pos", pos)?;
    if t < 4 {
        return Err(shape_error("pos", format!("expected shape (B, T, J, 3) with T >= 4, got {}", fmt_shape(p.shape()))));
    }
    let data = p.data(); // borrowed from the guard `p`, which outlives the call
    let out = call(py, data.len(), move || km::jerk(view4(data, b, t, j)))?;
    Ok(out.into_pyarray(py).into_any().unbind())
}

/// Per-frame jerk (B, T-3) of positions (B, T, J, 3).
#[pyfunction]
fn jerk(py: Python<'_>, pos: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    match dtype_of("pos", pos)? {
        Dt::F32 => jerk_t::<f32>(py, pos),
        Dt::F64 => jerk_t::<f64>(py, pos),
    }
}

fn skate_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>, feet: Vec<usize>, p: km::SkateParams) -> PyResult<Py<PyAny>> {
    let (x, b, t, j) = pos4::<T>("pos", pos)?;
    if t < 2 {
        return Err(shape_error("pos", format!("expected shape (B, T, J, 3) with T >= 2, got {}", fmt_shape(x.shape()))));
    }
    let data = x.data();
    let out = call(py, b * t * feet.len() * 3, move || km::foot_skating(view4(data, b, t, j), &feet, &p))?;
    Ok(out.into_pyarray(py).into_any().unbind())
}

/// Foot-skating ratio per sample (B,); reads only the `feet` joints of `pos`.
#[pyfunction]
#[pyo3(signature = (pos, feet, *, fps, height_threshold, velocity_threshold, all_feet, avg_window, up_axis))]
#[allow(clippy::too_many_arguments)]
fn foot_skating(
    py: Python<'_>,
    pos: &Bound<'_, PyAny>,
    feet: Vec<usize>,
    fps: f64,
    height_threshold: f64,
    velocity_threshold: f64,
    all_feet: bool,
    avg_window: Option<usize>,
    up_axis: usize,
) -> PyResult<Py<PyAny>> {
    let p = km::SkateParams { fps, height_threshold, velocity_threshold, all_feet, avg_window, up_axis };
    match dtype_of("pos", pos)? {
        Dt::F32 => skate_t::<f32>(py, pos, feet, p),
        Dt::F64 => skate_t::<f64>(py, pos, feet, p),
    }
}

fn kpe_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>, gt: &Bound<'_, PyAny>, mask: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (p, g, b, t, j) = pair::<T>(pos, gt)?;
    if mask.cast::<PyArrayDyn<u8>>().is_err() {
        return Err(shape_error("key_frames", "expected a uint8 mask array"));
    }
    let m = In::<u8>::new("key_frames", mask)?;
    if m.shape() != [b, t] {
        return Err(shape_error("key_frames", format!("expected a mask of shape ({b}, {t}), got {}", fmt_shape(m.shape()))));
    }
    let (pd, gd, md) = (p.data(), g.data(), m.data());
    let keys = md.iter().filter(|&&k| k != 0).count();
    let mask = ArrayView2::from_shape((b, t), md).expect("mask shape checked");
    let out = call(py, 2 * keys * j * 3, move || km::keyframe_error(view4(pd, b, t, j), view4(gd, b, t, j), mask))?;
    Ok(out.into_pyarray(py).into_any().unbind())
}

/// Keyframe error per sample (B,), `mask` a uint8 (B, T) keyframe mask; only
/// the keyframes of `pos` / `gt_pos` are read.
#[pyfunction]
fn keyframe_error(py: Python<'_>, pos: &Bound<'_, PyAny>, gt_pos: &Bound<'_, PyAny>, mask: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    match dtype_of("pos", pos)? {
        Dt::F32 => kpe_t::<f32>(py, pos, gt_pos, mask),
        Dt::F64 => kpe_t::<f64>(py, pos, gt_pos, mask),
    }
}

fn kpe_idx_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>, gt: &Bound<'_, PyAny>, idx: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (p, g, b, t, j) = pair::<T>(pos, gt)?;
    if idx.cast::<PyArrayDyn<i64>>().is_err() {
        return Err(shape_error("key_frames", "expected an int64 index array"));
    }
    let ix = In::<i64>::new("key_frames", idx)?;
    let (k, shared) = match ix.shape() {
        [k] => (*k, true),
        [bb, k] if *bb == b => (*k, false),
        s => {
            return Err(shape_error("key_frames", format!("expected shape (K,), ({b}, K) or a bool mask ({b}, {t}), got {}", fmt_shape(s))))
        }
    };
    let (pd, gd) = (p.data(), g.data());
    // range-checked, sorted and de-duplicated here; (K,) is repeated for every sample
    let (keys, starts) = km::keys_from_indices(ix.data(), b, k, shared, t).map_err(NativeError::from)?;
    let out = call(py, 2 * keys.len() * j * 3, move || {
        km::keyframe_error_keys(view4(pd, b, t, j), view4(gd, b, t, j), &keys, &starts)
    })?;
    Ok(out.into_pyarray(py).into_any().unbind())
}

/// Keyframe error per sample (B,) from int64 frame indices `idx`: (K,) shared
/// by the batch or (B, K) per sample (duplicates count once; range-checked
/// here). Only the keyframes of `pos` / `gt_pos` are read.
#[pyfunction]
fn keyframe_error_idx(py: Python<'_>, pos: &Bound<'_, PyAny>, gt_pos: &Bound<'_, PyAny>, idx: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    match dtype_of("pos", pos)? {
        Dt::F32 => kpe_idx_t::<f32>(py, pos, gt_pos, idx),
        Dt::F64 => kpe_idx_t::<f64>(py, pos, gt_pos, idx),
    }
}

fn mpjpe_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>, gt: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (p, g, b, t, j) = pair::<T>(pos, gt)?;
    let (pd, gd) = (p.data(), g.data());
    let out = call(py, 2 * pd.len(), move || km::mpjpe(view4(pd, b, t, j), view4(gd, b, t, j)))?;
    Ok(out.into_pyarray(py).into_any().unbind())
}

/// MPJPE per sample (B,).
#[pyfunction]
fn mpjpe(py: Python<'_>, pos: &Bound<'_, PyAny>, gt_pos: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    match dtype_of("pos", pos)? {
        Dt::F32 => mpjpe_t::<f32>(py, pos, gt_pos),
        Dt::F64 => mpjpe_t::<f64>(py, pos, gt_pos),
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(jerk, m)?)?;
    m.add_function(wrap_pyfunction!(foot_skating, m)?)?;
    m.add_function(wrap_pyfunction!(keyframe_error, m)?)?;
    m.add_function(wrap_pyfunction!(keyframe_error_idx, m)?)?;
    m.add_function(wrap_pyfunction!(mpjpe, m)?)?;
    Ok(())
}
