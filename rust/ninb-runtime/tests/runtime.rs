//! The runtime on the committed fixture export (`tests/data`, made by `tests/data/make_fixture.py`):
//! torch's samples from the same noise, the CLI, and refusals of bad input.

use ninb_runtime::{Options, Runtime, RuntimeError};
use std::path::{Path, PathBuf};
use std::process::Command;

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

fn f64s(path: &Path) -> Vec<f64> {
    std::fs::read(path).unwrap().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
}

fn noise() -> Vec<f32> {
    std::fs::read(data().join("noise.f32")).unwrap().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

fn runtime() -> Runtime {
    Runtime::load(&data().join("tiny")).expect("the fixture export loads")
}

fn keys_text() -> String {
    std::fs::read_to_string(data().join("keys.json")).unwrap()
}

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ninb-rt-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn samples_match_torch_from_the_same_noise() {
    let rt = runtime();
    let keys = rt.parse_keys(&keys_text()).unwrap();
    for (exact, file) in [(false, "expected_positions.f64"), (true, "expected_exact_positions.f64")] {
        let opts = Options { noise: Some(noise()), exact, ..Default::default() };
        let m = rt.inbetween(&keys, &opts).unwrap();
        let pos = rt.positions(&m).unwrap();
        let want = f64s(&data().join(file));
        let err = max_abs_diff(&pos, &want);
        eprintln!("{file}: max joint position difference {err:.2e} m");
        // the target is 1e-3 m; float32 through the same graphs lands near 1e-6
        assert!(err < 1e-4, "{file}: max joint position difference {err} m");
        let scale = want.iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert!(scale > 0.1, "the reference motion is not degenerate");
    }
}

#[test]
fn the_sampler_follows_the_manifest() {
    let rt = runtime();
    let s = &rt.manifest().sampler;
    assert_eq!(s.steps, 10);
    assert_eq!(s.timesteps.len(), 10);
    assert_eq!(s.timesteps[0], 999);
    assert!((rt.manifest().cfg - 1.5).abs() < 1e-12);
    // another step count written into the manifest changes the sample
    let keys = rt.parse_keys(&keys_text()).unwrap();
    let opts = Options { noise: Some(noise()), ..Default::default() };
    let a = rt.positions(&rt.inbetween(&keys, &opts).unwrap()).unwrap();
    let dir = tempdir("steps");
    for f in ["dit_step.onnx", "decoder.onnx"] {
        std::fs::copy(data().join("tiny").join(f), dir.join(f)).unwrap();
    }
    let mut man: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data().join("tiny/manifest.json")).unwrap()).unwrap();
    let sampler = man["sampler"].as_object_mut().unwrap();
    let keep = [0usize, 3, 6, 9];
    for key in ["timesteps", "alpha_bar", "guided"] {
        let v: Vec<serde_json::Value> = keep.iter().map(|&i| sampler[key][i].clone()).collect();
        sampler.insert(key.into(), v.into());
    }
    sampler.insert("steps".into(), 4.into());
    std::fs::write(dir.join("manifest.json"), man.to_string()).unwrap();
    let rt4 = Runtime::load(&dir).unwrap();
    let b = rt4.positions(&rt4.inbetween(&keys, &opts).unwrap()).unwrap();
    assert!(max_abs_diff(&a, &b) > 1e-3, "4 steps sample the same motion as 10");
}

#[test]
fn exact_keys_are_hit() {
    let rt = runtime();
    let keys = rt.parse_keys(&keys_text()).unwrap();
    let m = rt.inbetween(&keys, &Options { seed: 11, exact: true, ..Default::default() }).unwrap();
    let j = rt.manifest().n_joints;
    for (k, &f) in keys.frames.iter().enumerate() {
        assert_eq!(m.root_pos[f], keys.root_pos[k]);
        assert_eq!(m.local_rot[f * j..(f + 1) * j], keys.local_rot[k * j..(k + 1) * j]);
    }
}

#[test]
fn seeds_are_reproducible_and_lengths_honoured() {
    let rt = runtime();
    let keys = rt.parse_keys(&keys_text()).unwrap();
    let a = rt.inbetween(&keys, &Options { seed: 5, ..Default::default() }).unwrap();
    let b = rt.inbetween(&keys, &Options { seed: 5, ..Default::default() }).unwrap();
    let c = rt.inbetween(&keys, &Options { seed: 6, length: Some(121), ..Default::default() }).unwrap();
    assert_eq!(a.root_pos, b.root_pos);
    assert_eq!(c.n_frames(), 121);
    assert_ne!(a.root_pos[60], c.root_pos[60]);
}

#[test]
fn bad_keys_name_the_field() {
    let rt = runtime();
    let text = keys_text();
    let cases = [
        (text.replacen("\"Hips\"", "\"Pelvis\"", 1), "$.skeleton.joints"),
        (text.replacen("\"frame\": 120", "\"frame\": 300", 1), "$.keys[3].frame"),
        (text.replacen("\"fps\": 30", "\"fps\": 60", 1), "$.fps"),
        (text.replacen("\"root_position\": [", "\"root_position\": [1, ", 1), "$.keys[0].root_position"),
        (text[..text.len() / 2].to_string(), "$: not valid JSON"),
    ];
    for (doc, want) in cases {
        let err = rt.parse_keys(&doc).and_then(|k| rt.check(&k, &Options::default()).map(|_| ()));
        match err {
            Err(e @ RuntimeError::Keyframes(_)) => assert!(e.to_string().contains(want), "{e} lacks {want}"),
            other => panic!("expected a keyframes error naming {want}, got {other:?}"),
        }
    }
}

#[test]
fn a_truncated_graph_is_refused() {
    let dir = tempdir("truncated");
    for f in ["manifest.json", "decoder.onnx"] {
        std::fs::copy(data().join("tiny").join(f), dir.join(f)).unwrap();
    }
    let bytes = std::fs::read(data().join("tiny/dit_step.onnx")).unwrap();
    std::fs::write(dir.join("dit_step.onnx"), &bytes[..bytes.len() / 3]).unwrap();
    match Runtime::load(&dir) {
        Err(e @ RuntimeError::Model(_)) => assert!(e.to_string().contains("checksum"), "{e}"),
        Err(e) => panic!("expected a model error, got {e:?}"),
        Ok(_) => panic!("a truncated graph loaded"),
    }
}

fn cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ninb-rt")).args(args).output().unwrap()
}

#[test]
fn cli_writes_a_bvh_and_refuses_bad_input() {
    let dir = tempdir("cli");
    let (model, keys) = (data().join("tiny"), data().join("keys.json"));
    let out = dir.join("out.bvh");
    let pos = dir.join("pos.f64");
    let noise = data().join("noise.f32");
    let r = cli(&[
        "inbetween",
        keys.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--noise",
        noise.to_str().unwrap(),
        "--positions",
        pos.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let raw = ninb_core::bvh::read_file(&out).unwrap();
    assert_eq!(raw.n_frames, 128);
    let pos = f64s(&pos);
    assert_eq!(pos.len(), 128 * 21 * 3);
    assert!(raw.frames.iter().chain(&pos).all(|x| x.is_finite()));
    assert!(raw.names.iter().any(|n| n == "Hips"));

    // an existing file is kept without --overwrite; bad input: exit 2, one line, nothing written
    let again = cli(&["inbetween", keys.to_str().unwrap(), "--model", model.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(2));
    let bad_keys = dir.join("bad.json");
    std::fs::write(&bad_keys, keys_text().replacen("\"frame\": 120", "\"frame\": 500", 1)).unwrap();
    let fresh = dir.join("fresh.bvh");
    let truncated = tempdir("cli-truncated");
    for f in ["manifest.json", "dit_step.onnx"] {
        std::fs::copy(model.join(f), truncated.join(f)).unwrap();
    }
    std::fs::write(truncated.join("decoder.onnx"), b"not a graph").unwrap();
    let cases: Vec<Vec<String>> = vec![
        vec!["inbetween".into(), bad_keys.display().to_string(), "--model".into(), model.display().to_string()],
        vec!["inbetween".into(), keys.display().to_string(), "--model".into(), truncated.display().to_string()],
        vec!["inbetween".into(), keys.display().to_string(), "--model".into(), model.display().to_string(), "--cfg".into(), "nan".into()],
        vec!["inbetween".into(), keys.display().to_string(), "--model".into(), model.display().to_string(), "--length".into(), "9999".into()],
        vec!["inbetween".into(), "/nonexistent.json".into(), "--model".into(), model.display().to_string()],
        vec!["frobnicate".into()],
    ];
    for mut args in cases {
        if args[0] == "inbetween" {
            args.extend(["--out".to_string(), fresh.display().to_string()]);
        }
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let r = cli(&a);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.starts_with("ninb-rt: error: ") && stderr.trim_end().lines().count() == 1, "{args:?}: {stderr}");
        assert!(!fresh.exists(), "{args:?} wrote {}", fresh.display());
    }
}

#[test]
fn header_is_current() {
    let generated = std::fs::read_to_string(Path::new(env!("OUT_DIR")).join("ninb_runtime.h")).unwrap();
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("include/ninb_runtime.h");
    if std::env::var_os("NINB_RT_UPDATE_HEADER").is_some() {
        std::fs::write(&committed, &generated).unwrap();
    }
    let text = std::fs::read_to_string(&committed).unwrap_or_default();
    assert!(
        text == generated,
        "include/ninb_runtime.h is not cbindgen's header of src/ffi.rs; rerun the tests with NINB_RT_UPDATE_HEADER=1"
    );
}

fn rig_text(name: &str) -> String {
    std::fs::read_to_string(data().join(name)).unwrap()
}

#[test]
fn rig_samples_match_the_python_path_from_the_same_noise() {
    let rt = runtime();
    let (keys, map) = (rig_text("rig_keys.json"), rig_text("rig_map.json"));
    for (exact, file) in [(false, "rig_expected_positions.f64"), (true, "rig_expected_exact_positions.f64")] {
        let opts = Options { noise: Some(noise()), exact, ..Default::default() };
        let (sk, m) = rt.inbetween_document(&keys, Some(&map), &opts).unwrap();
        assert_eq!(sk.names.len(), 55);
        assert!((m.file_scale - 0.01).abs() < 1e-12, "the Mixamo rig's centimetres inferred: {}", m.file_scale);
        let pos = ninb_runtime::positions_on(&sk, &m).unwrap();
        let want = f64s(&data().join(file));
        let err = max_abs_diff(&pos, &want);
        eprintln!("{file}: max joint position difference {err:.2e} m");
        assert!(err < 1e-4, "{file}: max joint position difference {err} m");
    }
}

#[test]
fn exact_keys_hit_every_joint_of_the_rig() {
    let rt = runtime();
    let text = rig_text("rig_keys.json");
    let (sk, m) = rt.inbetween_document(&text, Some(&rig_text("rig_map.json")), &Options { seed: 4, exact: true, ..Default::default() }).unwrap();
    let mut metres = ninb_runtime::document_skeleton(&text).unwrap();
    let mut keys = ninb_runtime::parse_keys(&text, &metres).unwrap();
    for o in &mut metres.offsets {
        *o = o.map(|x| x * 0.01);
    }
    for r in &mut keys.root_pos {
        *r = r.map(|x| x * 0.01);
    }
    let key_motion = ninb_runtime::Motion { fps: keys.fps, local_rot: keys.local_rot.clone(), root_pos: keys.root_pos.clone(), file_scale: 0.01 };
    let want = ninb_runtime::positions_on(&metres, &key_motion).unwrap();
    let got = ninb_runtime::positions_on(&sk, &m).unwrap();
    let j = sk.names.len();
    for (k, &f) in keys.frames.iter().enumerate() {
        let err = max_abs_diff(&got[f * j * 3..(f + 1) * j * 3], &want[k * j * 3..(k + 1) * j * 3]);
        assert!(err < 1e-3, "key {k}: a joint {err} m off its key");
    }
    // between the keys the motion is sampled, not the keys held
    let mid = ninb_runtime::positions_on(&sk, &m).unwrap();
    assert!(max_abs_diff(&mid[30 * j * 3..31 * j * 3], &want[..j * 3]) > 1e-3);
}

#[test]
fn bad_maps_and_rig_keys_are_refused() {
    let rt = runtime();
    let (keys, map) = (rig_text("rig_keys.json"), rig_text("rig_map.json"));
    let model_map = rig_text("model_map.json");
    let cases: Vec<(String, Option<String>, &str)> = vec![
        (keys.clone(), None, "another skeleton"),
        (keys.clone(), Some(map.replacen("\"hips\": \"", "\"hips\": \"Missing", 1)), "does not have"),
        (keys.clone(), Some(model_map), "does not have"),
        (keys.clone(), Some(map.replacen("\"hips\"", "\"pelvis\"", 1)), "unknown role"),
        (keys.clone(), Some("{\"roles\": ".into()), "not valid JSON"),
        (keys.clone(), Some(map.replacen("\"head\"", "\"neck\"", 1)), "joint map"),
        (keys.replacen("\"frame\": 120", "\"frame\": 300", 1), Some(map.clone()), "$.keys[2].frame"),
    ];
    for (k, m, want) in cases {
        match rt.inbetween_document(&k, m.as_deref(), &Options::default()) {
            Err(e @ RuntimeError::Keyframes(_)) => assert!(e.to_string().contains(want), "{e} lacks {want}"),
            other => panic!("expected a keyframes error naming {want}, got {:?}", other.map(|_| ())),
        }
    }
    // keys on the model's skeleton with a map: the model's path
    let a = rt.inbetween_document(&keys_text(), Some(&map), &Options { seed: 2, ..Default::default() }).unwrap();
    let b = rt.inbetween(&rt.parse_keys(&keys_text()).unwrap(), &Options { seed: 2, ..Default::default() }).unwrap();
    assert_eq!(a.1.root_pos, b.root_pos);
}

#[test]
fn cli_writes_the_rig_hierarchy() {
    let dir = tempdir("cli-rig");
    let out = dir.join("rig.bvh");
    let (model, keys, map) = (data().join("tiny"), data().join("rig_keys.json"), data().join("rig_map.json"));
    let r = cli(&[
        "inbetween",
        keys.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--rig",
        map.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--exact",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let raw = ninb_core::bvh::read_file(&out).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&rig_text("rig_keys.json")).unwrap();
    let names: Vec<&str> = doc["skeleton"]["joints"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(raw.names, names);
    assert_eq!(raw.n_frames, 128);
    // centimetres, as the keys came: the hips' offset is the file's
    let off = doc["skeleton"]["offsets"][1].as_array().unwrap()[1].as_f64().unwrap();
    assert!((raw.offsets[1][1] - off).abs() < 1e-6 * off.abs().max(1.0), "{} vs {off}", raw.offsets[1][1]);
    let bad = dir.join("bad.json");
    std::fs::write(&bad, "{\"roles\": {}}").unwrap();
    let fresh = dir.join("fresh.bvh");
    let r = cli(&["inbetween", keys.to_str().unwrap(), "--model", model.to_str().unwrap(), "--rig", bad.to_str().unwrap(), "--out", fresh.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{stderr}");
    assert!(stderr.starts_with("ninb-rt: error: --rig ") && stderr.contains("no joint for the roles"), "{stderr}");
    assert!(!fresh.exists());
}
