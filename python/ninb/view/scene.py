"""The data a viewer page draws: motions as quantised world joint positions, keys, ghosts.

A scene is a JSON-ready dict. Each motion carries its skeleton's parents and names, its
frame rate, and its world joint positions in metres quantised to 16 bits over the motion's
bounding box (a 10 m box keeps 0.15 mm steps), little-endian and base64-encoded: 4 samples
of 128 frames on a 21-joint skeleton take about 90 kB. The page draws positions only, so any
skeleton the BVH reader takes is shown as it is.
"""

from __future__ import annotations

import base64
import math
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ..errors import NinbValueError
from ..motion import Motion
from ..rig.units import UNITS

__all__ = ["SCENE_FORMAT", "FIGURE_HEIGHT", "display_scale", "encode_positions", "decode_positions", "motion_entry", "build_scene"]

SCENE_FORMAT = "ninb-view 1"
#: metres from the feet to the highest joint of a standing person, for :func:`display_scale`
FIGURE_HEIGHT = 1.6
_LEVELS = 65535


def display_scale(positions: np.ndarray, scale: float = 1.0) -> float:
    """Factor from a motion's length unit to metres for display.

    A motion read with a scale (``scale != 1``) is in metres already. One in its file's units
    is shown in the unit of :data:`ninb.rig.units.UNITS` (m, cm, mm, in, ft, dm, the CMU unit)
    that makes its figure's height at its first frame the closest to :data:`FIGURE_HEIGHT`
    (the page of ``ninb serve`` applies the same rule to uploads on other rigs)."""
    if abs(scale - 1.0) > 1e-12:
        return 1.0
    first = np.asarray(positions)[0]
    height = float(first[:, 1].max() - first[:, 1].min()) if first.size else 0.0
    if not (height > 0 and math.isfinite(height)):
        return 1.0
    return min(UNITS.values(), key=lambda per: abs(math.log(height * per / FIGURE_HEIGHT)))


def encode_positions(pos: np.ndarray) -> Dict[str, Any]:
    """(T, J, 3) metres -> ``{"origin", "step", "data"}``: uint16 steps above ``origin``."""
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3 or pos.shape[0] == 0:
        raise NinbValueError(f"positions: expected a (frames, joints, 3) array with frames > 0, got shape {pos.shape}")
    if not np.isfinite(pos).all():
        raise NinbValueError("positions: not all finite (a motion with NaN or infinite joint positions)")
    lo = pos.reshape(-1, 3).min(0)
    span = float((pos.reshape(-1, 3).max(0) - lo).max())
    step = max(span / _LEVELS, 1e-9)
    q = np.clip(np.rint((pos - lo) / step), 0, _LEVELS).astype("<u2")
    return {"origin": [float(x) for x in lo], "step": step, "data": base64.b64encode(q.tobytes()).decode("ascii")}


def decode_positions(enc: Dict[str, Any], n_frames: int, n_joints: int) -> np.ndarray:
    """The inverse of :func:`encode_positions` (what the page computes), (T, J, 3) metres."""
    q = np.frombuffer(base64.b64decode(enc["data"]), dtype="<u2").reshape(n_frames, n_joints, 3)
    return np.asarray(enc["origin"])[None, None, :] + q.astype(np.float64) * float(enc["step"])


def motion_entry(motion: Motion, name: Optional[str] = None, positions: Optional[np.ndarray] = None,
                 factor: Optional[float] = None) -> Dict[str, Any]:
    """One motion of a scene: skeleton topology, fps and encoded world positions in metres
    (``positions``: (T, J, 3) in the motion's units instead of its forward kinematics;
    ``factor``: to metres, default :func:`display_scale`)."""
    pos = motion.global_positions() if positions is None else np.asarray(positions, dtype=np.float64)
    f = display_scale(pos[:1], float(motion.scale)) if factor is None else factor
    return {"name": name or motion.name or "motion", "fps": float(motion.fps), "frames": int(pos.shape[0]),
            "joints": list(motion.skeleton.names), "parents": [int(p) for p in motion.skeleton.parents],
            "positions": encode_positions(pos * f)}


def build_scene(motions: Sequence[Motion], key_frames: Optional[Sequence[int]] = None,
                key_positions: Optional[np.ndarray] = None, names: Optional[Sequence[str]] = None,
                title: str = "ninb view") -> Dict[str, Any]:
    """The scene of ``motions`` with keyframes at ``key_frames``.

    ``key_positions`` ((K, J, 3) world joint positions of the key poses, in the motions' units,
    e.g. :attr:`Keyframes.positions`) are drawn as ghosts at the keys; without them the ghosts
    are the first motion's poses at those frames. Frames past the first motion's end are refused."""
    if not motions:
        raise NinbValueError("motions: nothing to show (no motion given)")
    names = list(names) if names is not None else [m.name or f"motion {i}" for i, m in enumerate(motions)]
    frames = sorted({int(k) for k in (key_frames or [])})
    first = motions[0]
    for k in frames:
        if not 0 <= k < first.n_frames:
            raise NinbValueError(f"key frame {k}: outside the motion's frames 0..{first.n_frames - 1}")
    fps = float(first.fps)
    if not (math.isfinite(fps) and fps > 0):
        raise NinbValueError(f"fps: expected a positive frame rate, got {fps!r}")
    entries: List[Dict[str, Any]] = [motion_entry(m, n) for m, n in zip(motions, names)]
    ghost: Optional[Dict[str, Any]] = None
    if frames:
        factor = display_scale(first.global_positions()[:1], float(first.scale))
        if key_positions is None:
            key_positions = first.global_positions()[frames]
        elif np.shape(key_positions) != (len(frames), first.n_joints, 3):
            raise NinbValueError(f"key_positions: expected shape ({len(frames)}, {first.n_joints}, 3), "
                                 f"got {np.shape(key_positions)}")
        ghost = motion_entry(first, "keys", positions=key_positions, factor=factor)
    return {"format": SCENE_FORMAT, "title": title, "fps": fps, "key_frames": frames, "motions": entries, "ghosts": ghost}
