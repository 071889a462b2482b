"""The one motion type of ninb: a skeleton plus per-frame local rotations and root translation.

Conventions: quaternions ``(x, y, z, w)``; Y up; lengths in metres once a BVH is
loaded with the right ``scale`` (the loader records it so saving restores the
file's units); frames are 0-indexed.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple

import numpy as np

from .errors import KeyframeError, NinbValueError, ShapeError
from .skeleton import BvhNode, Skeleton

__all__ = ["Skeleton", "Motion", "BvhNode", "FPS_TOLERANCE", "same_fps", "yaw_matrix", "inverse_transform",
           "placement_transform", "place_windows", "pose_headings", "heading_rotation"]

#: BVH frame times are written rounded (0.0333333 s reads as 30.00003 fps): frame rates
#: this close (relative) are the same rate, taken as is rather than resampled.
FPS_TOLERANCE = 1e-3


def same_fps(a: float, b: float) -> bool:
    """Whether two frame rates are the same up to the rounding of BVH frame times."""
    return abs(float(a) - float(b)) <= FPS_TOLERANCE * max(abs(float(a)), abs(float(b)))


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation by ``yaw`` radians about +Y (column vectors)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def inverse_transform(yaw: float, shift: np.ndarray) -> Tuple[float, np.ndarray]:
    """The (yaw, shift) that undoes :meth:`Motion.transformed` with ``(yaw, shift)``."""
    return -yaw, -(yaw_matrix(-yaw) @ np.asarray(shift, dtype=np.float64))

def placement_transform(hip_left: np.ndarray, hip_right: np.ndarray, root_pos: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """THE placement convention of ninb, shared by training, ``inbetween`` and evaluation.

    A window is placed so that its placement frame (the first keyframe's frame, frame 0 when
    nothing is keyed) has its root at the origin in x/z, facing +Z, heights unchanged. Facing is
    the horizontal normal of the left-to-right hip axis at that frame.

    Args:
        hip_left, hip_right: (..., 3) world positions of the hip pair (:meth:`Skeleton.hip_pair`)
            at the placement frame.
        root_pos: (..., 3) the root's world position at that frame.
    Returns:
        ``(yaw (...), shift (..., 3))`` for :meth:`Motion.transformed` (rotate about +Y through
        the origin by ``yaw``, then translate by ``shift``).
    """
    across = np.asarray(hip_left, dtype=np.float64) - np.asarray(hip_right, dtype=np.float64)
    # forward = across x up, horizontal part: (-across_z, 0, across_x)
    fx, fz = -across[..., 2], across[..., 0]
    if (np.hypot(fx, fz) < 1e-9).any():
        raise NinbValueError("placement: the hips are vertical at the placement frame; facing is undefined")
    yaw = -np.arctan2(fx, fz)
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.asarray(root_pos, dtype=np.float64)
    px = c * r[..., 0] + s * r[..., 2]
    pz = -s * r[..., 0] + c * r[..., 2]
    shift = np.stack([-px, np.zeros_like(px), -pz], axis=-1)
    return yaw, shift


def place_windows(local_rot: np.ndarray, root_pos: np.ndarray, frames: np.ndarray,
                  skeleton: Skeleton) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Place a batch of windows with :func:`placement_transform` at a frame per window.

    Args:
        local_rot: (B, T, J, 4) xyzw, root_pos: (B, T, 3), in any placement.
        frames: (B,) the placement frame of each window (its first keyframe's frame).
    Returns:
        ``(local_rot, root_pos, yaw (B,), shift (B, 3))``: the placed windows (only joint 0's
        rotation and the root translation change) and the transform applied.
    """
    from .kinematics import forward_kinematics
    from .rotations import quat_mul

    lr = np.asarray(local_rot, dtype=np.float64)
    rp = np.asarray(root_pos, dtype=np.float64)
    f = np.asarray(frames, dtype=np.int64)
    b, t = lr.shape[:2]
    if f.shape != (b,) or (f < 0).any() or (f >= t).any():
        raise NinbValueError(f"frames: expected {b} placement frames in [0, {t}), got {f.tolist()}")
    ar = np.arange(b)
    pos = forward_kinematics(np.ascontiguousarray(lr[ar, f]), np.ascontiguousarray(rp[ar, f]),
                             np.ascontiguousarray(skeleton.offsets), skeleton.parents)[0]
    left, right = skeleton.hip_pair()
    yaw, shift = placement_transform(pos[:, left], pos[:, right], rp[ar, f])
    c, s = np.cos(yaw), np.sin(yaw)
    rmat = np.zeros((b, 3, 3))
    rmat[:, 0, 0], rmat[:, 0, 2], rmat[:, 1, 1], rmat[:, 2, 0], rmat[:, 2, 2] = c, s, 1.0, -s, c
    out_root = np.einsum("bij,btj->bti", rmat, rp) + shift[:, None, :]
    half = 0.5 * yaw
    q = np.zeros((b, t, 4))
    q[..., 1], q[..., 3] = np.sin(half)[:, None], np.cos(half)[:, None]
    out_rot = lr.copy()
    out_rot[:, :, 0] = quat_mul(np.ascontiguousarray(q), np.ascontiguousarray(lr[:, :, 0]))
    return out_rot, out_root, yaw, shift


def quat_fix(q: np.ndarray) -> np.ndarray:
    """Sign continuity along the first axis (time)."""
    from .rotations import quat_fix_continuity

    return quat_fix_continuity(np.ascontiguousarray(q), axis=0)


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of (..., 4) quaternions with weights u broadcast to (..., 1)."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


@dataclass
class Motion:
    """A skeleton animation.

    Attributes:
        skeleton: the joint hierarchy.
        local_rot: (T, J, 4) float64 parent-relative rotations, xyzw.
        root_pos: (T, 3) float64 root translation.
        fps: frames per second.
        scale: factor from the source file's units to these units (saving divides by it).
        units: a label for the length unit ("m" after scaling a centimetre file by 0.01).
        bvh_euler_alt: optional (T, J) bool, set by the BVH loader: frames and joints whose
            Euler angles the file wrote on the non-principal branch (middle angle beyond
            +-90 degrees). Saving writes those the same way, so load -> save -> load keeps
            every channel; it never changes a pose (both branches are the same rotation).
    """

    skeleton: Skeleton
    local_rot: np.ndarray
    root_pos: np.ndarray
    fps: float = 30.0
    scale: float = 1.0
    units: str = "m"
    name: str = ""
    bvh_euler_alt: Optional[np.ndarray] = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.local_rot = np.asarray(self.local_rot, dtype=np.float64)
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        j = self.skeleton.n_joints
        if self.local_rot.ndim != 3 or self.local_rot.shape[1:] != (j, 4):
            raise ShapeError(f"local_rot: expected shape (T, {j}, 4), got {self.local_rot.shape}")
        t = self.local_rot.shape[0]
        if self.root_pos.shape != (t, 3):
            raise ShapeError(f"root_pos: expected shape ({t}, 3), got {self.root_pos.shape}")
        if not np.isfinite(self.local_rot).all() or not np.isfinite(self.root_pos).all():
            raise NinbValueError("motion: local_rot or root_pos contains NaN or inf")
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise NinbValueError(f"fps: expected a positive number, got {self.fps}")

    # --- basic views -------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self.local_rot.shape[0]

    @property
    def n_joints(self) -> int:
        return self.skeleton.n_joints

    def __len__(self) -> int:
        return self.n_frames

    def copy(self) -> "Motion":
        return copy.deepcopy(self)

    def fk(self) -> Tuple[np.ndarray, np.ndarray]:
        """(global positions (T, J, 3), global rotations (T, J, 4)) through the native FK."""
        from .kinematics import forward_kinematics

        return forward_kinematics(
            np.ascontiguousarray(self.local_rot),
            np.ascontiguousarray(self.root_pos),
            np.ascontiguousarray(self.skeleton.offsets),
            self.skeleton.parents,
        )

    def global_positions(self) -> np.ndarray:
        """Global joint positions (T, J, 3)."""
        return self.fk()[0]

    def global_rotations(self) -> np.ndarray:
        """Global joint rotations (T, J, 4) xyzw."""
        return self.fk()[1]

    # --- editing -------------------------------------------------------------------
    def slice(self, start: int, stop: Optional[int] = None) -> "Motion":
        """Frames ``[start, stop)`` as a new Motion."""
        stop = self.n_frames if stop is None else stop
        if not (0 <= start < stop <= self.n_frames):
            raise NinbValueError(f"slice: expected 0 <= start < stop <= {self.n_frames}, got [{start}, {stop})")
        out = self.copy()
        out.local_rot = self.local_rot[start:stop].copy()
        out.root_pos = self.root_pos[start:stop].copy()
        if self.bvh_euler_alt is not None:
            out.bvh_euler_alt = self.bvh_euler_alt[start:stop].copy()
        return out

    def __getitem__(self, item: slice) -> "Motion":
        if not isinstance(item, slice) or item.step not in (None, 1):
            raise TypeError("Motion supports contiguous slices only, e.g. motion[10:50]")
        start, stop, _ = item.indices(self.n_frames)
        return self.slice(start, stop)

    def resample(self, fps: float) -> "Motion":
        """Resample to ``fps`` (slerp for rotations, linear for the root), keeping the duration."""
        if not (fps > 0 and np.isfinite(fps)):
            raise NinbValueError(f"fps: expected a positive number, got {fps}")
        if self.n_frames < 2 or abs(fps - self.fps) < 1e-9:
            out = self.copy()
            out.fps = float(fps)
            return out
        duration = (self.n_frames - 1) / self.fps
        # BVH frame times are written rounded (0.0333333 s is 30.00003 fps): allow 1e-3 of a
        # frame, or 100 frames of such a file would resample to 198 frames at 60 fps, not 199
        n_new = int(np.floor(duration * fps + 1e-3)) + 1
        src = np.arange(n_new) * (self.fps / fps)
        i0 = np.clip(np.floor(src).astype(np.int64), 0, self.n_frames - 1)
        i1 = np.clip(i0 + 1, 0, self.n_frames - 1)
        u = (src - i0)[:, None]
        rot = _slerp(self.local_rot[i0], self.local_rot[i1], u[:, None, :].repeat(self.n_joints, 1))
        root = self.root_pos[i0] * (1 - u) + self.root_pos[i1] * u
        out = self.copy()
        out.local_rot, out.root_pos, out.fps = rot, root, float(fps)
        out.bvh_euler_alt = None  # new frames: no file branch to keep
        return out

    def mirror_frames(self) -> np.ndarray:
        """Per joint, the reflection K_j (3, 3) relating its local frame to its mirror
        counterpart's, as used by :meth:`mirror`.

        K_j must map every child's bone offset onto the counterpart child's offset
        (so mirrored positions are exact up to the skeleton's own asymmetry); among the
        axis flips that do, the one whose mirrored rotations best match this motion's
        own average rotations of the joint is kept (it fixes the twist a bone offset
        alone leaves open). K_j = K_s(j), so mirroring twice is the identity.
        """
        from .rotations import quat_to_matrix

        sk = self.skeleton
        swap = sk.mirror_map()
        cands = [np.diag(d).astype(np.float64) for d in ([-1, 1, 1], [1, -1, 1], [1, 1, -1], [-1, -1, -1])]
        mats = quat_to_matrix(np.ascontiguousarray(self.local_rot))
        mean = mats.mean(axis=0)  # (J, 3, 3) chordal average of each joint's rotation
        m_world = np.diag([-1.0, 1.0, 1.0])
        ks = [None] * sk.n_joints
        children = [[c for c in range(sk.n_joints) if sk.parents[c] == j] for j in range(sk.n_joints)]
        for j in range(sk.n_joints):
            if ks[j] is not None:
                continue
            pair = sorted({j, int(swap[j])})
            scale = max(1e-6, float(np.abs(sk.offsets).max()))
            def offset_err(k):
                return sum(np.abs(k @ sk.offsets[c] - sk.offsets[swap[c]]).sum() for q in pair for c in children[q]) / scale
            errs = [offset_err(k) for k in cands]
            ok = [k for k, e in zip(cands, errs) if e <= min(errs) + 1e-3 * max(1, len(children[j]))]
            def rot_err(k):
                tot = 0.0
                for q in pair:
                    sq = int(swap[q])
                    if sk.parents[q] < 0:
                        mirrored = m_world @ mean[sq] @ k
                    else:
                        kp = ks[int(sk.parents[q])]
                        mirrored = kp @ mean[sq] @ k
                    tot += np.abs(mirrored - mean[q]).sum()
                return tot
            best = min(ok, key=rot_err)
            for q in pair:
                ks[q] = best
        return np.stack(ks)

    def mirror(self, frames: Optional[np.ndarray] = None) -> "Motion":
        """Left/right mirror across the world YZ plane (x -> -x), swapping joints by name.

        The skeleton is kept; ``frames`` are the per-joint reflections of
        :meth:`mirror_frames` (computed from this motion when not given — pass one set
        to mirror many clips of a skeleton consistently). Mirroring twice with the same
        frames is exactly the identity.
        """
        from .rotations import matrix_to_quat, quat_to_matrix

        sk = self.skeleton
        swap = sk.mirror_map()
        k = self.mirror_frames() if frames is None else np.asarray(frames, dtype=np.float64)
        m_world = np.diag([-1.0, 1.0, 1.0])
        mats = quat_to_matrix(np.ascontiguousarray(self.local_rot))
        new = np.empty_like(mats)
        for j in range(sk.n_joints):
            p = int(sk.parents[j])
            left = m_world if p < 0 else k[p]
            new[:, j] = left @ mats[:, int(swap[j])] @ k[j]
        out = self.copy()
        out.local_rot = quat_fix(matrix_to_quat(np.ascontiguousarray(new)))
        out.root_pos = self.root_pos @ m_world.T
        out.bvh_euler_alt = None
        return out

    def facing(self, frame: int = 0) -> np.ndarray:
        """Unit horizontal facing direction (3,) at ``frame`` (Y up)."""
        pos = self.slice(frame, frame + 1).global_positions()[0]
        left, right = self.skeleton.hip_pair()
        across = pos[left] - pos[right]
        fwd = np.cross(across, np.array([0.0, 1.0, 0.0]))
        fwd[1] = 0.0
        n = np.linalg.norm(fwd)
        if n < 1e-9:
            raise NinbValueError("facing: the hips are vertical at this frame; facing is undefined")
        return fwd / n

    def transformed(self, yaw: float, shift: np.ndarray) -> "Motion":
        """Rotate the whole motion by ``yaw`` radians about +Y (through the origin), then
        translate it by ``shift`` (3,)."""
        from .rotations import quat_mul

        half = 0.5 * yaw
        q = np.array([0.0, np.sin(half), 0.0, np.cos(half)])
        rmat = yaw_matrix(yaw)
        out = self.copy()
        out.root_pos = self.root_pos @ rmat.T + np.asarray(shift, dtype=np.float64)
        out.local_rot[:, 0] = quat_mul(np.ascontiguousarray(np.broadcast_to(q, (self.n_frames, 4))), np.ascontiguousarray(self.local_rot[:, 0]))
        return out

    def canonical_transform(self, frame: int = 0) -> Tuple[float, np.ndarray]:
        """(yaw, shift) such that ``transformed(yaw, shift)`` puts ``frame``'s root at the
        origin in x/z, facing +Z (heights unchanged): :func:`placement_transform` at ``frame``."""
        pos = self.slice(frame, frame + 1).global_positions()[0]
        left, right = self.skeleton.hip_pair()
        yaw, shift = placement_transform(pos[left], pos[right], self.root_pos[frame])
        return float(yaw), shift

    def canonicalize(self, ground: bool = True, frame: int = 0) -> "Motion":
        """Move ``frame``'s root to the origin (x, z), facing +Z, and (if ``ground``)
        its lowest joint onto y = 0."""
        out = self.transformed(*self.canonical_transform(frame))
        if ground:
            pos = out.slice(frame, frame + 1).global_positions()[0]
            out.root_pos[:, 1] -= pos[:, 1].min()
        return out

    def with_arrays(self, local_rot: np.ndarray, root_pos: np.ndarray, fps: Optional[float] = None) -> "Motion":
        """A Motion of this skeleton with new frames."""
        return Motion(self.skeleton, local_rot, root_pos, fps or self.fps, self.scale, self.units, self.name)

    def __repr__(self) -> str:
        return (
            f"Motion(name={self.name!r}, frames={self.n_frames}, joints={self.n_joints}, "
            f"fps={self.fps:g}, units={self.units!r})"
        )


def stack_motions(motions: Sequence[Motion]) -> Tuple[np.ndarray, np.ndarray]:
    """Stack equally long motions of one skeleton into ((B, T, J, 4), (B, T, 3))."""
    if not motions:
        raise NinbValueError("motions: expected at least one motion")
    t = motions[0].n_frames
    for m in motions:
        if m.n_frames != t or not m.skeleton.same_as(motions[0].skeleton):
            raise NinbValueError("motions: all motions must share one skeleton and length")
    return np.stack([m.local_rot for m in motions]), np.stack([m.root_pos for m in motions])


def pose_headings(skeleton: Skeleton, local_rot: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """(K,) headings (radians about +Y, 0 = +Z) of poses, NaN where the hips are vertical."""
    from .kinematics import forward_kinematics

    pos = forward_kinematics(np.ascontiguousarray(local_rot), np.ascontiguousarray(root_pos),
                             np.ascontiguousarray(skeleton.offsets), skeleton.parents)[0]
    left, right = skeleton.hip_pair()
    across = pos[:, left] - pos[:, right]
    fx, fz = -across[:, 2], across[:, 0]  # forward = across x up (placement_transform)
    out = np.arctan2(fx, fz)
    out[np.hypot(fx, fz) < 1e-9] = np.nan
    return out


def heading_rotation(skeleton: Skeleton, heading: np.ndarray) -> np.ndarray:
    """(K, 4) root rotations (xyzw) whose pose faces ``heading`` (K,) radians: a yaw about +Y
    of the rotation that turns the skeleton's left-right hip offset onto +X (used to give
    root-only keys a pose that faces where they say)."""
    from .rotations import quat_mul

    left, right = skeleton.hip_pair()
    par = skeleton.parents
    if par[left] != 0 or par[right] != 0:
        raise KeyframeError("facing: the skeleton's hip pair is not attached to the root; give poses instead")
    a = np.asarray(skeleton.offsets[left] - skeleton.offsets[right], dtype=np.float64)
    a = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(a, x)
    s, c = np.linalg.norm(axis), float(a @ x)
    if s < 1e-12:
        base = np.array([0.0, 0.0, 0.0, 1.0]) if c > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    else:
        ang = np.arctan2(s, c)
        base = np.concatenate([axis / s * np.sin(ang / 2), [np.cos(ang / 2)]])
    h = np.asarray(heading, dtype=np.float64).reshape(-1)
    yaw = np.zeros((len(h), 4))
    yaw[:, 1], yaw[:, 3] = np.sin(h / 2), np.cos(h / 2)
    return quat_mul(np.ascontiguousarray(yaw), np.ascontiguousarray(np.broadcast_to(base, (len(h), 4))))
