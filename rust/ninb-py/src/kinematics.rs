//! Bindings of the rotation and kinematics kernels (`rot_op`, `fk_forward`,
//! `slerp_reference`, `keyframe_weights`).
//!
//! The big inputs of `rot_op` and `fk_forward` are read in place when
//! C-contiguous (see `arrays::In`); the others are copied into owned
//! C-ordered buffers. Every array is checked for the expected shape, dtype
//! (float32/float64, output dtype follows the first array argument) and for
//! NaN/inf, then the GIL is released for the work. Core errors become
//! `ninb.errors` classes; a panic becomes pyo3's `PanicException`.

use ndarray::{ArrayView2, ArrayView3, ArrayView4};
use ninb_core::kinematics as k;
use ninb_core::rotation::{rot_batch, Real, RotOp};
use numpy::Element;
use pyo3::prelude::*;

use crate::arrays::{check_finite, dtype_of, fmt_shape, owned, owned_f64, run, to_numpy, Dt, In};
use crate::errors::{shape_error, NativeError};

// ---------------------------------------------------------------- rot_op

fn rot_op_t<T: Real + Element>(py: Python<'_>, op: RotOp, x: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (wi, wo) = op.widths();
    let x = In::<T>::new("x", x)?;
    if x.shape().last() != Some(&wi) {
        return Err(shape_error("x", format!("expected shape (..., {wi}), got {}", fmt_shape(x.shape()))));
    }
    let mut shape = x.shape().to_vec();
    *shape.last_mut().unwrap_or(&mut 0) = wo;
    let data = x.data(); // borrowed from the guard `x`, which outlives the call
    let out = run(py, move || {
        check_finite("x", data)?;
        let mut out = vec![T::from_f64(0.0); data.len() / wi * wo];
        rot_batch(op, data, &mut out)?;
        Ok(out)
    })?;
    to_numpy(py, out, &shape)
}

/// Batched rotation conversion `op` on `x` of shape (..., in_width).
#[pyfunction]
#[pyo3(signature = (op, x, *, order=None))]
fn rot_op(py: Python<'_>, op: &str, x: &Bound<'_, PyAny>, order: Option<&str>) -> PyResult<Py<PyAny>> {
    let op = RotOp::parse(op, order).map_err(NativeError::from)?;
    match dtype_of("x", x)? {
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

fn fk_shapes(lr: &[usize], root: &[usize], offs: &[usize], j_par: usize) -> PyResult<FkShapes> {
    if lr.len() < 2 || lr[lr.len() - 1] != 4 {
        return Err(shape_error("local_rot", format!("expected shape (..., J, 4), got {}", fmt_shape(lr))));
    }
    let j = lr[lr.len() - 2];
    let lead = lr[..lr.len() - 2].to_vec();
    if j != j_par {
        return Err(shape_error("parents", format!("expected shape ({j},) to match local_rot's J, got ({j_par},)")));
    }
    if offs != [j, 3] {
        return Err(shape_error("offsets", format!("expected shape ({j}, 3), got {}", fmt_shape(offs))));
    }
    let mut want = lead.clone();
    want.push(3);
    if root != want.as_slice() {
        return Err(shape_error("root_pos", format!("expected shape {}, got {}", fmt_shape(&want), fmt_shape(root))));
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
    let lr = In::<T>::new("local_rot", local_rot)?;
    let rp = In::<T>::new("root_pos", root_pos)?;
    let off = owned_f64("offsets", offsets)?;
    let s = fk_shapes(lr.shape(), rp.shape(), &off.shape, parents.len())?;
    let (n, j) = (s.n, s.j);
    let (lrd, rpd) = (lr.data(), rp.data()); // borrowed from the guards, which outlive the call
    let (gp, gr) = run(py, move || {
        check_finite("local_rot", lrd)?;
        check_finite("root_pos", rpd)?;
        check_finite("offsets", &off.data)?;
        let lr = ArrayView3::from_shape((n, j, 4), lrd).expect("shape checked by fk_shapes");
        let rp = ArrayView2::from_shape((n, 3), rpd).expect("shape checked by fk_shapes");
        let of = ArrayView2::from_shape((j, 3), &off.data[..]).expect("shape checked by fk_shapes");
        let (gp, gr) = k::fk_forward(lr, rp, of, &parents)?;
        Ok((gp.into_raw_vec_and_offset().0, gr.into_raw_vec_and_offset().0))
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
    match dtype_of("local_rot", local_rot)? {
        Dt::F32 => fk_forward_t::<f32>(py, local_rot, root_pos, offsets, parents),
        Dt::F64 => fk_forward_t::<f64>(py, local_rot, root_pos, offsets, parents),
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
    let kr = owned::<T>("key_rot", key_rot)?;
    let kt = owned::<T>("key_root", key_root)?;
    let b = key_frames.len();
    let kk = key_frames.first().map(|r| r.len()).unwrap_or(0);
    if key_frames.iter().any(|r| r.len() != kk) {
        return Err(shape_error("key_frames", "expected shape (B, K): every row needs the same K"));
    }
    if kr.shape.len() != 4 || kr.shape[0] != b || kr.shape[1] != kk || kr.shape[3] != 4 {
        return Err(shape_error("key_rot", format!("expected shape ({b}, {kk}, J, 4), got {}", fmt_shape(&kr.shape))));
    }
    let j = kr.shape[2];
    if kt.shape != [b, kk, 3] {
        return Err(shape_error("key_root", format!("expected shape ({b}, {kk}, 3), got {}", fmt_shape(&kt.shape))));
    }
    let frames: Vec<i64> = key_frames.into_iter().flatten().collect();
    let (rot, root) = run(py, move || {
        check_finite("key_rot", &kr.data)?;
        check_finite("key_root", &kt.data)?;
        let kf = ArrayView2::from_shape((b, kk), &frames[..]).expect("rows of one length");
        let kr = ArrayView4::from_shape((b, kk, j, 4), &kr.data[..]).expect("shape checked");
        let kt = ArrayView3::from_shape((b, kk, 3), &kt.data[..]).expect("shape checked");
        k::slerp_reference(kf, kr, kt, length)
    })?;
    Ok((to_numpy(py, rot.into_raw_vec_and_offset().0, &[b, length, j, 4])?,
        to_numpy(py, root.into_raw_vec_and_offset().0, &[b, length, 3])?))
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
    match dtype_of("key_rot", key_rot)? {
        Dt::F32 => slerp_t::<f32>(py, key_frames, key_rot, key_root, length),
        Dt::F64 => slerp_t::<f64>(py, key_frames, key_rot, key_root, length),
    }
}

// ---------------------------------------------------------------- weights

/// Gaussian keyframe weights of a uint8 mask (..., T); see
/// `ninb_core::kinematics::keyframe_weights` for the formula.
#[pyfunction]
#[pyo3(signature = (mask, window, *, float32=false))]
fn keyframe_weights(py: Python<'_>, mask: &Bound<'_, PyAny>, window: usize, float32: bool) -> PyResult<Py<PyAny>> {
    let m = owned::<u8>("mask", mask).map_err(|_| shape_error("mask", "expected a uint8 numpy array"))?;
    let t = *m.shape.last().ok_or_else(|| shape_error("mask", "expected shape (..., T), got ()"))?;
    let shape = m.shape.clone();
    let rows = if t == 0 { 0 } else { m.data.len() / t };
    let view = ArrayView2::from_shape((rows, t), &m.data[..]).expect("(..., T) rows");
    if float32 {
        let out = run(py, move || k::keyframe_weights::<f32>(view, window))?;
        to_numpy(py, out.into_raw_vec_and_offset().0, &shape)
    } else {
        let out = run(py, move || k::keyframe_weights::<f64>(view, window))?;
        to_numpy(py, out.into_raw_vec_and_offset().0, &shape)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(rot_op, m)?)?;
    m.add_function(wrap_pyfunction!(fk_forward, m)?)?;
    m.add_function(wrap_pyfunction!(slerp_reference, m)?)?;
    m.add_function(wrap_pyfunction!(keyframe_weights, m)?)?;
    Ok(())
}
