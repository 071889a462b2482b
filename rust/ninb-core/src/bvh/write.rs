//! BVH writer: standard HIERARCHY / MOTION layout, tab indentation, LF.

use super::RawBvh;
use crate::error::{CoreError, Result};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// Appends `v` with 6 decimals, trailing zeros trimmed (`85.5759`, `0`, `-1.5`);
/// huge magnitudes use exponent notation. Error <= 5e-7 absolute.
pub(crate) fn push_num(out: &mut String, v: f64) {
    if v.abs() >= 1e15 {
        let _ = write!(out, "{v:e}");
        return;
    }
    let start = out.len();
    let _ = write!(out, "{v:.6}");
    let bytes = out.as_bytes();
    let mut end = out.len();
    while end > start && bytes[end - 1] == b'0' {
        end -= 1;
    }
    if end > start && bytes[end - 1] == b'.' {
        end -= 1;
    }
    out.truncate(end);
    if &out[start..] == "-0" {
        out.truncate(start);
        out.push('0');
    }
}

fn push_frame_time(out: &mut String, v: f64) {
    if (1e-6..1e15).contains(&v) {
        let _ = write!(out, "{v}");
    } else {
        let _ = write!(out, "{v:e}");
    }
}

fn indent(out: &mut String, depth: usize) {
    for _ in 0..depth {
        out.push('\t');
    }
}

fn push_offset(out: &mut String, depth: usize, o: &[f64; 3]) {
    indent(out, depth);
    out.push_str("OFFSET");
    for &v in o {
        out.push(' ');
        push_num(out, v);
    }
    out.push('\n');
}

/// Formats `raw` as BVH text (validates it first; `file` names the
/// destination in errors).
pub fn format_checked(raw: &RawBvh, file: &str) -> Result<String> {
    raw.validate(file)?;
    let nj = raw.n_joints();
    let nc = raw.total_channels();
    let mut out = String::with_capacity(256 * nj + raw.frames.len() * 11 + 64);
    out.push_str("HIERARCHY\n");
    // Joints are in depth-first order (validated): walk them with a stack of open joints.
    let mut open: Vec<usize> = Vec::new();
    let close = |out: &mut String, open: &mut Vec<usize>| {
        let j = open.pop().unwrap();
        let depth = open.len();
        if let Some(es) = &raw.end_sites[j] {
            indent(out, depth + 1);
            out.push_str("End Site\n");
            indent(out, depth + 1);
            out.push_str("{\n");
            push_offset(out, depth + 2, es);
            indent(out, depth + 1);
            out.push_str("}\n");
        }
        indent(out, depth);
        out.push_str("}\n");
    };
    for j in 0..nj {
        let p = raw.parents[j];
        while let Some(&top) = open.last() {
            if p >= 0 && top == p as usize {
                break;
            }
            close(&mut out, &mut open);
        }
        let depth = open.len();
        indent(&mut out, depth);
        out.push_str(if p < 0 { "ROOT " } else { "JOINT " });
        out.push_str(&raw.names[j]);
        out.push('\n');
        indent(&mut out, depth);
        out.push_str("{\n");
        push_offset(&mut out, depth + 1, &raw.offsets[j]);
        indent(&mut out, depth + 1);
        let _ = write!(out, "CHANNELS {}", raw.channels[j].len());
        for c in &raw.channels[j] {
            out.push(' ');
            out.push_str(c.name());
        }
        out.push('\n');
        open.push(j);
    }
    while !open.is_empty() {
        close(&mut out, &mut open);
    }
    out.push_str("MOTION\n");
    let _ = writeln!(out, "Frames: {}", raw.n_frames);
    out.push_str("Frame Time: ");
    push_frame_time(&mut out, raw.frame_time);
    out.push('\n');
    if nc > 0 {
        for row in raw.frames.chunks_exact(nc) {
            for (i, &v) in row.iter().enumerate() {
                if i > 0 {
                    out.push(' ');
                }
                push_num(&mut out, v);
            }
            out.push('\n');
        }
    }
    Ok(out)
}

/// Formats `raw` as BVH text (validated; errors name `<text>`).
pub fn format(raw: &RawBvh) -> Result<String> {
    format_checked(raw, "<text>")
}

/// Writes `raw` to `path` atomically (temp file in the same folder, then
/// rename). Refuses to replace an existing file unless `overwrite`.
pub fn write_file(raw: &RawBvh, path: &Path, overwrite: bool) -> Result<()> {
    let file = path.to_string_lossy().into_owned();
    let err = |message: String| CoreError::Bvh { file: file.clone(), line: 0, message };
    let text = format_checked(raw, &file)?;
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => return Err(err("is a directory; cannot write a BVH file there".into())),
        Ok(_) if !overwrite => {
            return Err(err("file exists; pass overwrite=True to replace it".into()))
        }
        _ => {}
    }
    let fname = path
        .file_name()
        .ok_or_else(|| err("not a file path".into()))?
        .to_string_lossy()
        .into_owned();
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(err(format!("folder {} does not exist", dir.display())));
    }
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let nonce = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let tmp = dir.join(format!(".{fname}.{}.{nonce}.{nanos}.tmp", std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(format!("cannot write: {e}")));
    }
    let placed = if overwrite {
        std::fs::rename(&tmp, path).map_err(|e| err(format!("cannot write: {e}")))
    } else {
        // hard_link fails atomically if `path` appeared meanwhile.
        match std::fs::hard_link(&tmp, path) {
            Ok(()) => {
                let _ = std::fs::remove_file(&tmp);
                Ok(())
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                Err(err("file exists; pass overwrite=True to replace it".into()))
            }
            Err(_) => {
                // filesystems without hard links: check-then-rename
                if path.exists() {
                    Err(err("file exists; pass overwrite=True to replace it".into()))
                } else {
                    std::fs::rename(&tmp, path).map_err(|e| err(format!("cannot write: {e}")))
                }
            }
        }
    };
    if placed.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    placed
}
