//! BVH bindings: raw reading/writing and the arrays of a Motion, as plain
//! dicts of lists and numpy arrays (`ninb.io` wraps them).

use crate::errors::{shape_error, value_error, NativeError};
use ndarray::{Array1, Array2, Array3};
use ninb_core::bvh::{self, BvhMotion, Channel, RawBvh};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyString};
use std::path::Path;

fn to_dict<'py>(py: Python<'py>, raw: RawBvh) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let j = raw.names.len();
    let c = raw.total_channels();
    let channels: Vec<Vec<&'static str>> =
        raw.channels.iter().map(|cs| cs.iter().map(|c| c.name()).collect()).collect();
    let end_sites: Vec<Option<(f64, f64, f64)>> =
        raw.end_sites.iter().map(|e| e.map(|[x, y, z]| (x, y, z))).collect();
    let offsets: Vec<f64> = raw.offsets.iter().flatten().copied().collect();
    d.set_item("names", raw.names)?;
    d.set_item("parents", Array1::from_vec(raw.parents).into_pyarray(py))?;
    d.set_item(
        "offsets",
        Array2::from_shape_vec((j, 3), offsets).expect("offsets shape").into_pyarray(py),
    )?;
    d.set_item("channels", channels)?;
    d.set_item("end_sites", end_sites)?;
    d.set_item("frame_time", raw.frame_time)?;
    d.set_item(
        "frames",
        Array2::from_shape_vec((raw.n_frames, c), raw.frames).expect("frames shape").into_pyarray(py),
    )?;
    Ok(d)
}

fn get<'py>(raw: &Bound<'py, PyAny>, key: &str) -> PyResult<Bound<'py, PyAny>> {
    match raw.get_item(key) {
        Ok(v) => Ok(v),
        Err(_) => Err(value_error("raw", format!("missing key '{key}'"))),
    }
}

fn as_array<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    np.call_method("ascontiguousarray", (obj,), Some(&kwargs))
}

/// Converts the dict layout (as returned by `read_bvh`) into a `RawBvh`.
fn from_dict(py: Python<'_>, raw: &Bound<'_, PyAny>) -> PyResult<RawBvh> {
    let names: Vec<String> = get(raw, "names")?
        .extract()
        .map_err(|_| value_error("raw['names']", "must be a list of str"))?;
    let j = names.len();

    let parents_obj = as_array(py, &get(raw, "parents")?, "int64")
        .map_err(|e| value_error("raw['parents']", format!("must be integers: {e}")))?;
    let parents_arr: PyReadonlyArray1<i64> = parents_obj
        .extract()
        .map_err(|_| shape_error("raw['parents']", format!("must have shape ({j},)")))?;
    let parents_view = parents_arr.as_array();
    if parents_view.len() != j {
        return Err(shape_error("raw['parents']", format!("has {} entries, expected ({j},)", parents_view.len())));
    }
    let mut parents = Vec::with_capacity(j);
    for (i, &p) in parents_view.iter().enumerate() {
        if p < -1 || p >= j as i64 {
            return Err(value_error("raw['parents']", format!("parents[{i}] = {p} is out of range")));
        }
        parents.push(p as i32);
    }

    let off_obj = as_array(py, &get(raw, "offsets")?, "float64")
        .map_err(|e| value_error("raw['offsets']", format!("must be numbers: {e}")))?;
    let off_arr: PyReadonlyArray2<f64> = off_obj
        .extract()
        .map_err(|_| shape_error("raw['offsets']", format!("must have shape ({j}, 3)")))?;
    let ov = off_arr.as_array();
    if ov.shape() != [j, 3] {
        return Err(shape_error("raw['offsets']", format!("has shape {:?}, expected ({j}, 3)", ov.shape())));
    }
    let offsets: Vec<[f64; 3]> = ov.outer_iter().map(|r| [r[0], r[1], r[2]]).collect();

    let ch_names: Vec<Vec<String>> = get(raw, "channels")?
        .extract()
        .map_err(|_| value_error("raw['channels']", "must be a list of lists of channel names"))?;
    if ch_names.len() != j {
        return Err(shape_error("raw['channels']", format!("has {} entries, expected {j}", ch_names.len())));
    }
    let mut channels = Vec::with_capacity(j);
    for (i, list) in ch_names.iter().enumerate() {
        let mut cs = Vec::with_capacity(list.len());
        for n in list {
            match Channel::from_name(n.as_bytes()) {
                Some(c) => cs.push(c),
                None => {
                    return Err(value_error(
                        "raw['channels']",
                        format!("joint {i}: unknown channel {n:?} (expected Xposition..Zrotation)"),
                    ))
                }
            }
        }
        channels.push(cs);
    }

    let es_obj = get(raw, "end_sites")?;
    let es: Vec<Option<Vec<f64>>> = es_obj
        .extract()
        .map_err(|_| value_error("raw['end_sites']", "must be a list of None or (x, y, z)"))?;
    if es.len() != j {
        return Err(shape_error("raw['end_sites']", format!("has {} entries, expected {j}", es.len())));
    }
    let mut end_sites = Vec::with_capacity(j);
    for (i, e) in es.into_iter().enumerate() {
        end_sites.push(match e {
            None => None,
            Some(v) if v.len() == 3 => Some([v[0], v[1], v[2]]),
            Some(v) => {
                return Err(shape_error("raw['end_sites']", format!("entry {i} has {} values, expected 3", v.len())))
            }
        });
    }

    let frame_time: f64 = get(raw, "frame_time")?
        .extract()
        .map_err(|_| value_error("raw['frame_time']", "must be a float"))?;

    let c: usize = channels.iter().map(Vec::len).sum();
    let fr_obj = as_array(py, &get(raw, "frames")?, "float64")
        .map_err(|e| value_error("raw['frames']", format!("must be numbers: {e}")))?;
    let fr_arr: PyReadonlyArray2<f64> = fr_obj
        .extract()
        .map_err(|_| shape_error("raw['frames']", format!("must be 2-D with shape (T, {c})")))?;
    let fv = fr_arr.as_array();
    if fv.shape()[1] != c {
        return Err(shape_error(
            "raw['frames']",
            format!("has shape {:?}, expected (T, {c}) for the {c} channels listed", fv.shape()),
        ));
    }
    let n_frames = fv.shape()[0];
    let frames: Vec<f64> = fv.iter().copied().collect();
    Ok(RawBvh { names, parents, offsets, channels, end_sites, frame_time, n_frames, frames })
}

/// read_bvh(path) -> dict: parse one BVH file.
#[pyfunction]
fn read_bvh<'py>(py: Python<'py>, path: &str) -> PyResult<Bound<'py, PyDict>> {
    let p = path.to_string();
    let raw = py.detach(|| bvh::read_file(Path::new(&p))).map_err(NativeError::from)?;
    to_dict(py, raw)
}

/// read_bvh_bytes(data, name) -> dict: parse BVH bytes (e.g. a tar member); `name` is used in errors.
#[pyfunction]
fn read_bvh_bytes<'py>(py: Python<'py>, data: &[u8], name: &str) -> PyResult<Bound<'py, PyDict>> {
    let raw = py.detach(|| bvh::parse(data, name)).map_err(NativeError::from)?;
    to_dict(py, raw)
}

/// read_bvh_many(paths) -> list[dict]: parse files in parallel with the GIL released.
#[pyfunction]
fn read_bvh_many<'py>(py: Python<'py>, paths: Vec<String>) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let raws = py.detach(|| bvh::read_many(&paths)).map_err(NativeError::from)?;
    raws.into_iter().map(|r| to_dict(py, r)).collect()
}

/// read_bvh_many_bytes(items) -> list[dict]: parse (name, bytes) pairs in parallel.
#[pyfunction]
fn read_bvh_many_bytes<'py>(
    py: Python<'py>,
    items: Vec<(Bound<'py, PyString>, Bound<'py, PyBytes>)>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let mut owned_names = Vec::with_capacity(items.len());
    for (n, _) in &items {
        owned_names.push(n.to_str()?.to_string());
    }
    let pairs: Vec<(&str, &[u8])> =
        owned_names.iter().zip(&items).map(|(n, (_, b))| (n.as_str(), b.as_bytes())).collect();
    let raws = py.detach(|| bvh::parse_many(&pairs)).map_err(NativeError::from)?;
    raws.into_iter().map(|r| to_dict(py, r)).collect()
}

/// write_bvh(path, raw, overwrite=False): write atomically; refuses to replace a file unless overwrite.
#[pyfunction]
#[pyo3(signature = (path, raw, overwrite = false))]
fn write_bvh(py: Python<'_>, path: &str, raw: &Bound<'_, PyAny>, overwrite: bool) -> PyResult<()> {
    let r = from_dict(py, raw)?;
    let p = path.to_string();
    Ok(py.detach(|| bvh::write_file(&r, Path::new(&p), overwrite)).map_err(NativeError::from)?)
}

/// format_bvh(raw) -> str: the BVH text `write_bvh` would write.
#[pyfunction]
fn format_bvh(py: Python<'_>, raw: &Bound<'_, PyAny>) -> PyResult<String> {
    let r = from_dict(py, raw)?;
    Ok(py.detach(|| bvh::format(&r)).map_err(NativeError::from)?)
}

fn channel_names(cs: &[Channel]) -> Vec<&'static str> {
    cs.iter().map(|c| c.name()).collect()
}

/// The dict `ninb.io.bvh` turns into a Motion (arrays move, no copy).
fn motion_dict<'py>(py: Python<'py>, m: BvhMotion) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (t, j) = (m.n_frames, m.names.len());
    let vec3 = |v: [f64; 3]| PyArray1::from_slice(py, &v);
    let end_sites: Vec<Option<Bound<'py, PyArray1<f64>>>> = m.end_sites.iter().map(|e| e.map(vec3)).collect();
    let prefix: Vec<_> = m.prefix.into_iter().map(|n| (n.name, vec3(n.offset), channel_names(&n.channels))).collect();
    let offsets: Vec<f64> = m.offsets.iter().flatten().copied().collect();
    d.set_item("names", m.names)?;
    d.set_item("parents", Array1::from_vec(m.parents).into_pyarray(py))?;
    d.set_item("offsets", Array2::from_shape_vec((j, 3), offsets).expect("offsets shape").into_pyarray(py))?;
    d.set_item("end_sites", end_sites)?;
    d.set_item("channels", m.channels.iter().map(|c| channel_names(c)).collect::<Vec<_>>())?;
    d.set_item("prefix", prefix)?;
    d.set_item("root_offset", vec3(m.root_offset))?;
    d.set_item("local_rot", Array3::from_shape_vec((t, j, 4), m.local_rot).expect("local_rot shape").into_pyarray(py))?;
    d.set_item("root_pos", Array2::from_shape_vec((t, 3), m.root_pos).expect("root_pos shape").into_pyarray(py))?;
    match m.euler_alt {
        Some(a) => d.set_item("euler_alt", Array2::from_shape_vec((t, j), a).expect("euler_alt shape").into_pyarray(py))?,
        None => d.set_item("euler_alt", py.None())?,
    }
    d.set_item("fps", m.fps)?;
    d.set_item("scale", m.scale)?;
    Ok(d)
}

/// bvh_motion(path, scale) -> dict: parse one file and build its Motion arrays.
#[pyfunction]
fn bvh_motion<'py>(py: Python<'py>, path: &str, scale: f64) -> PyResult<Bound<'py, PyDict>> {
    let m = py.detach(|| bvh::load_file(Path::new(path), scale)).map_err(NativeError::from)?;
    motion_dict(py, m)
}

/// bvh_motion_bytes(data, name, scale) -> dict: the same for in-memory text.
#[pyfunction]
fn bvh_motion_bytes<'py>(py: Python<'py>, data: &[u8], name: &str, scale: f64) -> PyResult<Bound<'py, PyDict>> {
    let m = py.detach(|| bvh::load_bytes(data, name, scale)).map_err(NativeError::from)?;
    motion_dict(py, m)
}

/// bvh_motion_many(paths, scale, threads=None) -> list[dict]: in parallel, GIL released.
#[pyfunction]
#[pyo3(signature = (paths, scale, threads = None))]
fn bvh_motion_many<'py>(
    py: Python<'py>,
    paths: Vec<String>,
    scale: f64,
    threads: Option<usize>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let ms = py.detach(|| bvh::load_many(&paths, scale, threads)).map_err(NativeError::from)?;
    ms.into_iter().map(|m| motion_dict(py, m)).collect()
}

/// bvh_motion_from_raw(raw, scale, file) -> dict: the Motion arrays of a raw dict.
#[pyfunction]
fn bvh_motion_from_raw<'py>(py: Python<'py>, raw: &Bound<'py, PyAny>, scale: f64, file: &str) -> PyResult<Bound<'py, PyDict>> {
    let r = from_dict(py, raw)?;
    let m = py
        .detach(|| bvh::build_motion(&r, scale, file, None))
        .map_err(NativeError::from)?;
    motion_dict(py, m)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(bvh_motion, m)?)?;
    m.add_function(wrap_pyfunction!(bvh_motion_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(bvh_motion_many, m)?)?;
    m.add_function(wrap_pyfunction!(bvh_motion_from_raw, m)?)?;
    m.add_function(wrap_pyfunction!(read_bvh, m)?)?;
    m.add_function(wrap_pyfunction!(read_bvh_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(read_bvh_many, m)?)?;
    m.add_function(wrap_pyfunction!(read_bvh_many_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(write_bvh, m)?)?;
    m.add_function(wrap_pyfunction!(format_bvh, m)?)?;
    Ok(())
}
