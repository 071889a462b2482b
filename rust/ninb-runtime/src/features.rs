//! Keys on the model's canonical window and the DiT's key features, as the Python pipeline
//! builds them (`ninb.motion.placement_transform`, `InBetweener._canonical_batch`,
//! `ninb.guidance.conditioning.KeyframeBatch.build`).

use crate::error::{Result, RuntimeError};
use crate::keys::Keys;
use crate::manifest::Manifest;
use glam::{DMat3, DQuat, DVec3};
use ninb_core::kinematics::fk_forward;
use ndarray::{Array2, Array3, ArrayView2};

/// A rotation by `yaw` about +Y through the origin, then a translation by `shift`
/// (`ninb.Motion.transformed`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub yaw: f64,
    pub shift: [f64; 3],
}

impl Placement {
    fn matrix(yaw: f64) -> DMat3 {
        DMat3::from_rotation_y(yaw)
    }

    /// The placement that undoes this one (`ninb.motion.inverse_transform`).
    pub fn inverse(&self) -> Placement {
        let s = Self::matrix(-self.yaw) * DVec3::from_array(self.shift);
        Placement { yaw: -self.yaw, shift: (-s).to_array() }
    }

    /// Applies the placement to one frame's root rotation and position.
    pub fn apply(&self, root_rot: &mut [f64; 4], root_pos: &mut [f64; 3]) {
        let q = DQuat::from_rotation_y(self.yaw);
        *root_rot = (q * DQuat::from_array(*root_rot)).to_array();
        *root_pos = (Self::matrix(self.yaw) * DVec3::from_array(*root_pos) + DVec3::from_array(self.shift)).to_array();
    }
}

/// (world positions `J*3`, global rotations `J*4`) of one pose, `rot` its `J*4` local rotations.
fn pose_fk(m: &Manifest, rot: Vec<f64>, root: [f64; 3]) -> Result<(Vec<f64>, Vec<f64>)> {
    let j = m.n_joints;
    let internal = |e: ninb_core::CoreError| RuntimeError::Internal(format!("forward kinematics: {e}"));
    let rot = Array3::from_shape_vec((1, j, 4), rot).map_err(|e| RuntimeError::Internal(e.to_string()))?;
    let offsets = Array2::from_shape_vec((j, 3), m.skeleton.flat_offsets()).map_err(|e| RuntimeError::Internal(e.to_string()))?;
    let (pos, glob) = fk_forward(rot.view(), ArrayView2::from_shape((1, 3), &root[..]).expect("(1, 3)"), offsets.view(),
                                 &m.skeleton.parents).map_err(internal)?;
    Ok((pos.into_raw_vec_and_offset().0, glob.into_raw_vec_and_offset().0))
}

/// World positions `J*3` of one pose.
pub fn pose_positions(m: &Manifest, local_rot: &[[f64; 4]], root: &[f64; 3]) -> Result<Vec<f64>> {
    let rot: Vec<f64> = local_rot.iter().flatten().copied().collect();
    let (pos, _) = pose_fk(m, rot, *root)?;
    Ok(pos)
}

/// The canonical placement of the keys (`placement_transform` at the first key): its root at
/// the origin in x/z, facing +Z (the horizontal normal of the hip axis), heights unchanged.
pub fn canonical_placement(m: &Manifest, keys: &Keys) -> Result<Placement> {
    let j = m.n_joints;
    let pos = pose_positions(m, &keys.local_rot[..j], &keys.root_pos[0])?;
    let [l, r] = m.skeleton.hip_pair;
    let across = [pos[3 * l] - pos[3 * r], pos[3 * l + 1] - pos[3 * r + 1], pos[3 * l + 2] - pos[3 * r + 2]];
    let (fx, fz) = (-across[2], across[0]);
    if fx.hypot(fz) < 1e-9 {
        return Err(RuntimeError::Keyframes(
            "$.keys[0]: the hips are vertical at the first key; facing is undefined".into(),
        ));
    }
    let yaw = -fx.atan2(fz);
    let (c, s) = (yaw.cos(), yaw.sin());
    let rp = keys.root_pos[0];
    let (px, pz) = (c * rp[0] + s * rp[2], -s * rp[0] + c * rp[2]);
    Ok(Placement { yaw, shift: [-px, 0.0, -pz] })
}

/// The first two rows of `m`, row-major (`ninb.ops.geometry.matrix_to_6d`).
fn sixd(m: &DMat3) -> [f64; 6] {
    let r = m.transpose(); // columns of the transpose are the rows
    [r.x_axis.x, r.x_axis.y, r.x_axis.z, r.y_axis.x, r.y_axis.y, r.y_axis.z]
}

/// The z-scored key features `W*F` (zero off the keys) and the key mask `W` of keys already
/// placed on the canonical window. Per key frame: root-relative joint positions (3J),
/// root-relative global 6D rotations (6J), the root orientation 6D (6), the root position (3).
pub fn key_features(m: &Manifest, keys: &Keys) -> Result<(Vec<f32>, Vec<f32>)> {
    let (j, w, f) = (m.n_joints, m.window, m.key_feature_dim);
    let (mut feats, mut mask) = (vec![0f32; w * f], vec![0f32; w]);
    let (mean, std) = (&m.key_features.mean, &m.key_features.std);
    for (k, &frame) in keys.frames.iter().enumerate() {
        let pose = &keys.local_rot[k * j..(k + 1) * j];
        let mut unified: Vec<f64> = Vec::with_capacity(j * 4);
        unified.extend_from_slice(&[0.0, 0.0, 0.0, 1.0]);
        for q in &pose[1..] {
            unified.extend_from_slice(q);
        }
        let (pos, glob) = pose_fk(m, unified, [0.0; 3])?;
        let mut raw = Vec::with_capacity(f);
        raw.extend_from_slice(&pos);
        for g in glob.chunks_exact(4) {
            raw.extend_from_slice(&sixd(&DMat3::from_quat(DQuat::from_slice(g).normalize())));
        }
        raw.extend_from_slice(&sixd(&DMat3::from_quat(DQuat::from_array(pose[0]).normalize())));
        raw.extend_from_slice(&keys.root_pos[k]);
        let row = &mut feats[frame * f..(frame + 1) * f];
        for c in 0..f {
            row[c] = ((raw[c] - mean[c]) / std[c]) as f32;
        }
        mask[frame] = 1.0;
    }
    Ok((feats, mask))
}
