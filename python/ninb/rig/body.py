"""What a humanoid rig's roles say about its body where its joint names alone do not.

Training and placement ask a skeleton for its hip pair (the facing direction), its foot joints
(contacts) and each joint's left/right counterpart (mirroring). :class:`~ninb.skeleton.Skeleton`
finds them from name patterns, which miss rigs such as CMU's, whose first left/right pair
(``LHipJoint``/``RHipJoint``) has zero length and so no facing, or SMPL's ``L_Hip``. Here they
come from the roles' joints instead: the thighs, the feet and toes, the mirrored roles, and
for the joints no role names (fingers, twist bones) the joint of the other side with the
same base name (:func:`ninb.joint_names.split_name`) under the mirrored parent.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Dict, List

import numpy as np

from ..errors import KeyframeError, NinbValueError
from ..skeleton import Skeleton
from .joint_map import JointMap
from ..joint_names import split_name
from .roles import MIRROR

__all__ = ["body_of", "with_body"]


def _mirror(sk: Skeleton, idx: Dict[str, int]) -> List[int]:
    out = list(range(sk.n_joints))
    fixed = set()
    for role, j in idx.items():
        other = MIRROR.get(role)
        if other is not None and other in idx:
            out[j] = idx[other]
            fixed.add(j)
    info = [split_name(n) for n in sk.names]
    par = [int(p) for p in sk.parents]
    for j in range(sk.n_joints):
        side, base = info[j]
        if j in fixed or side is None:
            continue
        want_parent = -1 if par[j] < 0 else out[par[j]]
        cands = [k for k in range(sk.n_joints) if k not in fixed and info[k] == ("r" if side == "l" else "l", base)
                 and par[k] == want_parent]
        if len(cands) != 1:
            raise KeyframeError(f"rig: joint {sk.names[j]} has {'no' if not cands else 'more than one'} "
                                f"counterpart on the other side under {sk.names[want_parent] if want_parent >= 0 else 'the root'}"
                                "; mirroring needs one (prepare with mirror=False, --no-mirror)")
        out[j] = cands[0]
    for j in range(sk.n_joints):
        k = out[j]
        pk = -1 if par[j] < 0 else out[par[j]]
        if out[k] != j or par[k] != pk:
            raise KeyframeError(f"rig: joints {sk.names[j]} and {sk.names[k]} do not mirror each other in the "
                                "hierarchy; mirroring needs a symmetric rig (prepare with mirror=False, --no-mirror)")
    return out


def body_of(skeleton: Skeleton, jmap: JointMap, mirror: bool = True) -> Dict[str, List[int]]:
    """The :attr:`Skeleton.body` entries (``hips``, ``feet``, ``mirror``) the roles give that the
    names do not (an entry is left out where the name patterns find the same joints).

    Raises :class:`KeyframeError` for a map that does not fit, or (with ``mirror``) a rig
    whose sides do not mirror each other."""
    idx = jmap.indices(skeleton)
    bare = replace(skeleton, body={})
    want: Dict[str, List[int]] = {"hips": [idx["thigh_l"], idx["thigh_r"]],
                                  "feet": [idx[r] for r in ("foot_l", "toe_l", "foot_r", "toe_r") if r in idx]}
    if mirror:
        want["mirror"] = _mirror(skeleton, idx)
    named: Dict[str, object] = {}
    for key, fn in (("hips", bare.hip_pair), ("feet", bare.foot_joints), ("mirror", bare.mirror_map)):
        try:
            named[key] = [int(j) for j in np.asarray(fn()).tolist()]
        except NinbValueError:
            named[key] = None
    return {k: v for k, v in want.items() if named.get(k) != v}


def with_body(skeleton: Skeleton, jmap: JointMap, mirror: bool = True) -> Skeleton:
    """``skeleton`` with :attr:`~Skeleton.body` from the roles of ``jmap`` (:func:`body_of`)."""
    return replace(skeleton, body=body_of(skeleton, jmap, mirror))
