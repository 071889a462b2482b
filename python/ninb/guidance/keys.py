"""Keyframes on the model's canonical window: the tensors and key features a
:class:`~ninb.guidance.conditioning.KeyframeBatch` is built from.

Every set is placed as the model's training windows were (:meth:`ninb.Keyframes.canonical_transform`:
the first key's root at the origin in x/z, facing +Z), full-body and partial keys alike; with any
partial set in a batch the key mask is the constraint tensor of :func:`pack_partial`.
"""

from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import numpy as np
import torch

__all__ = ["canonical_keys", "partial_channels", "pack_partial", "unpack_partial", "key_token_counts", "key_feature_dim",
           "root_position_channels", "key_feature_stats", "key_features_from_raw", "raw_key_features"]


def partial_channels(n_joints: int) -> int:
    """Channels of the constraint tensor of :func:`pack_partial`: 4J + 4."""
    return 4 * n_joints + 4


def pack_partial(joint_mask: torch.Tensor, root_axes: torch.Tensor, positions: torch.Tensor,
                 facing: torch.Tensor) -> torch.Tensor:
    """The constraint tensor (B, T, 4J + 4) float32 of per-frame partial keys.

    Layout along the last axis: ``[0, J)`` joint mask (1 where a key constrains joint j's
    global position; at the root joint 0: the facing), ``[J, J+3)`` the root axes x, y, z it
    constrains, ``[J+3, 4J+3)`` the target positions (J, 3) flattened, ``4J+3`` the target
    heading (radians about +Y, 0 faces +Z). A frame with every mask channel set is a full-body
    key (its pose in ``key_rot`` / ``key_root`` is the target); one with none is no key.
    """
    b, t, j = joint_mask.shape
    return torch.cat([joint_mask.float(), root_axes.float(), positions.float().reshape(b, t, 3 * j),
                      facing.float().reshape(b, t, 1)], dim=-1)


def unpack_partial(x: torch.Tensor, n_joints: int) -> Dict[str, torch.Tensor]:
    """:func:`pack_partial`'s tensor -> ``joints`` (B, T, J) bool, ``root_axes`` (B, T, 3) bool,
    ``positions`` (B, T, J, 3), ``facing`` (B, T)."""
    j = n_joints
    b, t = x.shape[:2]
    return {"joints": x[..., :j] > 0.5, "root_axes": x[..., j:j + 3] > 0.5,
            "positions": x[..., j + 3:4 * j + 3].reshape(b, t, j, 3), "facing": x[..., 4 * j + 3]}


def key_token_counts(key_mask: torch.Tensor, n_joints: int) -> torch.Tensor:
    """Keyed frames per row (B,) of a (B, T) key mask or a :func:`pack_partial` tensor: the
    number of keyframe tokens each row has, whose batch maximum sets the token axis of a run."""
    if key_mask.dim() == 3:  # the joint mask and root axes lead the channels (a bad layout is build's to refuse)
        return (key_mask[..., :n_joints + 3] > 0.5).any(-1).sum(1)
    return key_mask.to(torch.bool).sum(1)


def key_feature_dim(n_joints: int) -> int:
    return 9 * n_joints + 9


def root_position_channels(n_joints: int) -> slice:
    """The root position's three channels in a key feature vector (raw or z-scored): after the J
    root-relative positions (3J), the J 6D rotations (6J) and the root orientation (6)."""
    return slice(9 * n_joints + 6, 9 * n_joints + 9)


def _feature_slices(vae, dtype) -> Tuple[torch.Tensor, torch.Tensor]:
    j = vae.skeleton.n_joints
    lm = vae.local_mean.reshape(j, 15)
    ls = vae.local_std.reshape(j, 15)
    mean = torch.cat([lm[:, 0:3].reshape(-1), lm[:, 6:12].reshape(-1), vae.global_mean[:9]])
    std = torch.cat([ls[:, 0:3].reshape(-1), ls[:, 6:12].reshape(-1), vae.global_std[:9]])
    return mean.to(dtype), std.to(dtype)


def key_feature_stats(vae, dtype: torch.dtype = torch.float32) -> Tuple[torch.Tensor, torch.Tensor]:
    """The (mean, std) (F,) that z-score the key features (slices of the VAE's feature statistics)."""
    return _feature_slices(vae, dtype)


def key_features_from_raw(vae, raw: torch.Tensor) -> torch.Tensor:
    """Unnormalised per-frame key features (..., F) -> z-scored ones."""
    mean, std = _feature_slices(vae, raw.dtype)
    return (raw - mean) / std


def raw_key_features(f: Dict[str, torch.Tensor]) -> torch.Tensor:
    """From :func:`ninb.data.representation.compute_features` output -> (B, T, 9J+9)."""
    b, t = f["pos"].shape[:2]
    return torch.cat(
        [f["pos"].reshape(b, t, -1), f["rot6"].reshape(b, t, -1), f["root_orient"], f["root_pos"]], dim=-1
    )


def canonical_keys(keysets: Sequence, grids: Sequence[np.ndarray], n_joints: int, window: int
                   ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, List[Tuple[float, np.ndarray]]]:
    """Keyframe sets (:class:`ninb.Keyframes`, their keys at model frames ``grids``) on the
    canonical window: float32 rotations (B, W, J, 4) (identity off the keys), roots (B, W, 3), the
    key mask (B, W) bool, or with any partial set the constraint tensor (B, W, 4J + 4) of
    :func:`pack_partial`, and each set's placing ``(yaw, shift)`` (its inverse maps results back)."""
    b, j, w = len(keysets), n_joints, window
    partial = any(k.is_partial for k in keysets)
    rot = np.zeros((b, w, j, 4), dtype=np.float32)
    rot[..., 3] = 1.0
    root = np.zeros((b, w, 3), dtype=np.float32)
    jm = np.zeros((b, w, j), dtype=bool)
    axes = np.zeros((b, w, 3), dtype=bool)
    pos = np.zeros((b, w, j, 3) if partial else (0,), dtype=np.float32)
    facing = np.zeros((b, w) if partial else (0,), dtype=np.float32)
    placing = []
    for i, (keys, frames) in enumerate(zip(keysets, grids)):
        yaw, shift = keys.canonical_transform()
        c = keys.transformed(yaw, shift)
        rot[i, frames], root[i, frames] = c.local_rot, c.root_pos
        if c.joint_mask is None:
            jm[i, frames], axes[i, frames] = True, True
        else:
            jm[i, frames], axes[i, frames] = c.joint_mask, c.root_axes()
            pos[i, frames], facing[i, frames] = c.positions, np.nan_to_num(np.asarray(c.facing))
        placing.append((yaw, shift))
    if partial:
        mask = pack_partial(*(torch.from_numpy(x) for x in (jm, axes, pos, facing)))
    else:
        mask = torch.from_numpy(jm[..., 0].copy())
    return torch.from_numpy(rot), torch.from_numpy(root), mask, placing
