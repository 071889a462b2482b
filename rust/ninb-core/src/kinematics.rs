//! Forward kinematics, the SLERP reference motion and the Gaussian keyframe
//! weights. (The differentiable FK is the torch one in `ninb/ops/fk.py`.)
//!
//! FK conventions: parents are topologically ordered (`parents[j] < j`, `-1`
//! for roots). With `L[j] = R(q[j])` (the unnormalised-quaternion matrix,
//! i.e. `R(q/|q|)`):
//! `G[j] = G[p] L[j]`, `P[j] = P[p] + G[p] offset[j]`; a root has `G = L`,
//! `P = root_pos + offset[j]`. The global quaternion output is
//! `Qg[j] = Qg[p] * (q[j]/|q[j]|)` (unit, the same rotation as `G[j]`).
//!
//! Batches are flat: `n` poses of `J` joints each, processed in parallel.
// Index loops mirror the math (rows, columns, xyz) more clearly than iterators.
#![allow(clippy::needless_range_loop)]

use glam::{DQuat, DVec3};
use rayon::prelude::*;

use crate::error::{check_len, CoreError, Result};
use crate::rotation::{quat_at, unit, Real};
use crate::threads;

/// Checks `parents` (`-1` or `0 <= p < j`) and converts them to `Option`s.
pub fn validate_parents(parents: &[i64]) -> Result<Vec<Option<usize>>> {
    parents
        .iter()
        .enumerate()
        .map(|(j, &p)| {
            if p == -1 {
                Ok(None)
            } else if p >= 0 && (p as usize) < j {
                Ok(Some(p as usize))
            } else {
                Err(CoreError::Value(
                    "parents".into(),
                    format!("parents[{j}] = {p}: must be -1 or in [0, {j}) (topological order)"),
                ))
            }
        })
        .collect()
}

/// Poses per rayon job of the FK loops (22 joints: ~10-50 us of work).
const POSES_PER_JOB: usize = 8;

/// Batched FK. `local_rot` is `n*J*4`, `root_pos` `n*3`, `offsets` `J*3`;
/// writes `global_pos` (`n*J*3`) and `global_rot` (`n*J*4`).
pub fn fk_forward<T: Real>(
    local_rot: &[T],
    root_pos: &[T],
    offsets: &[f64],
    parents: &[i64],
    global_pos: &mut [T],
    global_rot: &mut [T],
) -> Result<()> {
    let par = validate_parents(parents)?;
    let j = par.len();
    check_len("offsets", offsets.len(), j * 3, "(J, 3)")?;
    let n = root_pos.len() / 3;
    check_len("root_pos", root_pos.len(), n * 3, "(..., 3)")?;
    check_len("local_rot", local_rot.len(), n * j * 4, "(..., J, 4)")?;
    check_len("global_pos", global_pos.len(), n * j * 3, "(..., J, 3)")?;
    check_len("global_rot", global_rot.len(), n * j * 4, "(..., J, 4)")?;
    if j == 0 || n == 0 {
        return Ok(());
    }
    let offs: Vec<DVec3> = offsets.chunks_exact(3).map(DVec3::from_slice).collect();
    global_pos
        .par_chunks_mut(j * 3)
        .zip(global_rot.par_chunks_mut(j * 4))
        .zip(local_rot.par_chunks(j * 4).zip(root_pos.par_chunks(3)))
        .with_min_len(threads::min_len(local_rot.len(), POSES_PER_JOB))
        .for_each_init(
            || (vec![DVec3::ZERO; j], vec![DQuat::IDENTITY; j]),
            |(gp, gq), ((opos, orot), (lr, rp))| {
                // quaternions only: G[p] off is the unit Qg[p] applied to off
                let root = DVec3::new(rp[0].to_f64(), rp[1].to_f64(), rp[2].to_f64());
                for k in 0..j {
                    let qn = unit(quat_at(&lr[k * 4..]));
                    match par[k] {
                        None => {
                            gq[k] = qn;
                            gp[k] = root + offs[k];
                        }
                        Some(p) => {
                            gp[k] = gp[p] + gq[p] * offs[k];
                            gq[k] = gq[p] * qn;
                        }
                    }
                    for (o, v) in opos[k * 3..k * 3 + 3].iter_mut().zip(gp[k].to_array()) {
                        *o = T::from_f64(v);
                    }
                    for (o, v) in orot[k * 4..k * 4 + 4].iter_mut().zip(gq[k].to_array()) {
                        *o = T::from_f64(v);
                    }
                }
            },
        );
    Ok(())
}

/// Validates sorted, unique keyframe indices in `[0, length)`.
pub fn validate_keyframes(arg: &str, frames: &[i64], length: usize) -> Result<()> {
    if frames.is_empty() {
        return Err(CoreError::Value(arg.into(), "need at least one keyframe".into()));
    }
    for (i, &f) in frames.iter().enumerate() {
        if f < 0 || f as u64 >= length as u64 {
            return Err(CoreError::Value(arg.into(), format!("index {f} out of range [0, {length})")));
        }
        if i > 0 && f <= frames[i - 1] {
            return Err(CoreError::Value(arg.into(), format!("indices must be strictly increasing ({} then {f})", frames[i - 1])));
        }
    }
    Ok(())
}

/// SLERP reference motion for `b` keyframe sets. `key_frames` is `b*K`
/// (each row sorted, unique, in `[0, length)`), `key_rot` `b*K*J*4`,
/// `key_root` `b*K*3`; writes `rot` (`b*T*J*4`) and `root` (`b*T*3`).
/// Per joint: shortest-path slerp of the normalised quaternions between the
/// neighbouring keyframes; root: linear; constant hold outside `[k0, kK-1]`.
#[allow(clippy::too_many_arguments)]
pub fn slerp_reference<T: Real>(
    key_frames: &[i64],
    key_rot: &[T],
    key_root: &[T],
    b: usize,
    k: usize,
    j: usize,
    length: usize,
    rot: &mut [T],
    root: &mut [T],
) -> Result<()> {
    check_len("key_frames", key_frames.len(), b * k, "(B, K)")?;
    check_len("key_rot", key_rot.len(), b * k * j * 4, "(B, K, J, 4)")?;
    check_len("key_root", key_root.len(), b * k * 3, "(B, K, 3)")?;
    check_len("rot", rot.len(), b * length * j * 4, "(B, T, J, 4)")?;
    check_len("root", root.len(), b * length * 3, "(B, T, 3)")?;
    if b == 0 {
        return Ok(());
    }
    for row in key_frames.chunks(k) {
        validate_keyframes("key_frames", row, length)?;
    }
    let tj4 = length * j * 4;
    rot.par_chunks_mut(tj4.max(1))
        .zip(root.par_chunks_mut((length * 3).max(1)))
        .enumerate()
        .with_min_len(threads::min_len(b * tj4, 1))
        .for_each(|(bi, (orot, oroot))| {
            let kf = &key_frames[bi * k..(bi + 1) * k];
            let kr = &key_rot[bi * k * j * 4..(bi + 1) * k * j * 4];
            let kt = &key_root[bi * k * 3..(bi + 1) * k * 3];
            let mut seg = 0usize; // kf[seg] <= t < kf[seg+1]
            for t in 0..length {
                let ti = t as i64;
                while seg + 1 < k && kf[seg + 1] <= ti {
                    seg += 1;
                }
                let (a, bb, u) = if ti <= kf[0] {
                    (0, 0, 0.0)
                } else if seg + 1 >= k {
                    (k - 1, k - 1, 0.0)
                } else {
                    (seg, seg + 1, (ti - kf[seg]) as f64 / (kf[seg + 1] - kf[seg]) as f64)
                };
                for c in 0..3 {
                    let ra = kt[a * 3 + c].to_f64();
                    let rb = kt[bb * 3 + c].to_f64();
                    oroot[t * 3 + c] = T::from_f64(ra + u * (rb - ra));
                }
                for jj in 0..j {
                    let qa = unit(quat_at(&kr[(a * j + jj) * 4..]));
                    let q = if a == bb || u == 0.0 {
                        qa
                    } else {
                        // glam's slerp takes the shorter arc
                        qa.slerp(unit(quat_at(&kr[(bb * j + jj) * 4..])), u)
                    };
                    for (o, v) in orot[(t * j + jj) * 4..(t * j + jj) * 4 + 4].iter_mut().zip(q.to_array()) {
                        *o = T::from_f64(v);
                    }
                }
            }
        });
    Ok(())
}

/// Gaussian keyframe weights. `mask` is `n*T` (nonzero = keyframe); with
/// `d[t]` the distance to the nearest keyframe and `sigma = window / 3`:
/// `weight[t] = exp(-d^2 / (2 sigma^2))` if `d <= window`, else 0
/// (equivalently the max over keyframes of the truncated Gaussian). A row
/// without keyframes is all zeros; `window = 0` returns the mask.
pub fn keyframe_weights<T: Real>(mask: &[u8], t: usize, window: usize, out: &mut [T]) -> Result<()> {
    check_len("weights", out.len(), mask.len(), "same as mask")?;
    if t == 0 || mask.is_empty() {
        return Ok(());
    }
    check_len("mask", mask.len(), (mask.len() / t) * t, "(..., T)")?;
    let sigma = window as f64 / 3.0;
    let table: Vec<f64> = (0..=window)
        .map(|d| if d == 0 { 1.0 } else { (-((d * d) as f64) / (2.0 * sigma * sigma)).exp() })
        .collect();
    let min_len = threads::min_len(mask.len(), (1 << 14) / t);
    out.par_chunks_mut(t).zip(mask.par_chunks(t)).with_min_len(min_len).for_each(|(o, m)| {
        let big = usize::MAX / 2;
        let mut dist = vec![big; t];
        let mut last = big;
        for i in 0..t {
            if m[i] != 0 {
                last = i;
            }
            if last != big {
                dist[i] = i - last;
            }
        }
        let mut next = big;
        for i in (0..t).rev() {
            if m[i] != 0 {
                next = i;
            }
            if next != big {
                dist[i] = dist[i].min(next - i);
            }
        }
        for i in 0..t {
            o[i] = T::from_f64(if dist[i] <= window { table[dist[i]] } else { 0.0 });
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain() -> (Vec<i64>, Vec<f64>) {
        (vec![-1, 0, 1, 1, -1], vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 2.0])
    }

    #[test]
    fn parents_validation() {
        assert!(validate_parents(&[-1, 0, 1]).is_ok());
        assert!(validate_parents(&[-1, 1]).is_err());
        assert!(validate_parents(&[0]).is_err());
        assert!(validate_parents(&[-1, -2]).is_err());
    }

    #[test]
    fn fk_identity_sums_offsets() {
        let (par, off) = chain();
        let j = par.len();
        let lr: Vec<f64> = (0..j).flat_map(|_| [0.0, 0.0, 0.0, 1.0]).collect();
        let root = [1.0, 2.0, 3.0];
        let mut gp = vec![0.0; j * 3];
        let mut gr = vec![0.0; j * 4];
        fk_forward(&lr, &root, &off, &par, &mut gp, &mut gr).unwrap();
        assert_eq!(&gp[6..9], &[2.0, 3.0, 3.0]);
        assert_eq!(&gp[12..15], &[1.0, 2.0, 5.0]);
    }

    #[test]
    fn fk_rotation_of_root_moves_children() {
        // root rotated 90 deg about z: child offset x -> y
        let par = vec![-1, 0];
        let off = vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let lr = vec![0.0, 0.0, h, h, 0.0, 0.0, 0.0, 1.0];
        let mut gp = vec![0.0; 6];
        let mut gr = vec![0.0; 8];
        fk_forward(&lr, &[0.0; 3], &off, &par, &mut gp, &mut gr).unwrap();
        assert!((gp[3]).abs() < 1e-12 && (gp[4] - 1.0).abs() < 1e-12);
        assert!(quat_at(&gr[4..]).dot(DQuat::from_xyzw(0.0, 0.0, h, h)) > 1.0 - 1e-12);
    }

    #[test]
    fn slerp_reference_holds_and_interpolates() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let kf = [2i64, 6];
        let kr = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h];
        let kt = [0.0, 0.0, 0.0, 4.0, 0.0, 0.0];
        let t = 9;
        let mut rot = vec![0.0; t * 4];
        let mut root = vec![0.0; t * 3];
        slerp_reference(&kf, &kr, &kt, 1, 2, 1, t, &mut rot, &mut root).unwrap();
        assert_eq!(root[0], 0.0);
        assert_eq!(root[4 * 3], 2.0);
        assert_eq!(root[8 * 3], 4.0);
        // frame 4 = halfway: 45 deg about z
        let a = std::f64::consts::PI / 8.0;
        assert!((rot[4 * 4 + 2] - a.sin()).abs() < 1e-12);
        assert!(slerp_reference(&[6, 2], &kr, &kt, 1, 2, 1, t, &mut rot, &mut root).is_err());
        assert!(slerp_reference(&[2, 9], &kr, &kt, 1, 2, 1, t, &mut rot, &mut root).is_err());
    }

    #[test]
    fn weights_formula() {
        let mask = [0u8, 0, 1, 0, 0, 0, 0, 0, 0, 0];
        let mut w = vec![0.0f64; 10];
        keyframe_weights(&mask, 10, 3, &mut w).unwrap();
        assert_eq!(w[2], 1.0);
        assert!((w[3] - (-0.5f64).exp()).abs() < 1e-12);
        assert!((w[5] - (-4.5f64).exp()).abs() < 1e-12);
        assert_eq!(w[6], 0.0);
        keyframe_weights(&mask, 10, 0, &mut w).unwrap();
        assert_eq!(w, mask.iter().map(|&m| m as f64).collect::<Vec<_>>());
    }
}
