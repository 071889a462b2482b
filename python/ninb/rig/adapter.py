"""Keyframes on any humanoid rig in, in-betweens on that rig out.

:func:`adapt_keysets` puts each keyframe set into metres (the unit inferred from the rig's
height unless the keys were loaded with a scale), retargets its poses onto the model's
skeleton (partial keys: their constrained joints by role, positions scaled like the root
path), and returns a :class:`RigContext` that carries the model's in-betweens back:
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
from .retarget import leg_length, retarget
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


def _rig_map(keys: Keyframes, rig: RigOption, model_map: JointMap, model_skeleton: Skeleton
             ) -> Tuple[JointMap, Dict[str, int]]:
    """The joint map of ``keys``' rig and its role -> joint indices; partial keys must constrain
    joints the model has (:func:`_partial_targets`)."""
    jm = resolve_rig(rig, keys.skeleton)
    idx = jm.indices(keys.skeleton)
    if keys.is_partial:
        _partial_targets(keys, idx, model_map.indices(model_skeleton))
    return jm, idx


def _partial_targets(keys: Keyframes, idx: Dict[str, int], model_idx: Dict[str, int]) -> Dict[int, int]:
    """user joint -> model joint of every joint whose position a partial key constrains (0: the
    model's root, its hips); a :class:`KeyframeError` naming a joint the model cannot take."""
    assert keys.joint_mask is not None and keys.root_mask is not None
    names, role_of = keys.skeleton.names, {i: r for r, i in idx.items()}
    partial = ~keys.full_keys
    if model_idx.get("hips") != 0:
        raise KeyframeError("partial keys on another rig need a model whose root is its hips")
    if (keys.root_mask & partial).any() and role_of.get(0) != "hips":
        hips = names[idx["hips"]] if "hips" in idx else "?"
        raise KeyframeError(f"root_position: the root joint {names[0]!r} of this rig is not its hips ({hips!r}); "
                            f"constrain the hips' position instead")
    out: Dict[int, int] = {}
    for j in np.flatnonzero(keys.joint_mask[partial][:, 1:].any(axis=0)) + 1:
        role = role_of.get(int(j))
        if role is None or role not in model_idx:
            raise KeyframeError(f"positions: joint {names[j]!r} plays no role the model has (mapped: "
                                f"{', '.join(names[i] for r, i in idx.items() if r in model_idx)})")
        out[int(j)] = model_idx[role]
    if 0 in out.values() and (keys.root_mask & partial).any():
        raise KeyframeError("positions: the hips' position and the root position are both constrained; give one")
    return out


def _partial_on_model(mine: Keyframes, posed: Motion, model_skeleton: Skeleton, targets: Dict[int, int],
                      ratio: float) -> Keyframes:
    """``mine``'s partial keys (metres, the user's rig) on the model's skeleton: full-body keys
    take their retargeted poses (``posed``), constrained positions and root paths scale by the
    legs' ``ratio`` (as the retargeted root path does), facings carry over."""
    assert mine.joint_mask is not None and mine.root_mask is not None and mine.ground_only is not None
    assert mine.positions is not None and mine.facing is not None
    k, jn = len(mine), model_skeleton.n_joints
    full = mine.full_keys
    jmask = np.zeros((k, jn), dtype=bool)
    jmask[:, 0] = mine.joint_mask[:, 0]
    rmask, ground = mine.root_mask.copy(), mine.ground_only.copy()
    root = np.where(full[:, None], posed.root_pos, mine.root_pos * ratio)
    positions = posed.global_positions().copy()
    for j, m in targets.items():
        rows = mine.joint_mask[:, j] & ~full
        if m == 0:
            rmask[rows], ground[rows] = True, False
            root[rows] = mine.positions[rows, j] * ratio
        else:
            jmask[rows, m] = True
            positions[rows, m] = mine.positions[rows, j] * ratio
    jmask[full], rmask[full], ground[full] = True, True, False
    return Keyframes(model_skeleton, mine.frames, posed.local_rot, root, mine.fps, 1.0, joint_mask=jmask,
                     root_mask=rmask, ground_only=ground, positions=positions, facing=np.array(mine.facing))

def check_rig(keys: Keyframes, model_skeleton: Skeleton, rig: RigOption = "auto") -> None:
    """Raises :class:`KeyframeError` (naming what is wrong) where :func:`adapt_keysets` would
    refuse the rig of ``keys``; nothing is retargeted (a service checks a request with it)."""
    if rig is None or same_rig(keys.skeleton, model_skeleton):
        return
    jm, idx = _rig_map(keys, rig, JointMap.detect(model_skeleton), model_skeleton)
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
            jm, idx = _rig_map(keys, rig, model_map, model_skeleton)
            if keys.scale == 1.0:
                unit, per, height = infer_units(keys.skeleton, idx)
            else:
                unit, per, height = "m", 1.0, check_height(keys.skeleton, idx, keys.scale)
        except KeyframeError as e:
            raise KeyframeError(f"{where}: {e}") from None
        sk = _scaled(keys.skeleton, per)
        if keys.is_partial:
            mine = Keyframes(sk, keys.frames, keys.local_rot, keys.root_pos * per, keys.fps, keys.scale * per,
                             joint_mask=keys.joint_mask, root_mask=keys.root_mask, ground_only=keys.ground_only,
                             positions=np.asarray(keys.positions) * per, facing=keys.facing)
        else:
            mine = Keyframes(sk, keys.frames, keys.local_rot, keys.root_pos * per, keys.fps, keys.scale * per)
        pose = Motion(sk, mine.local_rot, mine.root_pos, keys.fps, mine.scale, "m")
        hold = None if reference is None else np.broadcast_to(reference, (len(keys), model_skeleton.n_joints, 4))
        km = retarget(pose, model_skeleton, jm, model_map, hold=hold)
        if keys.is_partial:
            model_idx = model_map.indices(model_skeleton)
            ratio = leg_length(model_skeleton, model_idx) / max(leg_length(sk, idx), 1e-9)
            try:
                out.append(_partial_on_model(mine, km, model_skeleton, _partial_targets(mine, idx, model_idx), ratio))
            except KeyframeError as e:
                raise KeyframeError(f"{where}: {e}") from None
        else:
            out.append(Keyframes(model_skeleton, keys.frames, km.local_rot, km.root_pos, keys.fps, 1.0))
        ctxs.append(RigContext(mine, jm, model_map, unit, per, height))
    return out, ctxs
