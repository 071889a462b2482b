//! ninb-runtime: runs an ONNX export of a ninb model (`ninb export onnx`) end to end without
//! Python: keyframes JSON in, keyframe tokens, DDIM with classifier-free guidance, the VAE
//! decode, forward kinematics, optional `exact` key hits, BVH out (through `ninb-core`).
//!
//! The method is the export's (`none`: CFG without gradient guidance; IMG's guidance needs
//! autograd through the decoder). One request is one window of the model (128 frames for
//! `bandai-small`) at the model's frame rate, with full-body keys on the model's skeleton or,
//! with its joint map, on any humanoid rig ([`rig`], [`Runtime::inbetween_document`]).
//! A CLI (`ninb-rt`) and a C ABI ([`ffi`], header `include/ninb_runtime.h`) wrap [`Runtime`].

pub mod bvh_out;
pub mod error;
pub mod exact;
pub mod features;
pub mod ffi;
pub mod keys;
pub mod manifest;
pub mod model;
pub mod rig;
pub mod sampler;

pub use error::{Result, RuntimeError};
pub use keys::{document_skeleton, parse_keys, Keys};
pub use manifest::{Manifest, Skeleton};
pub use rig::JointMap;

use features::{canonical_placement, key_features};
use glam::{DQuat, DVec3};
use std::path::Path;

/// How to sample one request; `None` fields take the export's defaults.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Output frames (default: the model's window); every key must lie inside.
    pub length: Option<usize>,
    /// Classifier-free guidance scale (default: the manifest's).
    pub cfg: Option<f64>,
    /// Seed of the runtime's own noise when `noise` is not given.
    pub seed: u64,
    /// The initial latent, `latent_dim` numbers (e.g. read from a file).
    pub noise: Option<Vec<f32>>,
    /// Set the keyed joints exactly at the keys, the correction blended over the neighbouring
    /// frames (`ninb.guidance.exact.exact_hits`).
    pub exact: bool,
}

/// A sampled motion on the model's skeleton, in the keys' world placement (metres).
#[derive(Debug, Clone)]
pub struct Motion {
    pub fps: f64,
    /// `T x J` local rotations, xyzw (joint 0 global).
    pub local_rot: Vec<[f64; 4]>,
    /// `T` root positions.
    pub root_pos: Vec<[f64; 3]>,
    /// BVH units -> metres of the output file (the keys document's `file_scale`).
    pub file_scale: f64,
}

impl Motion {
    pub fn n_frames(&self) -> usize {
        self.root_pos.len()
    }
}

/// A loaded export, ready to sample.
pub struct Runtime {
    pub model: model::Model,
}

impl Runtime {
    /// Loads an export folder (manifest, graphs; checksums verified).
    pub fn load(dir: &Path) -> Result<Runtime> {
        Ok(Runtime { model: model::Model::load(dir)? })
    }

    pub fn manifest(&self) -> &Manifest {
        &self.model.manifest
    }

    /// Parses a keyframes document onto the model's skeleton.
    pub fn parse_keys(&self, text: &str) -> Result<Keys> {
        parse_keys(text, &self.manifest().skeleton)
    }

    /// Checks `keys` and `opts` against the model; returns the output length.
    pub fn check(&self, keys: &Keys, opts: &Options) -> Result<usize> {
        let m = self.manifest();
        // BVH frame times are written rounded (0.0333333 s reads as 30.00003 fps): the same
        // relative tolerance as ninb.motion.FPS_TOLERANCE
        if (keys.fps - m.fps).abs() > 1e-3 * keys.fps.max(m.fps) {
            return Err(RuntimeError::Keyframes(format!(
                "$.fps: {} fps; the runtime samples at the model's {} fps (resample the keys first)",
                keys.fps, m.fps
            )));
        }
        let length = opts.length.unwrap_or(m.window);
        if length == 0 || length > m.window {
            return Err(RuntimeError::Argument(format!(
                "length: expected 1 to {} frames (one window of the model), got {length}",
                m.window
            )));
        }
        if let Some((i, &f)) = keys.frames.iter().enumerate().find(|(_, &f)| f >= length) {
            return Err(RuntimeError::Keyframes(format!(
                "$.keys[{i}].frame: {f} is outside the {length}-frame window (frames 0 to {}; \
                 longer shots need the Python pipeline's chaining)",
                length - 1
            )));
        }
        if let Some(c) = opts.cfg {
            if !(c.is_finite() && (0.0..=100.0).contains(&c)) {
                return Err(RuntimeError::Argument(format!("cfg: expected a number in [0, 100], got {c}")));
            }
        }
        if let Some(n) = &opts.noise {
            if n.len() != m.latent_dim {
                return Err(RuntimeError::Argument(format!(
                    "noise: expected {} numbers (the latent), got {}",
                    m.latent_dim,
                    n.len()
                )));
            }
            if n.iter().any(|x| !x.is_finite()) {
                return Err(RuntimeError::Argument("noise: contains NaN or inf".into()));
            }
        }
        Ok(length)
    }

    /// One in-between through `keys`.
    pub fn inbetween(&self, keys: &Keys, opts: &Options) -> Result<Motion> {
        let length = self.check(keys, opts)?;
        let m = self.manifest();
        let j = m.n_joints;
        let place = canonical_placement(m, keys)?;
        let mut canon = keys.clone();
        for k in 0..keys.frames.len() {
            place.apply(&mut canon.local_rot[k * j], &mut canon.root_pos[k]);
        }
        let (feats, mask) = key_features(m, &canon)?;
        let cfg = opts.cfg.unwrap_or(m.cfg) as f32;
        let mut rng = sampler::Gaussian::new(opts.seed);
        let mut z = match &opts.noise {
            Some(n) => n.clone(),
            None => rng.vector(m.latent_dim),
        };
        sampler::ddim(
            &m.sampler,
            &mut z,
            |z_t, t, guided| self.model.denoise(z_t, t, &feats, &mask, if guided { cfg } else { 1.0 }),
            |n| rng.vector(n),
        )?;
        let (mats, root) = self.model.decode(&z)?;
        let back = place.inverse();
        let mut out = Motion { fps: m.fps, local_rot: Vec::with_capacity(length * j), root_pos: Vec::with_capacity(length), file_scale: keys.file_scale };
        for t in 0..length {
            for jj in 0..j {
                let r = &mats[(t * j + jj) * 9..(t * j + jj + 1) * 9];
                let rows: [f64; 9] = std::array::from_fn(|i| r[i] as f64);
                out.local_rot.push(ninb_core::rotation::quat_of_matrix(&ninb_core::rotation::from_rows(&rows)).to_array());
            }
            let mut p = [root[3 * t] as f64, root[3 * t + 1] as f64, root[3 * t + 2] as f64];
            back.apply(&mut out.local_rot[t * j], &mut p);
            out.root_pos.push(p);
        }
        if opts.exact {
            exact::exact_hits(&mut out, keys, j, m.exact_window)?;
        }
        Ok(out)
    }

    /// One in-between through the keyframes document `text`, on the skeleton it carries: the
    /// model's, or (with `joint_map`, JSON text of a `ninb-joint-map`) any humanoid rig. Keys on
    /// another rig are put into metres (the unit inferred from the rig's height when the
    /// document's `file_scale` is 1), retargeted onto the model's skeleton (holding the model's
    /// typical pose where a joint has no bone to aim), sampled, and the motion carried back onto
    /// the rig: joints the model lacks and bone ends it cannot aim follow the keys' own rotations,
    /// interpolated between keys; `exact` then sets every joint of the rig at the keys.
    /// Returns the skeleton the motion is on (lengths in metres) and the motion.
    pub fn inbetween_document(&self, text: &str, joint_map: Option<&str>, opts: &Options) -> Result<(Skeleton, Motion)> {
        let model = &self.manifest().skeleton;
        let Some(map_text) = joint_map else {
            return Ok((model.clone(), self.inbetween(&self.parse_keys(text)?, opts)?));
        };
        let jm = JointMap::parse(map_text, "joint map")?;
        let mut sk = document_skeleton(text)?;
        if sk.names == model.names && sk.parents == model.parents {
            return Ok((model.clone(), self.inbetween(&self.parse_keys(text)?, opts)?));
        }
        let mut keys = parse_keys(text, &sk)?;
        let mut user = rig::Rig { names: sk.names.clone(), parents: sk.parents.clone(), offsets: sk.offsets.clone() };
        let idx = jm.indices(&user)?;
        let per = if keys.file_scale == 1.0 {
            rig::infer_units(&user, &idx)?.1
        } else {
            rig::check_height(&user, &idx, keys.file_scale)?;
            1.0
        };
        if per != 1.0 {
            for o in user.offsets.iter_mut().chain(sk.offsets.iter_mut()) {
                *o = o.map(|x| x * per);
            }
            for e in sk.end_sites.iter_mut().flatten() {
                *e = e.map(|x| x * per);
            }
            for r in &mut keys.root_pos {
                *r = r.map(|x| x * per);
            }
            keys.file_scale *= per;
        }
        let m = self.manifest();
        let (Some(model_map), Some(reference)) = (&m.joint_map, &m.reference_pose) else {
            return Err(RuntimeError::Model(
                "manifest: no joint_map / reference_pose, which keys on another rig need (re-export with `ninb export onnx`)".into(),
            ));
        };
        let model_map = JointMap::from_value(model_map, "manifest: joint_map").map_err(|e| RuntimeError::Model(e.to_string()))?;
        let model_rig = rig::Rig { names: model.names.clone(), parents: model.parents.clone(), offsets: model.offsets.clone() };
        let midx = model_map.indices(&model_rig).map_err(|e| RuntimeError::Model(format!("manifest: {e}")))?;
        let (k, ju) = (keys.frames.len(), user.n_joints());
        let quats = |v: &[[f64; 4]]| v.iter().map(|q| DQuat::from_array(*q)).collect::<Vec<_>>();
        let poses = rig::Poses { local_rot: quats(&keys.local_rot), root_pos: keys.root_pos.iter().map(|p| DVec3::from_array(*p)).collect() };
        let hold: Vec<DQuat> = (0..k).flat_map(|_| quats(reference)).collect();
        let on_model = rig::retarget(&user, &idx, &poses, &model_rig, &midx, Some(&hold))?;
        let model_keys = Keys {
            fps: keys.fps,
            frames: keys.frames.clone(),
            local_rot: on_model.local_rot.iter().map(|q| q.to_array()).collect(),
            root_pos: on_model.root_pos.iter().map(|p| p.to_array()).collect(),
            file_scale: 1.0,
        };
        let sampled = self.inbetween(&model_keys, &Options { exact: false, ..opts.clone() })?;
        let t = sampled.n_frames();
        let frames: Vec<i64> = keys.frames.iter().map(|&f| f as i64).collect();
        let flat_rot: Vec<f64> = keys.local_rot.iter().flatten().copied().collect();
        let flat_root: Vec<f64> = keys.root_pos.iter().flatten().copied().collect();
        let shape = |e: ndarray::ShapeError| RuntimeError::Internal(format!("slerp: {e}"));
        let (rot, _) = ninb_core::kinematics::slerp_reference(
            ndarray::ArrayView2::from_shape((1, k), &frames[..]).map_err(shape)?,
            ndarray::ArrayView4::from_shape((1, k, ju, 4), &flat_rot[..]).map_err(shape)?,
            ndarray::ArrayView3::from_shape((1, k, 3), &flat_root[..]).map_err(shape)?,
            t,
        )
        .map_err(|e| RuntimeError::Internal(format!("slerp: {e}")))?;
        let rot = rot.into_raw_vec_and_offset().0;
        let hold: Vec<DQuat> = rot.chunks_exact(4).map(|q| DQuat::from_xyzw(q[0], q[1], q[2], q[3])).collect();
        let model_poses = rig::Poses {
            local_rot: quats(&sampled.local_rot),
            root_pos: sampled.root_pos.iter().map(|p| DVec3::from_array(*p)).collect(),
        };
        let back = rig::retarget(&model_rig, &midx, &model_poses, &user, &idx, Some(&hold))?;
        let mut out = Motion {
            fps: sampled.fps,
            local_rot: back.local_rot.iter().map(|q| q.to_array()).collect(),
            root_pos: back.root_pos.iter().map(|p| p.to_array()).collect(),
            file_scale: keys.file_scale,
        };
        if opts.exact {
            exact::exact_hits(&mut out, &keys, ju, m.exact_window)?;
        }
        Ok((sk, out))
    }

    /// World joint positions `T*J*3` of a motion on the model's skeleton (forward kinematics,
    /// `ninb-core`).
    pub fn positions(&self, motion: &Motion) -> Result<Vec<f64>> {
        positions_on(&self.manifest().skeleton, motion)
    }

    /// Writes `motion` as BVH in the model skeleton's channel layout (refuses to replace a
    /// file unless `overwrite`; written atomically).
    pub fn write_bvh(&self, motion: &Motion, path: &Path, overwrite: bool) -> Result<()> {
        write_bvh_on(&self.manifest().skeleton, motion, path, overwrite)
    }
}

/// World joint positions `T*J*3` (metres) of a motion on `sk`.
pub fn positions_on(sk: &Skeleton, motion: &Motion) -> Result<Vec<f64>> {
    let r = rig::Rig { names: sk.names.clone(), parents: sk.parents.clone(), offsets: sk.offsets.clone() };
    if motion.local_rot.len() != motion.n_frames() * r.n_joints() {
        return Err(RuntimeError::Internal("positions: the motion is on another skeleton".into()));
    }
    let poses = rig::Poses {
        local_rot: motion.local_rot.iter().map(|q| DQuat::from_array(*q)).collect(),
        root_pos: motion.root_pos.iter().map(|p| DVec3::from_array(*p)).collect(),
    };
    Ok(rig::world_positions(&r, &poses).iter().flat_map(|p| p.to_array()).collect())
}

/// Writes `motion` (on `sk`) as BVH in `sk`'s channel layout and the motion's file units
/// (refuses to replace a file unless `overwrite`; written atomically).
pub fn write_bvh_on(sk: &Skeleton, motion: &Motion, path: &Path, overwrite: bool) -> Result<()> {
    let raw = bvh_out::motion_to_raw(sk, motion)?;
    ninb_core::bvh::write_file(&raw, path, overwrite)?;
    Ok(())
}
