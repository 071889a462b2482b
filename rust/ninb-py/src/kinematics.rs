//! Bindings of the rotation and kinematics kernels (`rot_op`, `fk_forward`,
//! `fk_backward`, `slerp_reference`, `keyframe_weights`), plus the shared
//! array helpers the metric bindings use.
//!
//! Every array is copied into an owned C-ordered buffer (non-contiguous
//! input is accepted and copied), checked for the expected shape, dtype
//! (float32/float64, output dtype follows the first array argument) and for
//! NaN/inf, then the GIL is released for the work. Core errors become
//! `ninb.errors` classes; a panic becomes pyo3's `PanicException`.

use ndarray::{ArrayD, IxDyn};
use ninb_core::kinematics as k;
use ninb_core::rotation::{rot_batch, Real, RotOp};
use ninb_core::{threads, CoreError};
use numpy::{Element, IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::{shape_error, value_error};

/// The float dtype of an array argument.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Dt {
    F32,
    F64,
}

pub(crate) fn dtype_of(py: Python<'_>, arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<Dt> {
    if obj.cast::<PyArrayDyn<f64>>().is_ok() {
        Ok(Dt::F64)
    } else if obj.cast::<PyArrayDyn<f32>>().is_ok() {
        Ok(Dt::F32)
    } else {
        let what = match obj.getattr("dtype") {
            Ok(d) => format!("dtype {}", d.str().map(|s| s.to_string()).unwrap_or_default()),
            Err(_) => format!("type {}", obj.get_type().name().map(|s| s.to_string()).unwrap_or_default()),
        };
        Err(shape_error(py, arg, format!("expected a float32 or float64 numpy array, got {what}")))
    }
}

/// An owned, C-ordered copy of an array argument.
pub(crate) struct Owned<T> {
    pub data: Vec<T>,
    pub shape: Vec<usize>,
}

pub(crate) fn owned<T: Element + Copy>(py: Python<'_>, arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<Owned<T>> {
    let arr = obj
        .cast::<PyArrayDyn<T>>()
        .map_err(|_| shape_error(py, arg, "dtype must match the other float arguments (all float32 or all float64)"))?;
    let ro = arr.try_readonly().map_err(|e| value_error(py, arg, format!("cannot borrow array: {e}")))?;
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
pub(crate) fn owned_f64(py: Python<'_>, arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<Owned<f64>> {
    match dtype_of(py, arg, obj)? {
        Dt::F64 => owned::<f64>(py, arg, obj),
        Dt::F32 => {
            let o = owned::<f32>(py, arg, obj)?;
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
    py.detach(f).map_err(PyErr::from)
}

pub(crate) fn to_numpy<T: Element>(py: Python<'_>, data: Vec<T>, shape: &[usize]) -> PyResult<Py<PyAny>> {
    let a = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| value_error(py, "output", format!("internal shape error: {e}")))?;
    Ok(a.into_pyarray(py).into_any().unbind())
}

// ---------------------------------------------------------------- rot_op

fn rot_op_t<T: Real + Element>(py: Python<'_>, op: RotOp, x: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (wi, wo) = op.widths();
    let x = owned::<T>(py, "x", x)?;
    if x.shape.last() != Some(&wi) {
        return Err(shape_error(py, "x", format!("expected shape (..., {wi}), got {}", fmt_shape(&x.shape))));
    }
    let mut shape = x.shape.clone();
    *shape.last_mut().unwrap_or(&mut 0) = wo;
    let n = x.data.len() / wi;
    let out = run(py, move || {
        check_finite("x", &x.data)?;
        let mut out = vec![T::from_f64(0.0); n * wo];
        rot_batch(op, &x.data, &mut out)?;
        Ok(out)
    })?;
    to_numpy(py, out, &shape)
}

/// Batched rotation conversion `op` on `x` of shape (..., in_width).
#[pyfunction]
#[pyo3(signature = (op, x, order=None))]
fn rot_op(py: Python<'_>, op: &str, x: &Bound<'_, PyAny>, order: Option<&str>) -> PyResult<Py<PyAny>> {
    let op = RotOp::parse(op, order)?;
    match dtype_of(py, "x", x)? {
        Dt::F32 => rot_op_t::<f32>(py, op, x),
        Dt::F64 => rot_op_t::<f64>(py, op, x),
    }
}

// ---------------------------------------------------------------- FK

struct FkShapes {
    lead: Vec<usize>,
    j: usize,
    n: usize,
}

fn fk_shapes(py: Python<'_>, lr: &[usize], root: Option<&[usize]>, offs: &[usize], j_par: usize) -> PyResult<FkShapes> {
    if lr.len() < 2 || lr[lr.len() - 1] != 4 {
        return Err(shape_error(py, "local_rot", format!("expected shape (..., J, 4), got {}", fmt_shape(lr))));
    }
    let j = lr[lr.len() - 2];
    let lead = lr[..lr.len() - 2].to_vec();
    if j != j_par {
        return Err(shape_error(py, "parents", format!("expected shape ({j},) to match local_rot's J, got ({j_par},)")));
    }
    if offs != [j, 3] {
        return Err(shape_error(py, "offsets", format!("expected shape ({j}, 3), got {}", fmt_shape(offs))));
    }
    if let Some(root) = root {
        let mut want = lead.clone();
        want.push(3);
        if root != want.as_slice() {
            return Err(shape_error(py, "root_pos", format!("expected shape {}, got {}", fmt_shape(&want), fmt_shape(root))));
        }
    }
    let n = lead.iter().product();
    Ok(FkShapes { lead, j, n })
}

fn fk_forward_t<T: Real + Element>(
    py: Python<'_>,
    local_rot: &Bound<'_, PyAny>,
    root_pos: &Bound<'_, PyAny>,
    offsets: &Bound<'_, PyAny>,
    parents: Vec<i64>,
) -> PyResult<(Py<PyAny>, Py<PyAny>)> {
    let lr = owned::<T>(py, "local_rot", local_rot)?;
    let rp = owned::<T>(py, "root_pos", root_pos)?;
    let off = owned_f64(py, "offsets", offsets)?;
    let s = fk_shapes(py, &lr.shape, Some(&rp.shape), &off.shape, parents.len())?;
    let (n, j) = (s.n, s.j);
    let (gp, gr) = run(py, move || {
        check_finite("local_rot", &lr.data)?;
        check_finite("root_pos", &rp.data)?;
        check_finite("offsets", &off.data)?;
        let mut gp = vec![T::from_f64(0.0); n * j * 3];
        let mut gr = vec![T::from_f64(0.0); n * j * 4];
        k::fk_forward(&lr.data, &rp.data, &off.data, &parents, &mut gp, &mut gr)?;
        Ok((gp, gr))
    })?;
    let mut sp = s.lead.clone();
    sp.extend([j, 3]);
    let mut sr = s.lead;
    sr.extend([j, 4]);
    Ok((to_numpy(py, gp, &sp)?, to_numpy(py, gr, &sr)?))
}

/// FK: (local_rot (..., J, 4), root_pos (..., 3), offsets (J, 3), parents
/// (J,)) -> (global_pos (..., J, 3), global_rot (..., J, 4)).
#[pyfunction]
fn fk_forward(
    py: Python<'_>,
    local_rot: &Bound<'_, PyAny>,
    root_pos: &Bound<'_, PyAny>,
    offsets: &Bound<'_, PyAny>,
    parents: Vec<i64>,
) -> PyResult<(Py<PyAny>, Py<PyAny>)> {
    match dtype_of(py, "local_rot", local_rot)? {
        Dt::F32 => fk_forward_t::<f32>(py, local_rot, root_pos, offsets, parents),
        Dt::F64 => fk_forward_t::<f64>(py, local_rot, root_pos, offsets, parents),
    }
}

fn fk_backward_t<T: Real + Element>(
    py: Python<'_>,
    local_rot: &Bound<'_, PyAny>,
    offsets: &Bound<'_, PyAny>,
    parents: Vec<i64>,
    grad_pos: &Bound<'_, PyAny>,
    grad_rot: &Bound<'_, PyAny>,
) -> PyResult<(Py<PyAny>, Py<PyAny>)> {
    let lr = owned::<T>(py, "local_rot", local_rot)?;
    let gp = owned::<T>(py, "grad_pos", grad_pos)?;
    let gr = owned::<T>(py, "grad_rot", grad_rot)?;
    let off = owned_f64(py, "offsets", offsets)?;
    let s = fk_shapes(py, &lr.shape, None, &off.shape, parents.len())?;
    let (n, j) = (s.n, s.j);
    let mut sp = s.lead.clone();
    sp.extend([j, 3]);
    if gp.shape != sp {
        return Err(shape_error(py, "grad_pos", format!("expected shape {}, got {}", fmt_shape(&sp), fmt_shape(&gp.shape))));
    }
    if gr.shape != lr.shape {
        return Err(shape_error(py, "grad_rot", format!("expected shape {}, got {}", fmt_shape(&lr.shape), fmt_shape(&gr.shape))));
    }
    let (glr, grp) = run(py, move || {
        check_finite("local_rot", &lr.data)?;
        check_finite("offsets", &off.data)?;
        check_finite("grad_pos", &gp.data)?;
        check_finite("grad_rot", &gr.data)?;
        let mut glr = vec![T::from_f64(0.0); n * j * 4];
        let mut grp = vec![T::from_f64(0.0); n * 3];
        k::fk_backward(&lr.data, &off.data, &parents, &gp.data, &gr.data, &mut glr, &mut grp)?;
        Ok((glr, grp))
    })?;
    let mut sroot = s.lead;
    sroot.push(3);
    Ok((to_numpy(py, glr, &lr.shape)?, to_numpy(py, grp, &sroot)?))
}

/// VJP of FK: -> (grad_local_rot (..., J, 4), grad_root_pos (..., 3)).
#[pyfunction]
fn fk_backward(
    py: Python<'_>,
    local_rot: &Bound<'_, PyAny>,
    offsets: &Bound<'_, PyAny>,
    parents: Vec<i64>,
    grad_pos: &Bound<'_, PyAny>,
    grad_rot: &Bound<'_, PyAny>,
) -> PyResult<(Py<PyAny>, Py<PyAny>)> {
    match dtype_of(py, "local_rot", local_rot)? {
        Dt::F32 => fk_backward_t::<f32>(py, local_rot, offsets, parents, grad_pos, grad_rot),
        Dt::F64 => fk_backward_t::<f64>(py, local_rot, offsets, parents, grad_pos, grad_rot),
    }
}

// ---------------------------------------------------------------- SLERP

fn slerp_t<T: Real + Element>(
    py: Python<'_>,
    key_frames: Vec<Vec<i64>>,
    key_rot: &Bound<'_, PyAny>,
    key_root: &Bound<'_, PyAny>,
    length: usize,
) -> PyResult<(Py<PyAny>, Py<PyAny>)> {
    let kr = owned::<T>(py, "key_rot", key_rot)?;
    let kt = owned::<T>(py, "key_root", key_root)?;
    let b = key_frames.len();
    let kk = key_frames.first().map(|r| r.len()).unwrap_or(0);
    if key_frames.iter().any(|r| r.len() != kk) {
        return Err(shape_error(py, "key_frames", "expected shape (B, K): every row needs the same K"));
    }
    if kr.shape.len() != 4 || kr.shape[0] != b || kr.shape[1] != kk || kr.shape[3] != 4 {
        return Err(shape_error(py, "key_rot", format!("expected shape ({b}, {kk}, J, 4), got {}", fmt_shape(&kr.shape))));
    }
    let j = kr.shape[2];
    if kt.shape != [b, kk, 3] {
        return Err(shape_error(py, "key_root", format!("expected shape ({b}, {kk}, 3), got {}", fmt_shape(&kt.shape))));
    }
    let frames: Vec<i64> = key_frames.into_iter().flatten().collect();
    let (rot, root) = run(py, move || {
        check_finite("key_rot", &kr.data)?;
        check_finite("key_root", &kt.data)?;
        let mut rot = vec![T::from_f64(0.0); b * length * j * 4];
        let mut root = vec![T::from_f64(0.0); b * length * 3];
        k::slerp_reference(&frames, &kr.data, &kt.data, b, kk, j, length, &mut rot, &mut root)?;
        Ok((rot, root))
    })?;
    Ok((to_numpy(py, rot, &[b, length, j, 4])?, to_numpy(py, root, &[b, length, 3])?))
}

/// Batched SLERP reference: key_frames (B, K) ints, key_rot (B, K, J, 4),
/// key_root (B, K, 3) -> (rot (B, T, J, 4), root (B, T, 3)).
#[pyfunction]
fn slerp_reference(
    py: Python<'_>,
    key_frames: Vec<Vec<i64>>,
    key_rot: &Bound<'_, PyAny>,
    key_root: &Bound<'_, PyAny>,
    length: usize,
) -> PyResult<(Py<PyAny>, Py<PyAny>)> {
    match dtype_of(py, "key_rot", key_rot)? {
        Dt::F32 => slerp_t::<f32>(py, key_frames, key_rot, key_root, length),
        Dt::F64 => slerp_t::<f64>(py, key_frames, key_rot, key_root, length),
    }
}

// ---------------------------------------------------------------- weights

/// Gaussian keyframe weights of a uint8 mask (..., T); see
/// `ninb_core::kinematics::keyframe_weights` for the formula.
#[pyfunction]
#[pyo3(signature = (mask, window, float32=false))]
fn keyframe_weights(py: Python<'_>, mask: &Bound<'_, PyAny>, window: usize, float32: bool) -> PyResult<Py<PyAny>> {
    let m = owned::<u8>(py, "mask", mask).map_err(|_| shape_error(py, "mask", "expected a uint8 numpy array"))?;
    let t = *m.shape.last().ok_or_else(|| shape_error(py, "mask", "expected shape (..., T), got ()"))?;
    let shape = m.shape.clone();
    if float32 {
        let out = run(py, move || {
            let mut o = vec![0f32; m.data.len()];
            k::keyframe_weights(&m.data, t, window, &mut o)?;
            Ok(o)
        })?;
        to_numpy(py, out, &shape)
    } else {
        let out = run(py, move || {
            let mut o = vec![0f64; m.data.len()];
            k::keyframe_weights(&m.data, t, window, &mut o)?;
            Ok(o)
        })?;
        to_numpy(py, out, &shape)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(rot_op, m)?)?;
    m.add_function(wrap_pyfunction!(fk_forward, m)?)?;
    m.add_function(wrap_pyfunction!(fk_backward, m)?)?;
    m.add_function(wrap_pyfunction!(slerp_reference, m)?)?;
    m.add_function(wrap_pyfunction!(keyframe_weights, m)?)?;
    Ok(())
}
