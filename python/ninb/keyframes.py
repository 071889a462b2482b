"""``Keyframes``: the poses an in-between must pass through, at given frames."""

from __future__ import annotations

from dataclasses import dataclass
import os
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np

from .errors import KeyframeError
from .motion import Motion, Skeleton

__all__ = ["Keyframes"]


#: The largest frame index a keyframe may carry (a 2,048-frame request is far below it).
MAX_FRAME = 10_000_000

@dataclass
class Keyframes:
    """K poses of a skeleton at frames ``frames`` (0-indexed, strictly increasing).

    Attributes:
        skeleton: the skeleton the poses belong to (outputs use it too).
        frames: (K,) int64 frame indices at ``fps``.
        local_rot: (K, J, 4) xyzw parent-relative rotations.
        root_pos: (K, 3) root positions (metres).
        fps: the frame rate ``frames`` refer to.
        scale: file units -> metres, carried to outputs so saved BVH keeps the source units.
        joint_mask: optional (K, J) bool, True where a key constrains a joint's rotation
            (``None``: every joint of every key). Values where it is False are ignored.
        root_mask: optional (K,) bool, True where a key constrains the root position.
    """

    skeleton: Skeleton
    frames: np.ndarray
    local_rot: np.ndarray
    root_pos: np.ndarray
    fps: float = 30.0
    scale: float = 1.0
    joint_mask: Optional[np.ndarray] = None
    root_mask: Optional[np.ndarray] = None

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
        # scaled by the largest component first: the norm of a 1e300 quaternion overflows to inf
        # and dividing by it would turn a valid rotation into a zero one
        big = np.abs(self.local_rot).max(axis=-1, keepdims=True)
        if (big > 1e100).any():
            self.local_rot = self.local_rot / np.where(big > 1e100, big, 1.0)
        norms = np.linalg.norm(self.local_rot, axis=-1)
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
        if self.joint_mask is None and self.root_mask is None:
            return
        jm = np.ones((k, j), dtype=bool) if self.joint_mask is None else np.asarray(self.joint_mask)
        rm = np.ones(k, dtype=bool) if self.root_mask is None else np.asarray(self.root_mask)
        if jm.shape != (k, j) or jm.dtype != np.bool_:
            raise KeyframeError(f"joint_mask: expected a ({k}, {j}) bool array, got {jm.dtype} {jm.shape}")
        if rm.shape != (k,) or rm.dtype != np.bool_:
            raise KeyframeError(f"root_mask: expected a ({k},) bool array, got {rm.dtype} {rm.shape}")
        empty = ~(jm.any(axis=1) | rm)
        if empty.any():
            raise KeyframeError(f"joint_mask: the keys at frames {self.frames[empty].tolist()} constrain nothing")
        self.joint_mask, self.root_mask = jm, rm

    @property
    def is_partial(self) -> bool:
        """True when some key constrains only some joints or leaves the root position free."""
        return bool((self.joint_mask is not None and not self.joint_mask.all())
                    or (self.root_mask is not None and not self.root_mask.all()))

    def require_full_body(self, what: str) -> None:
        """Raise :class:`KeyframeError` if the keys are partial and ``what`` needs full-body keys."""
        if self.is_partial:
            bad = ~self.joint_mask.all(axis=1) | ~self.root_mask  # type: ignore[union-attr]
            raise KeyframeError(
                f"joint_mask: the keys at frames {self.frames[bad].tolist()} constrain only some joints or leave the "
                f"root position free; {what} supports full-body keyframes only in this build"
            )

    @classmethod
    def from_json(cls, source: Union[str, bytes, os.PathLike, Mapping[str, Any]],
                  skeleton: Optional[Skeleton] = None) -> "Keyframes":
        """Keys from a ``ninb-keyframes`` version-1 document (JSON text, a path, or a dict).

        ``skeleton``: load onto this skeleton (names must match); otherwise the document's
        ``skeleton`` must carry parents and offsets. Invalid documents raise
        :class:`KeyframeError` naming the JSON path, e.g. ``$.keys[2].rotations.Hips``.
        See ``ninb/schema/keyframes-v1.json``.
        """
        from .keyframes_json import keyframes_from_json

        return keyframes_from_json(source, skeleton)

    def to_json(self, rotation: str = "quaternion", length_unit: str = "m", indent: Optional[int] = None) -> str:
        """The keys as a version-1 document; ``from_json(to_json())`` reproduces them exactly
        (quaternions, metres). ``rotation="euler"`` writes degrees in each joint's channel order."""
        from .keyframes_json import keyframes_to_json

        return keyframes_to_json(self, rotation, length_unit, indent)

    def to_dict(self, rotation: str = "quaternion", length_unit: str = "m") -> dict:
        """Like :meth:`to_json`, as a parsed dict."""
        from .keyframes_json import keyframes_to_dict

        return keyframes_to_dict(self, rotation, length_unit)

    @classmethod
    def from_motion(cls, motion: Motion, frames: Sequence[int]) -> "Keyframes":
        """Take the poses of ``motion`` at ``frames``."""
        f = np.asarray(list(frames))
        if f.ndim != 1 or len(f) == 0:
            raise KeyframeError("frames: expected at least one frame index")
        if not np.issubdtype(f.dtype, np.integer):
            raise KeyframeError(f"frames: expected integer frame indices, got {list(frames)}")
        bad = f[(f < 0) | (f >= motion.n_frames)]
        if len(bad):
            raise KeyframeError(f"frames: {bad.tolist()} out of range for a motion of {motion.n_frames} frames")
        return cls(motion.skeleton, f, motion.local_rot[f], motion.root_pos[f], motion.fps, motion.scale)

    @classmethod
    def from_poses(cls, skeleton: Skeleton, frames: Sequence[int], local_rot: np.ndarray, root_pos: np.ndarray,
                   fps: float = 30.0, scale: float = 1.0) -> "Keyframes":
        """Explicit poses: ``local_rot`` (K, J, 4) xyzw, ``root_pos`` (K, 3) metres.

        ``scale`` (file units -> metres, as in :func:`ninb.io.bvh.load_bvh`) is carried to
        the outputs, so saving them writes the skeleton's original file units."""
        return cls(skeleton, np.asarray(list(frames)), local_rot, root_pos, fps, scale)

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def as_motion(self) -> Motion:
        """The keyframe poses as a K-frame Motion (frame timing dropped).

        Raises :class:`KeyframeError` for partial keys (their free joints hold no pose)."""
        self.require_full_body("a Motion of the keyframe poses (and so InBetweener)")
        return Motion(self.skeleton, self.local_rot, self.root_pos, self.fps, self.scale)
