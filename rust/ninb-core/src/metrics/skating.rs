//! Foot-skating ratio (CondMDI `calculate_skating_ratio`, parameterised).

use super::{for_each_sample, nonfinite};
use crate::error::{check_len, CoreError, Result};
use crate::rotation::Real;

/// Parameters of the foot-skating ratio.
#[derive(Clone, Debug, PartialEq)]
pub struct SkateParams {
    pub fps: f64,
    pub height_threshold: f64,
    pub velocity_threshold: f64,
    /// `true`: a frame skates when ALL feet skate; `false`: when ANY does.
    pub all_feet: bool,
    /// Uniform moving-average window over the speed (scipy
    /// `uniform_filter1d(mode="constant")`); `None` disables it.
    pub avg_window: Option<usize>,
    pub up_axis: usize,
}

/// scipy `uniform_filter1d(v, w, mode="constant")` of one line, as the SUM of
/// each window (divide by `w` for the mean), with scipy's own running sum,
/// so that `sums[f] / w` is bit-for-bit scipy's output: over the zero-padded
/// line `x = [0; w/2] ++ v ++ [0; w - w/2 - 1]`, `s = x[0] + .. + x[w-1]`
/// (left to right, from 0), then `s += x[f + w - 1] - x[f - 1]` per frame.
/// `padded` is that padded line (`m + w - 1` values), `sums` gets `m`.
/// O(m), whatever `w` (also when `w > m`).
pub fn window_sums(padded: &[f64], w: usize, sums: &mut [f64]) {
    let m = sums.len();
    if m == 0 {
        return;
    }
    assert!(w >= 1 && padded.len() == m + w - 1, "padded line must have m + w - 1 values");
    let mut s = 0.0f64;
    for &x in &padded[..w] {
        s += x;
    }
    sums[0] = s;
    for f in 1..m {
        s += padded[f + w - 1] - padded[f - 1];
        sums[f] = s;
    }
}

/// Per-job scratch of the skating kernel (one sample at a time).
struct Scratch {
    /// one foot's coordinates as contiguous lines: horizontal a, b, up (`t` each)
    lines: [Vec<f64>; 3],
    /// its speeds, zero-padded for the window (`m + w - 1`)
    padded: Vec<f64>,
    /// window sums of the speeds (`m`)
    sums: Vec<f64>,
    /// per frame: skating so far (over the feet done)
    frames: Vec<bool>,
}

/// Foot-skating ratio per sample (`out` is `n`), needs `t >= 2`.
///
/// For each foot: `v[t] = |horizontal(p[t+1] - p[t])| * fps` (the two axes
/// other than `up_axis`), `contact[t] = h[t] < H && h[t+1] < H`,
/// `skate[t] = contact && v > V && (avg_window is None || vbar > V)`, where
/// `vbar` is scipy's `uniform_filter1d(v, avg_window, mode="constant")`,
/// bit for bit (same running sum, see [`window_sums`]; O(T) per foot). A
/// frame skates when all (or any) feet skate; ratio = skating frames / (T - 1).
///
/// Only the foot joints are read and checked for NaN/inf. Arithmetic is f64.
pub fn foot_skating<T: Real>(
    pos: &[T],
    n: usize,
    t: usize,
    j: usize,
    feet: &[usize],
    p: &SkateParams,
    out: &mut [T],
) -> Result<()> {
    if t < 2 {
        return Err(CoreError::Shape("pos".into(), format!("need T >= 2 frames, got {t}")));
    }
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    if p.up_axis > 2 {
        return Err(CoreError::Value("up_axis".into(), format!("must be 0, 1 or 2, got {}", p.up_axis)));
    }
    if feet.is_empty() {
        return Err(CoreError::Value("feet".into(), "need at least one foot joint".into()));
    }
    if let Some(&f) = feet.iter().find(|&&f| f >= j) {
        return Err(CoreError::Value("feet".into(), format!("joint {f} out of range [0, {j})")));
    }
    if let Some(0) = p.avg_window {
        return Err(CoreError::Value("avg_window".into(), "must be >= 1 or None".into()));
    }
    let ss = t * j * 3;
    let (m, w) = (t - 1, p.avg_window.unwrap_or(1));
    let init = || Scratch { lines: std::array::from_fn(|_| vec![0.0; t]), padded: vec![0.0; m + w - 1], sums: vec![0.0; m], frames: vec![false; m] };
    // a sample reads the feet's xyz: about one cache line per foot and frame
    let finite = for_each_sample(out, 1, t * feet.len() * 16, init, |sc, i, o| {
        let ratio = skate_sample(&pos[i * ss..(i + 1) * ss], t, j * 3, feet, p, sc);
        o[0] = T::from_f64(ratio.unwrap_or(f64::NAN));
        ratio.is_some()
    });
    if !finite {
        return Err(nonfinite("pos"));
    }
    Ok(())
}

/// One sample (`t` rows of `fs` values): the ratio, or `None` when a foot
/// value is NaN/inf.
fn skate_sample<T: Real>(s: &[T], t: usize, fs: usize, feet: &[usize], p: &SkateParams, sc: &mut Scratch) -> Option<f64> {
    let m = t - 1;
    let axes = match p.up_axis {
        0 => [1, 2, 0],
        1 => [0, 2, 1],
        _ => [0, 1, 2],
    };
    let (hthr, vthr) = (p.height_threshold, p.velocity_threshold);
    let left = p.avg_window.map_or(0, |w| w / 2);
    // all feet: a frame skates until a foot does not; any foot: once one does
    sc.frames.fill(p.all_feet);
    for &foot in feet {
        // gather the foot into contiguous lines: the loops below then run over
        // plain arrays (and vectorise)
        let [a, b, h] = &mut sc.lines;
        for f in 0..t {
            let xyz = &s[f * fs + foot * 3..f * fs + foot * 3 + 3];
            (a[f], b[f], h[f]) = (xyz[axes[0]].to_f64(), xyz[axes[1]].to_f64(), xyz[axes[2]].to_f64());
        }
        if !sc.lines.iter().all(|l| l.iter().all(|v| v.is_finite())) {
            return None;
        }
        let [a, b, h] = &sc.lines;
        // the pads around the speeds stay zero: only this range is ever written
        let speed = &mut sc.padded[left..left + m];
        for (f, v) in speed.iter_mut().enumerate() {
            // as numpy's linalg.norm of two values: sqrt(dx^2 + dz^2)
            let (dx, dz) = (a[f + 1] - a[f], b[f + 1] - b[f]);
            *v = (dx * dx + dz * dz).sqrt() * p.fps;
        }
        if let Some(w) = p.avg_window {
            window_sums(&sc.padded, w, &mut sc.sums);
        }
        let speed = &sc.padded[left..left + m];
        for f in 0..m {
            let mut skates = h[f] < hthr && h[f + 1] < hthr && speed[f] > vthr;
            if let Some(w) = p.avg_window {
                skates &= sc.sums[f] / w as f64 > vthr;
            }
            sc.frames[f] = if p.all_feet { sc.frames[f] && skates } else { sc.frames[f] || skates };
        }
    }
    let count = sc.frames.iter().filter(|&&x| x).count();
    Some(count as f64 / m as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::test_util::{noise, to_f32};

    fn params(all: bool, avg: Option<usize>) -> SkateParams {
        SkateParams { fps: 20.0, height_threshold: 0.05, velocity_threshold: 0.5, all_feet: all, avg_window: avg, up_axis: 1 }
    }

    #[test]
    fn skating_counts_sliding_grounded_foot() {
        // two feet; foot 0 slides on the ground at 1 m/s, foot 1 static high
        let t = 11;
        let mut pos = vec![0.0; t * 2 * 3];
        for f in 0..t {
            pos[f * 6] = f as f64 * 0.05; // 0.05 m/frame * 20 fps = 1 m/s
            pos[f * 6 + 4] = 1.0;
        }
        let mut out = vec![0.0];
        foot_skating(&pos, 1, t, 2, &[0, 1], &params(false, None), &mut out).unwrap();
        assert_eq!(out[0], 1.0);
        foot_skating(&pos, 1, t, 2, &[0, 1], &params(true, None), &mut out).unwrap();
        assert_eq!(out[0], 0.0);
        // with a 5-frame zero-padded mean, the edges fall to 0.6 m/s: still > 0.5
        foot_skating(&pos, 1, t, 2, &[0], &params(false, Some(5)), &mut out).unwrap();
        assert_eq!(out[0], 1.0);
        // above 0.6 m/s the edge frames' means (3/5 m/s) fall short: 8 of 10 frames
        let sp = SkateParams { velocity_threshold: 0.65, ..params(false, Some(5)) };
        foot_skating(&pos, 1, t, 2, &[0], &sp, &mut out).unwrap();
        assert_eq!(out[0], 0.8);
        assert!(matches!(foot_skating(&pos, 1, t, 2, &[2], &params(false, None), &mut out), Err(CoreError::Value(a, _)) if a == "feet"));
        assert!(foot_skating(&pos, 1, t, 2, &[0], &params(false, Some(0)), &mut out).is_err());
        assert!(foot_skating(&pos, 1, t, 2, &[], &params(false, None), &mut out).is_err());
    }

    #[test]
    fn reads_and_checks_only_the_feet() {
        let (n, t, j) = (2, 6, 4);
        let mut p = noise(n * t * j * 3, 2);
        p[(t + 2) * j * 3 + 3 * 3 + 1] = f64::NAN; // sample 1, frame 2, joint 3
        let mut o = vec![0.0; n];
        foot_skating(&p, n, t, j, &[1, 2], &params(false, Some(3)), &mut o).unwrap();
        assert!(matches!(foot_skating(&p, n, t, j, &[3], &params(false, Some(3)), &mut o), Err(CoreError::Value(a, _)) if a == "pos"));
    }

    #[test]
    fn threads_dtypes_and_feet_order_change_nothing() {
        // a batch above the parallel threshold vs one sample at a time, f32 vs
        // the same values in f64; "all" / "any" do not depend on the feet's order
        let (n, t, j) = (600, 40, 5);
        assert!(n * t * 3 * 16 >= crate::threads::PAR_MIN_VALUES); // 3 feet, weighted as in foot_skating
        let p32 = to_f32(&noise(n * t * j * 3, 5).iter().map(|x| x * 0.08).collect::<Vec<_>>());
        let p64: Vec<f64> = p32.iter().map(|&v| v as f64).collect();
        let ss = t * j * 3;
        for up in 0..3 {
            for avg in [None, Some(1), Some(2), Some(5), Some(60)] {
                for all in [false, true] {
                    let sp = SkateParams { fps: 20.0, height_threshold: 0.03, velocity_threshold: 0.4, all_feet: all, avg_window: avg, up_axis: up };
                    let (mut a, mut b, mut c) = (vec![0.0f64; n], vec![0.0f32; n], vec![0.0f64; n]);
                    foot_skating(&p64, n, t, j, &[4, 1, 2], &sp, &mut a).unwrap();
                    foot_skating(&p32, n, t, j, &[4, 1, 2], &sp, &mut b).unwrap();
                    foot_skating(&p64, n, t, j, &[2, 4, 1], &sp, &mut c).unwrap();
                    assert_eq!(to_f32(&a), b);
                    assert_eq!(a, c);
                    for i in (0..n).step_by(149) {
                        let mut o = [0.0f64];
                        foot_skating(&p64[i * ss..(i + 1) * ss], 1, t, j, &[4, 1, 2], &sp, &mut o).unwrap();
                        assert_eq!(a[i], o[0]);
                    }
                }
            }
        }
    }

    #[test]
    fn window_sums_is_the_zero_padded_window_sum() {
        // running sum vs the direct sum of each window, for windows shorter
        // and longer than the line
        for m in [1usize, 2, 3, 7, 20] {
            for w in [1usize, 2, 3, 4, 5, 8, 25] {
                let v: Vec<f64> = noise(m, (m * 31 + w) as u64).iter().map(|x| x.abs() * 3.0).collect();
                let l = w / 2;
                let mut padded = vec![0.0; l];
                padded.extend(&v);
                padded.resize(m + w - 1, 0.0);
                let mut s = vec![0.0; m];
                window_sums(&padded, w, &mut s);
                for (f, &got) in s.iter().enumerate() {
                    let lo = f as isize - l as isize;
                    let direct: f64 = (lo..lo + w as isize).filter(|&i| i >= 0 && (i as usize) < m).map(|i| v[i as usize]).sum();
                    assert!((got - direct).abs() <= 1e-12 * direct.max(1.0), "m={m} w={w} f={f}: {got} vs {direct}");
                }
            }
        }
    }
}
