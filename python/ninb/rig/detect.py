"""Humanoid roles found in a skeleton from its joint names and its topology.

Names find the limb ends and the joints above them (a hand, then the nearest forearm and
upper arm above it; a foot, then the shin and thigh), each on its side. Topology settles the
rest: the hips are the pelvis above both thighs (else the thighs' common ancestor), the chest
is where the two arms meet, the spine chain is the path between them, the clavicle is the
joint between the chest and the upper arm, the head is the joint named head above the chest
(else the end of the one chain that is not an arm), the neck the first joint towards it, and
the toe the foot's first child. Both sides must have the same structure (symmetry).
"""

from __future__ import annotations

from typing import Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from ..errors import KeyframeError
from ..skeleton import Skeleton
from ..joint_names import _strip, matches, split_name
from .presets import PRESETS
from .roles import REQUIRED, SPINE

__all__ = ["detect_roles", "preset_candidates", "preset_of", "preset_roles"]


def _ancestors(parents: Union[Sequence[int], np.ndarray], j: int) -> List[int]:
    out = []
    while j >= 0:
        out.append(j)
        j = int(parents[j])
    return out  # j itself first, the root last


def _path(parents: Sequence[int], top: int, bottom: int) -> List[int]:
    """Joints strictly between ``top`` and its descendant ``bottom``, top-down."""
    up = _ancestors(parents, bottom)
    return list(reversed(up[1:up.index(top)]))


def _lca(parents: Sequence[int], a: int, b: int) -> int:
    up = set(_ancestors(parents, a))
    return next(j for j in _ancestors(parents, b) if j in up)


def _fail(what: str, sk: Skeleton) -> KeyframeError:
    shown = ", ".join(sk.names[:40]) + (" ..." if sk.n_joints > 40 else "")
    return KeyframeError(f"rig: {what} (joints: {shown}); pass a joint map (--rig MAP.json)")


def _limb(sk: Skeleton, info, side: str, end: str, mid: str, top: str) -> Tuple[int, int, int]:
    par = sk.parents
    ends = [j for j, (s, b) in enumerate(info) if s == side and matches(b, end)]
    if not ends:
        word = {"hand": "hand or wrist", "foot": "foot or ankle"}[end]
        raise _fail(f"no {'left' if side == 'l' else 'right'} {word} joint found", sk)
    e = min(ends, key=lambda j: (len(_ancestors(par, j)), j))
    above = _ancestors(par, e)[1:]

    def nearest(part: str, chain: List[int]) -> int:
        for j in chain:
            if matches(info[j][1], part) and info[j][0] in (side, None):
                return j
        if not chain:
            raise _fail(f"the {sk.names[e]} joint has no parent chain for its {part}", sk)
        return chain[0]

    m = nearest(mid, above)
    t = nearest(top, _ancestors(par, m)[1:])
    return t, m, e


def detect_roles(sk: Skeleton) -> Dict[str, str]:
    """role -> joint name for ``sk``; raises :class:`KeyframeError` naming what is missing."""
    info = [split_name(n) for n in sk.names]
    par = [int(p) for p in sk.parents]
    roles: Dict[str, int] = {}
    for s in "lr":
        roles[f"upper_arm_{s}"], roles[f"forearm_{s}"], roles[f"hand_{s}"] = _limb(sk, info, s, "hand", "forearm", "upper_arm")
        roles[f"thigh_{s}"], roles[f"shin_{s}"], roles[f"foot_{s}"] = _limb(sk, info, s, "foot", "shin", "thigh")
    hip_lca = _lca(par, roles["thigh_l"], roles["thigh_r"])
    if hip_lca in (roles["thigh_l"], roles["thigh_r"]):
        raise _fail("one thigh is above the other: the legs are not two branches", sk)
    named = [j for j in _ancestors(par, hip_lca) if info[j][0] is None and matches(info[j][1], "hips")]
    hips = named[0] if named else hip_lca
    roles["hips"] = hips
    chest = _lca(par, roles["upper_arm_l"], roles["upper_arm_r"])
    if chest in (roles["upper_arm_l"], roles["upper_arm_r"]):
        raise _fail("one upper arm is above the other: the arms are not two branches", sk)
    if hips not in _ancestors(par, chest) or chest == hips:
        raise _fail(f"the arms meet at {sk.names[chest]}, which is not above the hips {sk.names[hips]}", sk)
    roles["chest"] = chest
    for name, j in zip(SPINE, _path(par, hips, chest)):
        roles[name] = j
    arm_tops = set()
    for s in "lr":
        between = _path(par, chest, roles[f"upper_arm_{s}"])
        if between:
            roles[f"clavicle_{s}"] = between[0]
        arm_tops.add((between or [roles[f"upper_arm_{s}"]])[0])
    children: Dict[int, List[int]] = {j: [] for j in range(sk.n_joints)}
    for j, p in enumerate(par):
        if p >= 0:
            children[p].append(j)
    def below(j: int) -> List[int]:
        out, todo = [], list(children[j])
        while todo:
            k = todo.pop(0)
            out.append(k)
            todo.extend(children[k])
        return out
    torso = [c for c in children[chest] if c not in arm_tops]
    head_zone = [k for c in torso for k in [c] + below(c)]
    heads = [j for j in head_zone if info[j][0] is None and matches(info[j][1], "head")]
    if heads:
        head = min(heads, key=lambda j: len(_ancestors(par, j)))
    elif torso:
        head = torso[0]
        while children[head]:
            head = children[head][0]
        if head != torso[0] and not children[head] and sk.end_sites[head] is None and info[head][1].endswith("end"):
            head = par[head]
    else:
        raise _fail(f"no head: nothing but the arms hangs from the chest {sk.names[chest]}", sk)
    roles["head"] = head
    neck = _path(par, chest, head)
    if neck:
        roles["neck"] = neck[0]
    for s in "lr":
        kids = [c for c in children[roles[f"foot_{s}"]] if not info[c][1].endswith("end")]
        if kids:
            roles[f"toe_{s}"] = kids[0]
    _check_symmetry(sk, roles, par)
    used: Dict[int, str] = {}
    for role, j in roles.items():
        if j in used:
            raise _fail(f"joint {sk.names[j]} would be both {used[j]} and {role}", sk)
        used[j] = role
    return {role: sk.names[j] for role, j in roles.items()}


def _check_symmetry(sk: Skeleton, roles: Dict[str, int], par: List[int]) -> None:
    for part, top in (("hand", "chest"), ("foot", "hips")):
        depth = [len(_path(par, roles[top], roles[f"{part}_{s}"])) for s in "lr"]
        if depth[0] != depth[1]:
            raise _fail(f"the left and right {part}s are {depth[0] + 1} and {depth[1] + 1} joints below the "
                        f"{top}: the two sides differ", sk)


def _key(name: str) -> str:
    return _strip(name).lower()


def preset_roles(name: str, sk: Skeleton) -> Dict[str, str]:
    """role -> joint name of preset ``name`` on ``sk`` (its roles whose joint ``sk`` has)."""
    if name not in PRESETS:
        raise KeyframeError(f"rig: unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    by_key: Dict[str, str] = {}
    for n in sk.names:
        by_key.setdefault(_key(n), n)
    out = {role: by_key[_key(j)] for role, j in PRESETS[name].items() if _key(j) in by_key}
    missing = [r for r in REQUIRED if r not in out]
    if missing:
        raise KeyframeError(f"rig: preset {name!r} does not fit this skeleton: no joint "
                            + ", ".join(f"{PRESETS[name][r]!r} ({r})" for r in missing[:6]))
    return out


def preset_of(roles: Dict[str, str]) -> Optional[str]:
    """The preset whose names are exactly ``roles`` (for the roles both name), or ``None``."""
    mine = {r: _key(n) for r, n in roles.items()}
    for name, pre in PRESETS.items():
        theirs = {r: _key(n) for r, n in pre.items()}
        if all(r in mine for r in REQUIRED) and all(mine.get(r) == v for r, v in theirs.items() if r in mine) \
                and sum(mine.get(r) == v for r, v in theirs.items()) >= len(REQUIRED):
            return name
    return None


def preset_candidates(sk: Skeleton) -> Iterator[Tuple[str, Dict[str, str]]]:
    """``(preset, roles)`` for each preset whose every joint name ``sk`` has, in preset order; the
    caller keeps the first whose chains follow ``sk``'s hierarchy (:meth:`JointMap.detect`)."""
    keys = {_key(n) for n in sk.names}
    for name, pre in PRESETS.items():
        if all(_key(j) in keys for j in pre.values()):
            try:
                roles = preset_roles(name, sk)
            except KeyframeError:
                continue
            yield name, roles
