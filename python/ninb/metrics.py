"""Motion metrics (native kernels for jerk, foot skating, keyframe error, MPJPE).

Positions are global joint positions ``(B, T, J, 3)`` in metres (Y up by
default). Definitions follow the reference code (research-anchors.md §2):

* :func:`foot_skating_ratio` -- CondMDI ``calculate_skating_ratio``,
  parameterised; presets ``"paper"`` (NINB text: both feet, 5 cm, 0.2 m/s, no
  averaging) and ``"condmdi"`` (the code: either foot, 5 cm, 0.5 m/s, 5-frame
  mean). Returns per-sample ratios (B,).
* :func:`jerk` / :func:`peak_jerk` / :func:`auj` -- FlowMDM: per-frame jerk is
  the third forward difference (no dt division, units m/frame^3), L1 over xyz,
  max over joints -> (B, T-3); peak jerk and AUJ use the batch-mean curve.
* :func:`keyframe_error` -- CondMDI: mean over joints of the L2 error at each
  keyframe, mean over the sample's keyframes -> (B,); with ``joint_mask`` over the
  constrained joints only (partial keys; numpy float64).
* :func:`mpjpe` -- mean per-joint L2 error over all frames -> (B,).
* :func:`l2p`, :func:`l2q`, :func:`npss` -- LAFAN1 ``benchmarks.py``.

Input rules: float32/float64 numpy arrays or torch tensors (moved to CPU);
the output dtype follows ``pos``; ``gt_pos`` is cast to ``pos``'s dtype;
C-contiguous arrays are read in place, others are copied. NaN/inf is reported for the data a metric
reads (foot skating reads only the foot joints, keyframe error only the
keyframes). Wrong shapes raise
:class:`ninb.errors.ShapeError` (naming the argument and expected shape);
NaN/inf and bad values raise :class:`ninb.errors.NinbValueError`.

Threads: calls that read at least 65,536 values release the GIL, and those
that read at least 1,048,576 split the batch over rayon's pool (``RAYON_NUM_THREADS``, default: all
cores); smaller ones run on the calling thread. Every sample is computed the
same way on any thread, so the numbers do not depend on the thread count.
Arithmetic is float64 for both dtypes (float32 results are the float64 ones
rounded once).
"""

from __future__ import annotations

import math
from typing import Any, Dict, Optional, Sequence, Union

import numpy as np

from . import _native
from ._checks import check_choice
from .errors import NinbValueError, ShapeError
from .rotations import FloatArray, _fmt, as_float_array, check_finite, quat_fix_continuity

__all__ = [
    "SKATING_PRESETS",
    "foot_skating_ratio",
    "jerk",
    "peak_jerk",
    "auj",
    "keyframe_error",
    "mpjpe",
    "l2p",
    "l2q",
    "npss",
]

#: Foot-skating presets. ``mode="both"``: a frame skates when every listed foot
#: skates; ``"either"``: when any does. ``avg_window``: None or the size of the
#: zero-padded uniform mean of the speed (scipy ``uniform_filter1d``,
#: ``mode="constant"``) that must also exceed the threshold.
SKATING_PRESETS: Dict[str, Dict[str, Any]] = {
    "paper": dict(height_threshold=0.05, velocity_threshold=0.2, mode="both", avg_window=None),
    "condmdi": dict(height_threshold=0.05, velocity_threshold=0.5, mode="either", avg_window=5),
}


_F32 = np.dtype(np.float32)
_F64 = np.dtype(np.float64)
_I64 = np.dtype(np.int64)


def _pos(x: Any, name: str, dtype: Optional[np.dtype] = None) -> np.ndarray:
    # fast path (a float32/float64 ndarray, nothing to convert): the kernels
    # take ~0.03-0.5 ms, so the microseconds of the generic checks count
    if type(x) is np.ndarray and (x.dtype is _F32 or x.dtype is _F64) and (dtype is None or x.dtype is dtype):
        a = x
    else:
        a = as_float_array(x, name, dtype=dtype)
    if a.ndim != 4 or a.shape[3] != 3:
        raise ShapeError(f"{name}: expected shape (B, T, J, 3), got {_fmt(a.shape)}")
    return a


def _pair(pos: Any, gt_pos: Any) -> tuple:
    p = _pos(pos, "pos")
    g = _pos(gt_pos, "gt_pos", dtype=p.dtype)
    if g.shape != p.shape:
        raise ShapeError(f"gt_pos: expected shape {_fmt(p.shape)} (same as pos), got {_fmt(g.shape)}")
    return p, g


def foot_skating_ratio(
    pos: Any,
    feet: Sequence[int],
    fps: float,
    preset: str = "paper",
    up_axis: int = 1,
    **overrides: Any,
) -> FloatArray:
    """Fraction of frames with foot skating, per sample.

    For each foot ``f`` and frame ``t < T-1``: horizontal speed
    ``v[t] = |p_h[t+1] - p_h[t]| * fps`` (the two axes other than ``up_axis``),
    contact ``h[t] < H and h[t+1] < H``; the foot skates when in contact with
    ``v[t] > V`` (and, with ``avg_window``, the windowed mean speed ``> V``).
    Frames skate when all (``mode="both"``) or any (``"either"``) feet skate.
    ``ratio = skating frames / (T - 1)``.

    Args:
        pos: (B, T, J, 3) positions in metres, T >= 2.
        feet: foot joint indices (HumanML3D: 10, 11).
        fps: frame rate of ``pos``.
        preset: ``"paper"`` or ``"condmdi"`` (see :data:`SKATING_PRESETS`).
        up_axis: 0, 1 or 2.
        **overrides: ``height_threshold``, ``velocity_threshold``, ``mode``,
            ``avg_window`` replace the preset's values.

    Returns:
        (B,) ratios in [0, 1] (dtype of ``pos``). Average them yourself.
    """
    check_choice(preset, "preset", sorted(SKATING_PRESETS))
    if overrides:
        unknown = set(overrides) - set(SKATING_PRESETS[preset])
        if unknown:
            raise NinbValueError(f"overrides: unknown parameter(s) {sorted(unknown)}")
        cfg = {**SKATING_PRESETS[preset], **overrides}
    else:
        cfg = SKATING_PRESETS[preset]
    if cfg["mode"] not in ("both", "either"):
        raise NinbValueError(f"mode: expected 'both' or 'either', got {cfg['mode']!r}")
    aw = cfg["avg_window"]
    if aw is not None and (isinstance(aw, bool) or not isinstance(aw, (int, np.integer)) or aw < 1):
        raise NinbValueError(f"avg_window: expected None or an int >= 1, got {aw!r}")
    if type(fps) is float or type(fps) is int:
        fps_ok = math.isfinite(fps) and fps > 0
    else:
        fps_ok = bool(np.isfinite(fps) and fps > 0)
    if not fps_ok:
        raise NinbValueError(f"fps: expected a positive number, got {fps!r}")
    if up_axis not in (0, 1, 2):
        raise NinbValueError(f"up_axis: expected 0, 1 or 2, got {up_axis!r}")
    p = _pos(pos, "pos")
    if p.shape[1] < 2:
        raise ShapeError(f"pos: expected shape (B, T, J, 3) with T >= 2, got {_fmt(p.shape)}")
    if type(feet) is list and all(type(f) is int for f in feet):
        feet_l = feet
    else:
        feet_l = [int(f) for f in np.atleast_1d(np.asarray(feet))]
    if not feet_l or any(f < 0 or f >= p.shape[2] for f in feet_l):
        raise NinbValueError(f"feet: joint indices must be in [0, {p.shape[2]}), got {feet_l}")
    # the kernel reads (and NaN-checks) only the foot joints, in place
    return _native.foot_skating(
        p,
        feet_l,
        fps=float(fps),
        height_threshold=float(cfg["height_threshold"]),
        velocity_threshold=float(cfg["velocity_threshold"]),
        all_feet=cfg["mode"] == "both",
        avg_window=None if aw is None else int(aw),
        up_axis=int(up_axis),
    )


def jerk(pos: Any) -> FloatArray:
    """Per-frame jerk (B, T-3): ``max_j sum_xyz |p[t+3] - 3p[t+2] + 3p[t+1] - p[t]|``."""
    p = _pos(pos, "pos")
    if p.shape[1] < 4:
        raise ShapeError(f"pos: expected shape (B, T, J, 3) with T >= 4, got {_fmt(p.shape)}")
    return _native.jerk(p)


def peak_jerk(pos: Any) -> float:
    """Max over frames of the batch-mean jerk curve (FlowMDM PeakJerk)."""
    return float(jerk(pos).mean(axis=0).max())


def auj(pos: Any, reference_jerk: Union[float, Any]) -> float:
    """Area under jerk: ``sum_f |mean_b jerk[b, f] - reference[f]|``.

    ``reference_jerk`` is a scalar (FlowMDM's dataset constant, e.g.
    0.033031363 for HumanML3D at 20 fps) or a (T-3,) curve.
    """
    curve = jerk(pos).mean(axis=0).astype(np.float64)
    ref = np.asarray(reference_jerk, dtype=np.float64)
    if ref.ndim not in (0, 1) or (ref.ndim == 1 and ref.shape != curve.shape):
        raise ShapeError(f"reference_jerk: expected a scalar or shape {_fmt(curve.shape)}, got {_fmt(ref.shape)}")
    check_finite(ref, "reference_jerk")
    return float(np.abs(curve - ref).sum())


def _keyframe_native(p: np.ndarray, g: np.ndarray, key_frames: Any) -> FloatArray:
    """Validates ``key_frames`` and calls the matching native kernel: a bool
    (B, T) mask goes in as a uint8 view (no copy when C-contiguous), integer
    indices (K,) / (B, K) go in as int64 (range-checked and de-duplicated
    natively, no (B, T) mask is built)."""
    b, t = p.shape[:2]
    if type(key_frames) is np.ndarray and key_frames.dtype is _I64 and key_frames.ndim == 1:
        # fast path: shared int64 indices (range errors come from the kernel)
        return _native.keyframe_error_idx(p, g, key_frames)
    if hasattr(key_frames, "detach"):
        key_frames = key_frames.detach().cpu().numpy()
    kf = key_frames if type(key_frames) is np.ndarray else np.asarray(key_frames)
    if kf.dtype == np.bool_:
        if kf.shape != (b, t):
            raise ShapeError(f"key_frames: expected a bool mask of shape ({b}, {t}), got {_fmt(kf.shape)}")
        m = kf.view(np.uint8) if kf.flags.c_contiguous else np.ascontiguousarray(kf, dtype=np.uint8)
        return _native.keyframe_error(p, g, m)
    if kf.size and kf.dtype.kind not in "iu":
        raise ShapeError(f"key_frames: expected integer indices (K,) / (B, K) or a bool mask (B, T), got dtype {kf.dtype}")
    if kf.ndim != 1 and (kf.ndim != 2 or kf.shape[0] != b):
        raise ShapeError(f"key_frames: expected shape (K,), ({b}, K) or a bool mask ({b}, {t}), got {_fmt(kf.shape)}")
    # range errors ("indices must be in [0, T), got range [min, max]") come from the kernel
    return _native.keyframe_error_idx(p, g, kf.astype(np.int64, copy=False))


def keyframe_error(pos: Any, gt_pos: Any, key_frames: Any, joint_mask: Any = None) -> FloatArray:
    """Keyframe error per sample (B,), in the unit of ``pos`` (metres).

    Mean over joints of ``|pos - gt_pos|_2`` at each keyframe, then the mean
    over that sample's keyframes. ``key_frames`` is (K,) indices shared by the
    batch, (B, K) per-sample indices, or a (B, T) bool mask. Duplicate
    indices count once. Every sample needs at least one keyframe.

    ``joint_mask`` (partial keys: the **constrained-joint error**): bool, (B, T, J) with a
    (B, T) mask, (B, K, J) or (K, J) with indices (a duplicated index takes the union of its
    rows); the mean at each keyframe is then over its masked joints only, and keyframes with
    none are left out. Computed in float64 numpy (the native kernel has no masks).
    """
    p, g = _pair(pos, gt_pos)
    if joint_mask is not None:
        return _keyframe_masked(p, g, key_frames, joint_mask)
    # the kernel reads (and NaN-checks) only the keyframes, in place
    return _keyframe_native(p, g, key_frames)


def _keyframe_masked(p: np.ndarray, g: np.ndarray, key_frames: Any, joint_mask: Any) -> FloatArray:
    b, t, j = p.shape[:3]
    if hasattr(key_frames, "detach"):
        key_frames = key_frames.detach().cpu().numpy()
    if hasattr(joint_mask, "detach"):
        joint_mask = joint_mask.detach().cpu().numpy()
    kf = np.asarray(key_frames)
    jm = np.asarray(joint_mask)
    if jm.dtype != np.bool_:
        raise ShapeError(f"joint_mask: expected a bool array, got dtype {jm.dtype}")
    per = np.zeros((b, t, j), dtype=bool)  # per (sample, frame): the joints constrained there
    if kf.dtype == np.bool_:
        if kf.shape != (b, t):
            raise ShapeError(f"key_frames: expected a bool mask of shape ({b}, {t}), got {_fmt(kf.shape)}")
        if jm.shape != (b, t, j):
            raise ShapeError(f"joint_mask: expected shape ({b}, {t}, {j}) with a (B, T) key_frames mask, got {_fmt(jm.shape)}")
        per = jm & kf[..., None]
    else:
        if kf.size and kf.dtype.kind not in "iu":
            raise ShapeError(f"key_frames: expected integer indices (K,) / (B, K) or a bool mask (B, T), got dtype {kf.dtype}")
        if kf.ndim == 1:
            kf = np.broadcast_to(kf, (b, kf.shape[0]))
        if kf.ndim != 2 or kf.shape[0] != b:
            raise ShapeError(f"key_frames: expected shape (K,), ({b}, K) or a bool mask ({b}, {t}), got {_fmt(kf.shape)}")
        k = kf.shape[1]
        if jm.shape == (k, j):
            jm = np.broadcast_to(jm, (b, k, j))
        if jm.shape != (b, k, j):
            raise ShapeError(f"joint_mask: expected shape ({k}, {j}) or ({b}, {k}, {j}) with (K,) / (B, K) key_frames, "
                             f"got {_fmt(jm.shape)}")
        if kf.size and (kf.min() < 0 or kf.max() >= t):
            raise NinbValueError(f"key_frames: indices must be in [0, {t}), got range [{kf.min()}, {kf.max()}]")
        for i in range(b):
            np.logical_or.at(per[i], kf[i], jm[i])
    frame_on = np.asarray(per.any(axis=-1))
    empty = ~frame_on.any(axis=1)
    if empty.any():
        bad = np.flatnonzero(empty)[:5].tolist()
        raise NinbValueError(f"joint_mask: every sample needs a keyframe with a constrained joint (samples {bad} have none)")
    sel = p[frame_on].astype(np.float64), g[frame_on].astype(np.float64)
    check_finite(sel[0], "pos")
    check_finite(sel[1], "gt_pos")
    d = np.zeros((b, t, j))
    d[frame_on] = np.sqrt(((sel[0] - sel[1]) ** 2).sum(-1))
    n_j = per.sum(-1)
    at_key = (d * per).sum(-1) / np.maximum(n_j, 1)  # (B, T) mean over the constrained joints
    out = (at_key * frame_on).sum(1) / frame_on.sum(1)
    return out.astype(p.dtype)


def mpjpe(pos: Any, gt_pos: Any) -> FloatArray:
    """Mean per-joint position error per sample (B,): mean over T and J of the L2 error."""
    p, g = _pair(pos, gt_pos)
    if p.shape[1] == 0 or p.shape[2] == 0:
        raise ShapeError(f"pos: expected shape (B, T, J, 3) with T, J >= 1, got {_fmt(p.shape)}")
    return _native.mpjpe(p, g)


def _stat(x: Any, name: str, d: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.size != d:
        raise ShapeError(f"{name}: expected {d} values (shape (J, 3), (J*3,) or (1, J*3, 1)), got {_fmt(a.shape)}")
    return a.reshape(d)


def l2p(pos: Any, gt_pos: Any, mean: Any = None, std: Any = None) -> float:
    """LAFAN1 L2P: mean over (B, T) of the L2 norm over all J*3 coordinates.

    With ``mean``/``std`` (the training-set statistics of global positions,
    J*3 values) both sides are normalised first, ``(x - mean) / std``, as in
    LAFAN1 ``benchmark_interpolation``.
    """
    p, g = _pair(pos, gt_pos)
    b, t, j, _ = p.shape
    pf = p.reshape(b, t, j * 3).astype(np.float64)
    gf = g.reshape(b, t, j * 3).astype(np.float64)
    if (mean is None) != (std is None):
        raise NinbValueError("mean, std: give both or neither")
    if mean is not None:
        mu = _stat(mean, "mean", j * 3)
        sd = _stat(std, "std", j * 3)
        check_finite(mu, "mean")
        check_finite(sd, "std")
        if (sd <= 0).any():
            raise NinbValueError("std: must be > 0")
        pf = (pf - mu) / sd
        gf = (gf - mu) / sd
    check_finite(pf, "pos")
    check_finite(gf, "gt_pos")
    return float(np.mean(np.sqrt(np.sum((pf - gf) ** 2, axis=-1))))


def _quat4(x: Any, name: str, dtype: Optional[np.dtype] = None) -> np.ndarray:
    a = as_float_array(x, name, dtype=dtype)
    if a.ndim != 4 or a.shape[3] != 4:
        raise ShapeError(f"{name}: expected shape (B, T, J, 4), got {_fmt(a.shape)}")
    check_finite(a, name)
    return a


def l2q(global_quat: Any, gt_global_quat: Any, hemisphere: bool = True) -> float:
    """LAFAN1 L2Q: mean over (B, T) of the L2 norm over (J, 4) of quaternion differences.

    Both sequences first get LAFAN1's sign continuity along time
    (:func:`ninb.rotations.quat_fix_continuity`, axis 1). With
    ``hemisphere=True`` (default) each predicted quaternion is then flipped
    into the ground truth's hemisphere (``q`` and ``-q`` are the same
    rotation), so the metric does not depend on sign conventions; set it to
    False for the raw LAFAN1 difference.
    """
    q = _quat4(global_quat, "global_quat")
    g = _quat4(gt_global_quat, "gt_global_quat", dtype=q.dtype)
    if g.shape != q.shape:
        raise ShapeError(f"gt_global_quat: expected shape {_fmt(q.shape)} (same as global_quat), got {_fmt(g.shape)}")
    q = q.astype(np.float64)
    g = g.astype(np.float64)
    if q.shape[1] > 1:
        q = quat_fix_continuity(q, axis=1)
        g = quat_fix_continuity(g, axis=1)
    if hemisphere:
        q = np.where((np.sum(q * g, axis=-1) < 0)[..., None], -q, q)
    return float(np.mean(np.sqrt(np.sum((q - g) ** 2, axis=(2, 3)))))


def npss(pred: Any, gt: Any) -> float:
    """LAFAN1 ``fast_npss(gt, pred)``: power-weighted EMD of normalised power spectra.

    ``pred`` and ``gt`` are (B, T, ...) (trailing dims are flattened to D,
    e.g. global quaternions (B, T, J, 4)). The real part of the FFT over time
    is squared, normalised per (sample, dim), cumulated, and the L1 distance
    of the cumulative spectra is averaged with the ground-truth total power
    as weights. Dimensions with zero ground-truth power give NaN (as LAFAN1).
    """
    p = as_float_array(pred, "pred")
    g = as_float_array(gt, "gt", dtype=p.dtype)
    if p.ndim < 3:
        raise ShapeError(f"pred: expected shape (B, T, ...) with a feature axis, got {_fmt(p.shape)}")
    if g.shape != p.shape:
        raise ShapeError(f"gt: expected shape {_fmt(p.shape)} (same as pred), got {_fmt(g.shape)}")
    check_finite(p, "pred")
    check_finite(g, "gt")
    p = p.reshape(p.shape[0], p.shape[1], -1).astype(np.float64)
    g = g.reshape(g.shape[0], g.shape[1], -1).astype(np.float64)
    gp = np.square(np.real(np.fft.fft(g, axis=1)))
    pp = np.square(np.real(np.fft.fft(p, axis=1)))
    gtot = gp.sum(axis=1)
    ptot = pp.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        gn = gp / gtot[:, None, :]
        pn = pp / ptot[:, None, :]
    emd = np.abs(np.cumsum(pn, axis=1) - np.cumsum(gn, axis=1)).sum(axis=1)
    return float(np.average(emd, weights=gtot))
