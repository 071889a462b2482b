"""Foot-contact cleanup: contacts found with the calibrated thresholds of :mod:`ninb.contacts`,
each contact's foot pinned on the ground and the leg moved there by an analytic two-bone IK
(hip-knee-ankle), blended in and out."""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..contacts import FootCalibration, _runs, calibrate_feet, calibrate_from_poses, detect_contacts
from ..errors import NinbValueError
from ..keyframes import Keyframes
from ..kinematics import keyframe_weights
from ..motion import Skeleton
from ..rotations import matrix_to_quat, quat_to_matrix
from ._postcheck import (
    MotionOrList, as_motions, check_frames, check_keys, interp_keys, key_masks, key_poses, new_motion,
)

__all__ = ["cleanup_feet"]


def _legs(skeleton: Skeleton, names: Sequence[str]) -> List[Tuple[int, int, int, List[int]]]:
    """(hip, knee, ankle, calibrated joints of the foot) per leg: the ankle is a calibrated
    joint whose parent is not calibrated, the foot holds it and its calibrated descendants."""
    idx = [skeleton.names.index(n) for n in names]
    par = skeleton.parents
    legs = []
    for a in idx:
        if int(par[a]) in idx:
            continue
        knee = int(par[a])
        hip = int(par[knee]) if knee >= 0 else -1
        if knee < 0 or hip < 0:
            raise NinbValueError(f"calibration: foot joint {skeleton.names[a]!r} needs two parent joints (hip, knee)")
        foot = []
        for f in idx:
            g = f
            while g >= 0 and g != a:
                g = int(par[g])
            if g == a:
                foot.append(idx.index(f))
        legs.append((hip, knee, a, foot))
    return legs


def _ramp(dist: np.ndarray, blend: int) -> np.ndarray:
    """1 at distance 0 from a contact, falling smoothly to 0 at ``blend + 1`` frames."""
    x = np.clip(dist / (blend + 1.0), 0.0, 1.0)
    return 1.0 - x * x * (3.0 - 2.0 * x)


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about unit ``axis`` (N, 3) by ``angle`` (N,)."""
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    k = np.zeros(axis.shape[:1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 0], k[:, 1, 2], k[:, 2, 0], k[:, 2, 1] = -z, y, z, -x, -y, x
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _align(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) minimal rotations taking directions ``u`` to ``v`` (N, 3)."""
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    angle = np.arctan2(s, np.sum(u * v, axis=-1))
    safe = s > 1e-12
    axis = np.where(safe[:, None], axis / np.where(safe, s, 1.0)[:, None], np.array([1.0, 0.0, 0.0]))
    return _rodrigues(axis, np.where(safe, angle, 0.0))


def _two_bone_ik(pos: np.ndarray, grot: np.ndarray, hip: int, knee: int, ankle: int, hip_parent: int,
                 target: np.ndarray, bend_local: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """New local rotation matrices (N, 3, 3) of hip, knee and ankle that put the ankle at
    ``target`` (N, 3) (clamped to the leg's reach) and keep the ankle's global rotation.

    ``pos`` (N, J, 3), ``grot`` (N, J, 3, 3) global; ``bend_local`` (3,) is the knee's
    bend axis in the thigh's frame, used where the leg is straight."""
    pa, pb, pc = pos[:, hip], pos[:, knee], pos[:, ankle]
    ga, gb, gc = grot[:, hip], grot[:, knee], grot[:, ankle]
    lab = np.linalg.norm(pb - pa, axis=-1)
    lbc = np.linalg.norm(pc - pb, axis=-1)
    # reach: short of a fully straight leg (its bend axis is undefined), but never shorter
    # than the leg already is, so a zero offset leaves a straight leg as it is
    reach = np.maximum((lab + lbc) * (1.0 - 1e-4), np.linalg.norm(pc - pa, axis=-1))
    lat = np.clip(np.linalg.norm(target - pa, axis=-1), np.abs(lab - lbc) + 1e-6, reach)
    w, u = pa - pb, pc - pb
    cos0 = np.sum(w * u, axis=-1) / np.maximum(lab * lbc, 1e-12)
    theta0 = np.arccos(np.clip(cos0, -1.0, 1.0))
    theta1 = np.arccos(np.clip((lab**2 + lbc**2 - lat**2) / np.maximum(2 * lab * lbc, 1e-12), -1.0, 1.0))
    n = np.cross(w, u)
    nn = np.linalg.norm(n, axis=-1)
    fallback = np.einsum("nij,j->ni", ga, bend_local)
    n = np.where((nn > 1e-6 * np.maximum(lab * lbc, 1e-12))[:, None], n / np.maximum(nn, 1e-12)[:, None], fallback)
    rk = _rodrigues(n, theta1 - theta0)
    c1 = pb + np.einsum("nij,nj->ni", rk, u)
    r2 = _align(c1 - pa, target - pa)
    ga2 = r2 @ ga
    gb2 = r2 @ rk @ gb
    gp = grot[:, hip_parent] if hip_parent >= 0 else np.broadcast_to(np.eye(3), ga.shape)
    tr = lambda a: np.swapaxes(a, -1, -2)  # noqa: E731
    return tr(gp) @ ga2, tr(ga2) @ gb2, tr(gb2) @ gc


def _bend_axis(pos: np.ndarray, grot: np.ndarray, hip: int, knee: int, ankle: int) -> np.ndarray:
    """The knee's mean bend axis in the thigh's frame over the frames where the leg is bent."""
    n = np.cross(pos[:, hip] - pos[:, knee], pos[:, ankle] - pos[:, knee])
    nn = np.linalg.norm(n, axis=-1)
    ok = nn > 0.05 * np.max(nn) if np.max(nn) > 0 else np.zeros_like(nn, bool)
    if ok.any():
        local = np.einsum("nji,nj->ni", grot[ok, hip], n[ok] / nn[ok, None]).mean(axis=0)
        if np.linalg.norm(local) > 1e-6:
            return local / np.linalg.norm(local)
    bone = np.einsum("nji,nj->ni", grot[:, hip], pos[:, knee] - pos[:, hip]).mean(axis=0)
    axis = np.cross(bone, [0.0, 0.0, 1.0] if abs(bone[2]) < 0.9 * np.linalg.norm(bone) else [1.0, 0.0, 0.0])
    return axis / np.linalg.norm(axis)


def _leash(p: np.ndarray, step: float, lag: float) -> np.ndarray:
    """The path (N, 3) that starts at ``p[0]`` and moves toward ``p`` by at most ``step``
    per frame, but never more than ``lag`` behind it: it follows a foot that creeps slower
    than the leash, lags behind one that slides faster, and follows (``lag`` behind) a
    foot that travels too far for a contact."""
    q = np.empty_like(p)
    q[0] = p[0]
    for t in range(1, len(p)):
        d = p[t] - q[t - 1]
        n = float(np.sqrt(d @ d))
        if n <= step:
            q[t] = p[t]
        elif n - step <= lag:
            q[t] = q[t - 1] + d * (step / n)
        else:
            q[t] = p[t] - d * (lag / n)
    return q


def _pin_field(p: np.ndarray, contact: np.ndarray, blend: int, step: float, lag: float,
               pins: Optional[dict]) -> Tuple[np.ndarray, np.ndarray]:
    """Horizontal correction (T, 3) and activation (T,) of one joint.

    Inside a contact run the joint is moved onto its leashed path (:func:`_leash`, at most
    ``step`` per frame), shifted so that the run's median correction is zero (or so that
    the path passes through ``pins[frame]`` at each key in the run); outside, the
    boundary corrections fade out over ``blend`` frames."""
    t_all = np.arange(len(p))
    d = np.zeros_like(p)
    act = np.zeros(len(p))
    for a, b in _runs(contact):
        q = _leash(p[a : b + 1], step, lag)
        keyed = [f for f in pins if a <= f <= b] if pins else []
        if keyed and pins:  # through every keyed position, the shift blended between keys
            kf = np.asarray(keyed) - a
            q += interp_keys(kf, np.stack([pins[f] for f in keyed]) - q[kf], len(q))
        else:
            q += np.median(p[a : b + 1] - q, axis=0)
        d[a : b + 1] += q - p[a : b + 1]
        act[a : b + 1] = 1.0
        if blend:
            for edge, side in ((a, t_all[max(0, a - blend) : a]), (b, t_all[b + 1 : b + 1 + blend])):
                side = side[~contact[side]]
                r = _ramp(np.abs(side - edge).astype(np.float64), blend)
                d[side] += r[:, None] * (q[edge - a] - p[edge])
                act[side] = np.maximum(act[side], r)
    return d, act


def cleanup_feet(
    motions: MotionOrList,
    calibration: Optional[FootCalibration] = None,
    keyframes: Optional[Keyframes] = None,
    contact_speed: float = 1.5,
    pin_speed: float = 0.1,
    max_lag: float = float("inf"),
    blend: int = 5,
    min_frames: int = 3,
    fill_gaps: int = 2,
) -> MotionOrList:
    """Removes foot sliding: pins each foot contact and moves the leg there by two-bone IK.

    Contacts come from :func:`ninb.contacts.detect_contacts`: a foot joint within
    ``calibration.margin`` of its rest height and slower than ``contact_speed`` (runs
    shorter than ``min_frames`` dropped, gaps up to ``fill_gaps`` closed). The speed
    bound is loose on purpose: it only keeps a swinging foot that skims the floor from
    being pinned, while a sliding foot (0.2-1.5 m/s) is what must be caught.

    Each contact run is pinned on a "leashed" path: it follows a foot that creeps slower
    than ``pin_speed`` (real feet shuffle and pivot), lags behind a faster one by at most
    ``max_lag``, and is centred on the run (median correction 0). With ``keyframes``, a
    run holding a key passes through the keyed pose's foot position (keys that fix the
    foot: the root and every joint down to it keyed) and, near keys
    outside contacts, the correction fades to 0, so the key frames keep their poses (run
    :func:`exact_hits` first: the keys then stay exact). Corrections fade in and out
    over ``blend`` frames (smoothstep).

    Per leg, the corrections of its foot joints (ankle, toes) are averaged by activation;
    the ankle is moved by that horizontal offset with an analytic two-bone IK on hip,
    knee and ankle (clamped to the leg's reach) and keeps its global rotation, so the
    foot translates rigidly. Heights of the feet, the root and every joint outside the
    legs are unchanged; frames without a correction are bit-identical.

    Args:
        motions: a Motion or a list of them.
        calibration: foot rest heights (:func:`ninb.contacts.calibrate_feet` on real
            clips of the skeleton, the best choice); default: the lowest keyed height of
            each foot joint when full-body ``keyframes`` are given
            (:func:`ninb.contacts.calibrate_from_poses`), else calibrated on ``motions``
            themselves (generated feet hover or sink, so this is the weakest choice).
        keyframes: optional keys the motions were generated from (same skeleton/fps).
        contact_speed: horizontal speed (m/s) above which a grounded foot is swinging.
        pin_speed: speed (m/s) a pinned foot may still creep at (0: rigid pins).
        max_lag: the farthest (metres) a pinned foot's path lags behind the foot before it
            follows. The default (no limit) removes the most sliding from generated
            motion; on real clips with long pivots or shuffles (dance, sword moves) a
            limit such as 0.05 keeps the cleanup from dragging the foot (on the 16 Bandai
            fixture clips the largest foot move falls from 34 to 6 cm).
        blend: frames over which corrections fade in and out.
        min_frames, fill_gaps: contact run clean-up (frames).

    Returns:
        New Motion(s), the same kind as ``motions``.

    Raises:
        NinbValueError: NaN/inf in a motion, a calibration whose joints the skeleton
            lacks, a skeleton without legs above the feet, bad numbers.
        KeyframeError: keyframes of another skeleton or fps, or outside a motion.
    """
    ms, single = as_motions(motions, "motions")
    if calibration is not None and not isinstance(calibration, FootCalibration):
        raise NinbValueError(f"calibration: expected a ninb.contacts.FootCalibration, got {type(calibration).__name__}")
    if not (np.isfinite(contact_speed) and contact_speed > 0):
        raise NinbValueError(f"contact_speed: expected a positive speed in m/s, got {contact_speed!r}")
    if not (max_lag > 0):
        raise NinbValueError(f"max_lag: expected a positive distance in metres (inf: no limit), got {max_lag!r}")
    if not (np.isfinite(pin_speed) and 0 <= pin_speed < contact_speed):
        raise NinbValueError(f"pin_speed: expected a speed in m/s in [0, contact_speed), got {pin_speed!r}")
    blend = check_frames(blend, "blend")
    skel_names = ms[0].skeleton.names
    for i, m in enumerate(ms):
        if m.skeleton.names != skel_names:
            raise NinbValueError(f"motions[{i}]: skeleton differs from motions[0]'s")
        if keyframes is not None:
            check_keys(keyframes, m, "motions" if single else f"motions[{i}]")
    if calibration is not None:
        cal = calibration
    elif keyframes is not None and not getattr(keyframes, "is_partial", False):
        cal = calibrate_from_poses(key_poses(keyframes))
    else:
        cal = calibrate_feet(ms)
    cal.joints(ms[0].skeleton)  # names every joint the skeleton lacks
    legs = _legs(ms[0].skeleton, cal.names)
    up = cal.up_axis
    horiz = np.ones(3)
    horiz[up] = 0.0
    key_pos = None
    if keyframes is not None:
        key_pos = key_poses(keyframes).global_positions()
        jm, rm = key_masks(keyframes)
        par = ms[0].skeleton.parents

        def fixes(k: int, joint: int) -> bool:  # does key k fix this joint's position?
            while joint >= 0:
                if not jm[k, joint]:
                    return False
                joint = int(par[joint])
            return bool(rm[k])
    out = []
    for m in ms:
        pos, grot_q = m.fk()
        grot = quat_to_matrix(np.ascontiguousarray(grot_q))
        contact = detect_contacts(m, cal, velocity_threshold=contact_speed, min_frames=min_frames, fill_gaps=fill_gaps)
        idx = cal.joints(m.skeleton)
        rot = m.local_rot.copy()
        for hip, knee, ankle, foot in legs:
            num = np.zeros((m.n_frames, 3))
            den = np.zeros(m.n_frames)
            for k in foot:
                pins = None
                if key_pos is not None:
                    pins = {int(f): key_pos[i, idx[k]] * horiz for i, f in enumerate(keyframes.frames)  # type: ignore[union-attr]
                            if fixes(i, idx[k])}
                p = pos[:, idx[k]] * horiz
                d, act = _pin_field(p, contact[:, k], blend, pin_speed / m.fps, max_lag, pins)
                num += act[:, None] * d
                den += act
            live = den > 0
            if not live.any():
                continue
            delta = np.zeros((m.n_frames, 3))
            delta[live] = num[live] / den[live, None]
            if keyframes is not None:
                # a key that sets this leg's rotations keeps them, unless it pins every foot
                # joint of the leg in a contact (the correction is 0 there by construction)
                guard = np.zeros(m.n_frames, dtype=bool)
                for i, f in enumerate(keyframes.frames):
                    if jm[i, [hip, knee, ankle]].any() and not all(
                            fixes(i, idx[k]) and contact[f, k] for k in foot):
                        guard[f] = True
                if guard.any():
                    delta *= 1.0 - keyframe_weights(guard, blend)[:, None]
                    live = np.abs(delta).sum(axis=1) > 0
                    if not live.any():
                        continue
            bend = _bend_axis(pos, grot, hip, knee, ankle)
            target = pos[live, ankle] + delta[live]
            la, lb, lc = _two_bone_ik(pos[live], grot[live], hip, knee, ankle, int(m.skeleton.parents[hip]), target, bend)
            for j, mat in ((hip, la), (knee, lb), (ankle, lc)):
                q = matrix_to_quat(np.ascontiguousarray(mat))
                old = m.local_rot[live, j]
                rot[live, j] = np.where(np.sum(q * old, axis=-1, keepdims=True) < 0, -q, q)
        out.append(new_motion(m, rot, m.root_pos.copy()))
    return out[0] if single else out
