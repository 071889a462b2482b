//! `ninb-rt`: the runtime's command line.
//!
//! ```text
//! ninb-rt inbetween KEYS.json --model DIR --out OUT.bvh [--rig MAP.json] [--length N] [--cfg S]
//!                   [--seed N] [--noise FILE] [--exact] [--overwrite] [--positions FILE]
//! ```
//! Exit status 0 on success, 2 with one `ninb-rt: error: ...` line on bad input.

use ninb_runtime::{positions_on, write_bvh_on, Options, Runtime, RuntimeError};
use std::path::PathBuf;
use std::process::ExitCode;

const USAGE: &str = "usage: ninb-rt inbetween KEYS.json --model DIR --out OUT.bvh [--rig MAP.json] [--length N] \
[--cfg S] [--seed N] [--noise FILE] [--exact] [--overwrite] [--positions FILE]

Samples an in-between through the full-body keys of KEYS.json (schema ninb-keyframes) with the
ONNX export in DIR (`ninb export onnx`): DDIM with classifier-free guidance, one window.
  --rig MAP.json    the joint map of the keys' rig (`ninb rig detect FILE`): keys on any humanoid
                    rig, the BVH written on that rig's hierarchy
  --noise FILE      initial latent: latent_dim little-endian float32 values
  --positions FILE  also write the world joint positions (frames x joints x 3, little-endian float64)
  --exact           set the keyed joints exactly at the keys (blended over 45 frames)";

fn arg_err(msg: String) -> RuntimeError {
    RuntimeError::Argument(msg)
}

fn value<T: std::str::FromStr>(it: &mut impl Iterator<Item = String>, name: &str) -> Result<T, RuntimeError> {
    let v = it.next().ok_or_else(|| arg_err(format!("{name}: expected a value")))?;
    v.parse().map_err(|_| arg_err(format!("{name}: cannot read {v:?}")))
}

fn read_noise(path: &str) -> Result<Vec<f32>, RuntimeError> {
    let b = std::fs::read(path).map_err(|e| RuntimeError::Io(format!("--noise {path}: {e}")))?;
    if b.len() % 4 != 0 {
        return Err(arg_err(format!("--noise {path}: {} bytes is not a whole number of float32 values", b.len())));
    }
    Ok(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
}

fn run(args: Vec<String>) -> Result<(), RuntimeError> {
    let mut it = args.into_iter();
    match it.next().as_deref() {
        Some("inbetween") => {}
        Some("-h" | "--help") | None => {
            println!("{USAGE}");
            return Ok(());
        }
        Some(other) => return Err(arg_err(format!("unknown command {other:?}; expected `inbetween` (--help)"))),
    }
    let (mut keys, mut model, mut out, mut positions): (Option<String>, Option<PathBuf>, Option<PathBuf>, Option<PathBuf>) =
        (None, None, None, None);
    let mut rig: Option<String> = None;
    let mut opts = Options::default();
    let mut overwrite = false;
    while let Some(a) = it.next() {
        match a.as_str() {
            "--model" => model = Some(value(&mut it, "--model")?),
            "--out" => out = Some(value(&mut it, "--out")?),
            "--rig" => rig = Some(value(&mut it, "--rig")?),
            "--length" => opts.length = Some(value(&mut it, "--length")?),
            "--cfg" => opts.cfg = Some(value(&mut it, "--cfg")?),
            "--seed" => opts.seed = value(&mut it, "--seed")?,
            "--noise" => opts.noise = Some(read_noise(&value::<String>(&mut it, "--noise")?)?),
            "--positions" => positions = Some(value(&mut it, "--positions")?),
            "--exact" => opts.exact = true,
            "--overwrite" => overwrite = true,
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(());
            }
            s if s.starts_with('-') => return Err(arg_err(format!("unknown option {s} (--help)"))),
            s if keys.is_none() => keys = Some(s.to_string()),
            s => return Err(arg_err(format!("unexpected argument {s:?} (one KEYS.json)"))),
        }
    }
    let keys = keys.ok_or_else(|| arg_err("KEYS.json: required".into()))?;
    let model = model.ok_or_else(|| arg_err("--model: required".into()))?;
    let out = out.ok_or_else(|| arg_err("--out: required".into()))?;
    if out.exists() && !overwrite {
        return Err(RuntimeError::Io(format!("--out {}: file exists; pass --overwrite to replace it", out.display())));
    }
    let text = std::fs::read_to_string(&keys).map_err(|e| RuntimeError::Io(format!("{keys}: {e}")))?;
    let map = match &rig {
        Some(p) => Some(std::fs::read_to_string(p).map_err(|e| RuntimeError::Io(format!("--rig {p}: {e}")))?),
        None => None,
    };
    let rt = Runtime::load(&model)?;
    let (sk, motion) = rt.inbetween_document(&text, map.as_deref(), &opts).map_err(|e| match e {
        RuntimeError::Keyframes(m) if m.starts_with("joint map") => {
            RuntimeError::Keyframes(format!("--rig {}: {m}", rig.as_deref().unwrap_or("")))
        }
        RuntimeError::Keyframes(m) => RuntimeError::Keyframes(format!("{keys}: {m}")),
        other => other,
    })?;
    let pos = positions_on(&sk, &motion)?;
    write_bvh_on(&sk, &motion, &out, overwrite)?;
    if let Some(p) = positions {
        let bytes: Vec<u8> = pos.iter().flat_map(|x| x.to_le_bytes()).collect();
        std::fs::write(&p, bytes).map_err(|e| RuntimeError::Io(format!("--positions {}: {e}", p.display())))?;
    }
    println!("{}", out.display());
    Ok(())
}

fn main() -> ExitCode {
    match run(std::env::args().skip(1).collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ninb-rt: error: {e}");
            ExitCode::from(2)
        }
    }
}
