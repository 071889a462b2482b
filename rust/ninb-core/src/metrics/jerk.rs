//! Per-frame jerk: `max_j sum_xyz |p[f+3] - 3 p[f+2] + 3 p[f+1] - p[f]|`.

use super::{all_finite, for_each_sample, nonfinite};
use crate::error::{check_len, CoreError, Result};
use crate::rotation::Real;

/// Per-frame jerk, `out` is `n * (t - 3)`; needs `t >= 4`. NaN/inf in `pos`
/// is an error.
pub fn jerk<T: Real>(pos: &[T], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    if t < 4 {
        return Err(CoreError::Shape("pos".into(), format!("need T >= 4 frames for jerk, got {t}")));
    }
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n * (t - 3), "(B, T-3)")?;
    let ss = t * j * 3;
    let finite = for_each_sample(
        out,
        t - 3,
        ss,
        || vec![0.0f64; j * 3],
        |d3, i, o| jerk_sample(&pos[i * ss..(i + 1) * ss], j * 3, o, d3),
    );
    // every value enters some frame's difference, so non-finite input shows
    // up in the sums; finite input whose jerk overflows is not an error
    if !finite && !all_finite(pos) {
        return Err(nonfinite("pos"));
    }
    Ok(())
}

/// Joints per block of the joint pass of [`jerk_sample`].
const BLOCK: usize = 8;

/// One sample (`t` rows of `fs = 3 * J` values) -> `t - 3` jerks; `d3` is
/// scratch for one row of third differences. Returns "all sums finite".
///
/// Per frame, one pass over the four rows (contiguous: SIMD), then the
/// joints' xyz sums and their maximum, in blocks of [`BLOCK`] joints with
/// one running maximum per joint slot (again loops over fixed-size arrays
/// that become SIMD), then the joints after the last whole block.
fn jerk_sample<T: Real>(p: &[T], fs: usize, out: &mut [T], d3: &mut [f64]) -> bool {
    // the sum of every joint sum: NaN or inf when any input value is
    let mut total = 0.0f64;
    for (f, o) in out.iter_mut().enumerate() {
        let (a, rest) = p[f * fs..(f + 4) * fs].split_at(fs);
        let (b, rest) = rest.split_at(fs);
        let (c, d) = rest.split_at(fs);
        for ((((x, a), b), c), d) in d3.iter_mut().zip(a).zip(b).zip(c).zip(d) {
            *x = ((d.to_f64() - a.to_f64()) + 3.0 * (b.to_f64() - c.to_f64())).abs();
        }
        let mut peak = [0.0f64; BLOCK];
        let mut sums = [0.0f64; BLOCK];
        let mut blocks = d3.chunks_exact(3 * BLOCK);
        for x in &mut blocks {
            for q in 0..BLOCK {
                let s = x[3 * q] + x[3 * q + 1] + x[3 * q + 2];
                sums[q] += s;
                peak[q] = if s > peak[q] { s } else { peak[q] };
            }
        }
        let mut m = peak.iter().fold(0.0f64, |m, &v| if v > m { v } else { m });
        for x in blocks.remainder().chunks_exact(3) {
            let s = x[0] + x[1] + x[2];
            total += s;
            m = if s > m { s } else { m };
        }
        total += sums.iter().sum::<f64>();
        *o = T::from_f64(m);
    }
    total.is_finite()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::test_util::{noise, to_f32, to_f64, with_bad_values};

    #[test]
    fn jerk_of_cubic_is_constant() {
        // x = f^3 -> third difference = 6
        let t = 7;
        let pos: Vec<f64> = (0..t).flat_map(|f| [(f * f * f) as f64, 0.0, 0.0]).collect();
        let mut out = vec![0.0; t - 3];
        jerk(&pos, 1, t, 1, &mut out).unwrap();
        assert!(out.iter().all(|&v| (v - 6.0).abs() < 1e-9));
        assert!(jerk(&pos[..9], 1, 3, 1, &mut out).is_err());
    }

    #[test]
    fn max_over_joints_of_the_xyz_sum() {
        // fewer joints than a block, whole blocks, blocks plus a remainder
        for j in [3, 8, 11, 22] {
            let t = 6;
            let p = noise(t * j * 3, j as u64);
            let mut out = vec![0.0; t - 3];
            jerk(&p, 1, t, j, &mut out).unwrap();
            for (f, &got) in out.iter().enumerate() {
                let at = |fr: usize, q: usize, x: usize| p[(fr * j + q) * 3 + x];
                let d3 = |q: usize, x: usize| at(f + 3, q, x) - 3.0 * at(f + 2, q, x) + 3.0 * at(f + 1, q, x) - at(f, q, x);
                let want = (0..j).map(|q| (0..3).map(|x| d3(q, x).abs()).sum::<f64>()).fold(0.0, f64::max);
                assert!((got - want).abs() <= 1e-14 * want, "j={j} f={f}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn float32_is_the_float64_kernel_rounded() {
        let (n, t, j) = (800, 24, 22);
        assert!(n * t * j * 3 >= crate::threads::PAR_MIN_VALUES);
        let p32 = to_f32(&noise(n * t * j * 3, 8));
        let (mut a, mut b) = (vec![0.0f64; n * (t - 3)], vec![0.0f32; n * (t - 3)]);
        jerk(&to_f64(&p32), n, t, j, &mut a).unwrap();
        jerk(&p32, n, t, j, &mut b).unwrap();
        assert_eq!(to_f32(&a), b);
        // one sample at a time (serial): the same numbers
        let ss = t * j * 3;
        for i in [0, 151, n - 1] {
            let mut o = vec![0.0f32; t - 3];
            jerk(&p32[i * ss..(i + 1) * ss], 1, t, j, &mut o).unwrap();
            assert_eq!(&b[i * (t - 3)..(i + 1) * (t - 3)], &o[..]);
        }
    }

    #[test]
    fn nan_is_an_error_overflow_is_not() {
        let (n, t, j) = (2, 6, 9);
        let p = noise(n * t * j * 3, 1);
        with_bad_values(&p, 7 * 3 + 1, |q| {
            let mut o = vec![0.0; n * (t - 3)];
            assert!(matches!(jerk(q, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "pos"));
            let mut o32 = vec![0.0f32; n * (t - 3)];
            assert!(matches!(jerk(&to_f32(q), n, t, j, &mut o32), Err(CoreError::Value(a, _)) if a == "pos"));
        });
        // finite f32 values whose jerk (2.4e39) does not fit f32: inf, no error
        let p: Vec<f32> = [3e38f32, 0.0, 0.0, -3e38, 0.0, 0.0, 3e38, 0.0, 0.0, -3e38, 0.0, 0.0].to_vec();
        let mut o = vec![0.0f32; 1];
        jerk(&p, 1, 4, 1, &mut o).unwrap();
        assert_eq!(o[0], f32::INFINITY);
    }
}
