//! Exact key hits for full-body keys (`ninb.guidance.exact.exact_hits`): at each key frame the
//! pose is set to the key, each joint's correction (and the root's offset) spread over the
//! neighbouring frames: interpolated between keys with a smootherstep, held beyond the first /
//! last key, and scaled by an envelope built from the Gaussian keyframe weights
//! (`ninb_core::kinematics::keyframe_weights`), so frames farther than `window` from every key
//! keep their bits.

use crate::error::{Result, RuntimeError};
use crate::keys::Keys;
use crate::Motion;
use ninb_core::kinematics::keyframe_weights;
use ninb_core::rotation::{axis_angle_to_quat, quat_inverse, quat_to_axis_angle};
use glam::DQuat;

/// `1 - prod_k (1 - w_k)` of each key's Gaussian weight, shifted to reach 0 at the window's edge.
fn envelope(frames: &[usize], length: usize, window: usize) -> Result<Vec<f64>> {
    if window == 0 {
        let mut w = vec![0.0; length];
        for &f in frames {
            w[f] = 1.0;
        }
        return Ok(w);
    }
    let edge = (-4.5f64).exp();
    let mut keep = vec![1.0; length];
    for &f in frames {
        let mut one = ndarray::Array2::<u8>::zeros((1, length));
        one[[0, f]] = 1;
        let wk: ndarray::Array2<f64> =
            keyframe_weights(one.view(), window).map_err(|e| RuntimeError::Internal(e.to_string()))?;
        let wk = wk.row(0);
        for t in 0..length {
            keep[t] *= 1.0 - ((wk[t] - edge) / (1.0 - edge)).clamp(0.0, 1.0);
        }
    }
    Ok(keep.into_iter().map(|k| 1.0 - k).collect())
}

/// Key values held outside the keys and blended between neighbours with a smootherstep.
fn interp<const N: usize>(frames: &[usize], values: &[[f64; N]], length: usize) -> Vec<[f64; N]> {
    (0..length)
        .map(|t| {
            let i = frames.partition_point(|&f| f <= t).saturating_sub(1);
            let j = (i + 1).min(frames.len() - 1);
            let span = (frames[j] as f64 - frames[i] as f64).max(1.0);
            let u = ((t as f64 - frames[i] as f64) / span).clamp(0.0, 1.0);
            let s = u * u * u * (u * (6.0 * u - 15.0) + 10.0);
            std::array::from_fn(|c| (1.0 - s) * values[i][c] + s * values[j][c])
        })
        .collect()
}

fn mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    (DQuat::from_array(*a) * DQuat::from_array(*b)).to_array()
}

/// Applies the exact hits of `keys` (full-body) to `motion` in place.
pub fn exact_hits(motion: &mut Motion, keys: &Keys, n_joints: usize, window: usize) -> Result<()> {
    let length = motion.n_frames();
    let frames = &keys.frames;
    let env = envelope(frames, length, window)?;
    let orig = motion.local_rot.clone();
    for j in 0..n_joints {
        let corr: Vec<[f64; 3]> = frames
            .iter()
            .enumerate()
            .map(|(k, &f)| {
                let mut c = mul(&keys.local_rot[k * n_joints + j], &quat_inverse(&orig[f * n_joints + j]));
                if c[3] < 0.0 {
                    c = c.map(|x| -x);
                }
                quat_to_axis_angle(&c)
            })
            .collect();
        let field = interp(frames, &corr, length);
        for t in 0..length {
            if env[t] > 0.0 {
                let aa = field[t].map(|x| x * env[t]);
                motion.local_rot[t * n_joints + j] = mul(&axis_angle_to_quat(&aa), &orig[t * n_joints + j]);
            }
        }
        for (k, &f) in frames.iter().enumerate() {
            motion.local_rot[f * n_joints + j] = keys.local_rot[k * n_joints + j];
        }
    }
    let offsets: Vec<[f64; 3]> = frames
        .iter()
        .enumerate()
        .map(|(k, &f)| std::array::from_fn(|c| keys.root_pos[k][c] - motion.root_pos[f][c]))
        .collect();
    let field = interp(frames, &offsets, length);
    for t in 0..length {
        for c in 0..3 {
            motion.root_pos[t][c] += field[t][c] * env[t];
        }
    }
    for (k, &f) in frames.iter().enumerate() {
        motion.root_pos[f] = keys.root_pos[k];
    }
    Ok(())
}
