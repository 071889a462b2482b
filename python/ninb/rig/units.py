"""A rig's units, inferred from its height, and the checks that it is a standing humanoid.

The height is measured along the bones (foot to thigh, thigh to head through the hips and
the spine), so it does not depend on the rest pose; the unit is the one that makes it the
closest to a person's (:data:`TYPICAL_HEIGHT`).
"""

from __future__ import annotations

import math
from typing import Dict, Tuple

import numpy as np

from ..errors import KeyframeError
from ..skeleton import Skeleton
from .retarget import _path_down, leg_length

__all__ = ["UNITS", "TYPICAL_HEIGHT", "HEIGHT_RANGE", "rig_height", "infer_units", "check_height"]

#: unit name -> metres per unit (``cmu``: the CMU mocap's ASF length unit, 1/0.45 inch)
UNITS: Dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048, "dm": 0.1,
                           "cmu": 0.0254 / 0.45}
TYPICAL_HEIGHT = 1.7
#: heights (metres) a rig may have once its unit is chosen
HEIGHT_RANGE = (0.5, 3.0)


def _chain(sk: Skeleton, top: int, bottom: int) -> float:
    return sum(math.hypot(*sk.offsets[k]) for k in _path_down(sk.parents, top, bottom))


def rig_height(skeleton: Skeleton, idx: Dict[str, int]) -> float:
    """The standing height (skeleton units) along the bones: leg, hips to head, and a head
    above the head joint (a sixth of that sum)."""
    leg = leg_length(skeleton, idx)
    torso = _chain(skeleton, idx["hips"], idx["head"])
    return 1.2 * (leg + torso)


def infer_units(skeleton: Skeleton, idx: Dict[str, int], scale: float = 1.0) -> Tuple[str, float, float]:
    """``(unit name, metres per unit, height in metres)`` of a skeleton loaded with ``scale``.

    Raises :class:`KeyframeError` when no unit gives a person's height, or the legs and torso
    are out of proportion."""
    h = rig_height(skeleton, idx) * float(scale)
    leg = leg_length(skeleton, idx)
    torso = _chain(skeleton, idx["hips"], idx["head"])
    if not (h > 0 and math.isfinite(h)):
        raise KeyframeError(f"rig: height {h:g} along the bones: the legs or the spine have no length")
    if not 0.2 < leg / max(torso, 1e-12) < 5.0:
        raise KeyframeError(f"rig: implausible proportions: legs {leg:.3g} and hips-to-head {torso:.3g} "
                            "(skeleton units); not a humanoid")
    name, per = min(UNITS.items(), key=lambda u: abs(math.log(h * u[1] / TYPICAL_HEIGHT)))
    metres = h * per
    if not HEIGHT_RANGE[0] <= metres <= HEIGHT_RANGE[1]:
        raise KeyframeError(f"rig: implausible height {h:.3g} (file units x {scale:g}); no unit of "
                            f"{', '.join(UNITS)} makes it {HEIGHT_RANGE[0]:g} to {HEIGHT_RANGE[1]:g} m")
    return name, per, metres


def check_height(skeleton: Skeleton, idx: Dict[str, int], scale: float) -> float:
    """The height in metres of a skeleton already in metres (loaded with ``scale``); raises
    :class:`KeyframeError` when it is not a person's (:data:`HEIGHT_RANGE`)."""
    h = rig_height(skeleton, idx)
    if not (math.isfinite(h) and HEIGHT_RANGE[0] <= h <= HEIGHT_RANGE[1]):
        raise KeyframeError(f"rig: implausible height {h:.3g} m (loaded with scale {scale:g}); a person is "
                            f"{HEIGHT_RANGE[0]:g} to {HEIGHT_RANGE[1]:g} m")
    return h
