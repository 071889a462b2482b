//! BVH bindings: raw reading/writing and the arrays of a Motion, as two read-only classes of lists
//! and numpy arrays, `RawBvh` and `BvhMotion` (`ninb.io` wraps them).

use crate::errors::{shape_error, value_error, NativeError};
use ndarray::{Array1, Array2, Array3};
use ninb_core::bvh::{self, BvhMotion, Channel, RawBvh};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList, PyString};
use std::path::Path;

/// A BVH file as written: what `read_bvh` returns (`ninb.io.raw.RawBvh` wraps it).
#[pyclass(name = "RawBvh", module = "ninb._native", frozen)]
struct PyRawBvh {
    #[pyo3(get)]
    names: Vec<String>,
    #[pyo3(get)]
    parents: Py<PyArray1<i32>>,
    #[pyo3(get)]
    offsets: Py<PyArray2<f64>>,
    #[pyo3(get)]
    channels: Vec<Vec<&'static str>>,
    #[pyo3(get)]
    end_sites: Vec<Option<(f64, f64, f64)>>,
    #[pyo3(get)]
    frame_time: f64,
    #[pyo3(get)]
    frames: Py<PyArray2<f64>>,
}

fn raw_object(py: Python<'_>, raw: RawBvh) -> PyRawBvh {
    let j = raw.names.len();
    let c = raw.total_channels();
    let offsets: Vec<f64> = raw.offsets.iter().flatten().copied().collect();
    PyRawBvh {
        channels: raw.channels.iter().map(|cs| channel_names(cs)).collect(),
        end_sites: raw.end_sites.iter().map(|e| e.map(|[x, y, z]| (x, y, z))).collect(),
        names: raw.names,
        parents: Array1::from_vec(raw.parents).into_pyarray(py).unbind(),
        offsets: Array2::from_shape_vec((j, 3), offsets).expect("offsets shape").into_pyarray(py).unbind(),
        frame_time: raw.frame_time,
        frames: Array2::from_shape_vec((raw.n_frames, c), raw.frames).expect("frames shape").into_pyarray(py).unbind(),
    }
}

fn get<'py>(raw: &Bound<'py, PyAny>, key: &str) -> PyResult<Bound<'py, PyAny>> {
    match raw.getattr(key) {
        Ok(v) => Ok(v),
        Err(_) => Err(value_error("raw", format!("has no field '{key}'"))),
    }
}

fn as_array<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    np.call_method("ascontiguousarray", (obj,), Some(&kwargs))
}

/// The `RawBvh` of any object with its fields (`ninb.io.raw.RawBvh`, or what `read_bvh` returns).
fn from_fields(py: Python<'_>, raw: &Bound<'_, PyAny>) -> PyResult<RawBvh> {
    let names: Vec<String> = get(raw, "names")?
        .extract()
        .map_err(|_| value_error("raw.names", "must be a list of str"))?;
    let j = names.len();

    let parents_obj = as_array(py, &get(raw, "parents")?, "int64")
        .map_err(|e| value_error("raw.parents", format!("must be integers: {e}")))?;
    let parents_arr: PyReadonlyArray1<i64> = parents_obj
        .extract()
        .map_err(|_| shape_error("raw.parents", format!("must have shape ({j},)")))?;
    let parents_view = parents_arr.as_array();
    if parents_view.len() != j {
        return Err(shape_error("raw.parents", format!("has {} entries, expected ({j},)", parents_view.len())));
    }
    let mut parents = Vec::with_capacity(j);
    for (i, &p) in parents_view.iter().enumerate() {
        if p < -1 || p >= j as i64 {
            return Err(value_error("raw.parents", format!("parents[{i}] = {p} is out of range")));
        }
        parents.push(p as i32);
    }

    let off_obj = as_array(py, &get(raw, "offsets")?, "float64")
        .map_err(|e| value_error("raw.offsets", format!("must be numbers: {e}")))?;
    let off_arr: PyReadonlyArray2<f64> = off_obj
        .extract()
        .map_err(|_| shape_error("raw.offsets", format!("must have shape ({j}, 3)")))?;
    let ov = off_arr.as_array();
    if ov.shape() != [j, 3] {
        return Err(shape_error("raw.offsets", format!("has shape {:?}, expected ({j}, 3)", ov.shape())));
    }
    let offsets: Vec<[f64; 3]> = ov.outer_iter().map(|r| [r[0], r[1], r[2]]).collect();

    let ch_names: Vec<Vec<String>> = get(raw, "channels")?
        .extract()
        .map_err(|_| value_error("raw.channels", "must be a list of lists of channel names"))?;
    if ch_names.len() != j {
        return Err(shape_error("raw.channels", format!("has {} entries, expected {j}", ch_names.len())));
    }
    let mut channels = Vec::with_capacity(j);
    for (i, list) in ch_names.iter().enumerate() {
        let mut cs = Vec::with_capacity(list.len());
        for n in list {
            match Channel::from_name(n.as_bytes()) {
                Some(c) => cs.push(c),
                None => {
                    return Err(value_error(
                        "raw.channels",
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
        .map_err(|_| value_error("raw.end_sites", "must be a list of None or (x, y, z)"))?;
    if es.len() != j {
        return Err(shape_error("raw.end_sites", format!("has {} entries, expected {j}", es.len())));
    }
    let mut end_sites = Vec::with_capacity(j);
    for (i, e) in es.into_iter().enumerate() {
        end_sites.push(match e {
            None => None,
            Some(v) if v.len() == 3 => Some([v[0], v[1], v[2]]),
            Some(v) => {
                return Err(shape_error("raw.end_sites", format!("entry {i} has {} values, expected 3", v.len())))
            }
        });
    }

    let frame_time: f64 = get(raw, "frame_time")?
        .extract()
        .map_err(|_| value_error("raw.frame_time", "must be a float"))?;

    let c: usize = channels.iter().map(Vec::len).sum();
    let fr_obj = as_array(py, &get(raw, "frames")?, "float64")
        .map_err(|e| value_error("raw.frames", format!("must be numbers: {e}")))?;
    let fr_arr: PyReadonlyArray2<f64> = fr_obj
        .extract()
        .map_err(|_| shape_error("raw.frames", format!("must be 2-D with shape (T, {c})")))?;
    let fv = fr_arr.as_array();
    if fv.shape()[1] != c {
        return Err(shape_error(
            "raw.frames",
            format!("has shape {:?}, expected (T, {c}) for the {c} channels listed", fv.shape()),
        ));
    }
    let n_frames = fv.shape()[0];
    let frames: Vec<f64> = fv.iter().copied().collect();
    Ok(RawBvh { names, parents, offsets, channels, end_sites, frame_time, n_frames, frames })
}

/// A BVH source: a file path (`str`) or in-memory text (`bytes`, named in errors by `name`).
enum Source {
    Path(String),
    Bytes(Vec<u8>, String),
}

fn source(arg: &str, obj: &Bound<'_, PyAny>, name: Option<&str>) -> PyResult<Source> {
    if let Ok(b) = obj.cast::<PyBytes>() {
        let name = name.ok_or_else(|| value_error("name", format!("{arg} is bytes: name it (the text's file name, for errors)")))?;
        return Ok(Source::Bytes(b.as_bytes().to_vec(), name.to_string()));
    }
    if let Ok(p) = obj.cast::<PyString>() {
        return Ok(Source::Path(p.to_str()?.to_string()));
    }
    Err(value_error(arg, format!("expected a path (str) or BVH text (bytes), got {}", obj.get_type().name()?)))
}

/// One source per item of `items`: a path, or a (name, bytes) pair.
fn sources(items: &Bound<'_, PyAny>) -> PyResult<Vec<Source>> {
    let mut out = Vec::new();
    for (i, item) in items.try_iter()?.enumerate() {
        let item = item?;
        let arg = format!("sources[{i}]");
        if let Ok((n, b)) = item.extract::<(String, Bound<'_, PyAny>)>() {
            out.push(source(&arg, &b, Some(&n))?);
        } else {
            out.push(source(&arg, &item, None)?);
        }
    }
    Ok(out)
}

/// read_bvh(source, name=None) -> RawBvh: parse one BVH file (a path) or BVH bytes (e.g. a tar member; `name` in errors).
#[pyfunction]
#[pyo3(signature = (source, *, name = None))]
fn read_bvh(py: Python<'_>, source: &Bound<'_, PyAny>, name: Option<&str>) -> PyResult<PyRawBvh> {
    let src = self::source("source", source, name)?;
    let raw = py
        .detach(|| match &src {
            Source::Path(p) => bvh::read_file(Path::new(p)),
            Source::Bytes(b, n) => bvh::parse(b, n),
        })
        .map_err(NativeError::from)?;
    Ok(raw_object(py, raw))
}

/// read_bvh_many(sources) -> list[RawBvh]: paths or (name, bytes) pairs, parsed in parallel with the GIL released.
#[pyfunction]
fn read_bvh_many(py: Python<'_>, sources: &Bound<'_, PyAny>) -> PyResult<Vec<PyRawBvh>> {
    let srcs = self::sources(sources)?;
    let raws = py
        .detach(|| -> Result<Vec<RawBvh>, ninb_core::CoreError> {
            let paths: Vec<String> = srcs.iter().filter_map(|s| if let Source::Path(p) = s { Some(p.clone()) } else { None }).collect();
            let pairs: Vec<(&str, &[u8])> =
                srcs.iter().filter_map(|s| if let Source::Bytes(b, n) = s { Some((n.as_str(), b.as_slice())) } else { None }).collect();
            let (mut from_paths, mut from_bytes) = (bvh::read_many(&paths)?.into_iter(), bvh::parse_many(&pairs)?.into_iter());
            Ok(srcs
                .iter()
                .map(|s| match s {
                    Source::Path(_) => from_paths.next().expect("one result per path"),
                    Source::Bytes(..) => from_bytes.next().expect("one result per text"),
                })
                .collect())
        })
        .map_err(NativeError::from)?;
    Ok(raws.into_iter().map(|r| raw_object(py, r)).collect())
}

/// write_bvh(path, raw, overwrite=False): write atomically; refuses to replace a file unless overwrite.
#[pyfunction]
#[pyo3(signature = (path, raw, *, overwrite = false))]
fn write_bvh(py: Python<'_>, path: &str, raw: &Bound<'_, PyAny>, overwrite: bool) -> PyResult<()> {
    let r = from_fields(py, raw)?;
    let p = path.to_string();
    Ok(py.detach(|| bvh::write_file(&r, Path::new(&p), overwrite)).map_err(NativeError::from)?)
}

/// format_bvh(raw) -> str: the BVH text `write_bvh` would write.
#[pyfunction]
fn format_bvh(py: Python<'_>, raw: &Bound<'_, PyAny>) -> PyResult<String> {
    let r = from_fields(py, raw)?;
    Ok(py.detach(|| bvh::format(&r)).map_err(NativeError::from)?)
}

fn channel_names(cs: &[Channel]) -> Vec<&'static str> {
    cs.iter().map(|c| c.name()).collect()
}

/// The arrays of a Motion, what `bvh_motion*` return (`ninb.io.bvh` wraps them; arrays move, no copy).
#[pyclass(name = "BvhMotion", module = "ninb._native", frozen)]
struct PyBvhMotion {
    #[pyo3(get)]
    names: Vec<String>,
    #[pyo3(get)]
    parents: Py<PyArray1<i32>>,
    #[pyo3(get)]
    offsets: Py<PyArray2<f64>>,
    /// per joint, its End Site offset (a (3,) array) or None
    #[pyo3(get)]
    end_sites: Py<PyList>,
    #[pyo3(get)]
    channels: Vec<Vec<&'static str>>,
    /// the nodes above the first joint: (name, offset, channels) each
    #[pyo3(get)]
    prefix: Py<PyList>,
    #[pyo3(get)]
    root_offset: Py<PyArray1<f64>>,
    #[pyo3(get)]
    local_rot: Py<PyArray3<f64>>,
    #[pyo3(get)]
    root_pos: Py<PyArray2<f64>>,
    /// None, or per frame and joint whether the file's angles took the other Euler branch
    #[pyo3(get)]
    euler_alt: Option<Py<PyArray2<bool>>>,
    #[pyo3(get)]
    fps: f64,
    #[pyo3(get)]
    scale: f64,
}

fn motion_object(py: Python<'_>, m: BvhMotion) -> PyResult<PyBvhMotion> {
    let (t, j) = (m.n_frames, m.names.len());
    let vec3 = |v: [f64; 3]| PyArray1::from_slice(py, &v);
    let end_sites = PyList::new(py, m.end_sites.iter().map(|e| e.map(vec3)))?.unbind();
    let prefix = PyList::new(py, m.prefix.into_iter().map(|n| (n.name, vec3(n.offset), channel_names(&n.channels))))?.unbind();
    let offsets: Vec<f64> = m.offsets.iter().flatten().copied().collect();
    Ok(PyBvhMotion {
        channels: m.channels.iter().map(|c| channel_names(c)).collect(),
        names: m.names,
        parents: Array1::from_vec(m.parents).into_pyarray(py).unbind(),
        offsets: Array2::from_shape_vec((j, 3), offsets).expect("offsets shape").into_pyarray(py).unbind(),
        end_sites,
        prefix,
        root_offset: vec3(m.root_offset).unbind(),
        local_rot: Array3::from_shape_vec((t, j, 4), m.local_rot).expect("local_rot shape").into_pyarray(py).unbind(),
        root_pos: Array2::from_shape_vec((t, 3), m.root_pos).expect("root_pos shape").into_pyarray(py).unbind(),
        euler_alt: m.euler_alt.map(|a| Array2::from_shape_vec((t, j), a).expect("euler_alt shape").into_pyarray(py).unbind()),
        fps: m.fps,
        scale: m.scale,
    })
}

/// bvh_motion(source, scale, name=None) -> BvhMotion: parse one file (a path) or BVH bytes and build its Motion arrays.
#[pyfunction]
#[pyo3(signature = (source, scale, *, name = None))]
fn bvh_motion(py: Python<'_>, source: &Bound<'_, PyAny>, scale: f64, name: Option<&str>) -> PyResult<PyBvhMotion> {
    let src = self::source("source", source, name)?;
    let m = py
        .detach(|| match &src {
            Source::Path(p) => bvh::load_file(Path::new(p), scale),
            Source::Bytes(b, n) => bvh::load_bytes(b, n, scale),
        })
        .map_err(NativeError::from)?;
    motion_object(py, m)
}

/// bvh_motion_many(paths, scale, threads=None) -> list[BvhMotion]: in parallel, GIL released.
#[pyfunction]
#[pyo3(signature = (paths, scale, *, threads = None))]
fn bvh_motion_many(py: Python<'_>, paths: Vec<String>, scale: f64, threads: Option<usize>) -> PyResult<Vec<PyBvhMotion>> {
    let ms = py.detach(|| bvh::load_many(&paths, scale, threads)).map_err(NativeError::from)?;
    ms.into_iter().map(|m| motion_object(py, m)).collect()
}

/// bvh_motion_from_raw(raw, scale, file) -> BvhMotion: the Motion arrays of a RawBvh.
#[pyfunction]
#[pyo3(signature = (raw, scale, *, file))]
fn bvh_motion_from_raw(py: Python<'_>, raw: &Bound<'_, PyAny>, scale: f64, file: &str) -> PyResult<PyBvhMotion> {
    let r = from_fields(py, raw)?;
    let m = py
        .detach(|| bvh::build_motion(&r, scale, file, None))
        .map_err(NativeError::from)?;
    motion_object(py, m)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRawBvh>()?;
    m.add_class::<PyBvhMotion>()?;
    m.add_function(wrap_pyfunction!(bvh_motion, m)?)?;
    m.add_function(wrap_pyfunction!(bvh_motion_many, m)?)?;
    m.add_function(wrap_pyfunction!(bvh_motion_from_raw, m)?)?;
    m.add_function(wrap_pyfunction!(read_bvh, m)?)?;
    m.add_function(wrap_pyfunction!(read_bvh_many, m)?)?;
    m.add_function(wrap_pyfunction!(write_bvh, m)?)?;
    m.add_function(wrap_pyfunction!(format_bvh, m)?)?;
    Ok(())
}
