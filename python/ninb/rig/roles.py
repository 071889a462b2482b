"""The humanoid roles a :class:`~ninb.rig.JointMap` assigns joints to.

A role is a part of the body that every humanoid rig has in some form (the hips, the spine
chain, the chest, neck and head, and per side the clavicle, upper arm, forearm, hand, thigh,
shin, foot and toe). Retargeting works on roles, so two rigs with different joint names,
counts and rest poses meet on them. Some roles may be missing (:data:`OPTIONAL`).
"""

from __future__ import annotations

from typing import Dict, Tuple

__all__ = ["ROLES", "REQUIRED", "OPTIONAL", "SPINE", "MIRROR", "AIMS", "LIMBS"]

SPINE: Tuple[str, ...] = ("spine", "spine1", "spine2")

_SIDED = ("clavicle", "upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe")

#: every role, root first, each after its parent role
ROLES: Tuple[str, ...] = ("hips",) + SPINE + ("chest", "neck", "head") + tuple(
    f"{part}_{side}" for side in ("l", "r") for part in _SIDED)

#: roles a rig may lack: the retargeting leaves their joints at rest or spans them
OPTIONAL: Tuple[str, ...] = SPINE + ("neck", "clavicle_l", "clavicle_r", "toe_l", "toe_r")

REQUIRED: Tuple[str, ...] = tuple(r for r in ROLES if r not in OPTIONAL)

#: each sided role's counterpart
MIRROR: Dict[str, str] = {f"{p}_{a}": f"{p}_{b}" for p in _SIDED for a, b in (("l", "r"), ("r", "l"))}

#: per role, the roles its bone points at, in order of preference (the first one both rigs have)
AIMS: Dict[str, Tuple[str, ...]] = {
    "spine": ("spine1", "spine2", "chest", "neck"),
    "spine1": ("spine2", "chest", "neck"),
    "spine2": ("chest", "neck"),
    "neck": ("head",),
    **{f"clavicle_{s}": (f"upper_arm_{s}",) for s in "lr"},
    **{f"upper_arm_{s}": (f"forearm_{s}",) for s in "lr"},
    **{f"forearm_{s}": (f"hand_{s}",) for s in "lr"},
    **{f"thigh_{s}": (f"shin_{s}",) for s in "lr"},
    **{f"shin_{s}": (f"foot_{s}",) for s in "lr"},
    **{f"foot_{s}": (f"toe_{s}",) for s in "lr"},
}

#: the legs' bones, whose summed length scales the root translation between rigs
LIMBS: Dict[str, Tuple[str, ...]] = {"leg_l": ("thigh_l", "shin_l", "foot_l"), "leg_r": ("thigh_r", "shin_r", "foot_r")}
