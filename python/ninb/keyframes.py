"""``Keyframes``: what an in-between must pass through, at given frames.

Two kinds of key, freely mixed in one set:

* a **full-body key** constrains the whole pose: every joint's local rotation and the root
  position (``joint_mask`` row all True, ``root_mask`` True, not ``ground_only``);
* a **partial key** constrains any of, in the world frame:

  - the **global positions** of some joints (``joint_mask[k, j]`` for a joint ``j`` other than
    the root): ``positions[k, j]``, by default the forward kinematics of the key's pose;
  - the **root position** (``root_mask[k]``): ``root_pos[k]``, all three axes, or with
    ``ground_only[k]`` only x and z (a 2-D waypoint on the ground, the height left free);
  - the **facing** (``joint_mask[k, 0]``, the bit of the root joint): the root's heading about
    +Y, ``facing[k]`` radians (0 faces +Z, pi/2 faces +X), by default the heading of the key's
    pose measured as the placement convention does (the horizontal normal of the left-right hip
    axis). The root joint's bit never means its position: that is ``root_mask``.

A partial key leaves everything else free: the joints' rotations, and the positions of joints
it does not name. Use :meth:`Keyframes.from_motion` with ``joints=`` (or :meth:`constrain`) to
key some joints of real poses, and :meth:`Keyframes.root_path` for a root path or ground
waypoints as the only condition.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from .errors import KeyframeError
from .keyframes_json import keyframes_fields, keyframes_to_dict, keyframes_to_json
from .motion import Motion, Skeleton, heading_rotation, pose_headings as _headings  # noqa: F401
from .rotations import quat_length

__all__ = ["Keyframes", "MAX_FRAME", "heading_rotation"]


#: The largest frame index a keyframe may carry (a 2,048-frame request is far below it).
MAX_FRAME = 10_000_000


def _bool_array(value: Any, shape: Tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(value)
    if a.shape != shape or a.dtype != np.bool_:
        raise KeyframeError(f"{name}: expected a {shape} bool array, got {a.dtype} {a.shape}")
    return a


@dataclass
class Keyframes:
    """K keys of a skeleton at frames ``frames`` (0-indexed, strictly increasing); full-body
    or partial (see the module docstring for what each mask constrains).

    Attributes:
        skeleton: the skeleton the poses belong to (outputs use it too).
        frames: (K,) int64 frame indices at ``fps``.
        local_rot: (K, J, 4) xyzw parent-relative rotations (the key poses; for partial keys
            built from positions alone they are the identity and constrain nothing).
        root_pos: (K, 3) root positions (metres).
        fps: the frame rate ``frames`` refer to.
        scale: file units -> metres, carried to outputs so saved BVH keeps the source units.
        joint_mask: optional (K, J) bool; ``None``: every key is full-body. On a partial key,
            True at a joint constrains its global position, at the root joint the facing.
        root_mask: optional (K,) bool, True where a key constrains the root position.
        ground_only: optional (K,) bool, True where the root constraint is on x and z only.
        positions: optional (K, J, 3) world-space targets of the constrained joints (metres);
            ``None``: the forward kinematics of the key poses (filled in on construction).
        facing: optional (K,) target headings (radians about +Y, 0 faces +Z); ``None``: the
            headings of the key poses (filled in; NaN where a pose has vertical hips).
    """

    skeleton: Skeleton
    frames: np.ndarray
    local_rot: np.ndarray
    root_pos: np.ndarray
    fps: float = 30.0
    scale: float = 1.0
    joint_mask: Optional[np.ndarray] = None
    root_mask: Optional[np.ndarray] = None
    ground_only: Optional[np.ndarray] = None
    positions: Optional[np.ndarray] = None
    facing: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        self.frames = np.asarray(self.frames)
        self.local_rot = np.asarray(self.local_rot, dtype=np.float64)
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        k = self.frames.shape[0] if self.frames.ndim == 1 else -1
        j = self.skeleton.n_joints
        if self.frames.ndim != 1 or k < 1:
            raise KeyframeError(f"frames: expected a non-empty 1-D list of frame indices, got shape {self.frames.shape}")
        if self.frames.dtype == object or self.frames.dtype.kind not in "iuf":
            raise KeyframeError(f"frames: expected integer frame indices, got {self.frames.tolist()!r:.200}")
        if (np.abs(self.frames) > MAX_FRAME).any():  # before the int64 cast, which would wrap 2**63 negative
            raise KeyframeError(f"frames: a frame index is beyond {MAX_FRAME:,} (got {self.frames.tolist()!r:.200})")
        if not np.issubdtype(self.frames.dtype, np.integer):
            if not np.all(np.isfinite(self.frames)) or not np.all(self.frames == np.round(self.frames)):
                raise KeyframeError(f"frames: expected integer frame indices, got {self.frames.tolist()}")
            self.frames = self.frames.astype(np.int64)
        self.frames = self.frames.astype(np.int64)
        if (self.frames < 0).any():
            raise KeyframeError(f"frames: negative frame index in {self.frames.tolist()}")
        if len(np.unique(self.frames)) != k:
            raise KeyframeError(f"frames: duplicated frame index in {self.frames.tolist()}")
        if (np.diff(self.frames) <= 0).any():
            raise KeyframeError(f"frames: expected increasing frame indices, got {self.frames.tolist()}")
        if self.local_rot.shape != (k, j, 4):
            raise KeyframeError(f"local_rot: expected shape ({k}, {j}, 4) for {k} keyframes of a {j}-joint skeleton, got {self.local_rot.shape}")
        if self.root_pos.shape != (k, 3):
            raise KeyframeError(f"root_pos: expected shape ({k}, 3), got {self.root_pos.shape}")
        if not (np.isfinite(self.local_rot).all() and np.isfinite(self.root_pos).all()):
            raise KeyframeError("keyframes contain NaN or inf")
        # a plain norm of a 1e300 quaternion is inf, and dividing by it would zero a valid rotation
        norms = quat_length(self.local_rot)
        if (norms < 1e-6).any():
            raise KeyframeError("local_rot: a keyframe holds a zero quaternion")
        # only renormalise quaternions that need it, so a JSON round trip keeps every bit
        off = np.abs(norms - 1.0) > 1e-12
        if off.any():
            fixed = self.local_rot.copy()  # never write into the caller's array
            fixed[off] = fixed[off] / norms[off][..., None]
            self.local_rot = fixed
        self._check_masks(k, j)

    def _check_masks(self, k: int, j: int) -> None:
        if self.joint_mask is None and self.root_mask is None and self.ground_only is None:
            for name in ("positions", "facing"):
                if getattr(self, name) is not None:
                    raise KeyframeError(f"{name}: targets of full-body keys are their poses; "
                                        "give joint_mask / root_mask to make the keys partial")
            return
        jm = np.ones((k, j), dtype=bool) if self.joint_mask is None else _bool_array(self.joint_mask, (k, j), "joint_mask")
        rm = np.ones(k, dtype=bool) if self.root_mask is None else _bool_array(self.root_mask, (k,), "root_mask")
        go = np.zeros(k, dtype=bool) if self.ground_only is None else _bool_array(self.ground_only, (k,), "ground_only")
        if (go & ~rm).any():
            raise KeyframeError(f"ground_only: the keys at frames {self.frames[go & ~rm].tolist()} are ground-only "
                                "but their root_mask is False (ground_only qualifies a root constraint)")
        empty = ~(jm.any(axis=1) | rm)
        if empty.any():
            raise KeyframeError(f"joint_mask: the keys at frames {self.frames[empty].tolist()} constrain nothing")
        self.joint_mask, self.root_mask, self.ground_only = jm, rm, go
        partial = ~self.full_keys
        if self.positions is None:
            from .kinematics import forward_kinematics

            self.positions = forward_kinematics(np.ascontiguousarray(self.local_rot), np.ascontiguousarray(self.root_pos),
                                                np.ascontiguousarray(self.skeleton.offsets), self.skeleton.parents)[0]
        else:
            pos = np.asarray(self.positions, dtype=np.float64)
            if pos.shape != (k, j, 3):
                raise KeyframeError(f"positions: expected shape ({k}, {j}, 3), got {pos.shape}")
            used = jm & partial[:, None]
            used[:, 0] = False
            if not np.isfinite(pos[used]).all():
                raise KeyframeError("positions: a constrained joint's target holds NaN or inf")
            self.positions = pos
        if self.facing is None:
            self.facing = _headings(self.skeleton, self.local_rot, self.root_pos)
        else:
            fac = np.asarray(self.facing, dtype=np.float64)
            if fac.shape != (k,):
                raise KeyframeError(f"facing: expected shape ({k},), got {fac.shape}")
            self.facing = fac
        bad = partial & jm[:, 0] & ~np.isfinite(self.facing)
        if bad.any():
            raise KeyframeError(f"facing: the keys at frames {self.frames[bad].tolist()} constrain the facing, but it is "
                                "NaN (given so, or their poses have vertical hips)")

    # --- what the keys constrain ----------------------------------------------------
    @property
    def is_partial(self) -> bool:
        """True when some key is not a full-body key."""
        return bool(self.joint_mask is not None and not self.full_keys.all())

    @property
    def full_keys(self) -> np.ndarray:
        """(K,) bool: True at full-body keys (every joint and the root position, all axes)."""
        if self.joint_mask is None:
            return np.ones(len(self), dtype=bool)
        assert self.root_mask is not None and self.ground_only is not None
        return self.joint_mask.all(axis=1) & self.root_mask & ~self.ground_only

    def root_axes(self) -> np.ndarray:
        """(K, 3) bool: the root position axes each key constrains (x, y, z)."""
        if self.joint_mask is None:
            return np.ones((len(self), 3), dtype=bool)
        assert self.root_mask is not None and self.ground_only is not None
        axes = np.repeat(self.root_mask[:, None], 3, axis=1)
        axes[:, 1] &= ~self.ground_only
        return axes

    def require_full_body(self, what: str) -> None:
        """Raise :class:`KeyframeError` if the keys are partial and ``what`` needs full-body keys."""
        if self.is_partial:
            bad = ~self.full_keys
            raise KeyframeError(
                f"joint_mask: the keys at frames {self.frames[bad].tolist()} constrain only some joints or leave the "
                f"root position free; {what} supports full-body keyframes only"
            )

    def constrain(self, joints: Union[None, Sequence[str], np.ndarray] = None, root: Union[None, bool, str] = None,
                  facing: Optional[bool] = None) -> "Keyframes":
        """These keys constraining only part of each pose, as a new :class:`Keyframes`.

        Args:
            joints: joint names (the same for every key) or a (K, J) bool array whose global
                positions the keys constrain, computed from the key poses; ``None``: every joint
                (full-body keys, unless ``root`` or ``facing`` say otherwise).
            root: ``True`` constrains the root position, ``"ground"`` its x and z only,
                ``False`` leaves it free; ``None``: ``True`` when ``joints`` names the root joint.
            facing: constrain the root's heading; ``None``: when ``joints`` names the root joint.
        Raises:
            KeyframeError: a name that is not a joint of the skeleton, or keys that constrain nothing.
        """
        k, nj = len(self), self.skeleton.n_joints
        root_name = self.skeleton.names[0]
        if joints is None:
            jm = np.ones((k, nj), dtype=bool)
        elif isinstance(joints, np.ndarray) and joints.dtype == np.bool_:
            jm = _bool_array(joints, (k, nj), "joints").copy()
        else:
            if isinstance(joints, (str, bytes)) or not isinstance(joints, (Sequence, np.ndarray)):
                raise KeyframeError(f"joints: expected a list of joint names, got {type(joints).__name__}")
            names = list(joints)
            if not names:
                raise KeyframeError("joints: expected at least one joint name")
            jm = np.zeros((k, nj), dtype=bool)
            for n in names:
                if not isinstance(n, str) or n not in self.skeleton.names:
                    raise KeyframeError(f"joints: {n!r} is not a joint of the skeleton (its joints: "
                                        f"{', '.join(self.skeleton.names)})")
                jm[:, self.skeleton.names.index(n)] = True
        names_root = bool(jm[:, 0].all())
        want_root = names_root if root is None else root
        if want_root not in (True, False, "ground"):
            raise KeyframeError(f"root: expected True, False, 'ground' or None, got {root!r}")
        want_facing = names_root if facing is None else facing
        if not isinstance(want_facing, (bool, np.bool_)):
            raise KeyframeError(f"facing: expected True, False or None, got {facing!r}")
        jm[:, 0] = bool(want_facing)
        rm = np.full(k, want_root is not False)
        go = np.full(k, want_root == "ground")
        return Keyframes(self.skeleton, self.frames.copy(), self.local_rot.copy(), self.root_pos.copy(), self.fps,
                         self.scale, joint_mask=jm, root_mask=rm, ground_only=go)

    # --- placement ---------------------------------------------------------------------
    def canonical_transform(self) -> Tuple[float, np.ndarray]:
        """(yaw, shift) that places the keys as the model's windows are placed: the first key's
        root at the origin in x/z, facing +Z (:func:`ninb.motion.placement_transform`).

        A partial first key uses what it constrains: its root position (else the mean x/z of
        its constrained joints) and its facing (else the direction of travel to the first key
        at least 0.3 m away, else the first later key's facing, else no turn)."""
        full = self.full_keys
        if full[0]:
            return Motion(self.skeleton, self.local_rot[:1], self.root_pos[:1], self.fps).canonical_transform(0)
        heading = self.facing[0] if self.joint_mask[0, 0] else None  # type: ignore[index]
        where = self._ground_points()
        if heading is None:
            far: np.ndarray = np.flatnonzero(np.hypot(*(where[1:] - where[0]).T) > 0.3)
            if len(far):
                d = where[1 + far[0]] - where[0]
                heading = float(np.arctan2(d[0], d[1]))
            else:
                faced = [i for i in range(len(self)) if full[i] or self.joint_mask[i, 0]]  # type: ignore[index]
                heading = float(self.facing[faced[0]]) if faced else 0.0  # type: ignore[index]
        yaw = -float(heading)
        c, s = np.cos(yaw), np.sin(yaw)
        x, z = where[0]
        return yaw, np.array([-(c * x + s * z), 0.0, -(-s * x + c * z)])

    def _ground_points(self) -> np.ndarray:
        """(K, 2) x/z of where each key puts the character: its root when constrained (or the
        pose's root for full keys), else the mean of its constrained joints."""
        out = self.root_pos[:, [0, 2]].copy()
        if self.joint_mask is None:
            return out
        for i in np.flatnonzero(~self.root_mask):  # type: ignore[operator]
            js = np.flatnonzero(self.joint_mask[i, 1:]) + 1
            out[i] = self.positions[i, js][:, [0, 2]].mean(axis=0)  # type: ignore[index]
        return out

    def transformed(self, yaw: float, shift: np.ndarray) -> "Keyframes":
        """The keys rotated by ``yaw`` about +Y (through the origin), then moved by ``shift``
        (as :meth:`ninb.Motion.transformed`): poses, position targets and headings alike."""
        from .motion import yaw_matrix

        m = Motion(self.skeleton, self.local_rot, self.root_pos, self.fps).transformed(yaw, shift)
        if self.joint_mask is None:
            return Keyframes(self.skeleton, self.frames.copy(), m.local_rot, m.root_pos, self.fps, self.scale)
        rmat = yaw_matrix(yaw)
        pos = self.positions @ rmat.T + np.asarray(shift, dtype=np.float64)  # type: ignore[operator]
        return Keyframes(self.skeleton, self.frames.copy(), m.local_rot, m.root_pos, self.fps, self.scale,
                         self.joint_mask.copy(), self.root_mask.copy(), self.ground_only.copy(),  # type: ignore[union-attr]
                         pos, np.asarray(self.facing) + yaw)

    @classmethod
    def from_json(cls, source: Union[str, bytes, os.PathLike, Mapping[str, Any]],
                  skeleton: Optional[Skeleton] = None, path: str = "$") -> "Keyframes":
        """Keys from a ``ninb-keyframes`` document, version 2 or 1 (JSON text, a path, or a dict).

        ``skeleton``: load onto this skeleton (names must match); otherwise the document's
        ``skeleton`` must carry parents and offsets. Invalid documents raise
        :class:`KeyframeError` naming the JSON path, e.g. ``$.keys[2].rotations.Hips``
        (``path``: the document's own path inside a larger one). See ``ninb/schema/keyframes-v2.json``.
        """
        return cls(**keyframes_fields(source, skeleton, path))

    def to_json(self, rotation: str = "quaternion", length_unit: str = "m", indent: Optional[int] = None) -> str:
        """The keys as a document: version 1 when every key is full-body (what version 1 can
        hold), else version 2. ``from_json(to_json())`` reproduces poses and positions exactly
        (quaternions, metres; headings to 1e-15 rad). ``rotation="euler"`` writes degrees in
        each joint's channel order."""
        return keyframes_to_json(self, rotation, length_unit, indent)

    def to_dict(self, rotation: str = "quaternion", length_unit: str = "m") -> dict:
        """Like :meth:`to_json`, as a parsed dict."""
        return keyframes_to_dict(self, rotation, length_unit)

    @classmethod
    def from_motion(cls, motion: Motion, frames: Sequence[int], joints: Union[None, Sequence[str], np.ndarray] = None,
                    root: Union[None, bool, str] = None, facing: Optional[bool] = None) -> "Keyframes":
        """Take the poses of ``motion`` at ``frames``: full-body keys, or with ``joints`` /
        ``root`` / ``facing`` partial keys of those poses (see :meth:`constrain`), e.g.
        ``from_motion(m, [0, 40], joints=["Hips", "Foot_L", "Foot_R"])`` keys the hips (position
        and facing) and the feet's positions."""
        try:
            f = np.asarray(list(frames))
        except (TypeError, ValueError):
            raise KeyframeError(f"frames: expected a list of frame indices, got {type(frames).__name__}") from None
        if f.ndim != 1:
            raise KeyframeError(f"frames: expected a flat list of frame indices (0, 40, 80), got {f.tolist()!r:.80} "
                                f"of shape {f.shape}")
        if len(f) == 0:
            raise KeyframeError("frames: expected at least one frame index")
        if not np.issubdtype(f.dtype, np.integer):
            raise KeyframeError(f"frames: expected integer frame indices, got {list(frames)}")
        bad = f[(f < 0) | (f >= motion.n_frames)]
        if len(bad):
            raise KeyframeError(f"frames: {bad.tolist()} out of range for a motion of {motion.n_frames} frames")
        keys = cls(motion.skeleton, f, motion.local_rot[f], motion.root_pos[f], motion.fps, motion.scale)
        if joints is None and root is None and facing is None:
            return keys
        return keys.constrain(joints, root, facing)

    @classmethod
    def from_poses(cls, skeleton: Skeleton, frames: Sequence[int], local_rot: np.ndarray, root_pos: np.ndarray,
                   fps: float = 30.0, scale: float = 1.0) -> "Keyframes":
        """Explicit poses: ``local_rot`` (K, J, 4) xyzw, ``root_pos`` (K, 3) metres.

        ``scale`` (file units -> metres, as in :func:`ninb.io.bvh.load_bvh`) is carried to
        the outputs, so saving them writes the skeleton's original file units."""
        return cls(skeleton, np.asarray(list(frames)), local_rot, root_pos, fps, scale)

    @classmethod
    def root_path(cls, skeleton: Skeleton, positions: Any, fps: float = 30.0, frames: Optional[Sequence[int]] = None,
                  facing: Any = None, scale: float = 1.0) -> "Keyframes":
        """A root path as the only condition: root-only keys.

        Args:
            skeleton: the skeleton the in-betweens use (e.g. ``InBetweener.skeleton``).
            positions: (T, 3) root positions in metres, or (T, 2) ground positions x, z (the
                height left free): a dense path when ``frames`` is omitted, else waypoints.
            fps: the frame rate of ``frames``.
            frames: (T,) increasing frame indices of the positions; default 0 .. T-1.
            facing: optional (T,) headings in radians about +Y (0 faces +Z, pi/2 faces +X).
            scale: file units -> metres, carried to the outputs (as :meth:`from_poses`).
        Raises:
            KeyframeError: a wrong shape or length, NaN, frames beyond :data:`MAX_FRAME`.
        """
        try:
            p = np.asarray(positions, dtype=np.float64)
        except (TypeError, ValueError):
            raise KeyframeError(f"positions: expected (T, 3) root positions or (T, 2) ground x, z, "
                                f"got {type(positions).__name__}") from None
        if p.ndim != 2 or p.shape[1] not in (2, 3) or p.shape[0] < 1:
            raise KeyframeError(f"positions: expected (T, 3) root positions or (T, 2) ground x, z, got shape {p.shape}")
        t = p.shape[0]
        if t > MAX_FRAME + 1:
            raise KeyframeError(f"positions: a path of {t:,} frames is beyond the limit of {MAX_FRAME + 1:,}")
        if not np.isfinite(p).all():
            raise KeyframeError(f"positions: NaN or inf at path index {int(np.flatnonzero(~np.isfinite(p).all(1))[0])}")
        if frames is None:
            f = np.arange(t)
        else:
            f = np.asarray(list(frames) if not isinstance(frames, np.ndarray) else frames)
            if f.shape != (t,):
                raise KeyframeError(f"frames: expected {t} frame indices (one per path position), got shape {f.shape}")
        j = skeleton.n_joints
        rot = np.zeros((t, j, 4))
        rot[..., 3] = 1.0
        jm = np.zeros((t, j), dtype=bool)
        head = None
        if facing is not None:
            try:
                head = np.asarray(facing, dtype=np.float64)
            except (TypeError, ValueError):
                raise KeyframeError(f"facing: expected {t} headings in radians, got {type(facing).__name__}") from None
            if head.shape != (t,):
                raise KeyframeError(f"facing: expected {t} headings in radians (one per path position), got shape {head.shape}")
            if not np.isfinite(head).all():
                raise KeyframeError("facing: NaN or inf in the headings")
            rot[:, 0] = heading_rotation(skeleton, head)
            jm[:, 0] = True
        root = p if p.shape[1] == 3 else np.stack([p[:, 0], np.zeros(t), p[:, 1]], axis=1)
        return cls(skeleton, f, rot, root, fps, scale, joint_mask=jm, root_mask=np.ones(t, dtype=bool),
                   ground_only=np.full(t, p.shape[1] == 2), facing=head)

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def as_motion(self) -> Motion:
        """The keyframe poses as a K-frame Motion (frame timing dropped).

        Raises :class:`KeyframeError` for partial keys (their free joints hold no pose)."""
        self.require_full_body("a Motion of the keyframe poses (and so InBetweener)")
        return Motion(self.skeleton, self.local_rot, self.root_pos, self.fps, self.scale)
