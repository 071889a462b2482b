"""Exact keyframe hits: the keyed joints' local rotations and the root position made equal
to the keyframes at the key frames, each correction spread over the neighbouring frames with
the project's Gaussian keyframe weights (:func:`ninb.kinematics.keyframe_weights`)."""

from __future__ import annotations

import numpy as np

from ..keyframes import Keyframes
from ..kinematics import keyframe_weights
from ..rotations import axis_angle_to_quat, quat_inverse, quat_mul, quat_to_axis_angle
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
    bit-identical. Partial keys (``keyframes.joint_mask`` / ``root_mask``) correct only
    what they constrain; a joint's global position is then exact where its ancestors
    are keyed too.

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
