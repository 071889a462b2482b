"""Training windows in the placement ``inbetween`` uses, and the keyframe draws that pick it.

``inbetween`` places every keyframe set with :func:`ninb.motion.placement_transform` at its
first keyframe. Training does the same: each step draws keyframe masks as at sampling time
(:func:`draw_key_masks`: Bernoulli keys, start/end blocks, and with probability ``p_late`` a
free lead-in of 1 to ``max_lead`` frames before the first key), takes the first keyed frame
of each window (:func:`first_key_frames`) and re-places the window there
(:func:`place_globals`). Frames before that key are the lead-in, decoded in the same frame.

Only the root's rotation and translation depend on the placement; the root-relative features
(joint positions, velocities, 6D rotations, angular velocities, contacts) do not, so the
trainers compute those once and re-place only the root channels here, per step.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import torch

from ..errors import NinbValueError
from ..motion import placement_transform, yaw_matrix
from ..ops.geometry import matrix_to_6d
from .representation import finite_velocity

__all__ = ["draw_key_masks", "first_key_frames", "place_globals", "placed_global_features"]


def draw_key_masks(b: int, t: int, gen: torch.Generator, p_bernoulli: float = 0.6, p_late: float = 0.35,
                   max_lead: int = 96, valid: Optional[torch.Tensor] = None,
                   max_startend_keys: int = 10) -> torch.Tensor:
    """Keyframe masks (B, T) bool, drawn as the sampler will meet them.

    With probability ``p_bernoulli`` independent per-frame keys with p ~ U[0.005, 0.2], else a
    start/end pattern of K ~ U{1..max_startend_keys} keys split between the start and the end. With
    probability ``p_late`` the first ``L ~ U{1..max_lead}`` frames are left free (a start block
    then begins at L): the first key comes late, as when a user leaves the start open. Keys
    fall only on real frames (``valid`` (B,) real frame counts; padded tails hold none); every
    row has at least one key.
    """
    ar = torch.arange(t)[None, :]
    n_real = torch.full((b,), t, dtype=torch.long) if valid is None else valid.long().clamp(1, t)
    use_bern = torch.rand(b, generator=gen) < p_bernoulli
    p = 0.005 + 0.195 * torch.rand(b, 1, generator=gen)
    bern = torch.rand(b, t, generator=gen) < p
    if max_startend_keys < 1:
        raise NinbValueError(f"max_startend_keys: expected >= 1, got {max_startend_keys}")
    k = torch.randint(1, max_startend_keys + 1, (b,), generator=gen)
    late = torch.rand(b, generator=gen) < p_late
    lead = torch.randint(1, max(2, max_lead + 1), (b,), generator=gen)
    lead = torch.where(late, torch.minimum(lead, n_real - 1).clamp_min(0), torch.zeros_like(lead))
    first, last = (k + 1) // 2, k // 2
    end = n_real[:, None]
    se = ((ar >= lead[:, None]) & (ar < lead[:, None] + first[:, None])) | ((ar >= end - last[:, None]) & (ar < end))
    mask = torch.where(use_bern[:, None], bern & (ar >= lead[:, None]), se) & (ar < end)
    empty = ~mask.any(1)
    if bool(empty.any()):
        rows = torch.nonzero(empty).flatten()
        span = (n_real[rows] - lead[rows]).clamp_min(1)
        at = lead[rows] + (torch.rand(len(rows), generator=gen) * span).long()
        mask[rows, at.clamp_max(t - 1)] = True
    return mask


def first_key_frames(mask: torch.Tensor) -> torch.Tensor:
    """(B, T) bool -> (B,) index of each row's first True (0 for a row without keys)."""
    t = mask.shape[1]
    idx = torch.where(mask, torch.arange(t)[None, :], torch.full_like(mask, t, dtype=torch.long))
    first = idx.min(1).values
    return torch.where(first >= t, torch.zeros_like(first), first)


def place_globals(root_mats: torch.Tensor, root_pos: torch.Tensor, hip_rel: torch.Tensor,
                  frames: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Re-place windows at ``frames`` with :func:`ninb.motion.placement_transform`.

    Args:
        root_mats: (B, T, 3, 3) root orientations, root_pos: (B, T, 3), in any placement.
        hip_rel: (B, T, 2, 3) the hip pair's (:meth:`Skeleton.hip_pair`: left, right) positions
            in the root frame (the ``pos`` feature).
        frames: (B,) placement frames.
    Returns:
        the placed (root_mats, root_pos), same dtype.
    """
    ar = torch.arange(root_mats.shape[0])
    f = frames.long()
    r_f, p_f = root_mats[ar, f].double(), root_pos[ar, f].double()
    hips = (r_f.unsqueeze(1) @ hip_rel[ar, f].double().unsqueeze(-1)).squeeze(-1) + p_f.unsqueeze(1)
    yaw, shift = placement_transform(hips[:, 0].numpy(), hips[:, 1].numpy(), p_f.numpy())
    ry = torch.from_numpy(np.stack([yaw_matrix(float(y)) for y in np.atleast_1d(yaw)])).to(root_mats.dtype)
    mats = ry[:, None] @ root_mats
    pos = root_pos @ ry.transpose(1, 2) + torch.from_numpy(shift).to(root_pos.dtype)[:, None, :]
    return mats, pos


def placed_global_features(root_mats: torch.Tensor, root_pos: torch.Tensor, fps: float) -> torch.Tensor:
    """(B, T, 12) global encoder channels [root_orient 6D, root_pos, root_vel] (as
    :func:`ninb.data.representation.global_features`) of placed root arrays."""
    return torch.cat([matrix_to_6d(root_mats), root_pos, finite_velocity(root_pos, fps)], dim=-1)
