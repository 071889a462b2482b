"""The joint hierarchy of a motion: names, parents, offsets and what a BVH file needs back.

Kept apart from :mod:`ninb.motion` (which re-exports :class:`Skeleton` and :class:`BvhNode`):
a skeleton is shared by every motion, model and keyframe set of one rig.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .errors import KeyframeError, NinbValueError, ShapeError
from .joint_names import split_name

__all__ = ["Skeleton", "BvhNode", "check_one_root", "roots_problem"]


def roots_problem(names: Sequence[str], parents: Sequence[int]) -> Optional[str]:
    """What is wrong with a hierarchy of more than one root (joints with parent ``-1``), naming
    them; ``None`` for a single root."""
    roots = [str(names[j]) for j, p in enumerate(parents) if int(p) == -1]
    if len(roots) < 2:
        return None
    others = "ROOT" if len(roots) == 2 else "ROOTs"
    shown = ", ".join(repr(r) for r in roots[:6]) + (f" and {len(roots) - 6} more" if len(roots) > 6 else "")
    return (f"the skeleton has {len(roots)} roots ({shown} have no parent joint); "
            f"a rig is one hierarchy under a single root joint: export the character without the other {others}")


def check_one_root(names: Sequence[str], parents: Sequence[int]) -> None:
    """Raises :class:`~ninb.errors.KeyframeError` naming the roots of a hierarchy with more than one."""
    problem = roots_problem(names, parents)
    if problem is not None:
        raise KeyframeError(problem)

def _is_left(name: str) -> bool:
    return split_name(name)[0] == "l"


@dataclass
class BvhNode:
    """A BVH node that a Motion folds into its root (for instance ``joint_Root``).

    Saving writes it back with its offset in its position channels and zero rotation.
    """

    name: str
    offset: np.ndarray  # in file units
    channels: List[str]


@dataclass
class Skeleton:
    """Joint hierarchy.

    Attributes:
        names: joint names, in topological order.
        parents: (J,) int32, ``-1`` for the root, ``parents[j] < j``.
        offsets: (J, 3) float64 bone offsets in the motion's units. The root's
            offset is zero: its placement lives in ``Motion.root_pos``.
        end_sites: per joint, the End Site offset (3,) or ``None``.
        channels: per joint, the BVH channel names it was read with (kept for saving).
        bvh_prefix: nodes above the root that were composed into it when loading.
        bvh_root_offset: the root's original OFFSET line (file units), written back on save.
        body: the joints a humanoid rig's roles give where its names alone do not
            (``ninb.rig.body``): ``"hips"`` (left, right) for facing, ``"feet"`` for contacts,
            ``"mirror"`` each joint's left/right counterpart; empty: found from the names.
    """

    names: List[str]
    parents: np.ndarray
    offsets: np.ndarray
    end_sites: List[Optional[np.ndarray]] = field(default_factory=list)
    channels: List[List[str]] = field(default_factory=list)
    bvh_prefix: List[BvhNode] = field(default_factory=list)
    bvh_root_offset: Optional[np.ndarray] = None
    body: Dict[str, List[int]] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int32).reshape(-1)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        j = len(self.names)
        if self.parents.shape != (j,):
            raise ShapeError(f"parents: expected shape ({j},), got {self.parents.shape}")
        if self.offsets.shape != (j, 3):
            raise ShapeError(f"offsets: expected shape ({j}, 3), got {self.offsets.shape}")
        check_one_root(self.names, self.parents)
        for k, p in enumerate(self.parents):
            if p >= k or p < -1 or (k > 0 and p < 0):
                raise NinbValueError(
                    f"parents: joint {k} ({self.names[k]}) has parent {p}; expected a single root at 0 "
                    "and parents[j] < j"
                )
        if not self.end_sites:
            self.end_sites = [None] * j
        if not self.channels:
            rot = ["Zrotation", "Xrotation", "Yrotation"]
            self.channels = [["Xposition", "Yposition", "Zposition"] + rot] + [list(rot) for _ in range(j - 1)]

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise NinbValueError(f"joint {name!r} is not in the skeleton ({', '.join(self.names)})") from None

    def mirror_map(self) -> np.ndarray:
        """Index of each joint's left/right counterpart (itself for centre joints): the joint of
        the other side with the same base name (:func:`ninb.joint_names.split_name`), where one is."""
        if "mirror" in self.body:
            return np.asarray(self.body["mirror"], dtype=np.int64)
        out = np.arange(self.n_joints)
        named = [split_name(n) for n in self.names]
        index: Dict[Tuple[str, str], List[int]] = {}
        for j, (side, base) in enumerate(named):
            if side is not None:
                index.setdefault((side, base), []).append(j)
        for j, (side, base) in enumerate(named):
            other = index.get(("r" if side == "l" else "l", base)) if side is not None else None
            if other is not None and len(other) == 1 and len(index[(side, base)]) == 1:
                out[j] = other[0]
        return out

    def foot_joints(self) -> List[int]:
        """Joints used for contacts and foot skating: feet and toes, left then right."""
        if "feet" in self.body:
            return [int(j) for j in self.body["feet"]]
        pats = [r"foot", r"toe", r"ankle"]
        feet = [j for j, n in enumerate(self.names) if any(re.search(p, n, re.I) for p in pats)]
        feet = [j for j in feet if self.names[j].lower().find("end") < 0]
        return sorted(feet, key=lambda j: (not _is_left(self.names[j]), j))

    def hip_pair(self) -> Tuple[int, int]:
        """(left, right) joint indices spanning the body's left-right axis."""
        if "hips" in self.body:
            left, right = self.body["hips"]
            return int(left), int(right)
        m = self.mirror_map()
        pairs = [(j, int(m[j])) for j in range(self.n_joints) if m[j] != j and _is_left(self.names[j])]
        if not pairs:
            raise NinbValueError("skeleton has no left/right joint pair; cannot find the facing direction")
        root_children = [p for p in pairs if self.parents[p[0]] == 0]
        legs = [p for p in pairs if re.search(r"(leg|thigh|hip)", self.names[p[0]], re.I)]
        return (legs or root_children or pairs)[0]

    def same_as(self, other: "Skeleton", atol: float = 1e-4) -> bool:
        return (
            self.names == other.names
            and np.array_equal(self.parents, other.parents)
            and np.allclose(self.offsets, other.offsets, atol=atol)
        )

    def to_dict(self) -> dict:
        return {
            "names": list(self.names),
            "parents": self.parents.tolist(),
            "offsets": self.offsets.tolist(),
            "end_sites": [None if e is None else np.asarray(e).tolist() for e in self.end_sites],
            "channels": [list(c) for c in self.channels],
            "bvh_prefix": [
                {"name": n.name, "offset": np.asarray(n.offset).tolist(), "channels": list(n.channels)}
                for n in self.bvh_prefix
            ],
            "bvh_root_offset": None if self.bvh_root_offset is None else np.asarray(self.bvh_root_offset).tolist(),
            **({"body": {k: [int(j) for j in v] for k, v in self.body.items()}} if self.body else {}),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Skeleton":
        return cls(
            names=list(d["names"]),
            parents=np.asarray(d["parents"], dtype=np.int32),
            offsets=np.asarray(d["offsets"], dtype=np.float64),
            end_sites=[None if e is None else np.asarray(e, dtype=np.float64) for e in d.get("end_sites") or []],
            channels=[list(c) for c in d.get("channels") or []],
            bvh_prefix=[
                BvhNode(n["name"], np.asarray(n["offset"], dtype=np.float64), list(n["channels"]))
                for n in d.get("bvh_prefix") or []
            ],
            bvh_root_offset=None if d.get("bvh_root_offset") is None else np.asarray(d["bvh_root_offset"]),
            body={k: [int(j) for j in v] for k, v in (d.get("body") or {}).items()},
        )
