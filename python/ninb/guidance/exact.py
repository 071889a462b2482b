"""Exact keyframe hits: at each key frame the motion's pose is made to meet the key exactly,
each correction spread over the neighbouring frames with the project's Gaussian keyframe
weights (:func:`ninb.kinematics.keyframe_weights`).

A full-body key sets every local rotation and the root position. A partial key
(:mod:`ninb.keyframes`) changes the pose as little as it can: the root moves onto its
constrained axes, the root turns about +Y onto the keyed facing, and a damped least-squares
IK (:func:`_solve_positions`) bends the joints between the root and each constrained joint
(never the root itself) until their global positions meet the targets.
"""

from __future__ import annotations

import warnings
from typing import List, Tuple

import numpy as np

from ..keyframes import Keyframes
from ..kinematics import forward_kinematics, keyframe_weights
from ..rotations import axis_angle_to_quat, quat_inverse, quat_mul, quat_to_axis_angle, quat_to_matrix
from ._postcheck import MotionOrList, as_motions, check_frames, check_keys, interp_keys, key_masks, new_motion

__all__ = ["exact_hits"]

# the truncated Gaussian of keyframe_weights is exp(-4.5) at the window's edge and 0 one
# frame later; shifting it down by that value removes the 1 % step there
_EDGE = float(np.exp(-4.5))


def _envelope(frames: np.ndarray, length: int, window: int) -> np.ndarray:
    """(T,) blend weight: 1 at the key frames, falling off around them.

    Each key's Gaussian weight (:func:`ninb.kinematics.keyframe_weights` of that key
    alone, shifted to reach exactly 0 at the window's edge) is combined as
    ``1 - prod_k (1 - w_k)``: 1 at every key like the max over keys, but smooth where
    two keys' windows overlap (the max has a kink half-way between them, and a kink
    shows up as a jerk spike)."""
    if window == 0:
        w = np.zeros(length)
        w[frames] = 1.0
        return w
    one_hot = np.zeros((len(frames), length), dtype=bool)
    one_hot[np.arange(len(frames)), frames] = True
    wk = np.clip((keyframe_weights(one_hot, window) - _EDGE) / (1.0 - _EDGE), 0.0, 1.0)
    return 1.0 - np.prod(1.0 - wk, axis=0)


def exact_hits(motions: MotionOrList, keyframes: Keyframes, window: int = 45) -> MotionOrList:
    """Makes the keyed joints hit their keyframes exactly, blending the correction in time.

    At each key frame ``f_k`` the correction of joint ``j`` is the rotation
    ``c = key_rot[k, j] * inverse(rot[f_k, j])`` (applied on the parent side) and the
    root's is the offset ``key_root[k] - root[f_k]``. Between keys the corrections are
    blended with a smootherstep (rotations in their axis-angle logarithm), held beyond
    the first / last key, and scaled by an envelope ``w[t]`` built from the Gaussian
    weights of :func:`ninb.kinematics.keyframe_weights` (1 at the keys, a Gaussian of
    half-width ``window`` frames around each, reaching 0 at the window's edge, keys
    combined as ``1 - prod(1 - w_k)``): the rotation
    correction at ``t`` is the slerp from identity toward it by ``w[t]``, the root
    offset is scaled linearly. Frames farther than ``window`` from every key are left
    bit-identical. Partial keys meet what they constrain (joint positions, the root on
    its axes, the facing: see the module docstring) to 1e-6 m, the pose at the key frame
    moved as little as the IK can; every joint's correction is then pinned at every key
    frame, so all keys stay exact together. A target the IK cannot reach (a joint that only
    the root could move, a limb too short) gets a ``UserWarning`` with the distance left.

    Args:
        motions: a Motion or a list of them (e.g. the samples of one request).
        keyframes: the keys, of the same skeleton and fps, inside each motion.
        window: half-width of the blend in frames (0: change only the key frames).

    Returns:
        New Motion(s), the same kind as ``motions``.

    Raises:
        KeyframeError: keys of another skeleton or fps, or frames outside a motion.
        NinbValueError: a motion with NaN or inf, a bad ``window``.
    """
    ms, single = as_motions(motions, "motions")
    window = check_frames(window, "window")
    for i, m in enumerate(ms):
        check_keys(keyframes, m, "motions" if single else f"motions[{i}]")
    jm, rm = key_masks(keyframes)
    frames = keyframes.frames.astype(np.int64)
    if keyframes.is_partial:
        return _exact_partial(ms, keyframes, window, single)
    out = []
    for m in ms:
        length = m.n_frames
        rot = m.local_rot.copy()
        root = m.root_pos.copy()
        for j in range(m.n_joints):
            ks = np.flatnonzero(jm[:, j])
            if not len(ks):
                continue
            f = frames[ks]
            c = quat_mul(keyframes.local_rot[ks, j], quat_inverse(m.local_rot[f, j]))
            c = np.where(c[:, 3:4] < 0, -c, c)  # shortest path from the identity
            field = interp_keys(f, quat_to_axis_angle(c), length)
            env = _envelope(f, length, window)
            touched = env > 0
            corr = axis_angle_to_quat(np.ascontiguousarray(field[touched] * env[touched, None]))
            rot[touched, j] = quat_mul(corr, m.local_rot[touched, j])
            rot[f, j] = keyframes.local_rot[ks, j]  # the key itself, not its round-off
        ks = np.flatnonzero(rm)
        if len(ks):
            f = frames[ks]
            field = interp_keys(f, keyframes.root_pos[ks] - m.root_pos[f], length)
            root = root + field * _envelope(f, length, window)[:, None]
            root[f] = keyframes.root_pos[ks]
        out.append(new_motion(m, rot, root))
    return out[0] if single else out


def _exact_partial(ms: List, keys: Keyframes, window: int, single: bool) -> MotionOrList:
    """:func:`exact_hits` for a set with partial keys: solve each key frame's pose, then blend
    the per-joint corrections (pinned at every key) as the full-body path does."""
    frames = keys.frames.astype(np.int64)
    sk = keys.skeleton
    full = keys.full_keys
    out = []
    for m in ms:
        length = m.n_frames
        solved_rot = m.local_rot[frames].copy()
        solved_root = m.root_pos[frames].copy()
        for i in range(len(keys)):
            if full[i]:
                solved_rot[i], solved_root[i] = keys.local_rot[i], keys.root_pos[i]
            else:
                solved_rot[i], solved_root[i] = _solve_key(sk, keys, i, solved_rot[i], solved_root[i], int(frames[i]))
        env = _envelope(frames, length, window)
        touched = env > 0
        rot = m.local_rot.copy()
        for j in range(m.n_joints):
            if np.array_equal(solved_rot[:, j], m.local_rot[frames, j]):
                continue  # untouched at every key: left bit-identical
            c = quat_mul(solved_rot[:, j], quat_inverse(m.local_rot[frames, j]))
            c = np.where(c[:, 3:4] < 0, -c, c)
            aa = quat_to_axis_angle(c)
            field = interp_keys(frames, aa, length)
            corr = axis_angle_to_quat(np.ascontiguousarray(field[touched] * env[touched, None]))
            rot[touched, j] = quat_mul(corr, m.local_rot[touched, j])
            rot[frames, j] = solved_rot[:, j]
        field = interp_keys(frames, solved_root - m.root_pos[frames], length)
        root = m.root_pos + field * env[:, None]
        root[frames] = solved_root
        out.append(new_motion(m, rot, root))
    return out[0] if single else out


def _solve_key(sk, keys: Keyframes, i: int, rot: np.ndarray, root: np.ndarray, frame: int) -> Tuple[np.ndarray, np.ndarray]:
    """The pose (J, 4), (3,) near ``rot``/``root`` that meets partial key ``i``."""
    from ..keyframes import _headings

    rot, root = rot.copy(), root.copy()
    axes = keys.root_axes()[i]
    root[axes] = keys.root_pos[i, axes]
    jm = keys.joint_mask[i]  # type: ignore[index]
    heading = float(keys.facing[i]) if jm[0] else None  # type: ignore[index]
    if heading is not None:  # turn the root about +Y onto the keyed heading (the IK keeps it)
        now = float(_headings(sk, rot[None], root[None])[0])
        if np.isfinite(now):
            d = heading - now
            rot[0] = quat_mul(np.array([0.0, np.sin(d / 2), 0.0, np.cos(d / 2)]), rot[0])
    targets = np.flatnonzero(jm[1:]) + 1
    if len(targets):
        rot, root = _solve_positions(sk, rot, root, targets, keys.positions[i, targets], ~axes, heading, frame)  # type: ignore[index]
    return rot, root


#: per-unit cost of each kind of change in the IK (a radian of a joint, of the root's turn, a
#: metre of the root's move): bend the limbs first, move the whole body only when they cannot reach
_COST_JOINT, _COST_ROOT_TURN, _COST_ROOT_MOVE = 1.0, 3.0, 10.0


def _solve_positions(sk, rot: np.ndarray, root: np.ndarray, joints: np.ndarray, want: np.ndarray,
                     free_axes: np.ndarray, heading, frame: int, iterations: int = 100, tol: float = 1e-7,
                     damping: float = 1e-6) -> Tuple[np.ndarray, np.ndarray]:
    """Damped least squares (Levenberg-Marquardt) for global positions ``want`` of ``joints``.

    Unknowns: a left (parent-frame) axis-angle increment of every strict ancestor of ``joints``
    below the root, of the root's rotation (in the world frame), and the root's move along
    ``free_axes``; each scaled by its cost above, so the solution is the cheapest change. A
    turn by ``w`` (world frame) of joint ``a`` moves ``p_j`` by ``w x (p_j - p_a)``. With a
    keyed ``heading`` its error (radians about +Y, of the hip axis' normal) is a residual too."""
    par = sk.parents
    movers: List[int] = [0]
    for j in joints:
        a = int(par[j])
        while a > 0:
            if a not in movers:
                movers.append(a)
            a = int(par[a])
    movers.sort()
    free = np.flatnonzero(free_axes)
    off, parents = np.ascontiguousarray(sk.offsets), sk.parents
    left_hip, right_hip = sk.hip_pair()
    desc = {a: {int(j) for j in joints if _is_below(par, int(j), a)} for a in movers}
    cost = np.concatenate([np.full(3 * len(movers), _COST_JOINT), np.full(len(free), _COST_ROOT_MOVE)])
    cost[:3] = _COST_ROOT_TURN

    def evaluate(r: np.ndarray, p: np.ndarray):
        pos, grot = forward_kinematics(np.ascontiguousarray(r[None]), np.ascontiguousarray(p[None]), off, parents)
        res = (want - pos[0, joints]).reshape(-1)
        if heading is not None:
            across = pos[0, left_hip] - pos[0, right_hip]
            now = np.arctan2(-across[2], across[0])
            res = np.append(res, np.angle(np.exp(1j * (heading - now))))
        return res, pos[0], grot[0]

    def increment(r: np.ndarray, p: np.ndarray, step: np.ndarray):
        r, p = r.copy(), p.copy()
        inc = axis_angle_to_quat(np.ascontiguousarray(step[:3 * len(movers)].reshape(-1, 3)))
        r[movers] = quat_mul(inc, r[movers])
        p[free] += step[3 * len(movers):]
        return r, p

    res, pos, grot = evaluate(rot, root)
    lam = damping
    for _ in range(iterations):
        err = float(np.abs(res).max())
        if err < tol:
            break
        gmat = quat_to_matrix(np.ascontiguousarray(grot))
        jac = np.zeros((len(res), len(cost)))
        for c, a in enumerate(movers):
            ga = np.eye(3) if a == 0 else gmat[int(par[a])]
            for r_, j in enumerate(joints):
                if int(j) in desc[a]:
                    v = pos[j] - pos[a]
                    skew = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
                    jac[3 * r_:3 * r_ + 3, 3 * c:3 * c + 3] = -skew @ ga
        for c, ax in enumerate(free):
            jac[np.arange(len(joints)) * 3 + ax, 3 * len(movers) + c] = 1.0
        if heading is not None:  # d(heading) / d(root turn w): the hip axis turns by w x across
            ax_ = pos[left_hip] - pos[right_hip]
            n2 = ax_[0] ** 2 + ax_[2] ** 2
            # heading = atan2(-a_z, a_x): d = (a_z da_x - a_x da_z) / n2, da = w x a
            dadw = -np.array([[0.0, -ax_[2], ax_[1]], [ax_[2], 0.0, -ax_[0]], [-ax_[1], ax_[0], 0.0]])
            jac[-1, :3] = (ax_[2] * dadw[0] - ax_[0] * dadw[2]) / n2
        js = jac / cost
        h = js.T @ js
        step = np.linalg.solve(h + lam * np.eye(len(h)), js.T @ res) / cost
        trial_rot, trial_root = increment(rot, root, step)
        r2, p2, g2 = evaluate(trial_rot, trial_root)
        if np.abs(r2).max() < err:
            rot, root, res, pos, grot = trial_rot, trial_root, r2, p2, g2
            lam = max(lam * 0.3, 1e-12)
        else:
            lam *= 10.0
    dist = np.linalg.norm(res[:3 * len(joints)].reshape(-1, 3), axis=-1)
    if dist.max() > 1e-3:
        worst = sk.names[int(joints[int(np.argmax(dist))])]
        warnings.warn(f"exact_hits: joint {worst!r} at frame {frame} stays {1000 * dist.max():.1f} mm from its target "
                      "(out of reach of the joints that may move)", UserWarning, stacklevel=4)
    return rot, root


def _is_below(parents: np.ndarray, j: int, a: int) -> bool:
    """Whether joint ``j`` lies strictly below joint ``a``."""
    p = int(parents[j])
    while p >= 0:
        if p == a:
            return True
        p = int(parents[p])
    return False
