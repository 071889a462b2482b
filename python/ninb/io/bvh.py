"""BVH files <-> :class:`~ninb.motion.Motion`.

Loading is one native call (``ninb._native.bvh_motion`` and ``bvh_motion_many``): the Rust core parses
the file and builds the Motion's arrays (its semantics are documented in
``rust/ninb-core/src/bvh/motion.rs``); this module only wraps them:

- a joint's position channels, when present, *are* its translation (they
  override its OFFSET); for the root they become ``Motion.root_pos``;
- position channels of non-root joints that merely repeat the OFFSET are
  accepted and written back the same way; ones that move raise an error;
- a chain of single-child nodes above the translating joint (Bandai's moving
  ``joint_Root`` above ``Hips``) is composed into the Motion's root rather than
  dropped, and written back as identity nodes on save;
- Euler channels are intrinsic in the order written ("Zrotation Xrotation
  Yrotation" is R = Rz Rx Ry), in degrees; quaternions are sign-continuous in
  time. Saving writes the principal branch (middle angle in [-90, 90]) except
  where the loaded file used the other one (``Motion.bvh_euler_alt``), so a
  round trip reproduces every channel.
"""

from __future__ import annotations

import numbers
import os
from pathlib import Path
from typing import Any, Callable, List, Optional, Sequence, Union

import numpy as np

from .. import _native
from ..errors import BvhError, NinbError, NinbValueError, RigHierarchyError
from ..motion import BvhNode, Motion, Skeleton
from ..skeleton import roots_problem
from .raw import RawBvh, read_raw, read_raw_bytes, write_raw

__all__ = ["load_bvh", "load_bvh_bytes", "load_bvh_many", "save_bvh", "motion_from_raw", "motion_to_raw"]

PathLike = Union[str, os.PathLike]
_AXES = {"X": 0, "Y": 1, "Z": 2}


#: The one default of every loader and of the CLI's --scale: file units are read as metres.
#: Nothing is guessed here (the loader has no model to compare with); InBetweener checks the
#: bone lengths against its skeleton and names the scale to use when they disagree.
DEFAULT_SCALE = 1.0

def _rot_channels(chans: Sequence[str]) -> List[tuple]:
    return [(k, c[0].upper()) for k, c in enumerate(chans) if c.lower().endswith("rotation")]


def _pos_channels(chans: Sequence[str]) -> List[tuple]:
    return [(k, _AXES[c[0].upper()]) for k, c in enumerate(chans) if c.lower().endswith("position")]


def _wrap(m: Any, name: str) -> Motion:
    """The Motion of a native ``BvhMotion`` (arrays are used as they are)."""
    sk = Skeleton(
        names=m.names,
        parents=m.parents,
        offsets=m.offsets,
        end_sites=m.end_sites,
        channels=m.channels,
        bvh_prefix=[BvhNode(n, off, ch) for n, off, ch in m.prefix],
        bvh_root_offset=m.root_offset,
    )
    units = "m" if abs(m.scale - 1.0) > 1e-12 else "file"
    return Motion(sk, m.local_rot, m.root_pos, fps=m.fps, scale=m.scale, units=units, name=name,
                  bvh_euler_alt=m.euler_alt)


def _one_rig(load: Callable[[], Any], hierarchy: Callable[[str], RawBvh]) -> Any:
    """``load()``; where it fails on a file whose hierarchy has more than one ROOT (the Motion
    builder takes one), the :class:`RigHierarchyError` naming the roots instead. ``hierarchy``
    reads the failing file's :class:`RawBvh` (by its path) to name them."""
    try:
        return load()
    except BvhError as e:
        try:
            raw = hierarchy(e.path)
        except NinbError:
            raise e from None  # not readable as a hierarchy either: the loader's error stands
        problem = roots_problem(raw.names, raw.parents)
        if problem is None:
            raise
        raise RigHierarchyError(problem, e.path, e.line) from None


def motion_from_raw(raw: RawBvh, scale: float = DEFAULT_SCALE, path: Optional[str] = None, name: str = "") -> Motion:
    """Build a Motion from parsed BVH channels; ``scale`` multiplies every length.

    Errors name ``path`` (or ``name``); they carry no line number, since ``raw``
    no longer knows where its values were in a file. A hierarchy of more than one root is a
    :class:`~ninb.errors.RigHierarchyError` naming them.
    """
    where = path or name or "<bvh>"
    return _one_rig(lambda: _wrap(_native.bvh_motion_from_raw(raw._for_native(), _scale(scale), file=where), name),
                    lambda _: raw)


def _scale(scale: float) -> float:
    """A float for the native call, which rejects zero, negative and NaN scales."""
    if not isinstance(scale, numbers.Real):
        raise NinbValueError(f"scale: expected a positive number, got {scale!r}")
    return float(scale)


def motion_to_raw(motion: Motion) -> RawBvh:
    """The BVH channels of a Motion, in the layout it was read with."""
    from ..rotations import quat_to_euler

    sk = motion.skeleton
    t = motion.n_frames
    s = motion.scale
    alt = motion.bvh_euler_alt
    if alt is not None and np.shape(alt) != (t, sk.n_joints):
        alt = None
    names: List[str] = []
    parents: List[int] = []
    offsets: List[np.ndarray] = []
    chans: List[List[str]] = []
    ends: List[Optional[np.ndarray]] = []
    cols: List[np.ndarray] = []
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
        end_sites=[None if e is None else (float(e[0]), float(e[1]), float(e[2])) for e in ends],
        frame_time=1.0 / motion.fps,
        frames=np.ascontiguousarray(frames),
    )


def load_bvh(path: PathLike, scale: float = DEFAULT_SCALE) -> Motion:
    """Read a BVH file into a :class:`Motion`; every length is multiplied by ``scale``
    (use 0.01 for centimetre files such as the Bandai-Namco data).

    Raises :class:`~ninb.errors.BvhError` naming the file (and the line, where
    the problem has one); for a file whose hierarchy has more than one ROOT, the
    :class:`~ninb.errors.RigHierarchyError` (a BvhError and a KeyframeError) naming the roots."""
    p = os.fspath(path)
    return _one_rig(lambda: _wrap(_native.bvh_motion(p, _scale(scale)), Path(p).stem), read_raw)


def load_bvh_bytes(data: bytes, name: str, scale: float = DEFAULT_SCALE) -> Motion:
    """Like :func:`load_bvh` for in-memory file contents (a tar member, say)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    return _one_rig(lambda: _wrap(_native.bvh_motion(data, _scale(scale), name=name), Path(name).stem),
                    lambda _: read_raw_bytes(data, name))


def load_bvh_many(paths: Sequence[PathLike], scale: float = DEFAULT_SCALE, threads: Optional[int] = None) -> List[Motion]:
    """:func:`load_bvh` for many files, parsed in parallel by native threads with
    the GIL released: on ``threads`` threads (at most one per file), or on all cores
    (``RAYON_NUM_THREADS``) when ``None``, one thread in a forked child. Returns the Motions in input order; if any file fails, raises
    the :class:`~ninb.errors.BvhError` of the first failing one in input order."""
    ps = [os.fspath(p) for p in paths]
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise NinbValueError(f"threads: expected a positive int or None, got {threads!r}")
    loaded = _one_rig(lambda: _native.bvh_motion_many(ps, _scale(scale), threads=threads), read_raw)
    return [_wrap(m, Path(p).stem) for p, m in zip(ps, loaded)]


def save_bvh(motion: Motion, path: PathLike, overwrite: bool = False) -> None:
    """Write ``motion`` as BVH in the channel layout and units it was read with.

    Raises :class:`~ninb.errors.BvhError` if ``path`` exists and ``overwrite`` is False.
    """
    write_raw(motion_to_raw(motion), os.fspath(path), overwrite=overwrite)
