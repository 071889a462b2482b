"""BVH files <-> :class:`~ninb.motion.Motion`.

The native parser (:mod:`ninb.io.raw`) reads channels as written; this module
turns them into a Motion and back:

- a joint's position channels, when present, *are* its translation (they
  override its OFFSET); for the root they become ``Motion.root_pos``;
- position channels of non-root joints that merely repeat the OFFSET are
  accepted and written back the same way; ones that move raise an error;
- a chain of single-child nodes above the translating joint (Bandai's moving
  ``joint_Root`` above ``Hips``) is composed into the Motion's root rather than
  dropped, and written back as identity nodes on save;
- Euler channels are intrinsic in the order written ("Zrotation Xrotation
  Yrotation" is R = Rz Rx Ry), in degrees. Saving writes the principal branch
  (middle angle in [-90, 90]) except where the loaded file used the other one
  (``Motion.bvh_euler_alt``), so a round trip reproduces every channel.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional, Sequence, Union

import numpy as np

from ..errors import BvhError, NinbError
from ..motion import BvhNode, Motion, Skeleton
from .raw import RawBvh, read_raw, read_raw_bytes, write_raw

__all__ = ["load_bvh", "load_bvh_bytes", "save_bvh", "motion_from_raw", "motion_to_raw"]

PathLike = Union[str, os.PathLike]
_AXES = {"X": 0, "Y": 1, "Z": 2}


def _rot_channels(chans: Sequence[str]) -> List[tuple]:
    return [(k, c[0].upper()) for k, c in enumerate(chans) if c.lower().endswith("rotation")]


def _pos_channels(chans: Sequence[str]) -> List[tuple]:
    return [(k, _AXES[c[0].upper()]) for k, c in enumerate(chans) if c.lower().endswith("position")]


def _euler_block_to_quat(block: np.ndarray, axes: str) -> np.ndarray:
    """(T, n) degrees in intrinsic order ``axes`` (1 to 3 letters) -> (T, 4)."""
    from ..rotations import axis_angle_to_quat, euler_to_quat, quat_mul

    t = block.shape[0]
    if len(axes) == 3 and len(set(axes)) == 3:
        return euler_to_quat(np.ascontiguousarray(block), axes)
    q = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (t, 1))
    for k, ax in enumerate(axes):
        aa = np.zeros((t, 3))
        aa[:, _AXES[ax]] = np.radians(block[:, k])
        q = quat_mul(q, axis_angle_to_quat(aa))
    return q


def _transform_chain(rots: List[np.ndarray], trans: List[np.ndarray]):
    """Compose [T(p0) R0] [T(p1) R1] ... -> (translation (T,3), rotation (T,4))."""
    from ..rotations import quat_mul, quat_to_matrix

    p = trans[0].copy()
    q = rots[0].copy()
    for r, t in zip(rots[1:], trans[1:]):
        p = p + np.einsum("tij,tj->ti", quat_to_matrix(np.ascontiguousarray(q)), t)
        q = quat_mul(q, r)
    return p, q


def motion_from_raw(raw: RawBvh, scale: float = 1.0, path: Optional[str] = None, name: str = "") -> Motion:
    """Build a Motion from parsed BVH channels; ``scale`` multiplies every length."""
    where = path or name or "<bvh>"
    if not (np.isfinite(scale) and scale > 0):
        raise NinbError(f"scale: expected a positive number, got {scale}")
    names, parents, chans = raw.names, np.asarray(raw.parents), raw.channels
    n_nodes = len(names)
    if (parents < 0).sum() != 1:
        raise BvhError("Motion supports exactly one ROOT hierarchy", where, 0)
    frames = np.asarray(raw.frames, dtype=np.float64)
    t = frames.shape[0]
    if t == 0:
        raise BvhError("the file has no frames", where, 0)
    starts = np.concatenate([[0], np.cumsum([len(c) for c in chans])])
    children = [[k for k in range(n_nodes) if parents[k] == j] for j in range(n_nodes)]

    def node_trans(j: int) -> np.ndarray:
        pc = _pos_channels(chans[j])
        out = np.tile(np.asarray(raw.offsets[j], dtype=np.float64), (t, 1))
        for k, ax in pc:
            out[:, ax] = frames[:, starts[j] + k]
        return out

    def node_rot(j: int) -> np.ndarray:
        rc = _rot_channels(chans[j])
        if not rc:
            return np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (t, 1))
        block = frames[:, [starts[j] + k for k, _ in rc]]
        return _euler_block_to_quat(block, "".join(a for _, a in rc))

    def moves(j: int) -> bool:
        pc = _pos_channels(chans[j])
        if not pc:
            return False
        off = np.asarray(raw.offsets[j], dtype=np.float64)
        vals = np.stack([frames[:, starts[j] + k] for k, _ in pc], 1)
        ref = off[[ax for _, ax in pc]]
        return bool(np.abs(vals - ref).max() > 1e-4 * max(1.0, np.abs(ref).max()))

    # find the joint that carries the translation: descend single-child chains
    root = 0
    while len(children[root]) == 1 and _pos_channels(chans[children[root][0]]) and moves(children[root][0]):
        root = children[root][0]
    chain = []
    j = root
    while j >= 0:
        chain.append(j)
        j = int(parents[j])
    chain = chain[::-1]  # BVH root ... translating joint

    keep = [j for j in range(n_nodes) if j == root or _descends(j, root, parents)]
    index = {j: k for k, j in enumerate(keep)}
    for j in keep[1:]:
        if moves(j):
            raise BvhError(
                f"joint {names[j]!r} has position channels that move; only the root may translate", where, 0
            )
    root_p, root_q = _transform_chain([node_rot(j) for j in chain], [node_trans(j) for j in chain])
    local = np.empty((t, len(keep), 4))
    local[:, 0] = root_q
    offsets = np.zeros((len(keep), 3))
    for j in keep[1:]:
        local[:, index[j]] = node_rot(j)
        pc = _pos_channels(chans[j])
        offsets[index[j]] = node_trans(j)[0] if pc else np.asarray(raw.offsets[j], dtype=np.float64)
    from ..rotations import quat_fix_continuity

    local = quat_fix_continuity(np.ascontiguousarray(local), axis=0)
    euler_alt = np.zeros((t, len(keep)), dtype=bool)
    for j in keep:
        rc = _rot_channels(chans[j])
        if len(rc) == 3 and len({a for _, a in rc}) == 3:
            mid = frames[:, starts[j] + rc[1][0]]
            euler_alt[:, index[j]] = np.abs((mid + 180.0) % 360.0 - 180.0) > 90.0
    sk = Skeleton(
        names=[names[j] for j in keep],
        parents=np.array([-1] + [index[int(parents[j])] for j in keep[1:]], dtype=np.int32),
        offsets=offsets * scale,
        end_sites=[None if raw.end_sites[j] is None else np.asarray(raw.end_sites[j]) * scale for j in keep],
        channels=[list(chans[j]) for j in keep],
        bvh_prefix=[BvhNode(names[j], np.asarray(raw.offsets[j], dtype=np.float64), list(chans[j])) for j in chain[:-1]],
        bvh_root_offset=np.asarray(raw.offsets[root], dtype=np.float64),
    )
    fps = 1.0 / raw.frame_time if raw.frame_time > 0 else 30.0
    units = "m" if abs(scale - 1.0) > 1e-12 else "file"
    return Motion(sk, local, root_p * scale, fps=fps, scale=scale, units=units, name=name,
                  bvh_euler_alt=euler_alt if euler_alt.any() else None)


def _descends(j: int, root: int, parents: np.ndarray) -> bool:
    while j >= 0:
        if j == root:
            return True
        j = int(parents[j])
    return False


def motion_to_raw(motion: Motion) -> RawBvh:
    """The BVH channels of a Motion, in the layout it was read with."""
    from ..rotations import quat_to_euler

    sk = motion.skeleton
    t = motion.n_frames
    s = motion.scale
    alt = motion.bvh_euler_alt
    if alt is not None and np.shape(alt) != (t, sk.n_joints):
        alt = None
    names, parents, offsets, chans, ends, cols = [], [], [], [], [], []
    prefix_shift = np.zeros(3)
    for k, node in enumerate(sk.bvh_prefix):
        names.append(node.name)
        parents.append(k - 1)
        offsets.append(np.asarray(node.offset, dtype=np.float64))
        chans.append(list(node.channels))
        ends.append(None)
        block = np.zeros((t, len(node.channels)))
        for c, ax in _pos_channels(node.channels):
            block[:, c] = node.offset[ax]
        prefix_shift = prefix_shift + node.offset  # identity rotation: offsets just add up
        cols.append(block)
    base = len(sk.bvh_prefix)
    for j in range(sk.n_joints):
        names.append(sk.names[j])
        parents.append(base - 1 if j == 0 else base + int(sk.parents[j]))
        ch = sk.channels[j]
        chans.append(list(ch))
        ends.append(None if sk.end_sites[j] is None else np.asarray(sk.end_sites[j]) / s)
        block = np.zeros((t, len(ch)))
        if j == 0:
            trans = motion.root_pos / s - prefix_shift
            off = sk.bvh_root_offset if sk.bvh_root_offset is not None else trans[0]
            pcs = _pos_channels(ch)
            if not pcs and not sk.bvh_prefix:
                off = trans[0]
            offsets.append(np.asarray(off, dtype=np.float64))
            for c, ax in pcs:
                block[:, c] = trans[:, ax]
        else:
            offsets.append(sk.offsets[j] / s)
            for c, ax in _pos_channels(ch):
                block[:, c] = sk.offsets[j, ax] / s
        rc = _rot_channels(ch)
        if rc:
            axes = "".join(a for _, a in rc)
            q = np.ascontiguousarray(motion.local_rot[:, j])
            if len(axes) == 3 and len(set(axes)) == 3:
                ang = quat_to_euler(q, axes)
                if alt is not None and alt[:, j].any():
                    # the same rotation on the file's branch: (a + 180, 180 - b, c + 180)
                    a = alt[:, j]
                    other = np.stack([ang[a, 0] + 180.0, 180.0 - ang[a, 1], ang[a, 2] + 180.0], axis=1)
                    ang[a] = (other + 180.0) % 360.0 - 180.0
                for (c, _), a in zip(rc, ang.T):
                    block[:, c] = a
            else:
                raise NinbError(
                    f"joint {sk.names[j]!r}: saving a joint with {len(axes)} rotation channels is not supported"
                )
        cols.append(block)
    frames = np.concatenate(cols, axis=1) if cols else np.zeros((t, 0))
    return RawBvh(
        names=names,
        parents=np.asarray(parents, dtype=np.int32),
        offsets=np.asarray(offsets, dtype=np.float64).reshape(-1, 3),
        channels=chans,
        end_sites=[None if e is None else tuple(float(x) for x in e) for e in ends],
        frame_time=1.0 / motion.fps,
        frames=np.ascontiguousarray(frames),
    )


def load_bvh(path: PathLike, scale: float = 1.0) -> Motion:
    """Read a BVH file into a :class:`Motion`; every length is multiplied by ``scale``
    (use 0.01 for centimetre files such as the Bandai-Namco data)."""
    p = os.fspath(path)
    raw = read_raw(p)
    return motion_from_raw(raw, scale=scale, path=p, name=Path(p).stem)


def load_bvh_bytes(data: bytes, name: str, scale: float = 1.0) -> Motion:
    """Like :func:`load_bvh` for in-memory file contents (a tar member, say)."""
    raw = read_raw_bytes(data, name)
    return motion_from_raw(raw, scale=scale, path=name, name=Path(name).stem)


def save_bvh(motion: Motion, path: PathLike, overwrite: bool = False) -> None:
    """Write ``motion`` as BVH in the channel layout and units it was read with.

    Raises :class:`~ninb.errors.BvhError` if ``path`` exists and ``overwrite`` is False.
    """
    write_raw(motion_to_raw(motion), os.fspath(path), overwrite=overwrite)
