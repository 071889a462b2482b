"""Checks of a keyframe set against a model at each call: its skeleton, units, positions, frame
rate and frame grid (the card of a model folder is checked by :mod:`ninb.model_card`)."""

from __future__ import annotations

import math

import numpy as np

from ._checks import UNITS_TOLERANCE, check_float, exp_text, log_bone_ratio
from .errors import KeyframeError
from .keyframes import Keyframes
from .motion import FPS_TOLERANCE, same_fps

__all__ = ["check_skeleton", "check_units", "check_keyframes", "check_positions", "model_length", "MAX_POSITION",
           "UNITS_TOLERANCE"]

_UNIT_NAMES = ((1.0, "metres"), (0.01, "centimetres"), (0.001, "millimetres"), (0.0254, "inches"),
               (0.3048, "feet"), (0.1, "decimetres"))

_MAX_FPS = 10_000.0
_MIN_FPS = 1e-3
#: keys (root positions, joint targets) further than this from the origin, in metres, are
#: refused before sampling: float32 sampling of such distances overflows into NaN
MAX_POSITION = 1e5


def model_length(length: int, scale: float) -> int:
    """Frames at the model's fps needed to cover ``length`` input frames (never fewer)."""
    return int(math.ceil((length - 1) * scale - 1e-9)) + 1


def check_positions(keys: Keyframes, name: str) -> None:
    """Root positions and joint targets within :data:`MAX_POSITION` metres of the origin."""
    parts = [("root_pos", keys.root_pos[keys.root_mask] if keys.root_mask is not None else keys.root_pos)]
    if keys.joint_mask is not None and keys.positions is not None:
        used = keys.joint_mask & ~keys.full_keys[:, None]
        used[:, 0] = False
        parts.append(("positions", keys.positions[used]))
    for what, values in parts:
        far = np.abs(values) > MAX_POSITION
        if far.any():
            raise KeyframeError(f"{name}.{what}: {float(values[far][0]):.3g} m is beyond {MAX_POSITION:g} m from the "
                                "origin (a unit mix-up? positions are in metres)")


def check_keyframes(keyframes, length: int, snap_keys: bool, name: str, skeleton, model_fps: float,
                    max_length: int) -> np.ndarray:
    """Checks one keyframe set (:class:`ninb.Keyframes`) against a model of ``skeleton`` at
    ``model_fps`` that answers at most ``max_length`` frames; returns its key frames on the
    model's grid (a :class:`KeyframeError` naming ``name`` and the field otherwise)."""
    if not isinstance(keyframes, Keyframes):
        raise KeyframeError(f"{name}: expected ninb.Keyframes, got {type(keyframes).__name__}")
    check_skeleton(keyframes.skeleton, skeleton, name)
    fps = check_float(keyframes.fps, f"{name}.fps", _MIN_FPS, _MAX_FPS, error=KeyframeError)
    check_units(keyframes, skeleton, name)
    check_positions(keyframes, name)
    scale = 1.0 if same_fps(fps, model_fps) else model_fps / fps
    if (length - 1) * scale + 1 > max_length:
        raise KeyframeError(
            f"length: {length} frames at {fps:g} fps is {(length - 1) * scale + 1:,.0f} frames at the model's "
            f"{model_fps:g} fps; at most {max_length} are supported (join longer shots from several requests)")
    frames = keyframes.frames
    if frames.max() >= length:
        raise KeyframeError(f"{name}.frames: {frames[frames >= length].tolist()} out of range for length {length}")
    exact = frames * scale
    on_grid = np.round(exact).astype(np.int64)
    # a BVH frame time is written rounded (1/120 s as 0.0083333): rates within FPS_TOLERANCE
    # of each other are one grid, so a key that close to a model frame (at most 0.01 frame) is on it
    off = np.abs(exact - on_grid) > np.clip(FPS_TOLERANCE * exact, 1e-6, 0.01)
    if off.any() and not snap_keys:
        raise KeyframeError(
            f"{name}.frames: {frames[off].tolist()} at {fps:g} fps fall between the model's {model_fps:g} fps frames "
            f"(at model frames {[round(float(x), 3) for x in exact[off]]}); move them to multiples of "
            f"{fps / model_fps:g}, or pass snap_keys=True to place them on the nearest model frame "
            f"(up to {0.5 / model_fps * 1000:.0f} ms away)")
    if len(np.unique(on_grid)) != len(on_grid):
        raise KeyframeError(f"{name}.frames: {frames.tolist()} collide after resampling to {model_fps:g} fps")
    return on_grid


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
