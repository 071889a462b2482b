//! Motion-quality metric kernels over global joint positions.
//!
//! Positions are flat `n * T * J * 3` (metres). Definitions follow the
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

use rayon::prelude::*;

use crate::error::CoreError;
use crate::rotation::Real;
use crate::threads;

mod jerk;
mod l2;
mod skating;

pub use jerk::jerk;
pub use l2::{keyframe_error, keyframe_error_keys, keys_from_indices, keys_from_mask, mpjpe};
pub use skating::{foot_skating, window_sums, SkateParams};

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
