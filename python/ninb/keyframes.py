"""``Keyframes``: the poses an in-between must pass through, at given frames."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import KeyframeError
from .motion import Motion, Skeleton

__all__ = ["Keyframes"]


@dataclass
class Keyframes:
    """K poses of a skeleton at frames ``frames`` (0-indexed, strictly increasing).

    Attributes:
        skeleton: the skeleton the poses belong to (outputs use it too).
        frames: (K,) int64 frame indices at ``fps``.
        local_rot: (K, J, 4) xyzw parent-relative rotations.
        root_pos: (K, 3) root positions (metres).
        fps: the frame rate ``frames`` refer to.
    """

    skeleton: Skeleton
    frames: np.ndarray
    local_rot: np.ndarray
    root_pos: np.ndarray
    fps: float = 30.0
    scale: float = 1.0

    def __post_init__(self) -> None:
        self.frames = np.asarray(self.frames)
        self.local_rot = np.asarray(self.local_rot, dtype=np.float64)
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        k = self.frames.shape[0] if self.frames.ndim == 1 else -1
        j = self.skeleton.n_joints
        if self.frames.ndim != 1 or k < 1:
            raise KeyframeError(f"frames: expected a non-empty 1-D list of frame indices, got shape {self.frames.shape}")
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
        norms = np.linalg.norm(self.local_rot, axis=-1)
        if (norms < 1e-6).any():
            raise KeyframeError("local_rot: a keyframe holds a zero quaternion")
        self.local_rot = self.local_rot / norms[..., None]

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
        """The keyframe poses as a K-frame Motion (frame timing dropped)."""
        return Motion(self.skeleton, self.local_rot, self.root_pos, self.fps, self.scale)
