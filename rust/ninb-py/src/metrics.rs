//! Bindings of the metric kernels (`jerk`, `foot_skating`, `keyframe_error`,
//! `mpjpe`). Positions are (B, T, J, 3) float32/float64; outputs follow the
//! input dtype. Same copying/NaN/GIL rules as `kinematics.rs`.

use ninb_core::metrics as km;
use ninb_core::rotation::Real;
use numpy::Element;
use pyo3::prelude::*;

use crate::errors::shape_error;
use crate::kinematics::{check_finite, dtype_of, fmt_shape, owned, run, to_numpy, Dt, Owned};

fn pos4<T: Element + Copy>(py: Python<'_>, arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<(Owned<T>, usize, usize, usize)> {
    let p = owned::<T>(py, arg, obj)?;
    if p.shape.len() != 4 || p.shape[3] != 3 {
        return Err(shape_error(py, arg, format!("expected shape (B, T, J, 3), got {}", fmt_shape(&p.shape))));
    }
    let (b, t, j) = (p.shape[0], p.shape[1], p.shape[2]);
    Ok((p, b, t, j))
}

/// (pos, gt_pos, B, T, J)
type Pair<T> = (Owned<T>, Owned<T>, usize, usize, usize);

fn pair<T: Element + Copy>(py: Python<'_>, pos: &Bound<'_, PyAny>, gt: &Bound<'_, PyAny>) -> PyResult<Pair<T>> {
    let (p, b, t, j) = pos4::<T>(py, "pos", pos)?;
    let g = owned::<T>(py, "gt_pos", gt)?;
    if g.shape != p.shape {
        return Err(shape_error(py, "gt_pos", format!("expected shape {} (same as pos), got {}", fmt_shape(&p.shape), fmt_shape(&g.shape))));
    }
    Ok((p, g, b, t, j))
}

fn jerk_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (p, b, t, j) = pos4::<T>(py, "pos", pos)?;
    if t < 4 {
        return Err(shape_error(py, "pos", format!("expected shape (B, T, J, 3) with T >= 4, got {}", fmt_shape(&p.shape))));
    }
    let out = run(py, move || {
        check_finite("pos", &p.data)?;
        let mut o = vec![T::from_f64(0.0); b * (t - 3)];
        km::jerk(&p.data, b, t, j, &mut o)?;
        Ok(o)
    })?;
    to_numpy(py, out, &[b, t - 3])
}

/// Per-frame jerk (B, T-3) of positions (B, T, J, 3).
#[pyfunction]
fn jerk(py: Python<'_>, pos: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    match dtype_of(py, "pos", pos)? {
        Dt::F32 => jerk_t::<f32>(py, pos),
        Dt::F64 => jerk_t::<f64>(py, pos),
    }
}

fn skate_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>, feet: Vec<usize>, p: km::SkateParams) -> PyResult<Py<PyAny>> {
    let (x, b, t, j) = pos4::<T>(py, "pos", pos)?;
    if t < 2 {
        return Err(shape_error(py, "pos", format!("expected shape (B, T, J, 3) with T >= 2, got {}", fmt_shape(&x.shape))));
    }
    let out = run(py, move || {
        check_finite("pos", &x.data)?;
        let mut o = vec![T::from_f64(0.0); b];
        km::foot_skating(&x.data, b, t, j, &feet, &p, &mut o)?;
        Ok(o)
    })?;
    to_numpy(py, out, &[b])
}

/// Foot-skating ratio per sample (B,).
#[pyfunction]
#[pyo3(signature = (pos, feet, fps, height_threshold, velocity_threshold, all_feet, avg_window, up_axis))]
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
    match dtype_of(py, "pos", pos)? {
        Dt::F32 => skate_t::<f32>(py, pos, feet, p),
        Dt::F64 => skate_t::<f64>(py, pos, feet, p),
    }
}

fn kpe_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>, gt: &Bound<'_, PyAny>, mask: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (p, g, b, t, j) = pair::<T>(py, pos, gt)?;
    let m = owned::<u8>(py, "key_frames", mask).map_err(|_| shape_error(py, "key_frames", "expected a uint8 mask array"))?;
    if m.shape != [b, t] {
        return Err(shape_error(py, "key_frames", format!("expected a mask of shape ({b}, {t}), got {}", fmt_shape(&m.shape))));
    }
    let out = run(py, move || {
        check_finite("pos", &p.data)?;
        check_finite("gt_pos", &g.data)?;
        let mut o = vec![T::from_f64(0.0); b];
        km::keyframe_error(&p.data, &g.data, &m.data, b, t, j, &mut o)?;
        Ok(o)
    })?;
    to_numpy(py, out, &[b])
}

/// Keyframe error per sample (B,), `mask` a uint8 (B, T) keyframe mask.
#[pyfunction]
fn keyframe_error(py: Python<'_>, pos: &Bound<'_, PyAny>, gt_pos: &Bound<'_, PyAny>, mask: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    match dtype_of(py, "pos", pos)? {
        Dt::F32 => kpe_t::<f32>(py, pos, gt_pos, mask),
        Dt::F64 => kpe_t::<f64>(py, pos, gt_pos, mask),
    }
}

fn mpjpe_t<T: Real + Element>(py: Python<'_>, pos: &Bound<'_, PyAny>, gt: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (p, g, b, t, j) = pair::<T>(py, pos, gt)?;
    let out = run(py, move || {
        check_finite("pos", &p.data)?;
        check_finite("gt_pos", &g.data)?;
        let mut o = vec![T::from_f64(0.0); b];
        km::mpjpe(&p.data, &g.data, b, t, j, &mut o)?;
        Ok(o)
    })?;
    to_numpy(py, out, &[b])
}

/// MPJPE per sample (B,).
#[pyfunction]
fn mpjpe(py: Python<'_>, pos: &Bound<'_, PyAny>, gt_pos: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    match dtype_of(py, "pos", pos)? {
        Dt::F32 => mpjpe_t::<f32>(py, pos, gt_pos),
        Dt::F64 => mpjpe_t::<f64>(py, pos, gt_pos),
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(jerk, m)?)?;
    m.add_function(wrap_pyfunction!(foot_skating, m)?)?;
    m.add_function(wrap_pyfunction!(keyframe_error, m)?)?;
    m.add_function(wrap_pyfunction!(mpjpe, m)?)?;
    Ok(())
}
