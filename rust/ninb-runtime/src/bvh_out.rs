//! A sampled motion -> the BVH channels of the model's skeleton (`ninb.io.bvh.motion_to_raw`),
//! written by `ninb_core::bvh`.

use crate::error::{Result, RuntimeError};
use crate::manifest::Skeleton;
use crate::Motion;
use ninb_core::bvh::{Channel, RawBvh};
use ninb_core::rotation::{quat_to_euler, EulerOrder};

fn channels(names: &[String], joint: &str) -> Result<Vec<Channel>> {
    names
        .iter()
        .map(|c| {
            Channel::from_name(c.as_bytes())
                .ok_or_else(|| RuntimeError::Model(format!("manifest: joint {joint:?} has an unknown channel {c:?}")))
        })
        .collect()
}

/// The BVH of `motion` (lengths divided by its `file_scale`, the units the keys came in).
pub fn motion_to_raw(sk: &Skeleton, motion: &Motion) -> Result<RawBvh> {
    let (t, nj, s) = (motion.n_frames(), sk.n_joints(), motion.file_scale);
    let mut names = Vec::new();
    let mut parents = Vec::new();
    let mut offsets = Vec::new();
    let mut chans = Vec::new();
    let mut ends = Vec::new();
    let mut cols: Vec<Vec<f64>> = Vec::new(); // per node, t x channels
    let mut prefix_shift = [0.0; 3];
    for (k, node) in sk.bvh_prefix.iter().enumerate() {
        let ch = channels(&node.channels, &node.name)?;
        names.push(node.name.clone());
        parents.push(k as i32 - 1);
        offsets.push(node.offset);
        let mut block = vec![0.0; t * ch.len()];
        for (c, chan) in ch.iter().enumerate() {
            if chan.is_position() {
                for f in 0..t {
                    block[f * ch.len() + c] = node.offset[chan.axis()];
                }
            }
        }
        for a in 0..3 {
            prefix_shift[a] += node.offset[a];
        }
        chans.push(ch);
        ends.push(None);
        cols.push(block);
    }
    let base = sk.bvh_prefix.len() as i32;
    for j in 0..nj {
        let ch = channels(&sk.channels[j], &sk.names[j])?;
        names.push(sk.names[j].clone());
        parents.push(if j == 0 { base - 1 } else { base + sk.parents[j] as i32 });
        ends.push(sk.end_sites[j].map(|e| e.map(|x| x / s)));
        let w = ch.len();
        let mut block = vec![0.0; t * w];
        let trans: Vec<[f64; 3]> =
            motion.root_pos.iter().map(|p| std::array::from_fn(|a| p[a] / s - prefix_shift[a])).collect();
        let has_pos = ch.iter().any(|c| c.is_position());
        if j == 0 {
            let mut off = sk.bvh_root_offset.unwrap_or(trans[0]);
            if !has_pos && sk.bvh_prefix.is_empty() {
                off = trans[0];
            }
            offsets.push(off);
        } else {
            offsets.push(sk.offsets[j].map(|x| x / s));
        }
        let rot: Vec<(usize, usize)> =
            ch.iter().enumerate().filter(|(_, c)| c.is_rotation()).map(|(k, c)| (k, c.axis())).collect();
        let order = match rot[..] {
            [] => None,
            [(_, a), (_, b), (_, c)] => Some(EulerOrder::from_axes([a, b, c]).ok_or_else(|| {
                RuntimeError::Model(format!("joint {:?}: rotation channels on repeated axes", sk.names[j]))
            })?),
            _ => {
                return Err(RuntimeError::Model(format!(
                    "joint {:?}: saving a joint with {} rotation channels is not supported",
                    sk.names[j],
                    rot.len()
                )))
            }
        };
        for f in 0..t {
            let row = &mut block[f * w..(f + 1) * w];
            for (c, chan) in ch.iter().enumerate() {
                if chan.is_position() {
                    row[c] = if j == 0 { trans[f][chan.axis()] } else { sk.offsets[j][chan.axis()] / s };
                }
            }
            if let Some(order) = order {
                let e = quat_to_euler(&motion.local_rot[f * nj + j], order);
                for (i, &(c, _)) in rot.iter().enumerate() {
                    row[c] = e[i];
                }
            }
        }
        chans.push(ch);
        cols.push(block);
    }
    let width: usize = chans.iter().map(Vec::len).sum();
    let mut frames = vec![0.0; t * width];
    for f in 0..t {
        let mut at = f * width;
        for (block, ch) in cols.iter().zip(&chans) {
            let w = ch.len();
            frames[at..at + w].copy_from_slice(&block[f * w..(f + 1) * w]);
            at += w;
        }
    }
    Ok(RawBvh { names, parents, offsets, channels: chans, end_sites: ends, frame_time: 1.0 / motion.fps, n_frames: t, frames })
}
