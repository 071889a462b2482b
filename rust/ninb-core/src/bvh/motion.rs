//! A parsed BVH -> the arrays of a `ninb.Motion`, in one pass over the frames.
//!
//! Semantics (the Python `Motion` documents the same):
//! - a node's translation is its OFFSET with any position channel replacing
//!   the matching component; its rotation is the product of its rotation
//!   channels in the order written (intrinsic, degrees): "Zrotation Xrotation
//!   Yrotation" is `Rz Rx Ry`;
//! - the Motion's root is the first node, descended through single-child
//!   nodes whose position channels move (Bandai's `joint_Root` -> `Hips`); the
//!   nodes above it are composed into the root's rotation and translation and
//!   kept as [`PrefixNode`]s so saving can write them back;
//! - joints below the root may repeat their OFFSET in position channels, but
//!   not move them;
//! - quaternions are xyzw, each joint's sign-continuous along time (the first
//!   frame keeps the sign of the channel product; a later frame flips whenever
//!   its dot product with the previous frame is negative);
//! - `scale` multiplies every length; the file's own OFFSETs of the root and
//!   the prefix stay in file units (they are written back as read).

use super::parse::{parse_with_lines, SourceLines};
use super::{files_per_job, path_str, read_bytes, Channel, RawBvh};
use crate::error::{CoreError, Result};
use crate::rotation::EulerOrder;
use glam::{DQuat, DVec3, EulerRot};
use rayon::prelude::*;
use std::path::Path;

/// A node above the Motion's root, folded into it (as written in the file).
#[derive(Clone, Debug, PartialEq)]
pub struct PrefixNode {
    pub name: String,
    pub offset: [f64; 3],
    pub channels: Vec<Channel>,
}

/// The arrays of a Motion built from one BVH file.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhMotion {
    /// The root and its descendants, in file order.
    pub names: Vec<String>,
    /// `-1` for the root, else an earlier joint.
    pub parents: Vec<i32>,
    /// Bone offsets times `scale`; the root's is zero (its placement is `root_pos`).
    pub offsets: Vec<[f64; 3]>,
    /// End Site offsets times `scale`.
    pub end_sites: Vec<Option<[f64; 3]>>,
    /// Each joint's channels as written (kept for saving).
    pub channels: Vec<Vec<Channel>>,
    /// The nodes above the root, outermost first.
    pub prefix: Vec<PrefixNode>,
    /// The root's OFFSET as written (file units).
    pub root_offset: [f64; 3],
    pub n_frames: usize,
    /// `n_frames x n_joints x 4`, xyzw.
    pub local_rot: Vec<f64>,
    /// `n_frames x 3`, times `scale`.
    pub root_pos: Vec<f64>,
    /// `n_frames x n_joints`: the file wrote this frame's Euler angles on the
    /// non-principal branch (middle angle beyond +-90 degrees); `None` when no
    /// frame did.
    pub euler_alt: Option<Vec<bool>>,
    /// `1 / frame_time`.
    pub fps: f64,
    pub scale: f64,
}

/// Columns of one node's channels in a motion row: `(column, axis)`.
struct Cols {
    pos: Vec<(usize, usize)>,
    rot: Vec<(usize, usize)>,
    /// `Some` when the node has three rotation channels (on distinct axes).
    euler: Option<EulerRot>,
}

impl Cols {
    fn new(start: usize, chans: &[Channel]) -> Cols {
        let mut pos = Vec::new();
        let mut rot = Vec::new();
        for (k, c) in chans.iter().enumerate() {
            if c.is_position() {
                pos.push((start + k, c.axis()));
            } else {
                rot.push((start + k, c.axis()));
            }
        }
        let euler = match rot[..] {
            [(_, a), (_, b), (_, c)] => EulerOrder::from_axes([a, b, c]).map(|o| o.0),
            _ => None,
        };
        Cols { pos, rot, euler }
    }

    #[inline]
    fn rotation(&self, row: &[f64]) -> DQuat {
        if let Some(order) = self.euler {
            let [a, b, c] = [self.rot[0].0, self.rot[1].0, self.rot[2].0].map(|k| row[k].to_radians());
            return DQuat::from_euler(order, a, b, c);
        }
        self.rot.iter().fold(DQuat::IDENTITY, |q, &(k, axis)| {
            let a = row[k].to_radians();
            q * match axis {
                0 => DQuat::from_rotation_x(a),
                1 => DQuat::from_rotation_y(a),
                _ => DQuat::from_rotation_z(a),
            }
        })
    }

    #[inline]
    fn translation(&self, row: &[f64], offset: &[f64; 3]) -> DVec3 {
        let mut t = *offset;
        for &(k, axis) in &self.pos {
            t[axis] = row[k];
        }
        DVec3::from_array(t)
    }

    /// Whether the position channels differ from the OFFSET in any frame
    /// (beyond the 6 significant digits a BVH writer keeps).
    fn moves(&self, raw: &RawBvh, offset: &[f64; 3]) -> bool {
        if self.pos.is_empty() {
            return false;
        }
        let reference = self.pos.iter().fold(1.0f64, |m, &(_, a)| m.max(offset[a].abs()));
        rows(raw).any(|row| {
            self.pos.iter().any(|&(k, a)| (row[k] - offset[a]).abs() > 1e-4 * reference)
        })
    }
}

/// The motion rows of `raw` (also when a file has no channels at all).
fn rows(raw: &RawBvh) -> impl Iterator<Item = &[f64]> {
    let width = raw.total_channels();
    (0..raw.n_frames).map(move |t| &raw.frames[t * width..(t + 1) * width])
}

/// Builds the Motion arrays of `raw`; `file` names it in errors and `lines`
/// (from [`parse_with_lines`]) gives them line numbers. Without `lines`, `raw`
/// did not come from the parser and is validated first.
pub fn build_motion(raw: &RawBvh, scale: f64, file: &str, lines: Option<&SourceLines>) -> Result<BvhMotion> {
    check_scale(scale)?;
    if lines.is_none() {
        raw.validate(file)?;
    }
    let line_of = |j: usize| lines.and_then(|l| l.joints.get(j).copied()).unwrap_or(0);
    let err = |line: usize, message: String| CoreError::Bvh { file: file.to_string(), line, message };
    let n = raw.n_joints();
    if let Some(second) = raw.parents.iter().enumerate().skip(1).find(|(_, &p)| p < 0).map(|(j, _)| j) {
        return Err(err(line_of(second), "Motion supports exactly one ROOT hierarchy".into()));
    }
    let t_len = raw.n_frames;
    if t_len == 0 {
        return Err(err(lines.map_or(0, |l| l.frames), "the file has no frames".into()));
    }
    let width = raw.total_channels();
    let starts = raw.channel_offsets();
    let cols: Vec<Cols> = (0..n).map(|j| Cols::new(starts[j], &raw.channels[j])).collect();
    let mut n_children = vec![0usize; n];
    for &p in &raw.parents[1..] {
        n_children[p as usize] += 1;
    }

    // The root: descend single-child chains whose position channels move.
    let mut root = 0;
    while n_children[root] == 1 {
        let child = root + 1; // depth-first order: an only child follows its parent
        if cols[child].moves(raw, &raw.offsets[child]) {
            root = child;
        } else {
            break;
        }
    }
    let chain: Vec<usize> = (0..=root).collect();
    let mut keep = vec![root];
    let mut below = vec![false; n];
    below[root] = true;
    for j in root + 1..n {
        if below[raw.parents[j] as usize] {
            below[j] = true;
            keep.push(j);
        }
    }
    for &j in &keep[1..] {
        if cols[j].moves(raw, &raw.offsets[j]) {
            return Err(err(
                line_of(j),
                format!("joint '{}' has position channels that move; only the root may translate", raw.names[j]),
            ));
        }
    }
    let mut index = vec![usize::MAX; n];
    for (k, &j) in keep.iter().enumerate() {
        index[j] = k;
    }
    let nj = keep.len();
    let first = &raw.frames[..width];
    let offsets: Vec<[f64; 3]> = keep
        .iter()
        .enumerate()
        .map(|(k, &j)| if k == 0 { [0.0; 3] } else { (cols[j].translation(first, &raw.offsets[j]) * scale).to_array() })
        .collect();

    let mut local_rot = vec![0.0; t_len * nj * 4];
    let mut root_pos = vec![0.0; t_len * 3];
    let mut alt = vec![false; t_len * nj];
    let mut prev = vec![DQuat::IDENTITY; nj];
    let mut sign = vec![1.0f64; nj];
    for (t, row) in rows(raw).enumerate() {
        let (mut p, mut q) = (cols[0].translation(row, &raw.offsets[0]), cols[0].rotation(row));
        for &j in &chain[1..] {
            p += q * cols[j].translation(row, &raw.offsets[j]);
            q *= cols[j].rotation(row);
        }
        root_pos[t * 3..t * 3 + 3].copy_from_slice(&(p * scale).to_array());
        for (k, &j) in keep.iter().enumerate() {
            let r = if k == 0 { q } else { cols[j].rotation(row) };
            if t > 0 && r.dot(prev[k]) < 0.0 {
                sign[k] = -sign[k];
            }
            prev[k] = r;
            let o = (t * nj + k) * 4;
            local_rot[o..o + 4].copy_from_slice(&(r * sign[k]).to_array());
            if cols[j].euler.is_some() {
                let mid = row[cols[j].rot[1].0];
                alt[t * nj + k] = ((mid + 180.0).rem_euclid(360.0) - 180.0).abs() > 90.0;
            }
        }
    }
    Ok(BvhMotion {
        names: keep.iter().map(|&j| raw.names[j].clone()).collect(),
        parents: keep.iter().map(|&j| if j == root { -1 } else { index[raw.parents[j] as usize] as i32 }).collect(),
        offsets,
        end_sites: keep.iter().map(|&j| raw.end_sites[j].map(|e| e.map(|v| v * scale))).collect(),
        channels: keep.iter().map(|&j| raw.channels[j].clone()).collect(),
        prefix: chain[..root]
            .iter()
            .map(|&j| PrefixNode { name: raw.names[j].clone(), offset: raw.offsets[j], channels: raw.channels[j].clone() })
            .collect(),
        root_offset: raw.offsets[root],
        n_frames: t_len,
        local_rot,
        root_pos,
        euler_alt: if alt.contains(&true) { Some(alt) } else { None },
        fps: 1.0 / raw.frame_time, // > 0: the parser and validate refuse anything else
        scale,
    })
}

fn check_scale(scale: f64) -> Result<()> {
    if scale.is_finite() && scale > 0.0 {
        Ok(())
    } else {
        Err(CoreError::Value("scale".into(), format!("expected a positive number, got {scale}")))
    }
}

/// Parses BVH bytes and builds the Motion arrays; `file` names it in errors.
pub fn load_bytes(data: &[u8], file: &str, scale: f64) -> Result<BvhMotion> {
    check_scale(scale)?; // a bad argument before a bad file
    let (raw, lines) = parse_with_lines(data, file)?;
    build_motion(&raw, scale, file, Some(&lines))
}

/// Reads one file and builds the Motion arrays.
pub fn load_file(path: &Path, scale: f64) -> Result<BvhMotion> {
    check_scale(scale)?;
    let file = path_str(path);
    load_bytes(&read_bytes(path, &file)?, &file, scale)
}

/// [`load_file`] for many files in parallel: on rayon's global pool (serially
/// in a forked child, see `crate::threads`), or on a new pool of `threads`
/// threads. On failure, the error of the first
/// failing file in input order.
pub fn load_many<P: AsRef<Path> + Sync>(paths: &[P], scale: f64, threads: Option<usize>) -> Result<Vec<BvhMotion>> {
    check_scale(scale)?;
    // collected in full, then the first error in input order (rayon's own
    // Result collection would return whichever error it met first)
    let run = |per_job: usize| -> Result<Vec<BvhMotion>> {
        let all: Vec<Result<BvhMotion>> =
            paths.par_iter().with_min_len(per_job).map(|p| load_file(p.as_ref(), scale)).collect();
        all.into_iter().collect()
    };
    match threads {
        None => run(files_per_job()),
        Some(0) => Err(CoreError::Value("threads".into(), "expected at least 1 (or None for the default)".into())),
        Some(k) => rayon::ThreadPoolBuilder::new()
            .num_threads(k.min(paths.len().max(1))) // never more threads than files
            .build()
            .map_err(|e| CoreError::Value("threads".into(), format!("cannot start {k} threads: {e}")))?
            .install(|| run(1)), // a pool of its own: safe in a forked child too
    }
}
