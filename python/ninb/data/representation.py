"""The model representation of a motion window (NeMF-style) and its exact inverse.

Per frame, for a skeleton of J joints with root 0 (Y up, metres, 30 fps):

=================  ============  ==================================================
feature            shape         meaning
=================  ============  ==================================================
``pos``            (T, J, 3)     joint positions in the root frame (root rotation
                                 replaced by the identity, no translation)
``vel``            (T, J, 3)     their velocity, m/s (central differences)
``rot6``           (T, J, 6)     root-relative global rotations, 6D (first two rows)
``ang``            (T, J, 3)     their angular velocity, rad/s
``root_orient``    (T, 6)        the root's global rotation, 6D
``root_pos``       (T, 3)        root translation
``root_vel``       (T, 3)        its velocity, m/s
``contacts``       (T, F)        foot contacts (feet and toes): 1 when the joint is
                                 below ``CONTACT_HEIGHT`` and slower than ``CONTACT_SPEED``
=================  ============  ==================================================

The encoder reads ``local = [pos, vel, rot6, ang]`` (J*15 channels) and
``glob = [root_orient, root_pos, root_vel]`` (12 channels). :func:`to_motion_arrays`
inverts the representation exactly: parent-relative rotations are recovered from
``rot6`` with the root orientation put back.
"""

from __future__ import annotations

from typing import Dict, Sequence

import torch

from ..ops.fk import fk_matrices
from ..ops.geometry import global_to_local, matrix_to_6d, sixd_to_matrix

__all__ = [
    "CONTACT_HEIGHT",
    "CONTACT_SPEED",
    "LOCAL_CHANNELS_PER_JOINT",
    "GLOBAL_CHANNELS",
    "finite_velocity",
    "angular_velocity",
    "compute_features",
    "local_features",
    "global_features",
    "to_motion_arrays",
    "local_from_global",
]

CONTACT_HEIGHT = 0.12  # metres, for ankle/toe joints of a grounded foot
CONTACT_SPEED = 0.3  # m/s
LOCAL_CHANNELS_PER_JOINT = 15
GLOBAL_CHANNELS = 12


def finite_velocity(x: torch.Tensor, fps: float, dim: int = 1) -> torch.Tensor:
    """Central differences inside, one-sided at both ends (NeMF's estimator), times fps."""
    n = x.shape[dim]
    if n < 2:
        return torch.zeros_like(x)
    first = (x.narrow(dim, 1, 1) - x.narrow(dim, 0, 1)) * fps
    last = (x.narrow(dim, n - 1, 1) - x.narrow(dim, n - 2, 1)) * fps
    if n == 2:
        return torch.cat([first, last], dim)
    mid = (x.narrow(dim, 2, n - 2) - x.narrow(dim, 0, n - 2)) * (0.5 * fps)
    return torch.cat([first, mid, last], dim)


def angular_velocity(mats: torch.Tensor, fps: float, dim: int = 1) -> torch.Tensor:
    """(..., T, ..., 3, 3) rotation matrices -> angular velocity (..., 3) from skew(dR/dt R^T)."""
    dr = finite_velocity(mats, fps, dim)
    w = dr @ mats.transpose(-1, -2)
    return 0.5 * torch.stack(
        [w[..., 2, 1] - w[..., 1, 2], w[..., 0, 2] - w[..., 2, 0], w[..., 1, 0] - w[..., 0, 1]], dim=-1
    )


def compute_features(
    local_mats: torch.Tensor,
    root_pos: torch.Tensor,
    offsets: torch.Tensor,
    parents: Sequence[int],
    feet: Sequence[int],
    fps: float = 30.0,
) -> Dict[str, torch.Tensor]:
    """All representation features of a batch of windows.

    Args:
        local_mats: (B, T, J, 3, 3) parent-relative rotations (joint 0 = root, global).
        root_pos: (B, T, 3) root translation.
        offsets: (J, 3) bone offsets, parents: (J,) topological parents.
        feet: joint indices for contacts.
    """
    root_mat = local_mats[:, :, 0]
    eye = torch.eye(3, dtype=local_mats.dtype, device=local_mats.device).expand_as(root_mat)
    unified = torch.cat([eye.unsqueeze(2), local_mats[:, :, 1:]], dim=2)
    zeros = torch.zeros_like(root_pos)
    pos, glob = fk_matrices(unified, zeros, offsets, parents)
    world = (root_mat.unsqueeze(2) @ pos.unsqueeze(-1)).squeeze(-1) + root_pos.unsqueeze(2)
    feet = list(feet)
    fw = world[:, :, feet]
    speed = finite_velocity(fw, fps).norm(dim=-1)
    contacts = ((fw[..., 1] < CONTACT_HEIGHT) & (speed < CONTACT_SPEED)).to(local_mats.dtype)
    return {
        "pos": pos,
        "vel": finite_velocity(pos, fps),
        "rot6": matrix_to_6d(glob),
        "ang": angular_velocity(glob, fps),
        "root_orient": matrix_to_6d(root_mat),
        "root_pos": root_pos,
        "root_vel": finite_velocity(root_pos, fps),
        "contacts": contacts,
        "world_pos": world,
    }


def local_features(f: Dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, T, J*15) encoder input of the local part."""
    b, t = f["pos"].shape[:2]
    return torch.cat([f["pos"], f["vel"], f["rot6"], f["ang"]], dim=-1).reshape(b, t, -1)


def global_features(f: Dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, T, 12) encoder input of the global part."""
    return torch.cat([f["root_orient"], f["root_pos"], f["root_vel"]], dim=-1)


def local_from_global(glob_mats: torch.Tensor, root_mats: torch.Tensor, parents: Sequence[int]) -> torch.Tensor:
    """Root-relative global rotations (..., J, 3, 3) and root orientations (..., 3, 3) ->
    parent-relative rotations (..., J, 3, 3) with the root's global rotation at joint 0."""
    local = global_to_local(glob_mats, parents)
    return torch.cat([root_mats.unsqueeze(-3), local[..., 1:, :, :]], dim=-3)


def to_motion_arrays(rot6: torch.Tensor, root_orient: torch.Tensor, root_pos: torch.Tensor, parents: Sequence[int]):
    """Inverse: (root-relative global 6D (..., J, 6), root 6D (..., 6), root_pos (..., 3))
    -> (parent-relative rotation matrices (..., J, 3, 3) with the root's global rotation
    at joint 0, root_pos)."""
    return local_from_global(sixd_to_matrix(rot6), sixd_to_matrix(root_orient), parents), root_pos
