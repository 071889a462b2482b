//! The C ABI from C: `tests/c/abi_check.c` compiled against cbindgen's header and the cdylib,
//! then run on the fixture export (a good request and every refusal of the contract).

use std::path::{Path, PathBuf};
use std::process::Command;

fn rig_joints(data: &Path) -> usize {
    let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(data.join("rig_keys.json")).unwrap()).unwrap();
    doc["skeleton"]["joints"].as_array().unwrap().len()
}

#[test]
fn c_program_runs_against_the_cdylib() {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let data = here.join("tests/data");
    // the cdylib lies beside the binary cargo built for the tests
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_ninb-rt")).parent().unwrap().to_path_buf();
    let name = format!("{}ninb_runtime{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX);
    // the newest of the two: `cargo test` builds into deps/ and leaves an older `cargo build`'s copy
    let lib = [bin_dir.join(&name), bin_dir.join("deps").join(&name)]
        .into_iter()
        .filter(|p| p.exists())
        .max_by_key(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok())
        .unwrap_or_else(|| panic!("no {name} in {} or its deps/", bin_dir.display()));
    let lib_dir = lib.parent().unwrap().to_path_buf();
    let work: PathBuf = std::env::temp_dir().join(format!("ninb-rt-c-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(work.join("truncated")).unwrap();
    std::fs::create_dir_all(work.join("out")).unwrap();
    for f in ["manifest.json", "dit_step.onnx", "decoder.onnx"] {
        let bytes = std::fs::read(data.join("tiny").join(f)).unwrap();
        let keep = if f == "decoder.onnx" { bytes.len() - 100 } else { bytes.len() };
        std::fs::write(work.join("truncated").join(f), &bytes[..keep]).unwrap();
    }
    let keys = std::fs::read_to_string(data.join("keys.json")).unwrap();
    std::fs::write(work.join("other.json"), keys.replace("\"Hips\"", "\"Pelvis\"")).unwrap();

    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let exe = work.join("abi_check");
    let status = Command::new(&cc)
        .arg(here.join("tests/c/abi_check.c"))
        .arg("-std=c99")
        .arg("-Wall")
        .arg("-Werror")
        .arg("-I")
        .arg(env!("OUT_DIR"))
        .arg(&lib)
        .arg(format!("-Wl,-rpath,{}", lib_dir.display()))
        .arg("-lm")
        .arg("-o")
        .arg(&exe)
        .status()
        .unwrap_or_else(|e| panic!("{cc}: {e} (the C ABI test needs a C compiler)"));
    assert!(status.success(), "compiling abi_check.c failed");
    let out = Command::new(&exe)
        .arg(data.join("tiny"))
        .arg(work.join("truncated"))
        .arg(data.join("keys.json"))
        .arg(work.join("other.json"))
        .arg(data.join("rig_keys.json"))
        .arg(data.join("rig_map.json"))
        .arg(rig_joints(&data).to_string())
        .arg(data.join("model_map.json"))
        .arg(work.join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "abi_check failed:\n{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("all checks passed"));
    assert!(work.join("out/good.bvh").exists());
    assert!(work.join("out/rig.bvh").exists());
    assert!(!work.join("out/refused.bvh").exists());
    let _ = std::fs::remove_dir_all(&work);
}
