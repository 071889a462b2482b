//! ninb-runtime: runs an ONNX export of a ninb model (`ninb export onnx`) end to end without
//! Python: keyframes JSON in, keyframe tokens, DDIM with classifier-free guidance, the VAE
//! decode, forward kinematics, optional `exact` key hits, BVH out (through `ninb-core`).
//!
//! The method is the export's (`none`: CFG without gradient guidance; IMG's guidance needs
//! autograd through the decoder). One request is one window of the model (128 frames for
//! `bandai-small`) at the model's frame rate, with full-body keys on the model's skeleton.
//! A CLI (`ninb-rt`) and a C ABI ([`ffi`], header `include/ninb_runtime.h`) wrap [`Runtime`].

pub mod bvh_out;
pub mod error;
pub mod exact;
pub mod features;
pub mod ffi;
pub mod keys;
pub mod manifest;
pub mod model;
pub mod sampler;

pub use error::{Result, RuntimeError};
pub use keys::{parse_keys, Keys};
pub use manifest::Manifest;

use features::{canonical_placement, key_features};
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
        if (keys.fps - m.fps).abs() > 1e-6 * m.fps {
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

    /// World joint positions `T*J*3` of a motion (forward kinematics, `ninb-core`).
    pub fn positions(&self, motion: &Motion) -> Result<Vec<f64>> {
        let m = self.manifest();
        let j = m.n_joints;
        let mut out = Vec::with_capacity(motion.n_frames() * j * 3);
        for t in 0..motion.n_frames() {
            out.extend(features::pose_positions(m, &motion.local_rot[t * j..(t + 1) * j], &motion.root_pos[t])?);
        }
        Ok(out)
    }

    /// Writes `motion` as BVH in the model skeleton's channel layout (refuses to replace a
    /// file unless `overwrite`; written atomically).
    pub fn write_bvh(&self, motion: &Motion, path: &Path, overwrite: bool) -> Result<()> {
        let raw = bvh_out::motion_to_raw(&self.manifest().skeleton, motion)?;
        ninb_core::bvh::write_file(&raw, path, overwrite)?;
        Ok(())
    }
}
