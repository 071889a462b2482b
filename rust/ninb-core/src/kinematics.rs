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
//! Inputs are `ndarray` views (a view that is not in standard layout is copied
//! once); outputs are owned arrays. Batches are processed in parallel.
// Index loops mirror the math (rows, columns, xyz) more clearly than iterators.
#![allow(clippy::needless_range_loop)]

use std::borrow::Cow;

use glam::{DQuat, DVec3};
use ndarray::{Array2, Array3, Array4, ArrayView, ArrayView2, ArrayView3, ArrayView4, Dimension};
use rayon::prelude::*;

use crate::error::{CoreError, Result};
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

/// The values of a view in standard (row-major) order: borrowed when it is laid out so.
fn flat<'a, T: Clone, D: Dimension>(a: &'a ArrayView<'a, T, D>) -> Cow<'a, [T]> {
    match a.as_slice() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(a.iter().cloned().collect()),
    }
}

/// `Shape(arg, "expected shape {want}, got {got:?}")` unless `got == want`.
fn check_shape(arg: &str, got: &[usize], want: &[usize], names: &str) -> Result<()> {
    if got == want {
        return Ok(());
    }
    Err(CoreError::Shape(arg.into(), format!("expected shape {names} = {want:?}, got {got:?}")))
}

/// Poses per rayon job of the FK loops (22 joints: ~10-50 us of work).
const POSES_PER_JOB: usize = 8;

/// Batched FK: `local_rot` (N, J, 4), `root_pos` (N, 3), `offsets` (J, 3) and
/// `parents` (J) -> (`global_pos` (N, J, 3), `global_rot` (N, J, 4)).
pub fn fk_forward<T: Real>(
    local_rot: ArrayView3<'_, T>,
    root_pos: ArrayView2<'_, T>,
    offsets: ArrayView2<'_, f64>,
    parents: &[i64],
) -> Result<(Array3<T>, Array3<T>)> {
    let par = validate_parents(parents)?;
    let j = par.len();
    let n = local_rot.dim().0;
    check_shape("local_rot", local_rot.shape(), &[n, j, 4], "(N, J, 4)")?;
    check_shape("root_pos", root_pos.shape(), &[n, 3], "(N, 3)")?;
    check_shape("offsets", offsets.shape(), &[j, 3], "(J, 3)")?;
    let mut global_pos = vec![T::from_f64(0.0); n * j * 3];
    let mut global_rot = vec![T::from_f64(0.0); n * j * 4];
    let shaped = |p: Vec<T>, r: Vec<T>| {
        (Array3::from_shape_vec((n, j, 3), p).expect("(N, J, 3)"), Array3::from_shape_vec((n, j, 4), r).expect("(N, J, 4)"))
    };
    if j == 0 || n == 0 {
        return Ok(shaped(global_pos, global_rot));
    }
    let (local_rot, root_pos, offsets) = (flat(&local_rot), flat(&root_pos), flat(&offsets));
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
    Ok(shaped(global_pos, global_rot))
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

/// SLERP reference motion for `B` keyframe sets: `key_frames` (B, K) (each
/// row sorted, unique, in `[0, length)`), `key_rot` (B, K, J, 4), `key_root`
/// (B, K, 3) -> (`rot` (B, length, J, 4), `root` (B, length, 3)).
/// Per joint: shortest-path slerp of the normalised quaternions between the
/// neighbouring keyframes; root: linear; constant hold outside `[k0, kK-1]`.
pub fn slerp_reference<T: Real>(
    key_frames: ArrayView2<'_, i64>,
    key_rot: ArrayView4<'_, T>,
    key_root: ArrayView3<'_, T>,
    length: usize,
) -> Result<(Array4<T>, Array3<T>)> {
    let (b, k) = key_frames.dim();
    let j = key_rot.dim().2;
    check_shape("key_rot", key_rot.shape(), &[b, k, j, 4], "(B, K, J, 4)")?;
    check_shape("key_root", key_root.shape(), &[b, k, 3], "(B, K, 3)")?;
    let mut rot = vec![T::from_f64(0.0); b * length * j * 4];
    let mut root = vec![T::from_f64(0.0); b * length * 3];
    let shaped = |r: Vec<T>, t: Vec<T>| {
        (Array4::from_shape_vec((b, length, j, 4), r).expect("(B, T, J, 4)"),
         Array3::from_shape_vec((b, length, 3), t).expect("(B, T, 3)"))
    };
    if b == 0 {
        return Ok(shaped(rot, root));
    }
    if k == 0 {
        return Err(CoreError::Value("key_frames".into(), "need at least one keyframe".into()));
    }
    let (key_frames, key_rot, key_root) = (flat(&key_frames), flat(&key_rot), flat(&key_root));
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
    Ok(shaped(rot, root))
}

/// Gaussian keyframe weights (N, T) of a mask (N, T) (nonzero = keyframe); with
/// `d[t]` the distance to the nearest keyframe and `sigma = window / 3`:
/// `weight[t] = exp(-d^2 / (2 sigma^2))` if `d <= window`, else 0
/// (equivalently the max over keyframes of the truncated Gaussian). A row
/// without keyframes is all zeros; `window = 0` returns the mask.
pub fn keyframe_weights<T: Real>(mask: ArrayView2<'_, u8>, window: usize) -> Result<Array2<T>> {
    let (n, t) = mask.dim();
    let mut out = vec![T::from_f64(0.0); n * t];
    if t == 0 || n == 0 {
        return Ok(Array2::from_shape_vec((n, t), out).expect("(N, T)"));
    }
    let mask = flat(&mask);
    let sigma = window as f64 / 3.0;
    let table: Vec<f64> = (0..=window)
        .map(|d| if d == 0 { 1.0 } else { (-((d * d) as f64) / (2.0 * sigma * sigma)).exp() })
        .collect();
    let min_len = threads::min_len(n * t, (1 << 14) / t);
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
    Ok(Array2::from_shape_vec((n, t), out).expect("(N, T)"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{arr2, Array2, Array3};

    fn chain() -> (Vec<i64>, Array2<f64>) {
        (vec![-1, 0, 1, 1, -1], arr2(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 0.0], [0.0, 0.0, 2.0]]))
    }

    fn identity(n: usize, j: usize) -> Array3<f64> {
        Array3::from_shape_fn((n, j, 4), |(_, _, c)| if c == 3 { 1.0 } else { 0.0 })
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
        let lr = identity(1, par.len());
        let root = arr2(&[[1.0, 2.0, 3.0]]);
        let (gp, _) = fk_forward(lr.view(), root.view(), off.view(), &par).unwrap();
        assert_eq!(gp.slice(ndarray::s![0, 2, ..]).to_vec(), vec![2.0, 3.0, 3.0]);
        assert_eq!(gp.slice(ndarray::s![0, 4, ..]).to_vec(), vec![1.0, 2.0, 5.0]);
    }

    #[test]
    fn fk_reads_views_in_any_layout_and_checks_shapes() {
        let (par, off) = chain();
        let j = par.len();
        let mut lr = identity(3, j);
        lr[[1, 0, 2]] = 0.3; // an unnormalised root rotation on pose 1
        let root = arr2(&[[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [-1.0, 0.5, 0.0]]);
        let (gp, gr) = fk_forward(lr.view(), root.view(), off.view(), &par).unwrap();
        // the same poses from a reversed (non-contiguous) view, then reversed back
        let rev_lr = lr.slice(ndarray::s![..;-1, .., ..]);
        let rev_root = root.slice(ndarray::s![..;-1, ..]);
        let (gp2, gr2) = fk_forward(rev_lr, rev_root, off.view(), &par).unwrap();
        assert_eq!(gp2.slice(ndarray::s![..;-1, .., ..]), gp);
        assert_eq!(gr2.slice(ndarray::s![..;-1, .., ..]), gr);
        assert!(fk_forward(lr.view(), root.slice(ndarray::s![..2, ..]), off.view(), &par).is_err());
        assert!(fk_forward(lr.view(), root.view(), off.slice(ndarray::s![..4, ..]), &par).is_err());
        assert!(fk_forward(lr.view(), root.view(), off.view(), &par[..4]).is_err());
    }

    #[test]
    fn fk_rotation_of_root_moves_children() {
        // root rotated 90 deg about z: child offset x -> y
        let par = vec![-1, 0];
        let off = arr2(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let lr = Array3::from_shape_vec((1, 2, 4), vec![0.0, 0.0, h, h, 0.0, 0.0, 0.0, 1.0]).unwrap();
        let (gp, gr) = fk_forward(lr.view(), arr2(&[[0.0; 3]]).view(), off.view(), &par).unwrap();
        assert!((gp[[0, 1, 0]]).abs() < 1e-12 && (gp[[0, 1, 1]] - 1.0).abs() < 1e-12);
        let g = gr.slice(ndarray::s![0, 1, ..]).to_vec();
        assert!(quat_at(&g).dot(DQuat::from_xyzw(0.0, 0.0, h, h)) > 1.0 - 1e-12);
    }

    #[test]
    fn slerp_reference_holds_and_interpolates() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let kf = arr2(&[[2i64, 6]]);
        let kr = Array4::from_shape_vec((1, 2, 1, 4), vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h]).unwrap();
        let kt = Array3::from_shape_vec((1, 2, 3), vec![0.0, 0.0, 0.0, 4.0, 0.0, 0.0]).unwrap();
        let t = 9;
        let (rot, root) = slerp_reference(kf.view(), kr.view(), kt.view(), t).unwrap();
        assert_eq!(rot.dim(), (1, t, 1, 4));
        assert_eq!(root[[0, 0, 0]], 0.0);
        assert_eq!(root[[0, 4, 0]], 2.0);
        assert_eq!(root[[0, 8, 0]], 4.0);
        // frame 4 = halfway: 45 deg about z
        let a = std::f64::consts::PI / 8.0;
        assert!((rot[[0, 4, 0, 2]] - a.sin()).abs() < 1e-12);
        assert!(slerp_reference(arr2(&[[6i64, 2]]).view(), kr.view(), kt.view(), t).is_err());
        assert!(slerp_reference(arr2(&[[2i64, 9]]).view(), kr.view(), kt.view(), t).is_err());
        assert!(slerp_reference(Array2::<i64>::zeros((1, 0)).view(), kr.slice(ndarray::s![.., ..0, .., ..]),
                                kt.slice(ndarray::s![.., ..0, ..]), t).is_err());
        assert!(slerp_reference(kf.view(), kr.view(), kt.slice(ndarray::s![.., ..1, ..]), t).is_err());
    }

    #[test]
    fn weights_formula() {
        let mask = arr2(&[[0u8, 0, 1, 0, 0, 0, 0, 0, 0, 0]]);
        let w: Array2<f64> = keyframe_weights(mask.view(), 3).unwrap();
        assert_eq!(w[[0, 2]], 1.0);
        assert!((w[[0, 3]] - (-0.5f64).exp()).abs() < 1e-12);
        assert!((w[[0, 5]] - (-4.5f64).exp()).abs() < 1e-12);
        assert_eq!(w[[0, 6]], 0.0);
        let w0: Array2<f64> = keyframe_weights(mask.view(), 0).unwrap();
        assert_eq!(w0, mask.mapv(|m| m as f64));
        let w32: Array2<f32> = keyframe_weights(mask.t().t(), 3).unwrap();
        assert_eq!(w32.mapv(|x| x as f64), w.mapv(|x| x as f32 as f64));
    }
}
