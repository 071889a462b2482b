"""Argument checks and small helpers shared by the post-processes (:mod:`.exact`, :mod:`.feet`):
motions in (one or a list, finite, consistent shapes), keys matching them, frame counts, and the
smootherstep interpolation of per-key values."""

from __future__ import annotations

from typing import List, Sequence, Tuple, Union

import numpy as np

from ..errors import KeyframeError, NinbValueError
from ..keyframes import Keyframes
from ..motion import Motion

__all__ = ["MotionOrList", "as_motions", "check_frames", "check_keys", "interp_keys", "key_masks", "key_poses",
           "new_motion"]

MotionOrList = Union[Motion, Sequence[Motion]]


def as_motions(motions: MotionOrList, name: str) -> Tuple[List[Motion], bool]:
    single = isinstance(motions, Motion)
    items: list = [motions] if single else list(motions) if isinstance(motions, (list, tuple)) else []
    if not items or not all(isinstance(m, Motion) for m in items):
        raise NinbValueError(f"{name}: expected a ninb.Motion or a non-empty list of them, got {type(motions).__name__}")
    ms: List[Motion] = items
    for i, m in enumerate(ms):
        where = name if single else f"{name}[{i}]"
        if not (np.isfinite(m.local_rot).all() and np.isfinite(m.root_pos).all()):
            raise NinbValueError(f"{where}: local_rot or root_pos contains NaN or inf")
        if m.local_rot.shape != (m.root_pos.shape[0], m.skeleton.n_joints, 4):
            raise NinbValueError(f"{where}: local_rot has shape {m.local_rot.shape}, expected "
                                 f"({m.root_pos.shape[0]}, {m.skeleton.n_joints}, 4)")
    return ms, single


def new_motion(m: Motion, rot: np.ndarray, root: np.ndarray) -> Motion:
    return Motion(m.skeleton, rot, root, m.fps, m.scale, m.units, m.name)


def check_frames(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise NinbValueError(f"{name}: expected an int >= 0 (frames), got {value!r}")
    return int(value)

def check_keys(keyframes: Keyframes, m: Motion, where: str) -> None:
    if not isinstance(keyframes, Keyframes):
        raise KeyframeError(f"keyframes: expected a ninb.Keyframes, got {type(keyframes).__name__}")
    if keyframes.skeleton.names != m.skeleton.names or not keyframes.skeleton.same_as(m.skeleton):
        raise KeyframeError(f"keyframes.skeleton: does not match the skeleton of {where}")
    if abs(float(keyframes.fps) - float(m.fps)) > 1e-6 * max(1.0, float(m.fps)):
        raise KeyframeError(f"keyframes.fps: {keyframes.fps:g} differs from {where}'s {m.fps:g} fps; "
                            "resample one of them first")
    bad = keyframes.frames[keyframes.frames >= m.n_frames]
    if len(bad):
        raise KeyframeError(f"keyframes.frames: {bad.tolist()} outside {where} of {m.n_frames} frames")


def key_masks(keyframes: Keyframes) -> Tuple[np.ndarray, np.ndarray]:
    k, j = len(keyframes), keyframes.skeleton.n_joints
    jm = np.ones((k, j), bool) if getattr(keyframes, "joint_mask", None) is None else np.asarray(keyframes.joint_mask, bool)
    rm = np.ones(k, bool) if getattr(keyframes, "root_mask", None) is None else np.asarray(keyframes.root_mask, bool)
    return jm, rm


def key_poses(keyframes: Keyframes) -> Motion:
    """The key poses as a K-frame Motion (partial keys too: masks are applied by the caller)."""
    return Motion(keyframes.skeleton, keyframes.local_rot, keyframes.root_pos, keyframes.fps)


def interp_keys(frames: np.ndarray, values: np.ndarray, length: int) -> np.ndarray:
    """(T, D): the key values held before the first / after the last key and blended
    between neighbouring keys with a smootherstep (zero slope and curvature at each key)."""
    t = np.arange(length)
    i = np.clip(np.searchsorted(frames, t, side="right") - 1, 0, len(frames) - 1)
    j = np.minimum(i + 1, len(frames) - 1)
    span = np.maximum(frames[j] - frames[i], 1)
    u = np.clip((t - frames[i]) / span, 0.0, 1.0)
    s = (u * u * u * (u * (6.0 * u - 15.0) + 10.0))[:, None]  # smootherstep: C2, no jerk spike at keys
    return (1.0 - s) * values[i] + s * values[j]
