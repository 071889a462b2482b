"""Forward kinematics, the SLERP reference motion and keyframe weights (native).

Conventions: quaternions ``(x, y, z, w)``; matrices act on column vectors.
Parents are topologically ordered (``parents[j] < j``, ``-1`` for roots).
With ``L[j] = R(q[j] / |q[j]|)``::

    G[j] = G[p] @ L[j]            P[j] = P[p] + G[p] @ offset[j]
    root (p == -1): G[j] = L[j],  P[j] = root_pos + offset[j]

The global rotation is returned as the unit quaternion
``Qg[j] = Qg[p] * (q[j] / |q[j]|)``. This FK is not differentiable: gradients
go through the torch FK, :func:`ninb.ops.fk_torch`.

All functions run natively with the GIL released (rayon over the flattened
batch). Input rules: float32/float64 numpy arrays (output dtype follows the
main input; companion float arrays are cast to it), non-contiguous input is
copied, wrong shapes raise :class:`ninb.errors.ShapeError` naming the argument
and the expected shape, NaN/inf and bad values (parents, keyframe indices)
raise :class:`ninb.errors.NinbValueError`.
"""

from __future__ import annotations

from typing import Any, Tuple

import numpy as np

from . import _native
from .errors import NinbValueError, ShapeError
from ._checks import FloatArray, _fmt, as_float_array, check_finite

__all__ = [
    "forward_kinematics",
    "slerp_reference",
    "slerp_reference_batched",
    "slerp_reference_masked",
    "keyframe_weights",
    "validate_parents",
]


def validate_parents(parents: Any, n_joints: int | None = None) -> np.ndarray:
    """Returns ``parents`` as an int64 (J,) array after checking it.

    Raises ShapeError for a wrong shape/dtype and NinbValueError unless every
    ``parents[j]`` is ``-1`` or in ``[0, j)``.
    """
    if hasattr(parents, "detach"):
        parents = parents.detach().cpu().numpy()
    p = np.asarray(parents)
    if p.ndim != 1 or (n_joints is not None and p.shape[0] != n_joints):
        want = f"({n_joints},)" if n_joints is not None else "(J,)"
        raise ShapeError(f"parents: expected shape {want}, got {_fmt(p.shape)}")
    if p.size and not np.issubdtype(p.dtype, np.integer):
        raise ShapeError(f"parents: expected an integer array, got dtype {p.dtype}")
    p = p.astype(np.int64)
    j = np.arange(p.shape[0])
    bad = ~((p == -1) | ((p >= 0) & (p < j)))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise NinbValueError(f"parents: parents[{k}] = {int(p[k])}: must be -1 or in [0, {k}) (topological order)")
    return p


def forward_kinematics(local_rot: Any, root_pos: Any, offsets: Any, parents: Any) -> Tuple[FloatArray, FloatArray]:
    """Global joint positions and rotations from local rotations.

    Args:
        local_rot: (..., J, 4) local quaternions (xyzw; need not be unit).
        root_pos: (..., 3) root translation (cast to ``local_rot``'s dtype).
        offsets: (J, 3) bone offsets in the parent frame.
        parents: (J,) ints, topologically ordered, ``-1`` for roots.

    Returns:
        ``(global_pos (..., J, 3), global_rot (..., J, 4))``, dtype of ``local_rot``.
    """
    lr = as_float_array(local_rot, "local_rot")
    if lr.ndim < 2 or lr.shape[-1] != 4:
        raise ShapeError(f"local_rot: expected shape (..., J, 4), got {_fmt(lr.shape)}")
    j = lr.shape[-2]
    lead = lr.shape[:-2]
    rp = as_float_array(root_pos, "root_pos", dtype=lr.dtype)
    if rp.shape != lead + (3,):
        raise ShapeError(f"root_pos: expected shape {_fmt(lead + (3,))}, got {_fmt(rp.shape)}")
    off = as_float_array(offsets, "offsets", dtype=np.dtype(np.float64))
    if off.shape != (j, 3):
        raise ShapeError(f"offsets: expected shape ({j}, 3), got {_fmt(off.shape)}")
    par = validate_parents(parents, j)
    return _native.fk_forward(lr, rp, off, par.tolist())


def _key_frames(key_frames: Any) -> np.ndarray:
    if hasattr(key_frames, "detach"):
        key_frames = key_frames.detach().cpu().numpy()
    kf = np.asarray(key_frames)
    if kf.dtype == np.bool_ or (kf.size and not np.issubdtype(kf.dtype, np.integer)):
        raise ShapeError(f"key_frames: expected integer frame indices, got dtype {kf.dtype}")
    return kf.astype(np.int64)


def _check_length(length: Any) -> int:
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or int(length) < 1:
        raise NinbValueError(f"length: expected a positive int, got {length!r}")
    return int(length)


def slerp_reference(key_frames: Any, key_rot: Any, key_root: Any, length: int) -> Tuple[FloatArray, FloatArray]:
    """The SLERP reference motion through keyframes.

    Args:
        key_frames: (K,) strictly increasing frame indices in ``[0, length)``, K >= 1.
        key_rot: (K, J, 4) keyframe quaternions (normalised internally).
        key_root: (K, 3) keyframe root positions (cast to ``key_rot``'s dtype).
        length: number of output frames T.

    Returns:
        ``(rot (T, J, 4), root (T, 3))``: per joint, the shortest-path slerp
        between the two neighbouring keyframes (matches scipy ``Slerp``);
        the root is linear; frames before the first / after the last
        keyframe hold that keyframe (constant extrapolation).
    """
    length = _check_length(length)
    kf = _key_frames(key_frames)
    kr = as_float_array(key_rot, "key_rot")
    if kf.ndim != 1:
        raise ShapeError(f"key_frames: expected shape (K,), got {_fmt(kf.shape)}")
    k = kf.shape[0]
    if kr.ndim != 3 or kr.shape[0] != k or kr.shape[2] != 4:
        raise ShapeError(f"key_rot: expected shape ({k}, J, 4), got {_fmt(kr.shape)}")
    kt = as_float_array(key_root, "key_root", dtype=kr.dtype)
    if kt.shape != (k, 3):
        raise ShapeError(f"key_root: expected shape ({k}, 3), got {_fmt(kt.shape)}")
    rot, root = _native.slerp_reference(kf[None].tolist(), kr[None], kt[None], length)
    return rot[0], root[0]


def slerp_reference_batched(key_frames: Any, key_rot: Any, key_root: Any, length: int) -> Tuple[FloatArray, FloatArray]:
    """:func:`slerp_reference` for B keyframe sets of the same K at once.

    ``key_frames`` is (K,) (shared) or (B, K); ``key_rot`` (B, K, J, 4);
    ``key_root`` (B, K, 3). Returns ``(rot (B, T, J, 4), root (B, T, 3))``.
    """
    length = _check_length(length)
    kf = _key_frames(key_frames)
    kr = as_float_array(key_rot, "key_rot")
    if kr.ndim != 4 or kr.shape[3] != 4:
        raise ShapeError(f"key_rot: expected shape (B, K, J, 4), got {_fmt(kr.shape)}")
    b, k = kr.shape[:2]
    if kf.ndim == 1:
        kf = np.broadcast_to(kf, (b, kf.shape[0]))
    if kf.shape != (b, k):
        raise ShapeError(f"key_frames: expected shape ({k},) or ({b}, {k}), got {_fmt(kf.shape)}")
    kt = as_float_array(key_root, "key_root", dtype=kr.dtype)
    if kt.shape != (b, k, 3):
        raise ShapeError(f"key_root: expected shape ({b}, {k}, 3), got {_fmt(kt.shape)}")
    return _native.slerp_reference(kf.tolist(), kr, kt, length)


def slerp_reference_masked(key_rot: Any, key_root: Any, mask: Any) -> Tuple[FloatArray, FloatArray]:
    """:func:`slerp_reference` for B windows whose keyframes are given by a mask.

    Args:
        key_rot: (B, T, J, 4) keyframe quaternions (values at non-keyframes are ignored).
        key_root: (B, T, 3) keyframe root positions (cast to ``key_rot``'s dtype).
        mask: (B, T) bool or 0/1, True at keyframes; every row needs one.

    Returns:
        ``(rot (B, T, J, 4), root (B, T, 3))``. The mask becomes frame lists here, once: rows
        with the same number of keyframes go to the native kernel in one call (usually all
        of them: one set of keyframes sampled n times).
    """
    kr = as_float_array(key_rot, "key_rot")
    if kr.ndim != 4 or kr.shape[3] != 4:
        raise ShapeError(f"key_rot: expected shape (B, T, J, 4), got {_fmt(kr.shape)}")
    b, t = kr.shape[:2]
    kt = as_float_array(key_root, "key_root", dtype=kr.dtype)
    if kt.shape != (b, t, 3):
        raise ShapeError(f"key_root: expected shape ({b}, {t}, 3), got {_fmt(kt.shape)}")
    if hasattr(mask, "detach"):
        mask = mask.detach().cpu().numpy()
    m = np.asarray(mask)
    if m.shape != (b, t):
        raise ShapeError(f"mask: expected shape ({b}, {t}), got {_fmt(m.shape)}")
    if m.dtype != np.bool_:
        if not (np.issubdtype(m.dtype, np.integer) or np.issubdtype(m.dtype, np.floating)) or (
                m.size and not np.isin(m, (0, 1)).all()):
            raise NinbValueError("mask: values must be 0 or 1 (or bool)")
        m = m.astype(bool)
    counts = m.sum(1)
    if b and (counts == 0).any():
        raise NinbValueError(f"mask: every row needs a keyframe (rows {np.flatnonzero(counts == 0)[:5].tolist()} have none)")
    rot = np.empty((b, t) + kr.shape[2:], kr.dtype)
    root = np.empty((b, t, 3), kr.dtype)
    for k in np.unique(counts):
        rows = np.flatnonzero(counts == k)
        frames = np.nonzero(m[rows])[1].reshape(len(rows), int(k))
        take = rows[:, None]
        r, p = _native.slerp_reference(frames.tolist(), np.ascontiguousarray(kr[take, frames]),
                                       np.ascontiguousarray(kt[take, frames]), t)
        rot[rows], root[rows] = r, p
    return rot, root


def keyframe_weights(mask: Any, window: int) -> FloatArray:
    """Gaussian blend weights around keyframes.

    ``mask`` is (..., T), bool or 0/1 numbers. With ``d[t]`` the distance (in
    frames) from ``t`` to the nearest keyframe, ``w = window`` and
    ``sigma = w / 3``::

        weight[t] = exp(-d[t]**2 / (2 * sigma**2))   if d[t] <= w
                  = 0                                 otherwise

    i.e. the max over keyframes of a Gaussian truncated at 3 sigma (``w`` is
    the half-width of the kernel). The weight is exactly 1 at keyframes,
    ``window=0`` returns the mask itself, and a row without keyframes is all
    zeros. Output: float32 if ``mask`` is float32, else float64.
    """
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or int(window) < 0:
        raise NinbValueError(f"window: expected an int >= 0, got {window!r}")
    if hasattr(mask, "detach"):
        mask = mask.detach().cpu().numpy()
    m = np.asarray(mask)
    if m.ndim < 1:
        raise ShapeError(f"mask: expected shape (..., T), got {_fmt(m.shape)}")
    f32 = m.dtype == np.float32
    if m.dtype != np.bool_:
        if not (np.issubdtype(m.dtype, np.integer) or np.issubdtype(m.dtype, np.floating)):
            raise ShapeError(f"mask: expected a bool or 0/1 numeric array, got dtype {m.dtype}")
        if np.issubdtype(m.dtype, np.floating):
            check_finite(m, "mask")
        if m.size and not np.isin(m, (0, 1)).all():
            raise NinbValueError("mask: values must be 0 or 1 (or bool)")
    m8 = np.ascontiguousarray(m, dtype=np.uint8)
    return _native.keyframe_weights(m8, int(window), float32=f32)
