//! The two graphs of an export, loaded with tract: the CFG denoiser step and the decoder.

use crate::error::{Result, RuntimeError};
use crate::manifest::{read_graph, Graph, Manifest};
use std::path::Path;
use tract_onnx::prelude::*;

type Plan = Arc<TypedRunnableModel>;

/// A loaded export: the manifest and the two optimised tract plans.
pub struct Model {
    pub manifest: Manifest,
    dit: Plan,
    decoder: Plan,
}

fn load_plan(dir: &Path, graph: &Graph) -> Result<Plan> {
    let bytes = read_graph(dir, graph)?;
    let path = dir.join(&graph.file);
    let bad = |e: TractError| RuntimeError::Model(format!("{}: not a graph this runtime runs ({e})", path.display()));
    let model = tract_onnx::onnx().model_for_read(&mut bytes.as_slice()).map_err(bad)?;
    model.into_optimized().map_err(bad)?.into_runnable().map_err(bad)
}

fn tensor(shape: &[usize], data: &[f32]) -> Result<TValue> {
    Tensor::from_shape(shape, data)
        .map(|t| t.into_tvalue())
        .map_err(|e| RuntimeError::Internal(format!("tensor of shape {shape:?}: {e}")))
}

fn values(out: &TValue, want: usize, what: &str) -> Result<Vec<f32>> {
    let v = out
        .to_plain_array_view::<f32>()
        .map_err(|e| RuntimeError::Inference(format!("{what}: {e}")))?;
    if v.len() != want {
        return Err(RuntimeError::Inference(format!("{what}: expected {want} values, got {}", v.len())));
    }
    Ok(v.iter().copied().collect())
}

impl Model {
    /// Loads `<dir>/manifest.json` and its graphs (checksums verified first).
    pub fn load(dir: &Path) -> Result<Model> {
        let manifest = Manifest::load(dir)?;
        let dit = load_plan(dir, &manifest.graphs.dit_step)?;
        let decoder = load_plan(dir, &manifest.graphs.decoder)?;
        Ok(Model { manifest, dit, decoder })
    }

    /// One guided denoiser call: z0 (D) from z_t (D) at timestep `t`, the key features
    /// (W*F, z-scored, zero off keys) and mask (W), at guidance scale `cfg`.
    pub fn denoise(&self, z_t: &[f32], t: f32, feats: &[f32], mask: &[f32], cfg: f32) -> Result<Vec<f32>> {
        let m = &self.manifest;
        let (d, w, f) = (m.latent_dim, m.window, m.key_feature_dim);
        let inputs = tvec![
            tensor(&[1, d], z_t)?,
            tensor(&[1], &[t])?,
            tensor(&[1, w, f], feats)?,
            tensor(&[1, w], mask)?,
            tensor(&[1], &[cfg])?,
        ];
        let out = self.dit.run(inputs).map_err(|e| RuntimeError::Inference(format!("dit_step: {e}")))?;
        values(&out[0], d, "dit_step.z0")
    }

    /// Decodes a z-scored latent: (parent-relative rotation matrices W*J*9 row-major, joint 0
    /// global; root positions W*3).
    pub fn decode(&self, z: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let m = &self.manifest;
        let (d, w, j) = (m.latent_dim, m.window, m.n_joints);
        let out = self
            .decoder
            .run(tvec![tensor(&[1, d], z)?])
            .map_err(|e| RuntimeError::Inference(format!("decoder: {e}")))?;
        Ok((values(&out[0], w * j * 9, "decoder.local_mats")?, values(&out[1], w * 3, "decoder.root_pos")?))
    }
}
