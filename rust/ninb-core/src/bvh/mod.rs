//! Raw BVH reading and writing (no rotation math).
//!
//! [`parse`] turns BVH text into a [`RawBvh`]: the hierarchy (names, parents
//! in file order, offsets, per-joint channel lists, End Sites) and the motion
//! block as one row-major `n_frames x total_channels` array of `f64`.
//! [`format`] / [`write_file`] do the reverse, reproducing the hierarchy and
//! channel layout exactly. Every problem is a [`CoreError::Bvh`] naming the
//! file and the 1-based line; the parser never panics and never returns a
//! partial result.

mod motion;
mod number;
mod parse;
mod write;

use crate::error::{CoreError, Result};
use rayon::prelude::*;
use std::path::Path;

pub use motion::{build_motion, load_bytes, load_file, load_many, BvhMotion, PrefixNode};
pub use parse::{parse, parse_with_lines, SourceLines};
pub use write::{format, write_file};

/// One channel of a BVH joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    pub const ALL: [Channel; 6] = [
        Channel::Xposition,
        Channel::Yposition,
        Channel::Zposition,
        Channel::Xrotation,
        Channel::Yrotation,
        Channel::Zrotation,
    ];

    /// The canonical name, e.g. `"Xposition"`.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }

    /// Parses a channel name, ASCII case-insensitively (`XPOSITION` too).
    pub fn from_name(s: &[u8]) -> Option<Channel> {
        Channel::ALL
            .into_iter()
            .find(|c| c.name().as_bytes().eq_ignore_ascii_case(s))
    }

    pub fn is_position(self) -> bool {
        matches!(self, Channel::Xposition | Channel::Yposition | Channel::Zposition)
    }

    pub fn is_rotation(self) -> bool {
        !self.is_position()
    }

    /// 0, 1 or 2 for X, Y, Z.
    pub fn axis(self) -> usize {
        match self {
            Channel::Xposition | Channel::Xrotation => 0,
            Channel::Yposition | Channel::Yrotation => 1,
            Channel::Zposition | Channel::Zrotation => 2,
        }
    }
}

/// A BVH file as written: hierarchy plus raw channel values.
#[derive(Clone, Debug, PartialEq)]
pub struct RawBvh {
    /// Joint names in file order (ROOTs and JOINTs; End Sites are not joints).
    pub names: Vec<String>,
    /// Parent index of each joint, `-1` for a ROOT; always `parents[j] < j`.
    pub parents: Vec<i32>,
    /// OFFSET of each joint.
    pub offsets: Vec<[f64; 3]>,
    /// CHANNELS of each joint, in the file's order (0 to 6 entries).
    pub channels: Vec<Vec<Channel>>,
    /// OFFSET of the joint's End Site, if it has one.
    pub end_sites: Vec<Option<[f64; 3]>>,
    /// `Frame Time:` in seconds.
    pub frame_time: f64,
    /// `Frames:`.
    pub n_frames: usize,
    /// Motion values, row-major `n_frames x total_channels()`.
    pub frames: Vec<f64>,
}

impl RawBvh {
    pub fn n_joints(&self) -> usize {
        self.names.len()
    }

    /// Sum of all joints' channel counts (the width of a motion row).
    pub fn total_channels(&self) -> usize {
        self.channels.iter().map(Vec::len).sum()
    }

    /// Column of each joint's first channel in a motion row.
    pub fn channel_offsets(&self) -> Vec<usize> {
        let mut out = Vec::with_capacity(self.channels.len());
        let mut acc = 0;
        for c in &self.channels {
            out.push(acc);
            acc += c.len();
        }
        out
    }

    /// Checks the invariants that [`format`] relies on; `file` names the
    /// destination in the error.
    pub fn validate(&self, file: &str) -> Result<()> {
        let err = |message: String| -> Result<()> {
            Err(CoreError::Bvh { file: file.to_string(), line: 0, message })
        };
        let j = self.names.len();
        if j == 0 {
            return err("a BVH needs at least one joint (names is empty)".into());
        }
        for (what, n) in [
            ("parents", self.parents.len()),
            ("offsets", self.offsets.len()),
            ("channels", self.channels.len()),
            ("end_sites", self.end_sites.len()),
        ] {
            if n != j {
                return err(format!("{what} has {n} entries but names has {j}"));
            }
        }
        let mut seen: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
        for (i, name) in self.names.iter().enumerate() {
            if let Some(k) = seen.insert(name.as_str(), i) {
                return err(format!("joints {k} and {i} are both named {name:?} (joint names must be unique)"));
            }
            if name.is_empty() {
                return err(format!("joint {i} has an empty name"));
            }
            if name.trim() != name {
                return err(format!("joint {i} name {name:?} has leading or trailing whitespace"));
            }
            if name.chars().any(|c| c.is_control() || c == '{' || c == '}') {
                return err(format!("joint {i} name {name:?} contains a control character or brace"));
            }
        }
        // parents: each joint's parent precedes it, in depth-first (file) order.
        let mut stack: Vec<usize> = Vec::new();
        for (i, &p) in self.parents.iter().enumerate() {
            if p < -1 || p >= i as i32 {
                return err(format!(
                    "parents[{i}] = {p}: each parent must be -1 or an earlier joint"
                ));
            }
            if p == -1 {
                stack.clear();
            } else {
                let p = p as usize;
                while let Some(&top) = stack.last() {
                    if top == p {
                        break;
                    }
                    stack.pop();
                }
                if stack.last() != Some(&p) {
                    return err(format!(
                        "parents[{i}] = {p}: joints must be in depth-first order as in a BVH file \
                         (joint {p}'s subtree was already closed)"
                    ));
                }
            }
            stack.push(i);
        }
        for (i, ch) in self.channels.iter().enumerate() {
            if ch.len() > 6 {
                return err(format!("joint {i} has {} channels (at most 6)", ch.len()));
            }
            for (a, c) in ch.iter().enumerate() {
                if ch[..a].contains(c) {
                    return err(format!("joint {i} lists channel {} twice", c.name()));
                }
            }
        }
        for (i, o) in self.offsets.iter().enumerate() {
            if o.iter().any(|v| !v.is_finite()) {
                return err(format!("offsets[{i}] is not finite: {o:?}"));
            }
        }
        for (i, o) in self.end_sites.iter().enumerate() {
            if let Some(o) = o {
                if o.iter().any(|v| !v.is_finite()) {
                    return err(format!("end_sites[{i}] is not finite: {o:?}"));
                }
            }
        }
        if !(self.frame_time.is_finite() && self.frame_time > 0.0) {
            return err(format!("frame_time must be finite and > 0, got {}", self.frame_time));
        }
        let c = self.total_channels();
        match self.n_frames.checked_mul(c) {
            Some(n) if n == self.frames.len() => {}
            _ => {
                return err(format!(
                    "frames has {} values but {} frames x {} channels were declared",
                    self.frames.len(),
                    self.n_frames,
                    c
                ))
            }
        }
        if let Some(k) = self.frames.iter().position(|v| !v.is_finite()) {
            let (t, col) = (k.checked_div(c).unwrap_or(0), k.checked_rem(c).unwrap_or(0));
            return err(format!("frames[{t}, {col}] is not finite ({})", self.frames[k]));
        }
        Ok(())
    }
}

fn path_str(path: &Path) -> String {
    path.to_string_lossy().into_owned()
}

/// Reads and parses one file. Directories, missing and unreadable files are
/// `CoreError::Bvh` with line 0.
pub fn read_file(path: &Path) -> Result<RawBvh> {
    let file = path_str(path);
    parse(&read_bytes(path, &file)?, &file)
}

/// The bytes of a file; `file` names it in errors (line 0).
fn read_bytes(path: &Path, file: &str) -> Result<Vec<u8>> {
    let io_err = |message: String| CoreError::Bvh { file: file.to_string(), line: 0, message };
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => return Err(io_err("is a directory, not a BVH file".into())),
        Ok(_) => {}
        Err(e) => return Err(io_err(format!("cannot read file: {e}"))),
    }
    std::fs::read(path).map_err(|e| io_err(format!("cannot read file: {e}")))
}

/// Files per rayon job: one file is always worth a job (thousands of values),
/// except in a forked child, where the loop stays on the calling thread
/// (`crate::threads`: the pool's workers do not exist there).
pub(crate) fn files_per_job() -> usize {
    crate::threads::min_len(crate::threads::PAR_MIN_VALUES, 1)
}

/// Reads many files in parallel (rayon). On failure returns the error of the
/// first failing file in input order.
pub fn read_many<P: AsRef<Path> + Sync>(paths: &[P]) -> Result<Vec<RawBvh>> {
    let results: Vec<Result<RawBvh>> =
        paths.par_iter().with_min_len(files_per_job()).map(|p| read_file(p.as_ref())).collect();
    results.into_iter().collect()
}

/// Parses many in-memory files `(name, bytes)` in parallel; first error in
/// input order.
pub fn parse_many<N: AsRef<str> + Sync, B: AsRef<[u8]> + Sync>(items: &[(N, B)]) -> Result<Vec<RawBvh>> {
    let results: Vec<Result<RawBvh>> = items
        .par_iter()
        .with_min_len(files_per_job())
        .map(|(n, b)| parse(b.as_ref(), n.as_ref()))
        .collect();
    results.into_iter().collect()
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod motion_tests;
