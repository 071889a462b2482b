//! Per-joint L2 errors: MPJPE over every frame, keyframe error over the
//! keyframes only.

use super::{all_finite, for_each_sample, nonfinite};
use crate::error::{check_len, CoreError, Result};
use crate::rotation::Real;

/// `|a - b|_2` of one xyz triple, in f64.
#[inline(always)]
fn dist<T: Real>(a: &[T], b: &[T]) -> f64 {
    let dx = a[0].to_f64() - b[0].to_f64();
    let dy = a[1].to_f64() - b[1].to_f64();
    let dz = a[2].to_f64() - b[2].to_f64();
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// Joints per block of [`l2_sum`].
const BLOCK: usize = 8;

/// Sum over the xyz triples of `p`, `g` (same length) of `|p - g|_2`, in f64.
///
/// Blocks of [`BLOCK`] joints go through fixed-size arrays, one step at a
/// time (squares, the xyz sums, roots, running sums per joint slot), so that
/// each step is a loop the compiler turns into SIMD; the joints after the
/// last whole block are added one by one.
#[inline]
fn l2_sum<T: Real>(p: &[T], g: &[T]) -> f64 {
    let mut acc = [0.0f64; BLOCK];
    let (mut pc, mut gc) = (p.chunks_exact(3 * BLOCK), g.chunks_exact(3 * BLOCK));
    for (a, b) in (&mut pc).zip(&mut gc) {
        let mut sq = [0.0f64; 3 * BLOCK];
        for ((s, a), b) in sq.iter_mut().zip(a).zip(b) {
            let d = a.to_f64() - b.to_f64();
            *s = d * d;
        }
        for (q, acc) in acc.iter_mut().enumerate() {
            *acc += (sq[3 * q] + sq[3 * q + 1] + sq[3 * q + 2]).sqrt();
        }
    }
    let tail: f64 = pc.remainder().chunks_exact(3).zip(gc.remainder().chunks_exact(3)).map(|(a, b)| dist(a, b)).sum();
    acc.iter().sum::<f64>() + tail
}

/// MPJPE per sample: mean over frames and joints of the L2 error. NaN/inf
/// in `pos` or `gt` is an error.
pub fn mpjpe<T: Real>(pos: &[T], gt: &[T], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    if t * j == 0 {
        return Err(CoreError::Shape("pos".into(), "need T >= 1 and J >= 1".into()));
    }
    let ss = t * j * 3;
    let finite = for_each_sample(out, 1, 2 * ss, || (), |_, i, o| {
        let s = l2_sum(&pos[i * ss..(i + 1) * ss], &gt[i * ss..(i + 1) * ss]);
        o[0] = T::from_f64(s / (t * j) as f64);
        s.is_finite()
    });
    if !finite {
        if !all_finite(pos) {
            return Err(nonfinite("pos"));
        }
        if !all_finite(gt) {
            return Err(nonfinite("gt_pos"));
        }
    }
    Ok(())
}

/// Keyframes of a `n * T` mask (nonzero = keyframe): the frame indices of
/// sample `i`, ascending, are `keys[starts[i]..starts[i + 1]]`.
pub fn keys_from_mask(mask: &[u8], n: usize, t: usize) -> (Vec<u32>, Vec<usize>) {
    let mut keys = Vec::new();
    let mut starts = vec![0];
    for i in 0..n {
        let row = &mask[i * t..(i + 1) * t];
        keys.extend(row.iter().enumerate().filter(|(_, &m)| m != 0).map(|(f, _)| f as u32));
        starts.push(keys.len());
    }
    (keys, starts)
}

/// Keyframes from integer indices: `idx` is `(k,)` shared by the `n` samples
/// (`shared`) or `(n, k)` per sample. Indices must lie in `[0, t)` (else
/// `Value("key_frames", "indices must be in [0, t), got range [min, max]")`);
/// duplicates count once. Layout as [`keys_from_mask`] (ascending).
pub fn keys_from_indices(idx: &[i64], n: usize, k: usize, shared: bool, t: usize) -> Result<(Vec<u32>, Vec<usize>)> {
    check_len("key_frames", idx.len(), if shared { k } else { n * k }, if shared { "(K,)" } else { "(B, K)" })?;
    if n == 0 {
        return Ok((Vec::new(), vec![0]));
    }
    if let (Some(&lo), Some(&hi)) = (idx.iter().min(), idx.iter().max()) {
        if lo < 0 || hi >= t as i64 {
            return Err(CoreError::Value("key_frames".into(), format!("indices must be in [0, {t}), got range [{lo}, {hi}]")));
        }
    }
    let sorted = |r: &[i64]| -> Vec<u32> {
        let mut v: Vec<u32> = r.iter().map(|&x| x as u32).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let mut keys = Vec::new();
    let mut starts = vec![0];
    for i in 0..n {
        keys.extend(sorted(if shared { idx } else { &idx[i * k..(i + 1) * k] }));
        starts.push(keys.len());
    }
    Ok((keys, starts))
}

/// Keyframe error per sample: `mask` is `n * T` (nonzero = keyframe); each
/// sample needs at least one keyframe. Same as [`keyframe_error_keys`] with
/// the mask's frames.
pub fn keyframe_error<T: Real>(pos: &[T], gt: &[T], mask: &[u8], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    check_len("key_frames", mask.len(), n * t, "(B, T) mask")?;
    let (keys, starts) = keys_from_mask(mask, n, t);
    keyframe_error_keys(pos, gt, &keys, &starts, n, t, j, out)
}

/// Keyframe error per sample from keyframe lists (`keys[starts[i]..starts[i + 1]]`
/// are sample `i`'s frames, no duplicates, as [`keys_from_mask`] /
/// [`keys_from_indices`] make them): the mean over the sample's keyframes of
/// the mean over the joints of the L2 error. Each sample needs at least one
/// keyframe. Only keyframes are read (and checked for NaN/inf).
#[allow(clippy::too_many_arguments)]
pub fn keyframe_error_keys<T: Real>(
    pos: &[T],
    gt: &[T],
    keys: &[u32],
    starts: &[usize],
    n: usize,
    t: usize,
    j: usize,
    out: &mut [T],
) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    check_len("key_frames", starts.len(), n + 1, "n + 1 sample offsets")?;
    if j == 0 {
        return Err(CoreError::Shape("pos".into(), "need at least one joint".into()));
    }
    if starts[0] != 0 || starts[n] != keys.len() || starts.windows(2).any(|w| w[0] > w[1]) {
        return Err(CoreError::Value("key_frames".into(), "sample offsets must be ascending from 0 to the number of keys".into()));
    }
    if let Some(b) = starts.windows(2).position(|w| w[0] == w[1]) {
        return Err(CoreError::Value("key_frames".into(), format!("sample {b} has no keyframes")));
    }
    if let Some(&k) = keys.iter().find(|&&k| k as usize >= t) {
        return Err(CoreError::Value("key_frames".into(), format!("frame {k} out of range [0, {t})")));
    }
    let fs = j * 3;
    let ss = t * fs;
    let per_sample = 2 * keys.len() * fs / n.max(1);
    let finite = for_each_sample(out, 1, per_sample, || (), |_, i, o| {
        let ks = &keys[starts[i]..starts[i + 1]];
        let mut s = 0.0f64;
        for &k in ks {
            let at = i * ss + k as usize * fs;
            s += l2_sum(&pos[at..at + fs], &gt[at..at + fs]);
        }
        o[0] = T::from_f64(s / (ks.len() * j) as f64);
        s.is_finite()
    });
    if !finite {
        // scan only the rows that were read
        let keyed_finite = |x: &[T]| {
            (0..n).all(|i| {
                keys[starts[i]..starts[i + 1]].iter().all(|&k| {
                    let at = i * ss + k as usize * fs;
                    x[at..at + fs].iter().all(|v| v.to_f64().is_finite())
                })
            })
        };
        if !keyed_finite(pos) {
            return Err(nonfinite("pos"));
        }
        if !keyed_finite(gt) {
            return Err(nonfinite("gt_pos"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::test_util::{noise, to_f32, to_f64, with_bad_values};

    #[test]
    fn keyframe_error_and_mpjpe_known_values() {
        let pos = vec![0.0; 2 * 2 * 3];
        let mut gt = pos.clone();
        gt[0] = 3.0;
        gt[1] = 4.0; // joint 0, frame 0: error 5
        let mut out = vec![0.0];
        keyframe_error(&pos, &gt, &[1, 0], 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 2.5);
        keyframe_error(&pos, &gt, &[0, 1], 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 0.0);
        assert!(matches!(keyframe_error(&pos, &gt, &[0, 0], 1, 2, 2, &mut out), Err(CoreError::Value(_, m)) if m.contains("sample 0 has no keyframes")));
        mpjpe(&pos, &gt, 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 1.25);
    }

    #[test]
    fn keyframe_lists_from_masks_and_indices() {
        let (n, t) = (3, 19);
        let mask: Vec<u8> = (0..n * t).map(|i| (i % 7 == 0 || i % 11 == 3) as u8).collect();
        let (keys, starts) = keys_from_mask(&mask, n, t);
        assert_eq!(starts.len(), n + 1);
        for i in 0..n {
            let want: Vec<u32> = (0..t).filter(|&f| mask[i * t + f] != 0).map(|f| f as u32).collect();
            assert_eq!(&keys[starts[i]..starts[i + 1]], &want[..]);
        }
        // indices: unsorted with duplicates -> ascending, unique; shared or per sample
        let (k, s) = keys_from_indices(&[5, 1, 5, 0], 2, 4, true, 6).unwrap();
        assert_eq!((k, s), (vec![0, 1, 5, 0, 1, 5], vec![0, 3, 6]));
        let (k, s) = keys_from_indices(&[3, 3, 2, 0], 2, 2, false, 6).unwrap();
        assert_eq!((k, s), (vec![3, 0, 2], vec![0, 1, 3]));
        assert!(matches!(keys_from_indices(&[0, 6], 1, 2, true, 6), Err(CoreError::Value(a, m)) if a == "key_frames" && m.contains("[0, 6]")));
        assert!(keys_from_indices(&[0, 6], 0, 2, true, 6).is_ok()); // no samples: nothing is read
        let (k, s) = keys_from_indices(&[], 2, 0, true, 6).unwrap();
        assert_eq!((k, s), (vec![], vec![0, 0, 0]));
        // mask and lists give the same numbers; bad offsets are rejected
        let j = 22;
        let p = noise(n * t * j * 3, 4);
        let g: Vec<f64> = noise(n * t * j * 3, 5).iter().zip(&p).map(|(a, b)| a * 0.1 + b).collect();
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        keyframe_error(&p, &g, &mask, n, t, j, &mut a).unwrap();
        keyframe_error_keys(&p, &g, &keys, &starts, n, t, j, &mut b).unwrap();
        assert_eq!(a, b);
        assert!(keyframe_error_keys(&p, &g, &keys, &[0, 0, starts[2], starts[3]], n, t, j, &mut b).is_err());
        assert!(keyframe_error_keys(&p, &g, &keys, &[1, starts[1], starts[2], starts[3]], n, t, j, &mut b).is_err());
        assert!(keyframe_error_keys(&p, &g, &[0, 19], &[0, 1, 1, 2], 3, t, j, &mut b).is_err());
    }

    #[test]
    fn float32_is_the_float64_kernel_rounded_and_threads_change_nothing() {
        let (n, t, j) = (400, 32, 22);
        assert!(2 * n * t * j * 3 >= crate::threads::PAR_MIN_VALUES); // MPJPE on the pool
        let p32 = to_f32(&noise(n * t * j * 3, 3));
        let g32 = to_f32(&noise(n * t * j * 3, 6));
        let (p64, g64) = (to_f64(&p32), to_f64(&g32));
        let (mut a, mut b) = (vec![0.0f64; n], vec![0.0f32; n]);
        mpjpe(&p64, &g64, n, t, j, &mut a).unwrap();
        mpjpe(&p32, &g32, n, t, j, &mut b).unwrap();
        assert_eq!(to_f32(&a), b);
        let (keys, starts) = keys_from_indices(&[0, 9, 31], n, 3, true, t).unwrap();
        let mut kb = vec![0.0f32; n];
        keyframe_error_keys(&p32, &g32, &keys, &starts, n, t, j, &mut kb).unwrap();
        keyframe_error_keys(&p64, &g64, &keys, &starts, n, t, j, &mut a).unwrap();
        assert_eq!(to_f32(&a), kb);
        let ss = t * j * 3;
        for i in [0, 201, n - 1] {
            let (pi, gi) = (&p32[i * ss..(i + 1) * ss], &g32[i * ss..(i + 1) * ss]);
            let mut o = [0.0f32];
            mpjpe(pi, gi, 1, t, j, &mut o).unwrap();
            assert_eq!(b[i], o[0]);
            keyframe_error_keys(pi, gi, &keys[..3], &starts[..2], 1, t, j, &mut o).unwrap();
            assert_eq!(kb[i], o[0]);
        }
    }

    #[test]
    fn nan_is_reported_with_the_argument_name() {
        let (n, t, j) = (2, 6, 9);
        let p = noise(n * t * j * 3, 1);
        with_bad_values(&p, 7 * 3 + 1, |q| {
            let mut o = vec![0.0; n];
            assert!(matches!(mpjpe(&p, q, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "gt_pos"));
            assert!(matches!(mpjpe(q, &p, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "pos"));
            let all = vec![1u8; n * t];
            assert!(matches!(keyframe_error(&p, q, &all, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "gt_pos"));
        });
        // keyframe error reads only keyframes: NaN in frame 1 of sample 0 is not read
        let mut q = p.clone();
        q[j * 3] = f64::NAN;
        let mut mask = vec![0u8; n * t];
        mask[0] = 1;
        mask[t] = 1;
        let mut o = vec![0.0; n];
        keyframe_error(&p, &q, &mask, n, t, j, &mut o).unwrap();
        // finite values whose squares overflow f64: inf, not an error
        let big = vec![1e200; 3];
        mpjpe(&big, &[0.0; 3], 1, 1, 1, &mut o[..1]).unwrap();
        assert_eq!(o[0], f64::INFINITY);
    }
}
