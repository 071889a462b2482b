//! Motion-quality metric kernels over global joint positions.
//!
//! Positions are `ndarray` views of shape (B, T, J, 3) (metres); a view that
//! is not in standard layout is copied once, the kernels read the flat rows
//! (`n * T * J * 3`). Definitions follow the
//! reference code cited in `research-anchors.md` §2:
//! - jerk (FlowMDM `calculate_jerk`): third forward difference per frame,
//!   no division by dt, L1 over xyz, max over joints -> `n * (T-3)`;
//! - foot skating (CondMDI `calculate_skating_ratio`, parameterised);
//! - keyframe error (CondMDI `compute_kps_error_arbitrary`): mean over
//!   joints of the L2 error, mean over the sample's keyframes;
//! - MPJPE: mean over frames and joints of the L2 error.
//!
//! Arithmetic is `f64` for both input types (float32 values are widened as
//! they are read, results rounded back), so a float32 call gives the float64
//! kernel's numbers on the same values, rounded once.
//!
//! Every kernel reports NaN/inf in the data it reads as
//! `CoreError::Value(arg, "contains NaN or infinite values")`: the per-sample
//! loops note whether their sums stayed finite, and only when one did not is
//! the read data scanned to name the argument (finite input whose f64 result
//! overflows is not an error).
//!
//! Threads: the loops go over the samples, on rayon's pool for calls that
//! read at least [`threads::PAR_MIN_VALUES`] values (see [`crate::threads`]).

use std::borrow::Cow;

use ndarray::{Array1, Array2, ArrayView2, ArrayView4};
use rayon::prelude::*;

use crate::error::{CoreError, Result};
use crate::rotation::Real;
use crate::threads;

mod jerk;
mod l2;
mod skating;

pub use l2::{keys_from_indices, keys_from_mask};
pub use skating::{window_sums, SkateParams};

/// The flat rows of a (B, T, J, 3) view and (B, T, J): borrowed when in standard layout.
fn rows<'a, T: Clone>(arg: &str, a: &'a ArrayView4<'a, T>) -> Result<(Cow<'a, [T]>, usize, usize, usize)> {
    let (n, t, j, c) = a.dim();
    if c != 3 {
        return Err(CoreError::Shape(arg.into(), format!("expected shape (B, T, J, 3), got ({n}, {t}, {j}, {c})")));
    }
    let flat = match a.as_slice() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(a.iter().cloned().collect()),
    };
    Ok((flat, n, t, j))
}

/// Two (B, T, J, 3) views of one shape: their rows and (B, T, J).
#[allow(clippy::type_complexity)]
fn pair<'a, T: Clone>(pos: &'a ArrayView4<'a, T>, gt: &'a ArrayView4<'a, T>) -> Result<(Cow<'a, [T]>, Cow<'a, [T]>, usize, usize, usize)> {
    if pos.dim() != gt.dim() {
        return Err(CoreError::Shape("gt_pos".into(), format!("expected shape {:?} (same as pos), got {:?}", pos.dim(), gt.dim())));
    }
    let (p, n, t, j) = rows("pos", pos)?;
    let (g, ..) = rows("gt_pos", gt)?;
    Ok((p, g, n, t, j))
}

/// Per-frame jerk (B, T-3) of positions (B, T, J, 3); needs `T >= 4`.
pub fn jerk<T: Real>(pos: ArrayView4<'_, T>) -> Result<Array2<T>> {
    let (p, n, t, j) = rows("pos", &pos)?;
    let w = t.saturating_sub(3);
    let mut out = vec![T::from_f64(0.0); n * w];
    jerk::jerk(&p, n, t, j, &mut out)?;
    Ok(Array2::from_shape_vec((n, w), out).expect("(B, T-3) outputs"))
}

/// MPJPE per sample (B,).
pub fn mpjpe<T: Real>(pos: ArrayView4<'_, T>, gt: ArrayView4<'_, T>) -> Result<Array1<T>> {
    let (p, g, n, t, j) = pair(&pos, &gt)?;
    let mut out = vec![T::from_f64(0.0); n];
    l2::mpjpe(&p, &g, n, t, j, &mut out)?;
    Ok(Array1::from_vec(out))
}

/// Keyframe error per sample (B,) at the nonzero frames of a (B, T) mask.
pub fn keyframe_error<T: Real>(pos: ArrayView4<'_, T>, gt: ArrayView4<'_, T>, mask: ArrayView2<'_, u8>) -> Result<Array1<T>> {
    let (p, g, n, t, j) = pair(&pos, &gt)?;
    if mask.dim() != (n, t) {
        return Err(CoreError::Shape("key_frames".into(), format!("expected a mask of shape ({n}, {t}), got {:?}", mask.dim())));
    }
    let m: Vec<u8> = mask.iter().copied().collect();
    let mut out = vec![T::from_f64(0.0); n];
    l2::keyframe_error(&p, &g, &m, n, t, j, &mut out)?;
    Ok(Array1::from_vec(out))
}

/// Keyframe error per sample (B,) from keyframe lists (`keys[starts[i]..starts[i + 1]]` are
/// sample `i`'s frames, as [`keys_from_mask`] / [`keys_from_indices`] make them).
pub fn keyframe_error_keys<T: Real>(pos: ArrayView4<'_, T>, gt: ArrayView4<'_, T>, keys: &[u32], starts: &[usize]) -> Result<Array1<T>> {
    let (p, g, n, t, j) = pair(&pos, &gt)?;
    let mut out = vec![T::from_f64(0.0); n];
    l2::keyframe_error_keys(&p, &g, keys, starts, n, t, j, &mut out)?;
    Ok(Array1::from_vec(out))
}

/// Foot-skating ratio per sample (B,) of the `feet` joints (see the kernel for the definition).
pub fn foot_skating<T: Real>(pos: ArrayView4<'_, T>, feet: &[usize], p: &SkateParams) -> Result<Array1<T>> {
    let (x, n, t, j) = rows("pos", &pos)?;
    let mut out = vec![T::from_f64(0.0); n];
    skating::foot_skating(&x, n, t, j, feet, p, &mut out)?;
    Ok(Array1::from_vec(out))
}

/// Values read per rayon job (at least): ~10-30 us of work.
const JOB_VALUES: usize = 1 << 15;

fn nonfinite(arg: &str) -> CoreError {
    CoreError::Value(arg.into(), "contains NaN or infinite values".into())
}

fn all_finite<T: Real>(d: &[T]) -> bool {
    d.par_chunks(JOB_VALUES)
        .with_min_len(threads::min_len(d.len(), 1))
        .all(|c| c.iter().all(|v| v.to_f64().is_finite()))
}

/// Runs `f(scratch, sample, out_chunk) -> finite` for every sample, where
/// `out` holds `chunk` outputs per sample and a sample reads
/// `values_per_sample` values; `scratch` comes from `init`, one per job.
/// Returns whether every sample was finite.
fn for_each_sample<T, S, I, F>(out: &mut [T], chunk: usize, values_per_sample: usize, init: I, f: F) -> bool
where
    T: Send,
    I: Fn() -> S + Sync + Send,
    F: Fn(&mut S, usize, &mut [T]) -> bool + Sync + Send,
{
    if chunk == 0 {
        return true;
    }
    let n = out.len() / chunk;
    let per = values_per_sample.max(1);
    let min_len = threads::min_len(n.saturating_mul(per), JOB_VALUES / per);
    out.par_chunks_mut(chunk)
        .enumerate()
        .with_min_len(min_len)
        .map_init(init, |s, (i, o)| f(s, i, o))
        .reduce(|| true, |a, b| a & b)
}

#[cfg(test)]
mod test_util {
    /// Deterministic pseudo-random values in [-1, 1).
    pub fn noise(len: usize, seed: u64) -> Vec<f64> {
        let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..len)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2.0
            })
            .collect()
    }

    pub fn to_f32(x: &[f64]) -> Vec<f32> {
        x.iter().map(|&v| v as f32).collect()
    }

    pub fn to_f64(x: &[f32]) -> Vec<f64> {
        x.iter().map(|&v| v as f64).collect()
    }

    /// Calls `check` with copies of `p` holding NaN or inf at the first, an
    /// inner and the last value (the places a chunked scan could miss).
    pub fn with_bad_values(p: &[f64], inner: usize, mut check: impl FnMut(&[f64])) {
        for at in [0, inner, p.len() - 1] {
            for bad in [f64::NAN, f64::INFINITY] {
                let mut q = p.to_vec();
                q[at] = bad;
                check(&q);
            }
        }
    }
}

#[cfg(test)]
mod view_tests {
    use super::test_util::noise;
    use super::*;
    use ndarray::{s, Array4, Axis};

    fn positions(n: usize, t: usize, j: usize, seed: u64) -> Array4<f64> {
        Array4::from_shape_vec((n, t, j, 3), noise(n * t * j * 3, seed)).unwrap()
    }

    #[test]
    fn views_give_the_flat_kernels_numbers_in_any_layout() {
        let (p, g) = (positions(3, 9, 4, 1), positions(3, 9, 4, 2));
        let mut flat = vec![0.0; 3 * 6];
        jerk::jerk(p.as_slice().unwrap(), 3, 9, 4, &mut flat).unwrap();
        assert_eq!(jerk(p.view()).unwrap().as_slice().unwrap(), &flat[..]);
        // a view out of standard layout (every other sample of a larger batch) is read the same
        let wide = ndarray::concatenate(Axis(0), &[p.view(), g.view()]).unwrap();
        let strided = wide.slice(s![..;2, .., .., ..]);
        assert!(strided.as_slice().is_none());
        let packed = strided.to_owned();
        assert_eq!(jerk(strided).unwrap(), jerk(packed.view()).unwrap());
        assert_eq!(mpjpe(strided, packed.view()).unwrap(), Array1::zeros(3));
        let mut m = vec![0.0; 3];
        l2::mpjpe(p.as_slice().unwrap(), g.as_slice().unwrap(), 3, 9, 4, &mut m).unwrap();
        assert_eq!(mpjpe(p.view(), g.view()).unwrap().to_vec(), m);
        let mask = ndarray::Array2::from_shape_fn((3, 9), |(_, f)| u8::from(f % 4 == 0));
        let (keys, starts) = keys_from_mask(mask.as_slice().unwrap(), 3, 9);
        assert_eq!(keyframe_error(p.view(), g.view(), mask.view()).unwrap(),
                   keyframe_error_keys(p.view(), g.view(), &keys, &starts).unwrap());
    }

    #[test]
    fn views_of_another_shape_are_refused_naming_the_argument() {
        let p = positions(2, 6, 3, 3);
        let short = p.slice(s![.., ..5, .., ..]);
        assert!(matches!(mpjpe(p.view(), short), Err(CoreError::Shape(a, _)) if a == "gt_pos"));
        let xy = p.slice(s![.., .., .., ..2]);
        assert!(matches!(jerk(xy), Err(CoreError::Shape(a, _)) if a == "pos"));
        let mask = ndarray::Array2::<u8>::ones((2, 5));
        assert!(matches!(keyframe_error(p.view(), p.view(), mask.view()), Err(CoreError::Shape(a, _)) if a == "key_frames"));
    }
}
