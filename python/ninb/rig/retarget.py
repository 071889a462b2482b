"""Retargeting between humanoid rigs from the mapped joints' world positions.

Rest poses and joint-frame conventions differ between rigs (a T-pose, an A-pose, bones along
local X, frames rotated any way a tool exported them), so nothing here reads a source joint's
local rotation. From the source's world positions, each mapped target bone is turned onto the
source bone's world direction: the hips and the chest take a full frame (their bone up the
spine, and the left-right axis of the thighs or of the shoulders), every other bone the
smallest rotation from where its parent and its held local rotation (the target's rest, or
the ``hold`` given) carry it, so its twist comes from the bones above and the hold. Ends
without a bone to aim (hands, head, toes) and unmapped joints keep their held rotation. The root translation is the source's hips path
scaled by the ratio of leg lengths, so the target's units and proportions are kept.
"""

from __future__ import annotations

import math
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ..errors import KeyframeError
from ..motion import Motion, quat_fix
from ..rotations import axis_angle_to_quat, matrix_to_quat, quat_to_axis_angle, quat_to_matrix
from ..skeleton import Skeleton
from .joint_map import JointMap
from .roles import AIMS, LIMBS, SPINE

__all__ = ["retarget", "leg_length", "resolve_map"]

_EPS = 1e-9


def resolve_map(skeleton: Skeleton, jmap: Optional[JointMap], name: str) -> Tuple[JointMap, Dict[str, int]]:
    """``jmap`` (detected when ``None``) and its role -> joint index on ``skeleton``."""
    if jmap is None:
        jmap = JointMap.detect(skeleton)
    elif not isinstance(jmap, JointMap):
        raise KeyframeError(f"{name}: expected a ninb.JointMap or None, got {type(jmap).__name__}")
    return jmap, jmap.indices(skeleton)


def _path_down(parents: np.ndarray, top: int, bottom: int) -> List[int]:
    """Joints after ``top`` down to ``bottom`` (inclusive), top-down."""
    out = []
    j = bottom
    while j != top:
        if j < 0:
            raise KeyframeError(f"rig: joint {bottom} is not below joint {top}")
        out.append(j)
        j = int(parents[j])
    return out[::-1]


def leg_length(skeleton: Skeleton, idx: Dict[str, int]) -> float:
    """Mean over both legs of the bone lengths from the thigh down to the foot (skeleton units)."""
    total = []
    for chain in LIMBS.values():
        length = 0.0
        for a, b in zip(chain, chain[1:]):
            length += sum(math.hypot(*skeleton.offsets[k]) for k in _path_down(skeleton.parents, idx[a], idx[b]))
        total.append(length)
    return float(np.mean(total))


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, _EPS)


def _frame(up: np.ndarray, across: np.ndarray) -> np.ndarray:
    """(..., 3, 3) orthonormal columns (across, up, across x up) from two directions."""
    y = _unit(up)
    x = _unit(across - np.sum(across * y, axis=-1, keepdims=True) * y)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) smallest rotations turning directions ``a`` onto ``b`` (identity where one is zero)."""
    ua, ub = _unit(a), _unit(b)
    axis = np.cross(ua, ub)
    w = 1.0 + np.sum(ua * ub, axis=-1, keepdims=True)
    q = np.concatenate([axis, w], axis=-1)
    flip = w[:, 0] < 1e-8  # opposite directions: a half turn about any axis across a
    if flip.any():
        other = np.where(np.abs(ua[flip, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
        q[flip, :3] = _unit(np.cross(ua[flip], other))
        q[flip, 3] = 0.0
    zero = (np.linalg.norm(a, axis=-1) < _EPS) | (np.linalg.norm(b, axis=-1) < _EPS)
    q[zero] = (0.0, 0.0, 0.0, 1.0)
    return quat_to_matrix(np.ascontiguousarray(q))


class _Target:
    """Where the target's joints are relative to each other, with unmapped joints at ``hold``."""

    def __init__(self, sk: Skeleton, hold: np.ndarray):
        self.sk, self.hold = sk, hold  # hold: (T, J, 3, 3) local rotations of the joints not solved

    def vec(self, top: int, bottom: int) -> np.ndarray:
        """(T, 3) from joint ``top`` to ``bottom`` in ``top``'s frame."""
        path = _path_down(self.sk.parents, top, bottom)
        v = np.broadcast_to(self.sk.offsets[path[-1]], (self.hold.shape[0], 3)).copy()
        for k in reversed(path[:-1]):
            v = self.sk.offsets[k] + np.einsum("tij,tj->ti", self.hold[:, k], v)
        return v


def retarget(motion: Motion, target: Union[Skeleton, Motion], source_map: Optional[JointMap] = None,
             target_map: Optional[JointMap] = None, hold: Optional[np.ndarray] = None) -> Motion:
    """``motion`` on the skeleton of ``target`` (a Skeleton, or a Motion whose fps, scale and
    units are kept too).

    Args:
        motion: the source motion, any humanoid rig.
        target: the target rig; a Motion also gives the output's frame rate and units.
        source_map, target_map: the rigs' joint maps (``None``: :meth:`JointMap.detect`).
        hold: optional (T, J_target, 4) local rotations for the target joints that are not
            solved (unmapped joints and the ends: hands, head, toes); default their rest.
    Returns:
        A Motion on the target skeleton, at the target's fps when ``target`` is a Motion
        (else the source's), with the mapped bones along the source's bone directions.
    Raises:
        KeyframeError: a rig that is not a humanoid the maps can describe, a bad ``hold``.
    """
    if not isinstance(motion, Motion):
        raise KeyframeError(f"motion: expected a ninb.Motion, got {type(motion).__name__}")
    tgt_motion = target if isinstance(target, Motion) else None
    tsk = target.skeleton if isinstance(target, Motion) else target
    if not isinstance(tsk, Skeleton):
        raise KeyframeError(f"target: expected a ninb.Skeleton or ninb.Motion, got {type(target).__name__}")
    smap, sidx = resolve_map(motion.skeleton, source_map, "source_map")
    tmap, tidx = resolve_map(tsk, target_map, "target_map")
    fps = tgt_motion.fps if tgt_motion is not None else motion.fps
    scale = tgt_motion.scale if tgt_motion is not None else motion.scale
    units = tgt_motion.units if tgt_motion is not None else motion.units
    if abs(fps - motion.fps) > 1e-9 * fps:
        motion = motion.resample(fps)
    if hold is None and motion.skeleton.same_as(tsk, atol=0.0) and smap.roles == tmap.roles:
        out = motion.copy()  # a rig onto itself: the motion as it is, bit for bit
        out.skeleton, out.scale, out.units = tsk, scale, units
        return out
    t, j = motion.n_frames, tsk.n_joints
    if hold is None:
        hmat = np.broadcast_to(np.eye(3), (t, j, 3, 3)).copy()
    else:
        h = np.asarray(hold, dtype=np.float64)
        if h.shape != (t, j, 4):
            raise KeyframeError(f"hold: expected shape ({t}, {j}, 4), got {h.shape}")
        hmat = np.asarray(quat_to_matrix(np.ascontiguousarray(h)), dtype=np.float64)
    src = motion.global_positions()
    sp = {r: src[:, i] for r, i in sidx.items()}
    ratio = leg_length(tsk, tidx) / max(leg_length(motion.skeleton, sidx), _EPS)
    tg = _Target(tsk, hmat)
    role_of = {i: r for r, i in tidx.items()}
    g = np.empty((t, j, 3, 3))
    pos = np.zeros((t, j, 3))
    par = tsk.parents
    eye = np.broadcast_to(np.eye(3), (t, 3, 3))
    for k in range(j):
        p = int(par[k])
        gp = eye if p < 0 else g[:, p]
        if p >= 0:
            pos[:, k] = pos[:, p] + np.einsum("tij,j->ti", gp, tsk.offsets[k])
        role = role_of.get(k)
        solved = _solve(role, k, gp, sp, tidx, tg) if role is not None else None
        g[:, k] = np.einsum("tij,tjk->tik", gp, hmat[:, k]) if solved is None else solved
    local = _locals(g, par)
    hips = tidx["hips"]
    root = sp["hips"] * ratio - pos[:, hips]
    # heights: the hips' height scaled, then the whole path moved so that the lowest foot joint is
    # as high above the ground as the source's (scaled); rigs whose hip joints sit lower or higher
    # above the thighs would otherwise float or sink
    feet = [r for r in ("foot_l", "foot_r", "toe_l", "toe_r") if r in sp and r in tidx]
    src_low = np.min([sp[r][:, 1] for r in feet], axis=0) * ratio
    tgt_low = np.min([root[:, 1] + pos[:, tidx[r], 1] for r in feet], axis=0)
    root[:, 1] += float(np.median(src_low - tgt_low))
    q = matrix_to_quat(np.ascontiguousarray(local))
    return Motion(tsk, quat_fix(q), root, fps, scale, units, motion.name)


def _locals(g: np.ndarray, parents: np.ndarray) -> np.ndarray:
    out = np.empty_like(g)
    for k, p in enumerate(parents):
        out[:, k] = g[:, k] if p < 0 else np.einsum("tji,tjk->tik", g[:, p], g[:, k])
    return out


def _reach(role: str, k: int, options: Sequence[str], sp: Dict[str, np.ndarray], tidx: Dict[str, int],
           tg: _Target) -> Optional[Tuple[str, np.ndarray]]:
    """The first of ``options`` both rigs have at a distance from ``role`` (a zero-length bone
    has no direction), with its (T, 3) rest vector from target joint ``k``."""
    for aim in options:
        if aim in sp and aim in tidx:
            rest = tg.vec(k, tidx[aim])
            if np.linalg.norm(rest, axis=-1).min() > _EPS and np.linalg.norm(sp[aim] - sp[role], axis=-1).min() > _EPS:
                return aim, rest
    return None


def _solve(role: str, k: int, gp: np.ndarray, sp: Dict[str, np.ndarray], tidx: Dict[str, int],
           tg: _Target) -> Optional[np.ndarray]:
    """The world rotation of target joint ``k`` playing ``role``, or ``None`` to keep its hold."""
    if role not in sp:
        return None
    if role in ("hips", "chest"):
        found = _reach(role, k, SPINE + ("chest", "neck", "head") if role == "hips" else ("neck", "head"), sp, tidx, tg)
        if found is None:
            return None
        up, up_rest = found
        if role == "hips":
            left, right = "thigh_l", "thigh_r"
        else:
            left, right = "upper_arm_l", "upper_arm_r"
            if all(r in sp and r in tidx for r in ("clavicle_l", "clavicle_r")):
                # the clavicles' roots, when they are apart on both rigs (not at the chest's own point)
                def apart(a: np.ndarray, b: np.ndarray) -> bool:
                    return bool(np.linalg.norm(a, axis=-1).min() > 0.2 * np.linalg.norm(b, axis=-1).max())
                if apart(sp["clavicle_l"] - sp["clavicle_r"], sp[left] - sp[right]) and apart(
                        tg.vec(k, tidx["clavicle_l"]) - tg.vec(k, tidx["clavicle_r"]),
                        tg.vec(k, tidx[left]) - tg.vec(k, tidx[right])):
                    left, right = "clavicle_l", "clavicle_r"
        want = _frame(sp[up] - sp[role], sp[left] - sp[right])
        rest = _frame(up_rest, tg.vec(k, tidx[left]) - tg.vec(k, tidx[right]))
        return np.einsum("tij,tkj->tik", want, rest)
    found = _reach(role, k, AIMS.get(role, ()), sp, tidx, tg)
    if found is None:
        return None
    aim, rest = found
    base = np.einsum("tij,tjk->tik", gp, tg.hold[:, k])  # the joint at its held rotation: its twist
    cur = np.einsum("tij,tj->ti", base, rest)
    want = sp[aim] - sp[role]
    g = np.einsum("tij,tjk->tik", _swing(cur, want), base)
    if role[:-2] not in _HINGED:
        return g
    nxt = _reach(aim, tidx[aim], AIMS.get(aim, ()), sp, tidx, tg)
    if nxt is None:
        return g
    # a bent limb says its own twist: the plane of this bone and the next (the knee's, the
    # elbow's), where the limb is bent both in the source and at the hold
    rest_next = tg.vec(k, tidx[nxt[0]]) - rest
    src_next = sp[nxt[0]] - sp[aim]
    bend = np.minimum(_bent(want, src_next), _bent(rest, rest_next))
    w = np.clip((bend - _BENT[0]) / (_BENT[1] - _BENT[0]), 0.0, 1.0)
    if not w.any():
        return g
    planar = np.einsum("tij,tkj->tik", _frame(want, src_next), _frame(rest, rest_next))
    turn = quat_to_axis_angle(matrix_to_quat(np.ascontiguousarray(np.einsum("tij,tkj->tik", planar, g))))
    return np.einsum("tij,tjk->tik", quat_to_matrix(axis_angle_to_quat(turn * w[:, None])), g)


#: the limb bones whose twist follows the hinge below them (knee, elbow) when it is bent
_HINGED = ("upper_arm", "thigh")
#: sine of the bend below which a limb counts as straight, and above which as fully bent
_BENT = (0.05, 0.2)


def _bent(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T,) sine of the angle between two bones."""
    return np.linalg.norm(np.cross(_unit(a), _unit(b)), axis=-1)
