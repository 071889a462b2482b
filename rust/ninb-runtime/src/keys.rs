//! Keyframes documents (schema `ninb-keyframes`, versions 1 and 2; `ninb.keyframes_json`) read
//! onto the model's skeleton, or onto the skeleton the document carries ([`document_skeleton`]). The runtime takes full-body keys (every joint's rotation and the
//! root position); a partial key is refused with its JSON path. Errors name the path of the bad
//! field as the Python reader's do, e.g. `$.keys[2].rotations.Hips: expected 4 numbers`.

use crate::error::{Result, RuntimeError};
use crate::manifest::Skeleton;
use ninb_core::rotation::{euler_to_quat, EulerOrder};
use serde_json::{Map, Value};

/// Full-body keys on the model's skeleton, in the document's (world) placement, metres.
#[derive(Debug, Clone)]
pub struct Keys {
    pub fps: f64,
    /// Strictly increasing frame indices.
    pub frames: Vec<usize>,
    /// `K x J` local rotations, xyzw.
    pub local_rot: Vec<[f64; 4]>,
    /// `K` root positions, metres.
    pub root_pos: Vec<[f64; 3]>,
    /// The document's `file_scale` (BVH units -> metres; the output BVH is written in them).
    pub file_scale: f64,
}

const TOP: &[&str] = &["format", "version", "fps", "units", "file_scale", "skeleton", "keys"];
const KEY_V1: &[&str] = &["frame", "root_position", "rotations", "joints"];
const KEY_V2: &[&str] = &["frame", "root_position", "rotations", "root_ground", "positions", "facing"];
const SKEL: &[&str] = &["joints", "parents", "offsets", "channels", "end_sites"];

fn fail(path: &str, msg: impl AsRef<str>) -> RuntimeError {
    RuntimeError::Keyframes(format!("{path}: {}", msg.as_ref()))
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

fn obj<'a>(v: &'a Value, path: &str) -> Result<&'a Map<String, Value>> {
    v.as_object().ok_or_else(|| fail(path, format!("expected an object, got {}", kind(v))))
}

fn list<'a>(v: &'a Value, path: &str) -> Result<&'a Vec<Value>> {
    v.as_array().ok_or_else(|| fail(path, format!("expected a list, got {}", kind(v))))
}

fn num(v: &Value, path: &str) -> Result<f64> {
    match v.as_f64() {
        Some(x) if x.is_finite() && !v.is_boolean() => Ok(x),
        _ => Err(fail(path, format!("expected a finite number, got {}", kind(v)))),
    }
}

fn vec<const N: usize>(v: &Value, path: &str, what: &str) -> Result<[f64; N]> {
    let items = list(v, path)?;
    if items.len() != N {
        return Err(fail(path, format!("expected {N} numbers ({what}), got {}", items.len())));
    }
    let mut out = [0.0; N];
    for (i, x) in items.iter().enumerate() {
        out[i] = num(x, &format!("{path}[{i}]"))?;
    }
    Ok(out)
}

fn unknown(d: &Map<String, Value>, allowed: &[&str], path: &str) -> Result<()> {
    match d.keys().find(|k| !allowed.contains(&k.as_str())) {
        Some(k) => Err(fail(&format!("{path}.{k}"), format!("unknown field; expected one of {}", allowed.join(", ")))),
        None => Ok(()),
    }
}

fn joint_path(path: &str, name: &str) -> String {
    let ident = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if ident {
        format!("{path}.{name}")
    } else {
        format!("{path}[{}]", Value::String(name.into()))
    }
}

fn check_skeleton(doc: &Map<String, Value>, sk: &Skeleton) -> Result<()> {
    let sp = "$.skeleton";
    let s = obj(doc.get("skeleton").ok_or_else(|| fail(sp, "required field missing"))?, sp)?;
    unknown(s, SKEL, sp)?;
    let jp = format!("{sp}.joints");
    let joints = list(s.get("joints").ok_or_else(|| fail(&jp, "required field missing"))?, &jp)?;
    let names: Vec<&str> = joints.iter().map(|v| v.as_str().unwrap_or("")).collect();
    if names != sk.names.iter().map(String::as_str).collect::<Vec<_>>() {
        let missing: Vec<&String> = sk.names.iter().filter(|n| !names.contains(&n.as_str())).take(5).collect();
        return Err(fail(
            &jp,
            format!(
                "expected the model's {} joints in its order ({}, ...); the keys are on another skeleton{} \
                 (pass its joint map: `--rig MAP.json`, from `ninb rig detect FILE`)",
                sk.n_joints(),
                sk.names[..sk.n_joints().min(4)].join(", "),
                if missing.is_empty() { String::new() } else { format!(" (missing {missing:?})") }
            ),
        ));
    }
    if let Some(p) = s.get("parents") {
        let pp = format!("{sp}.parents");
        let got: Vec<Option<i64>> = list(p, &pp)?.iter().map(Value::as_i64).collect();
        if got != sk.parents.iter().map(|&x| Some(x)).collect::<Vec<_>>() {
            return Err(fail(&pp, "do not match the model skeleton's parents"));
        }
    }
    Ok(())
}

fn rotations(value: &Value, rp: &str, sk: &Skeleton, euler: bool, out: &mut [[f64; 4]]) -> Result<()> {
    let rots = obj(value, rp)?;
    if let Some(name) = rots.keys().find(|n| !sk.names.contains(n)) {
        return Err(fail(&joint_path(rp, name), "joint is not in the skeleton"));
    }
    for (j, name) in sk.names.iter().enumerate() {
        let np = joint_path(rp, name);
        let v = rots.get(name).ok_or_else(|| fail(&np, "required: a rotation for every joint of a full-body key"))?;
        if euler {
            let axes: Vec<usize> = sk.channels[j]
                .iter()
                .filter(|c| c.ends_with("rotation"))
                .map(|c| match c.as_bytes()[0] {
                    b'X' | b'x' => 0,
                    b'Y' | b'y' => 1,
                    _ => 2,
                })
                .collect();
            let order = match axes[..] {
                [a, b, c] => EulerOrder::from_axes([a, b, c]),
                _ => None,
            }
            .ok_or_else(|| fail(&np, format!("joint {name:?} has no three distinct rotation channels; use quaternions")))?;
            out[j] = euler_to_quat(&vec::<3>(v, &np, "degrees in channel order")?, order);
        } else {
            let q = vec::<4>(v, &np, "quaternion x, y, z, w")?;
            let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if n < 1e-6 {
                return Err(fail(&np, "a zero quaternion is not a rotation"));
            }
            out[j] = q.map(|x| x / n);
        }
    }
    Ok(())
}

fn int(v: &Value, path: &str, lo: i64, hi: i64) -> Result<i64> {
    match v.as_i64() {
        Some(x) if (lo..=hi).contains(&x) && !v.is_boolean() => Ok(x),
        _ => Err(fail(path, format!("expected an integer in [{lo}, {hi}], got {v}"))),
    }
}

const CHANNELS: &[&str] = &["Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"];

/// The skeleton a keyframes document carries (`$.skeleton`: joints, parents and offsets
/// required; channels and end sites optional), lengths in metres. `hip_pair` is left at the
/// root: it describes the model's skeleton only.
pub fn document_skeleton(text: &str) -> Result<Skeleton> {
    let root: Value = serde_json::from_str(text).map_err(|e| fail("$", format!("not valid JSON ({e})")))?;
    let doc = obj(&root, "$")?;
    let unit = match doc.get("units").and_then(|u| u.get("length")).and_then(Value::as_str) {
        Some("cm") => 0.01,
        Some("mm") => 0.001,
        _ => 1.0,
    };
    let sp = "$.skeleton";
    let s = obj(doc.get("skeleton").ok_or_else(|| fail(sp, "required field missing"))?, sp)?;
    unknown(s, SKEL, sp)?;
    let jp = format!("{sp}.joints");
    let joints = list(s.get("joints").ok_or_else(|| fail(&jp, "required field missing"))?, &jp)?;
    if joints.is_empty() {
        return Err(fail(&jp, "expected at least 1 joint"));
    }
    let mut names: Vec<String> = Vec::with_capacity(joints.len());
    for (i, n) in joints.iter().enumerate() {
        let n = n.as_str().filter(|n| !n.is_empty()).ok_or_else(|| fail(&format!("{jp}[{i}]"), "expected a joint name"))?;
        if names.iter().any(|m| m == n) {
            return Err(fail(&jp, format!("joint {n:?} is listed twice")));
        }
        names.push(n.to_string());
    }
    let j = names.len();
    let field = |name: &str| -> Result<&Vec<Value>> {
        let p = format!("{sp}.{name}");
        let v = list(s.get(name).ok_or_else(|| fail(&p, "required for keys on a rig other than the model's"))?, &p)?;
        if v.len() != j {
            return Err(fail(&p, format!("expected {j} items (one per joint), got {}", v.len())));
        }
        Ok(v)
    };
    let mut parents = Vec::with_capacity(j);
    for (i, p) in field("parents")?.iter().enumerate() {
        let p = int(p, &format!("{sp}.parents[{i}]"), -1, j as i64 - 1)?;
        if (i == 0) != (p == -1) || p >= i as i64 {
            return Err(fail(
                &format!("{sp}.parents[{i}]"),
                format!("joint {:?} has parent {p}; expected a single root at index 0 and parents[j] < j", names[i]),
            ));
        }
        parents.push(p);
    }
    let offsets = field("offsets")?
        .iter()
        .enumerate()
        .map(|(i, o)| vec::<3>(o, &format!("{sp}.offsets[{i}]"), "x, y, z").map(|v| v.map(|x| x * unit)))
        .collect::<Result<Vec<_>>>()?;
    let channels = if s.contains_key("channels") {
        let mut out = Vec::with_capacity(j);
        for (i, ch) in field("channels")?.iter().enumerate() {
            let cp = format!("{sp}.channels[{i}]");
            let mut c = Vec::new();
            for (k, name) in list(ch, &cp)?.iter().enumerate() {
                match name.as_str() {
                    Some(n) if CHANNELS.contains(&n) && !c.iter().any(|m: &String| m == n) => c.push(n.to_string()),
                    _ => return Err(fail(&format!("{cp}[{k}]"), format!("expected one of {} (once each)", CHANNELS.join(", ")))),
                }
            }
            out.push(c);
        }
        out
    } else {
        let rot = ["Zrotation", "Xrotation", "Yrotation"].map(String::from).to_vec();
        (0..j)
            .map(|i| if i == 0 { ["Xposition", "Yposition", "Zposition"].map(String::from).into_iter().chain(rot.clone()).collect() } else { rot.clone() })
            .collect()
    };
    let end_sites = if s.contains_key("end_sites") {
        field("end_sites")?
            .iter()
            .enumerate()
            .map(|(i, e)| {
                if e.is_null() {
                    Ok(None)
                } else {
                    vec::<3>(e, &format!("{sp}.end_sites[{i}]"), "x, y, z").map(|v| Some(v.map(|x| x * unit)))
                }
            })
            .collect::<Result<Vec<_>>>()?
    } else {
        vec![None; j]
    };
    Ok(Skeleton { names, parents, offsets, end_sites, channels, bvh_prefix: vec![], bvh_root_offset: None, hip_pair: [0, 0] })
}

/// Parses a keyframes document onto `sk` (the model's skeleton, or the document's own from
/// [`document_skeleton`]).
pub fn parse_keys(text: &str, sk: &Skeleton) -> Result<Keys> {
    let root: Value = serde_json::from_str(text).map_err(|e| fail("$", format!("not valid JSON ({e})")))?;
    let doc = obj(&root, "$")?;
    unknown(doc, TOP, "$")?;
    for f in ["format", "version", "fps", "keys"] {
        if !doc.contains_key(f) {
            return Err(fail(&format!("$.{f}"), "required field missing"));
        }
    }
    if doc["format"].as_str() != Some("ninb-keyframes") {
        return Err(fail("$.format", format!("expected \"ninb-keyframes\", got {}", kind(&doc["format"]))));
    }
    let version = match doc["version"].as_i64() {
        Some(v @ (1 | 2)) if !doc["version"].is_boolean() && doc["version"].is_i64() => v,
        _ => return Err(fail("$.version", "this runtime reads versions 1, 2")),
    };
    let fps = num(&doc["fps"], "$.fps")?;
    if !(fps > 0.0 && fps <= 1000.0) {
        return Err(fail("$.fps", format!("expected a frame rate in (0, 1000], got {fps}")));
    }
    let (mut unit, mut euler) = (1.0, false);
    if let Some(u) = doc.get("units") {
        let u = obj(u, "$.units")?;
        unknown(u, &["length", "rotation"], "$.units")?;
        if let Some(l) = u.get("length") {
            unit = match l.as_str() {
                Some("m") => 1.0,
                Some("cm") => 0.01,
                Some("mm") => 0.001,
                _ => return Err(fail("$.units.length", "expected one of m, cm, mm")),
            };
        }
        if let Some(r) = u.get("rotation") {
            euler = match r.as_str() {
                Some("quaternion") => false,
                Some("euler") => true,
                _ => return Err(fail("$.units.rotation", "expected one of quaternion, euler")),
            };
        }
    }
    let file_scale = match doc.get("file_scale") {
        Some(v) => num(v, "$.file_scale")?,
        None => 1.0,
    };
    if file_scale <= 0.0 {
        return Err(fail("$.file_scale", format!("expected a positive number, got {file_scale}")));
    }
    check_skeleton(doc, sk)?;
    let keys = list(&doc["keys"], "$.keys")?;
    if keys.is_empty() {
        return Err(fail("$.keys", "expected at least 1 item"));
    }
    let j = sk.n_joints();
    let mut out = Keys { fps, frames: vec![], local_rot: vec![[0.0, 0.0, 0.0, 1.0]; keys.len() * j], root_pos: vec![], file_scale };
    for (i, key) in keys.iter().enumerate() {
        let kp = format!("$.keys[{i}]");
        let key = obj(key, &kp)?;
        unknown(key, if version == 1 { KEY_V1 } else { KEY_V2 }, &kp)?;
        let fp = format!("{kp}.frame");
        let frame = key.get("frame").ok_or_else(|| fail(&fp, "required field missing"))?;
        let frame = frame
            .as_u64()
            .filter(|&f| f < (1 << 31))
            .ok_or_else(|| fail(&fp, format!("expected an integer >= 0, got {}", kind(frame))))? as usize;
        if let Some(&prev) = out.frames.last() {
            if frame <= prev {
                return Err(fail(&fp, format!("keys must be in increasing frame order; frame {frame} follows {prev}")));
            }
        }
        let Some(rots) = key.get("rotations") else {
            return Err(fail(
                &format!("{kp}.rotations"),
                "required: the runtime samples full-body keys (a partial key's positions, root_ground and facing need the Python pipeline)",
            ));
        };
        if let Some(f) = ["positions", "root_ground", "facing"].into_iter().find(|f| key.contains_key(*f)) {
            return Err(fail(&format!("{kp}.{f}"), "a full-body key (with `rotations`) constrains its whole pose; partial constraints go in a key without `rotations`"));
        }
        if key.contains_key("joints") {
            return Err(fail(&format!("{kp}.joints"), "version 1's rotation-only keys are not read"));
        }
        let rp = format!("{kp}.root_position");
        let r = key.get("root_position").ok_or_else(|| fail(&rp, "required field missing (a full-body key gives its root position)"))?;
        let r = vec::<3>(r, &rp, "x, y, z")?;
        out.root_pos.push([r[0] * unit, r[1] * unit, r[2] * unit]);
        rotations(rots, &format!("{kp}.rotations"), sk, euler, &mut out.local_rot[i * j..(i + 1) * j])?;
        out.frames.push(frame);
    }
    Ok(out)
}
