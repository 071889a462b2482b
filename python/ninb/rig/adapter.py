"""Keyframes on any humanoid rig in, in-betweens on that rig out.

:func:`adapt_keysets` puts each keyframe set into metres (the unit inferred from the rig's
height unless the keys were loaded with a scale), retargets its poses onto the model's
skeleton, and returns a :class:`RigContext` that carries the model's in-betweens back:
:meth:`RigContext.back` retargets them onto the keys' own skeleton, the joints the model does
not have (fingers, twist bones) and the bone ends it cannot aim (hands, head, toes) following
the keys' own rotations, interpolated between keys.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ..errors import KeyframeError
from ..keyframes import Keyframes
from ..kinematics import slerp_reference
from ..motion import Motion
from ..rotations import matrix_to_quat, sixd_to_matrix
from ..skeleton import Skeleton
from .joint_map import JointMap
from .presets import PRESETS
from .retarget import retarget
from .units import check_height, infer_units

__all__ = ["RigContext", "adapt_keysets", "check_rig", "reference_pose", "resolve_rig", "RigOption", "same_rig"]

#: what ``rig=`` takes: "auto", a preset name, a JointMap, a map file, or None (model's skeleton only)
RigOption = Union[None, str, os.PathLike, JointMap]


def same_rig(a: Skeleton, b: Skeleton) -> bool:
    """Whether ``a`` has ``b``'s joints and hierarchy (the model's own skeleton)."""
    return a.names == b.names and np.array_equal(a.parents, b.parents)


def resolve_rig(rig: RigOption, skeleton: Skeleton, name: str = "rig") -> JointMap:
    """The joint map that ``rig`` means for ``skeleton``."""
    if isinstance(rig, JointMap):
        rig.indices(skeleton)
        return rig
    if isinstance(rig, (str, os.PathLike)):
        text = os.fspath(rig)
        if text == "auto":
            return JointMap.detect(skeleton)
        if text.lower() in PRESETS:
            return JointMap.from_preset(text.lower(), skeleton)
        if text.endswith(".json") or os.path.exists(text):
            jm = JointMap.from_json(text)
            jm.indices(skeleton)
            return jm
        raise KeyframeError(f"{name}: {text!r} is neither 'auto', a preset ({', '.join(PRESETS)}) nor a joint map file")
    raise KeyframeError(f"{name}: expected 'auto', a preset name, a ninb.JointMap, a map file or None, "
                        f"got {type(rig).__name__}")


def _scaled(sk: Skeleton, per: float) -> Skeleton:
    if per == 1.0:
        return sk
    return replace(sk, offsets=sk.offsets * per,
                   end_sites=[None if e is None else np.asarray(e) * per for e in sk.end_sites])


@dataclass
class RigContext:
    """One keyframe set's rig: its keys in metres, its map, the model's, and the inferred unit."""

    keys: Keyframes
    joint_map: JointMap
    model_map: JointMap
    unit: str
    metres_per_unit: float
    height: float

    def record(self) -> dict:
        """What ``run.json`` records of the rig."""
        return {"joints": self.keys.skeleton.n_joints, "preset": self.joint_map.preset, "unit": self.unit,
                "metres_per_unit": self.metres_per_unit, "height_m": round(self.height, 4),
                "map": dict(self.joint_map.roles)}

    def back(self, motions: Sequence[Motion]) -> List[Motion]:
        """The model's in-betweens of this set on the keys' skeleton (units of the keys' file)."""
        out = []
        for m in motions:
            rot, _ = slerp_reference(self.keys.frames, self.keys.local_rot, self.keys.root_pos, m.n_frames)
            r = retarget(m, self.keys.skeleton, self.model_map, self.joint_map, hold=rot)
            r.fps, r.scale, r.units, r.name = m.fps, self.keys.scale, "m", m.name
            out.append(r)
        return out


def reference_pose(rot6: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(J, 4) local rotations of a skeleton's typical pose from (J, 6) mean root-relative global
    rotations (6D, :mod:`ninb.rotations`; the model's feature means), the root at identity."""
    glob = sixd_to_matrix(np.asarray(rot6, dtype=np.float64))
    glob[0] = np.eye(3)
    local = np.empty_like(glob)
    for j, p in enumerate(parents):
        local[j] = glob[j] if p < 0 else glob[p].T @ glob[j]
    return matrix_to_quat(np.ascontiguousarray(local))


def _full_body_map(keys: Keyframes, rig: RigOption) -> Tuple[JointMap, Dict[str, int]]:
    """The joint map of ``keys``' rig and its role -> joint indices; partial keys are refused."""
    jm = resolve_rig(rig, keys.skeleton)
    if keys.is_partial:
        raise KeyframeError("partial keys (joint positions, root paths) work on the model's skeleton only; "
                            "give full-body keys on this rig")
    return jm, jm.indices(keys.skeleton)

def check_rig(keys: Keyframes, model_skeleton: Skeleton, rig: RigOption = "auto") -> None:
    """Raises :class:`KeyframeError` (naming what is wrong) where :func:`adapt_keysets` would
    refuse the rig of ``keys``; nothing is retargeted (a service checks a request with it)."""
    if rig is None or same_rig(keys.skeleton, model_skeleton):
        return
    jm, idx = _full_body_map(keys, rig)
    if keys.scale == 1.0:
        infer_units(keys.skeleton, idx)
    else:
        check_height(keys.skeleton, idx, keys.scale)


def _model_body(keys: Keyframes, model_skeleton: Skeleton) -> Keyframes:
    """Keys on the model's rig read from a file take the model's facing, feet and sides
    (:attr:`Skeleton.body`), which the file does not carry."""
    if (isinstance(keys, Keyframes) and model_skeleton.body and keys.skeleton.body != model_skeleton.body
            and same_rig(keys.skeleton, model_skeleton)):
        return replace(keys, skeleton=replace(keys.skeleton, body=dict(model_skeleton.body)))
    return keys


def adapt_keysets(keysets: Sequence[Keyframes], model_skeleton: Skeleton, rig: RigOption,
                  reference: Optional[np.ndarray] = None) -> Tuple[List[Keyframes], List[Optional[RigContext]]]:
    """Per set, the keys on the model's skeleton and their :class:`RigContext` (``None`` for a set
    already on the model's skeleton, or with ``rig=None``). ``reference``: (J_model, 4) local
    rotations of the model's typical pose (:func:`reference_pose`), which the retargeted keys keep
    for the joints it cannot aim and twist from, so they look like the model's training data."""
    keysets = [_model_body(k, model_skeleton) for k in keysets]
    if rig is None:
        return list(keysets), [None] * len(keysets)
    model_map = JointMap.detect(model_skeleton)
    out: List[Keyframes] = []
    ctxs: List[Optional[RigContext]] = []
    for i, keys in enumerate(keysets):
        where = "keyframes" if len(keysets) == 1 else f"keysets[{i}]"
        if not isinstance(keys, Keyframes) or same_rig(keys.skeleton, model_skeleton):
            out.append(keys)
            ctxs.append(None)
            continue
        try:
            jm, idx = _full_body_map(keys, rig)
            if keys.scale == 1.0:
                unit, per, height = infer_units(keys.skeleton, idx)
            else:
                unit, per, height = "m", 1.0, check_height(keys.skeleton, idx, keys.scale)
        except KeyframeError as e:
            raise KeyframeError(f"{where}: {e}") from None
        sk = _scaled(keys.skeleton, per)
        mine = Keyframes(sk, keys.frames, keys.local_rot, keys.root_pos * per, keys.fps, keys.scale * per)
        pose = Motion(sk, mine.local_rot, mine.root_pos, keys.fps, mine.scale, "m")
        hold = None if reference is None else np.broadcast_to(reference, (len(keys), model_skeleton.n_joints, 4))
        km = retarget(pose, model_skeleton, jm, model_map, hold=hold)
        out.append(Keyframes(model_skeleton, keys.frames, km.local_rot, km.root_pos, keys.fps, 1.0))
        ctxs.append(RigContext(mine, jm, model_map, unit, per, height))
    return out, ctxs
