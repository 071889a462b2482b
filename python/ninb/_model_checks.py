"""Checks against a model: its folder's ``model.json`` (the model card) at load, and a
keyframe set's skeleton and units at each call.

The card is plain JSON written by ``ninb train package`` or by hand; a wrong value
(a string fps, a window that disagrees with the VAE, demo poses of the wrong shape)
would otherwise surface as a torch error deep in sampling or in the demo. Guidance
values are checked by :class:`~ninb.guidance.GuidanceConfig` itself.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import math

import numpy as np

from ._checks import UNITS_TOLERANCE, check_float, check_int, exp_text, log_bone_ratio
from .errors import CheckpointError, KeyframeError

__all__ = ["check_card", "check_skeleton", "check_units", "UNITS_TOLERANCE"]

_UNIT_NAMES = ((1.0, "metres"), (0.01, "centimetres"), (0.001, "millimetres"), (0.0254, "inches"),
               (0.3048, "feet"), (0.1, "decimetres"))

_TEXT_FIELDS = ("name", "data", "licence", "description")


def _fail(path: Path, field: str, message: str) -> CheckpointError:
    return CheckpointError(f"{path}: {field}: {message}")


def _numbers(value: Any, path: Path, field: str, shape: tuple) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(path, field, f"expected numbers of shape {shape}, got {type(value).__name__}") from None
    if a.shape != shape:
        raise _fail(path, field, f"expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise _fail(path, field, "contains NaN or infinite values")
    return a


def check_card(card: Any, path: Path, vae) -> None:
    """Raises :class:`CheckpointError` naming ``path`` and the field for a bad card value."""
    if not isinstance(card, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(card).__name__}")
    for key in _TEXT_FIELDS:
        if key in card and not isinstance(card[key], str):
            raise _fail(path, key, f"expected a string, got {type(card[key]).__name__}")
    try:
        if "fps" in card:
            fps = check_float(card["fps"], "fps", 0.0, lo_open=True, error=CheckpointError)
            if abs(fps - float(vae.fps)) > 1e-3 * fps:
                raise _fail(path, "fps", f"{fps:g} disagrees with the VAE's {float(vae.fps):g}")
        if "window" in card:
            w = check_int(card["window"], "window", 1, error=CheckpointError)
            if w != int(vae.window):
                raise _fail(path, "window", f"{w} disagrees with the VAE's {int(vae.window)}")
    except CheckpointError as e:
        if str(e).startswith(str(path)):
            raise
        raise CheckpointError(f"{path}: {e}") from None
    if "guidance" in card and not isinstance(card["guidance"], dict):
        raise _fail(path, "guidance", f"expected an object of GuidanceConfig fields, got {type(card['guidance']).__name__}")
    if "demo" in card:
        _check_demo(card["demo"], path, vae.skeleton.n_joints)


def _check_demo(demo: Any, path: Path, n_joints: int) -> None:
    if not isinstance(demo, dict):
        raise _fail(path, "demo", f"expected an object, got {type(demo).__name__}")
    poses = demo.get("poses", [])
    if not isinstance(poses, list):
        raise _fail(path, "demo.poses", f"expected a list, got {type(poses).__name__}")
    for i, p in enumerate(poses):
        if not isinstance(p, dict):
            raise _fail(path, f"demo.poses[{i}]", f"expected an object, got {type(p).__name__}")
        rot = _numbers(p.get("local_rot"), path, f"demo.poses[{i}].local_rot", (n_joints, 4))
        if (np.linalg.norm(rot, axis=-1) < 1e-6).any():
            raise _fail(path, f"demo.poses[{i}].local_rot", "holds a zero quaternion")
        _numbers(p.get("root_pos"), path, f"demo.poses[{i}].root_pos", (3,))
    if "frames" in demo:
        frames = demo["frames"]
        if not isinstance(frames, list) or not frames:
            raise _fail(path, "demo.frames", "expected a non-empty list of frame indices")
        for i, f in enumerate(frames):
            if isinstance(f, bool) or not isinstance(f, int) or not 0 <= f < 1 << 31:
                raise _fail(path, f"demo.frames[{i}]", f"expected a frame index >= 0, got {f!r}")
        if any(b <= a for a, b in zip(frames, frames[1:])):
            raise _fail(path, "demo.frames", f"expected increasing frame indices, got {frames}")
        if len(frames) > len(poses):
            raise _fail(path, "demo.frames", f"{len(frames)} frames for {len(poses)} poses")
    if "offset" in demo:
        _numbers(demo["offset"], path, "demo.offset", (3,))


def check_skeleton(sk, mine, name: str) -> None:  # sk, mine: ninb.Skeleton
    """Raises KeyframeError naming the first joint whose name or parent differs from the model's."""
    if sk.names != mine.names:
        if sk.n_joints != mine.n_joints:
            extra = sorted(set(sk.names) - set(mine.names))[:3]
            missing = sorted(set(mine.names) - set(sk.names))[:3]
            raise KeyframeError(
                f"{name}: skeleton of {sk.n_joints} joints, the model's has {mine.n_joints} "
                f"(not in the model: {extra or 'none'}; missing: {missing or 'none'})")
        j = next(i for i, (a, b) in enumerate(zip(sk.names, mine.names)) if a != b)
        raise KeyframeError(f"{name}: joint {j} is {sk.names[j]!r}, the model's skeleton has {mine.names[j]!r} there "
                            f"(joints must have the model's names, in its order)")
    if not np.array_equal(sk.parents, mine.parents):
        j = int(np.nonzero(sk.parents != mine.parents)[0][0])
        raise KeyframeError(f"{name}: joint {sk.names[j]!r} has parent {int(sk.parents[j])}, "
                            f"the model's has {int(mine.parents[j])}")


def check_units(keys, model_skeleton, name: str) -> None:
    """Bone lengths against the model's: a centimetre file loaded at scale 1 is 100x; the
    error suggests the ``scale`` that fits (any finite scale: the ratio is taken in logs)."""
    lr = log_bone_ratio(keys.skeleton.offsets, model_skeleton.offsets)
    if lr is None or abs(lr) <= math.log(UNITS_TOLERANCE):
        return
    if lr == -math.inf:
        mine = np.linalg.norm(model_skeleton.offsets[1:], axis=-1)
        raise KeyframeError(f"{name}: the skeleton's bones have zero length (the model's are {np.median(mine[mine > 1e-6]):.3g} m)")
    scale = float(keys.scale)
    hint = "load it with the scale that gives metres"
    if scale > 0 and math.isfinite(scale):
        log_want = math.log(scale) - lr
        unit = min(_UNIT_NAMES, key=lambda u: abs(math.log(u[0]) - log_want))
        hint = (f"the file looks like {unit[1]}: load it with scale={unit[0]:g} (CLI: --scale {unit[0]:g})"
                if abs(math.log(unit[0]) - log_want) < math.log(1.25) else f"load it with scale={exp_text(log_want)}")
    raise KeyframeError(f"{name}: bone lengths are {exp_text(lr)}x the model's (loaded with scale={scale:g}); {hint}")
