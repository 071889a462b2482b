"""Foot contacts calibrated per skeleton, and the foot-skating ratio built on them.

A fixed height threshold only means something for the skeleton it was tuned on:
HumanML3D's foot joints rest near the floor, but the Bandai toes rest at about
4.25 cm and the ankles at about 11.7 cm, so the published 5 cm threshold counts a
toe as grounded only within 0.75 cm of its rest height and an ankle never. Here
each foot joint's **rest height** is measured on real motion of the skeleton
(:func:`calibrate_feet`), and a joint is grounded while it is within ``margin``
of that rest height::

    grounded[t, f] = h[t, f] < rest_height[f] + margin

A **contact** is a grounded joint that also moves slowly horizontally
(:func:`detect_contacts`); **foot skating** is a grounded joint that moves fast
(:func:`skating_ratio`, computed by the native kernel of
:func:`ninb.metrics.foot_skating_ratio` on heights taken relative to the rest
heights, so the thresholds become per joint).

The default margin is 2 cm: on the 16 Bandai fixture clips 90 % of the frames in
which a toe is planted (horizontal speed < 0.1 m/s) lie within 1.5 cm of the toe's
rest height, so 2 cm holds nearly all real contacts while a swinging foot a few
centimetres up is not counted as grounded.

Heights are measured along ``up_axis`` (Y) from the world floor at 0, in the
motion's units (metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ._checks import FloatArray, as_float_array, check_choice, check_finite
from .errors import NinbValueError, ShapeError
from .motion import Motion, Skeleton

__all__ = [
    "CONTACT_PRESETS",
    "FootCalibration",
    "calibrate_feet",
    "calibrate_from_poses",
    "grounded",
    "detect_contacts",
    "skating_ratio",
]

#: Calibrated skating presets: the velocity rule of :data:`ninb.metrics.SKATING_PRESETS`
#: with the height test taken relative to each joint's rest height (``margin`` metres
#: above it) instead of an absolute height.
CONTACT_PRESETS: Dict[str, Dict[str, Any]] = {
    "paper": dict(margin=None, velocity_threshold=0.2, mode="both", avg_window=None),
    "condmdi": dict(margin=None, velocity_threshold=0.5, mode="either", avg_window=5),
}

DEFAULT_MARGIN = 0.02  # metres above the rest height
PLANTED_SPEED = 0.1  # m/s: a joint slower than this is taken as standing on the floor


@dataclass(frozen=True)
class FootCalibration:
    """Rest heights of a skeleton's foot joints and the contact height margin.

    Attributes:
        names: foot joint names (the calibration applies to any skeleton that has them).
        rest_height: (F,) height of each joint above the floor when the foot stands on it.
        margin: a joint is grounded below ``rest_height + margin``.
        up_axis: 0, 1 or 2 (Y up: 1).
        distal: names of the joints nearest the ground, one per foot (the toes when feet
            and toes are listed): the joints the skating ratio reads by default.
    """

    names: Tuple[str, ...]
    rest_height: np.ndarray
    margin: float = DEFAULT_MARGIN
    up_axis: int = 1
    distal: Tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        rest = np.asarray(self.rest_height, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "rest_height", rest)
        object.__setattr__(self, "names", tuple(self.names))
        if len(self.names) == 0 or rest.shape != (len(self.names),):
            raise ShapeError(f"rest_height: expected shape ({len(self.names)},) matching names, got {rest.shape}")
        if not np.isfinite(rest).all():
            raise NinbValueError("rest_height: contains NaN or infinite values")
        if not (np.isfinite(self.margin) and self.margin > 0):
            raise NinbValueError(f"margin: expected a positive number of metres, got {self.margin!r}")
        if self.up_axis not in (0, 1, 2):
            raise NinbValueError(f"up_axis: expected 0, 1 or 2, got {self.up_axis!r}")
        distal = tuple(self.distal) or self.names
        unknown = [n for n in distal if n not in self.names]
        if unknown:
            raise NinbValueError(f"distal: {unknown} are not among the calibrated joints {list(self.names)}")
        object.__setattr__(self, "distal", distal)

    @property
    def thresholds(self) -> np.ndarray:
        """(F,) height below which each joint counts as grounded: ``rest_height + margin``."""
        return self.rest_height + self.margin

    def joints(self, skeleton: Skeleton) -> List[int]:
        """Indices of the calibrated joints in ``skeleton`` (NinbValueError naming a missing one)."""
        missing = [n for n in self.names if n not in skeleton.names]
        if missing:
            raise NinbValueError(f"calibration: joints {missing} are not in the skeleton ({', '.join(skeleton.names)})")
        return [skeleton.names.index(n) for n in self.names]

    def with_margin(self, margin: float) -> "FootCalibration":
        """The same rest heights with another margin."""
        return FootCalibration(self.names, self.rest_height, float(margin), self.up_axis, self.distal)

    def to_dict(self) -> dict:
        return {"names": list(self.names), "rest_height": self.rest_height.tolist(), "margin": float(self.margin),
                "up_axis": int(self.up_axis), "distal": list(self.distal)}

    @classmethod
    def from_dict(cls, d: dict) -> "FootCalibration":
        return cls(tuple(d["names"]), np.asarray(d["rest_height"], dtype=np.float64), float(d["margin"]),
                   int(d.get("up_axis", 1)), tuple(d.get("distal") or ()))


def _distal(skeleton: Skeleton, joints: Sequence[int]) -> List[int]:
    """The joints of ``joints`` without a descendant among them (toes rather than ankles)."""
    par = [int(p) for p in skeleton.parents]
    out = []
    for f in joints:
        has_child = False
        for g in joints:
            a = par[g]
            while a >= 0:
                if a == f:
                    has_child = True
                    break
                a = par[a]
        if not has_child:
            out.append(f)
    return out or list(joints)


def _as_motions(motions: Union[Motion, Sequence[Motion]], name: str) -> List[Motion]:
    ms = [motions] if isinstance(motions, Motion) else list(motions) if isinstance(motions, (list, tuple)) else None
    if not ms or not all(isinstance(m, Motion) for m in ms):
        raise NinbValueError(f"{name}: expected a ninb.Motion or a non-empty list of them, got {type(motions).__name__}")
    for i, m in enumerate(ms):
        if not (np.isfinite(m.local_rot).all() and np.isfinite(m.root_pos).all()):
            raise NinbValueError(f"{name}[{i}]: local_rot or root_pos contains NaN or inf")
    return ms


def _horizontal_axes(up_axis: int) -> List[int]:
    return [a for a in range(3) if a != up_axis]


def _frame_speed(pos: np.ndarray, fps: float, up_axis: int) -> np.ndarray:
    """Horizontal speed per frame (T, ...) of positions (T, ..., 3): the mean of the speeds
    over the two neighbouring frame steps (one step at the ends), 0 for a single frame."""
    h = pos[..., _horizontal_axes(up_axis)]
    if h.shape[0] < 2:
        return np.zeros(h.shape[:-1])
    step = np.linalg.norm(np.diff(h, axis=0), axis=-1) * fps  # (T-1, ...)
    out = np.empty(h.shape[:-1])
    out[0] = step[0]
    out[-1] = step[-1]
    out[1:-1] = 0.5 * (step[:-1] + step[1:])
    return out


def calibrate_feet(
    motions: Union[Motion, Sequence[Motion]],
    joints: Optional[Sequence[Union[int, str]]] = None,
    margin: float = DEFAULT_MARGIN,
    planted_speed: float = PLANTED_SPEED,
    quantile: float = 0.25,
    up_axis: int = 1,
) -> FootCalibration:
    """Measures each foot joint's rest height on real motion of one skeleton.

    For every joint, the heights of all frames in which it is planted (horizontal
    speed below ``planted_speed``) are pooled over ``motions``; the rest height is their
    lower quartile (``quantile``), which ignores both tiptoe or heel-raised frames above
    and the odd penetrating frame below. A joint planted in fewer than 5 frames falls
    back to the 5th percentile of all its heights.

    Args:
        motions: real clips of the skeleton (a Motion or a list), in metres.
        joints: foot joints (indices or names); default ``skeleton.foot_joints()``.
        margin: contact height margin above the rest height (metres).
        planted_speed: horizontal speed (m/s) below which a joint is taken as planted.
        quantile: quantile of the planted heights taken as the rest height.
        up_axis: 0, 1 or 2.

    Returns:
        A :class:`FootCalibration` (its ``distal`` joints are those without a foot joint
        below them, e.g. the toes).
    """
    ms = _as_motions(motions, "motions")
    sk = ms[0].skeleton
    for i, m in enumerate(ms[1:], 1):
        if m.skeleton.names != sk.names:
            raise NinbValueError(f"motions[{i}]: skeleton differs from motions[0]'s; calibrate one skeleton at a time")
    if up_axis not in (0, 1, 2):
        raise NinbValueError(f"up_axis: expected 0, 1 or 2, got {up_axis!r}")
    if not (0.0 <= quantile <= 1.0):
        raise NinbValueError(f"quantile: expected a number in [0, 1], got {quantile!r}")
    if not (np.isfinite(planted_speed) and planted_speed > 0):
        raise NinbValueError(f"planted_speed: expected a positive speed in m/s, got {planted_speed!r}")
    if joints is None:
        idx = sk.foot_joints()
        if not idx:
            raise NinbValueError("joints: the skeleton has no joint named like a foot, toe or ankle; pass joints=")
    else:
        idx = [sk.index(j) if isinstance(j, str) else int(j) for j in joints]
        bad = [j for j in idx if not 0 <= j < sk.n_joints]
        if not idx or bad:
            raise NinbValueError(f"joints: expected joint indices in [0, {sk.n_joints}) or names, got {list(joints)}")
    heights: List[List[np.ndarray]] = [[] for _ in idx]
    planted: List[List[np.ndarray]] = [[] for _ in idx]
    for m in ms:
        pos = m.global_positions()[:, idx]  # (T, F, 3)
        speed = _frame_speed(pos, m.fps, up_axis)
        for k in range(len(idx)):
            heights[k].append(pos[:, k, up_axis])
            planted[k].append(pos[speed[:, k] < planted_speed, k, up_axis])
    rest = []
    for k in range(len(idx)):
        p = np.concatenate(planted[k])
        rest.append(np.quantile(p, quantile) if p.size >= 5 else np.quantile(np.concatenate(heights[k]), 0.05))
    names = tuple(sk.names[j] for j in idx)
    distal = tuple(sk.names[j] for j in _distal(sk, idx))
    return FootCalibration(names, np.asarray(rest), float(margin), up_axis, distal)


def calibrate_from_poses(
    poses: Motion,
    joints: Optional[Sequence[Union[int, str]]] = None,
    margin: float = DEFAULT_MARGIN,
    up_axis: int = 1,
) -> FootCalibration:
    """Rest heights from a few static poses (e.g. ``keyframes.as_motion()``): each foot
    joint's lowest height over the poses.

    For when no real clip of the skeleton is at hand: keyframes are real poses, and a foot
    planted in at least one of them gives its true rest height (on the 20 Bandai test
    windows with 5 keys each, the median is within 0.05 cm of :func:`calibrate_feet` on
    the fixture clips). A foot that is raised in every pose gets too high a rest height
    (in 5 keys of a walk, 1.2 cm too high for the right toes; in a kick, up to 7 cm), so
    prefer :func:`calibrate_feet` on real clips where there are any.
    """
    m = _as_motions(poses, "poses")[0]
    cal = calibrate_feet(m, joints, margin, up_axis=up_axis)  # validates the arguments
    h = m.global_positions()[:, cal.joints(m.skeleton), up_axis]
    return FootCalibration(cal.names, h.min(axis=0), cal.margin, up_axis, cal.distal)


def _select(calibration: FootCalibration, joints: Optional[Sequence[str]]) -> Tuple[List[str], np.ndarray]:
    names = list(calibration.distal if joints is None else joints)
    missing = [n for n in names if n not in calibration.names]
    if not names or missing:
        raise NinbValueError(f"joints: {missing or names} are not calibrated joints ({list(calibration.names)})")
    rest = np.array([calibration.rest_height[calibration.names.index(n)] for n in names])
    return names, rest


def grounded(motion: Motion, calibration: FootCalibration) -> np.ndarray:
    """(T, F) bool: each calibrated joint below its threshold (``rest_height + margin``)."""
    m = _as_motions(motion, "motion")[0]
    idx = calibration.joints(m.skeleton)
    h = m.global_positions()[:, idx, calibration.up_axis]
    return h < calibration.thresholds[None, :]


def detect_contacts(
    motion: Motion,
    calibration: FootCalibration,
    velocity_threshold: float = 0.2,
    min_frames: int = 1,
    fill_gaps: int = 0,
) -> np.ndarray:
    """Foot contacts (T, F) bool, F = ``calibration.names``.

    A joint is in contact at frame ``t`` when it is grounded (``h < rest + margin``)
    and its horizontal speed (mean of the two neighbouring frame steps) is below
    ``velocity_threshold`` m/s. Afterwards gaps of at most ``fill_gaps`` frames between
    two contacts are closed and contact runs shorter than ``min_frames`` are dropped.
    """
    m = _as_motions(motion, "motion")[0]
    if not (np.isfinite(velocity_threshold) and velocity_threshold > 0):
        raise NinbValueError(f"velocity_threshold: expected a positive speed in m/s, got {velocity_threshold!r}")
    for nm, v in (("min_frames", min_frames), ("fill_gaps", fill_gaps)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise NinbValueError(f"{nm}: expected an int >= 0, got {v!r}")
    idx = calibration.joints(m.skeleton)
    pos = m.global_positions()[:, idx]
    speed = _frame_speed(pos, m.fps, calibration.up_axis)
    c = (pos[..., calibration.up_axis] < calibration.thresholds[None, :]) & (speed < velocity_threshold)
    for k in range(c.shape[1]):
        runs = _runs(c[:, k])
        if fill_gaps:
            for (_, b0), (a1, _) in zip(runs[:-1], runs[1:]):
                if a1 - b0 - 1 <= fill_gaps:
                    c[b0 + 1 : a1, k] = True
            runs = _runs(c[:, k])
        for a, b in runs:
            if b - a + 1 < min_frames:
                c[a : b + 1, k] = False
    return c


def _runs(mask: np.ndarray) -> List[Tuple[int, int]]:
    """Inclusive (start, end) of each run of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist()))


def skating_ratio(
    motions: Union[Motion, Sequence[Motion], Any],
    calibration: FootCalibration,
    preset: str = "paper",
    joints: Optional[Sequence[str]] = None,
    fps: Optional[float] = None,
    skeleton: Optional[Skeleton] = None,
    **overrides: Any,
) -> FloatArray:
    """Calibrated foot-skating ratio per motion (B,).

    The rule of :func:`ninb.metrics.foot_skating_ratio` (same native kernel and
    presets' velocity rules), with the height test ``h < rest_height + margin`` per
    joint: each joint's height is taken relative to its rest height and the kernel's
    height threshold is the margin.

    Args:
        motions: a Motion, a list of Motions (any lengths), or global positions
            (B, T, J, 3) with ``fps`` and ``skeleton`` given.
        calibration: from :func:`calibrate_feet`.
        preset: ``"paper"`` (both feet, 0.2 m/s) or ``"condmdi"`` (either foot,
            0.5 m/s, 5-frame mean), see :data:`CONTACT_PRESETS`.
        joints: calibrated joint names to read (default: ``calibration.distal``, the toes).
        overrides: ``margin``, ``velocity_threshold``, ``mode``, ``avg_window``.

    Returns:
        (B,) float64 ratios in [0, 1].
    """
    from . import metrics

    check_choice(preset, "preset", sorted(CONTACT_PRESETS))
    unknown = set(overrides) - set(CONTACT_PRESETS[preset])
    if unknown:
        raise NinbValueError(f"overrides: unknown parameter(s) {sorted(unknown)}")
    cfg = {**CONTACT_PRESETS[preset], **overrides}
    margin_override = cfg.pop("margin")
    margin = calibration.margin if margin_override is None else float(margin_override)
    names, rest = _select(calibration, joints)
    up = calibration.up_axis
    if isinstance(motions, Motion) or (isinstance(motions, (list, tuple)) and motions and isinstance(motions[0], Motion)):
        ms = _as_motions(motions, "motions")
        batches = [(m.global_positions()[None], m.fps, m.skeleton) for m in ms]
    else:
        if fps is None or skeleton is None:
            raise NinbValueError("fps, skeleton: required when motions are given as a (B, T, J, 3) position array")
        pos = as_float_array(motions, "motions", dtype=np.dtype(np.float64))
        if pos.ndim != 4 or pos.shape[3] != 3:
            raise ShapeError(f"motions: expected Motions or positions of shape (B, T, J, 3), got {pos.shape}")
        batches = [(pos, fps, skeleton)]
    out = []
    for pos, f, sk in batches:
        missing = [n for n in names if n not in sk.names]
        if missing:
            raise NinbValueError(f"calibration: joints {missing} are not in the skeleton ({', '.join(sk.names)})")
        idx = [sk.names.index(n) for n in names]
        feet = np.ascontiguousarray(pos[:, :, idx], dtype=np.float64)  # (B, T, F, 3)
        check_finite(feet, "motions")
        feet[..., up] -= rest
        out.append(metrics.foot_skating_ratio(feet, list(range(len(idx))), f, preset=preset, up_axis=up,
                                              height_threshold=margin, **cfg))
    return np.concatenate(out).astype(np.float64)
