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
//! Accumulation is `f64`; every kernel runs in parallel over samples.
// Index loops mirror the math (rows, columns, xyz) more clearly than iterators.
#![allow(clippy::needless_range_loop)]

use crate::error::{CoreError, Result};
use crate::rotation::Real;
use rayon::prelude::*;

fn check_len(arg: &str, got: usize, want: usize, what: &str) -> Result<()> {
    if got != want {
        return Err(CoreError::Shape(arg.into(), format!("expected {want} values ({what}), got {got}")));
    }
    Ok(())
}

/// Per-frame jerk, `out` is `n * (t - 3)`; needs `t >= 4`.
pub fn jerk<T: Real>(pos: &[T], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    if t < 4 {
        return Err(CoreError::Shape("pos".into(), format!("need T >= 4 frames for jerk, got {t}")));
    }
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n * (t - 3), "(B, T-3)")?;
    if n == 0 {
        return Ok(());
    }
    let fs = j * 3;
    out.par_chunks_mut(t - 3).zip(pos.par_chunks(t * fs)).for_each(|(o, p)| {
        for (f, of) in o.iter_mut().enumerate() {
            let a = &p[f * fs..(f + 1) * fs];
            let b = &p[(f + 1) * fs..(f + 2) * fs];
            let c = &p[(f + 2) * fs..(f + 3) * fs];
            let d = &p[(f + 3) * fs..(f + 4) * fs];
            let mut m = if j == 0 { 0.0 } else { f64::NEG_INFINITY };
            for (((a, b), c), d) in a.chunks_exact(3).zip(b.chunks_exact(3)).zip(c.chunks_exact(3)).zip(d.chunks_exact(3)) {
                let mut s = 0.0;
                for k in 0..3 {
                    let v = d[k].to_f64() - 3.0 * c[k].to_f64() + 3.0 * b[k].to_f64() - a[k].to_f64();
                    s += v.abs();
                }
                m = if s > m { s } else { m };
            }
            *of = T::from_f64(m);
        }
    });
    Ok(())
}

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

/// Foot-skating ratio per sample (`out` is `n`), needs `t >= 2`.
///
/// For each foot: `v[t] = |horizontal(p[t+1] - p[t])| * fps` (the two axes
/// other than `up_axis`), `contact[t] = h[t] < H && h[t+1] < H`,
/// `skate[t] = contact && v > V && (avg_window is None || vbar > V)`. A frame
/// skates when all (or any) feet skate; ratio = skating frames / (T - 1).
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
    if n == 0 {
        return Ok(());
    }
    let (ha, hb) = match p.up_axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let fs = j * 3;
    let m = t - 1;
    out.par_iter_mut().zip(pos.par_chunks(t * fs)).for_each_init(
        || (vec![0.0f64; m], vec![0.0f64; m], vec![0u8; m]),
        |(v, vbar, skate), (o, s)| {
            for (fi, &foot) in feet.iter().enumerate() {
                for f in 0..m {
                    let a = f * fs + foot * 3;
                    let b = a + fs;
                    let dx = s[b + ha].to_f64() - s[a + ha].to_f64();
                    let dz = s[b + hb].to_f64() - s[a + hb].to_f64();
                    v[f] = (dx * dx + dz * dz).sqrt() * p.fps;
                }
                if let Some(w) = p.avg_window {
                    // scipy uniform_filter1d, mode="constant" (zeros outside):
                    // window [f - w/2, f - w/2 + w - 1]
                    let left = (w / 2) as isize;
                    for f in 0..m {
                        let lo = f as isize - left;
                        let hi = lo + w as isize - 1;
                        let mut acc = 0.0;
                        for i in lo.max(0)..=hi.min(m as isize - 1) {
                            acc += v[i as usize];
                        }
                        vbar[f] = acc / w as f64;
                    }
                }
                for f in 0..m {
                    let h0 = s[f * fs + foot * 3 + p.up_axis].to_f64();
                    let h1 = s[(f + 1) * fs + foot * 3 + p.up_axis].to_f64();
                    let contact = h0 < p.height_threshold && h1 < p.height_threshold;
                    let sk = contact
                        && v[f] > p.velocity_threshold
                        && (p.avg_window.is_none() || vbar[f] > p.velocity_threshold);
                    let sk = sk as u8;
                    skate[f] = if fi == 0 {
                        sk
                    } else if p.all_feet {
                        skate[f] & sk
                    } else {
                        skate[f] | sk
                    };
                }
            }
            let count = skate.iter().filter(|&&x| x != 0).count();
            *o = T::from_f64(count as f64 / m as f64);
        },
    );
    Ok(())
}

/// Keyframe error per sample: `mask` is `n * T` (nonzero = keyframe); each
/// sample needs at least one keyframe.
pub fn keyframe_error<T: Real>(pos: &[T], gt: &[T], mask: &[u8], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("key_frames", mask.len(), n * t, "(B, T) mask")?;
    check_len("out", out.len(), n, "(B,)")?;
    if j == 0 {
        return Err(CoreError::Shape("pos".into(), "need at least one joint".into()));
    }
    if let Some(b) = mask.chunks(t.max(1)).position(|m| m.iter().all(|&x| x == 0)) {
        if n > 0 {
            return Err(CoreError::Value("key_frames".into(), format!("sample {b} has no keyframes")));
        }
    }
    if n == 0 {
        return Ok(());
    }
    let fs = j * 3;
    out.par_iter_mut()
        .zip(pos.par_chunks(t * fs).zip(gt.par_chunks(t * fs)))
        .zip(mask.par_chunks(t))
        .for_each(|((o, (p, g)), m)| {
            let mut acc = 0.0;
            let mut cnt = 0usize;
            for f in 0..t {
                if m[f] == 0 {
                    continue;
                }
                acc += frame_l2(&p[f * fs..(f + 1) * fs], &g[f * fs..(f + 1) * fs]) / j as f64;
                cnt += 1;
            }
            *o = T::from_f64(acc / cnt as f64);
        });
    Ok(())
}

#[inline(always)]
fn frame_l2<T: Real>(p: &[T], g: &[T]) -> f64 {
    p.chunks_exact(3)
        .zip(g.chunks_exact(3))
        .map(|(a, b)| {
            let dx = a[0].to_f64() - b[0].to_f64();
            let dy = a[1].to_f64() - b[1].to_f64();
            let dz = a[2].to_f64() - b[2].to_f64();
            (dx * dx + dy * dy + dz * dz).sqrt()
        })
        .sum()
}

/// MPJPE per sample: mean over frames and joints of the L2 error.
pub fn mpjpe<T: Real>(pos: &[T], gt: &[T], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    if t * j == 0 {
        return Err(CoreError::Shape("pos".into(), "need T >= 1 and J >= 1".into()));
    }
    if n == 0 {
        return Ok(());
    }
    let fs = t * j * 3;
    out.par_iter_mut().zip(pos.par_chunks(fs).zip(gt.par_chunks(fs))).for_each(|(o, (p, g))| {
        *o = T::from_f64(frame_l2(p, g) / (t * j) as f64);
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert!(foot_skating(&pos, 1, t, 2, &[2], &params(false, None), &mut out).is_err());
    }

    #[test]
    fn keyframe_error_and_mpjpe() {
        let pos = vec![0.0; 2 * 2 * 3];
        let mut gt = pos.clone();
        gt[0] = 3.0;
        gt[1] = 4.0; // joint 0, frame 0: error 5
        let mut out = vec![0.0];
        keyframe_error(&pos, &gt, &[1, 0], 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 2.5);
        keyframe_error(&pos, &gt, &[0, 1], 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 0.0);
        assert!(keyframe_error(&pos, &gt, &[0, 0], 1, 2, 2, &mut out).is_err());
        mpjpe(&pos, &gt, 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 1.25);
    }
}
