//! `manifest.json` of an export (written by `ninb export onnx`): read, checked, and the
//! graphs' checksums verified.

use crate::error::{Result, RuntimeError};
use serde::Deserialize;
use sha2::{Digest, Sha256};
use std::path::Path;

/// The export format this runtime reads.
pub const FORMAT: &str = "ninb-onnx-export";
pub const VERSION: u32 = 2;

#[derive(Debug, Clone, Deserialize)]
pub struct Sampler {
    pub kind: String,
    pub steps: usize,
    pub eta: f64,
    /// The step count of the model's default sampler (what `ninb inbetween` takes with no `--steps`).
    pub default_steps: usize,
    pub timesteps: Vec<i64>,
    pub alpha_bar: Vec<f64>,
    /// Per step: classifier-free guidance at the export's scale (else scale 1, the conditional
    /// branch alone: the guidance interval, `GuidanceConfig.cfg_frac`).
    pub guided: Vec<bool>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct KeyFeatures {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct PrefixNode {
    pub name: String,
    pub offset: [f64; 3],
    pub channels: Vec<String>,
}

/// The model's skeleton, as `ninb.Skeleton.to_dict()` writes it (offsets in metres).
#[derive(Debug, Clone, Deserialize)]
pub struct Skeleton {
    pub names: Vec<String>,
    pub parents: Vec<i64>,
    pub offsets: Vec<[f64; 3]>,
    pub end_sites: Vec<Option<[f64; 3]>>,
    pub channels: Vec<Vec<String>>,
    #[serde(default)]
    pub bvh_prefix: Vec<PrefixNode>,
    #[serde(default)]
    pub bvh_root_offset: Option<[f64; 3]>,
    /// (left, right) joints whose horizontal normal is the facing direction.
    pub hip_pair: [usize; 2],
}

impl Skeleton {
    pub fn n_joints(&self) -> usize {
        self.names.len()
    }

    /// Offsets flattened `J*3` (the layout of `ninb_core::kinematics`).
    pub fn flat_offsets(&self) -> Vec<f64> {
        self.offsets.iter().flatten().copied().collect()
    }
}

#[derive(Debug, Clone, Deserialize)]
pub struct Graph {
    pub file: String,
    pub sha256: String,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Graphs {
    pub dit_step: Graph,
    pub decoder: Graph,
}

/// The parsed manifest.
#[derive(Debug, Clone, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    pub model: String,
    pub opset: u32,
    pub fps: f64,
    pub window: usize,
    pub latent_dim: usize,
    pub n_joints: usize,
    pub key_feature_dim: usize,
    pub file_scale: f64,
    pub method: String,
    pub sampler: Sampler,
    pub cfg: f64,
    pub exact_window: usize,
    pub key_features: KeyFeatures,
    pub skeleton: Skeleton,
    /// The model skeleton's joint map (`ninb.JointMap.to_dict()`), for keys on other rigs.
    #[serde(default)]
    pub joint_map: Option<serde_json::Value>,
    /// The model's typical pose (`n_joints` local quaternions, xyzw) that keys retargeted from
    /// another rig keep where they cannot aim or twist a joint.
    #[serde(default)]
    pub reference_pose: Option<Vec<[f64; 4]>>,
    pub graphs: Graphs,
}

impl Manifest {
    /// Reads and checks `<dir>/manifest.json`.
    pub fn load(dir: &Path) -> Result<Manifest> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path)
            .map_err(|e| RuntimeError::Model(format!("{}: cannot read the export's manifest ({e})", path.display())))?;
        let m: Manifest = serde_json::from_str(&text)
            .map_err(|e| RuntimeError::Model(format!("{}: not a ninb export manifest ({e})", path.display())))?;
        m.check().map_err(|msg| RuntimeError::Model(format!("{}: {msg}", path.display())))?;
        Ok(m)
    }

    fn check(&self) -> std::result::Result<(), String> {
        if self.format != FORMAT || self.version != VERSION {
            return Err(format!(
                "format {:?} version {}; this runtime reads {FORMAT:?} version {VERSION} (re-export with `ninb export onnx`)",
                self.format, self.version
            ));
        }
        let j = self.n_joints;
        let sk = &self.skeleton;
        let lens = [sk.names.len(), sk.parents.len(), sk.offsets.len(), sk.end_sites.len(), sk.channels.len()];
        if lens.iter().any(|&n| n != j) || j == 0 {
            return Err(format!("skeleton: expected {j} joints in every field, got {lens:?}"));
        }
        for (i, &p) in sk.parents.iter().enumerate() {
            if (i == 0) != (p == -1) || p >= i as i64 {
                return Err(format!("skeleton.parents[{i}] = {p}: expected one root at 0 and parents[j] < j"));
            }
        }
        if sk.hip_pair.iter().any(|&h| h >= j) {
            return Err(format!("skeleton.hip_pair {:?} out of range", sk.hip_pair));
        }
        let f = self.key_feature_dim;
        if f != 9 * j + 9 || self.key_features.mean.len() != f || self.key_features.std.len() != f {
            return Err(format!("key_features: expected {} means and stds", 9 * j + 9));
        }
        if self.key_features.std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err("key_features.std: expected positive numbers".into());
        }
        let s = &self.sampler;
        if s.kind != "ddim" || s.steps == 0 || s.timesteps.len() != s.steps || s.alpha_bar.len() != s.steps
            || s.guided.len() != s.steps
        {
            return Err(format!("sampler: expected kind \"ddim\" with {} timesteps, alpha_bar and guided values", s.steps));
        }
        if s.alpha_bar.iter().any(|a| !(*a > 0.0 && *a < 1.0)) || !(s.eta >= 0.0 && s.eta.is_finite()) {
            return Err("sampler: alpha_bar must lie in (0, 1) and eta be >= 0".into());
        }
        if let Some(r) = &self.reference_pose {
            if r.len() != j || r.iter().flatten().any(|x| !x.is_finite()) {
                return Err(format!("reference_pose: expected {j} finite quaternions"));
            }
        }
        if self.window == 0 || self.latent_dim == 0 || !(self.fps > 0.0) || !self.cfg.is_finite() {
            return Err("window, latent_dim, fps and cfg must be positive / finite".into());
        }
        Ok(())
    }
}

/// The bytes of `<dir>/<graph.file>`, checked against the manifest's SHA-256 (a truncated or
/// replaced file is refused before any parsing).
pub fn read_graph(dir: &Path, graph: &Graph) -> Result<Vec<u8>> {
    let path = dir.join(&graph.file);
    let bytes = std::fs::read(&path)
        .map_err(|e| RuntimeError::Model(format!("{}: cannot read the graph ({e})", path.display())))?;
    let digest = Sha256::digest(&bytes);
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    if hex != graph.sha256.to_ascii_lowercase() {
        return Err(RuntimeError::Model(format!(
            "{}: checksum mismatch ({} bytes; the file is truncated or not the one the manifest names)",
            path.display(),
            bytes.len()
        )));
    }
    Ok(bytes)
}
