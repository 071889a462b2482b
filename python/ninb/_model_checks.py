"""Checks of a keyframe set against a model at each call: its skeleton and its units (the card
of a model folder is checked by :mod:`ninb.model_card`)."""

from __future__ import annotations

import math

import numpy as np

from ._checks import UNITS_TOLERANCE, exp_text, log_bone_ratio
from .errors import KeyframeError

__all__ = ["check_skeleton", "check_units", "UNITS_TOLERANCE"]

_UNIT_NAMES = ((1.0, "metres"), (0.01, "centimetres"), (0.001, "millimetres"), (0.0254, "inches"),
               (0.3048, "feet"), (0.1, "decimetres"))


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
