"""Keyframe conditions on canonical windows: DiT tokens, loss targets, the SLERP reference.

A :class:`KeyframeBatch` describes B in-betweening problems on the model's
128-frame canonical window: a boolean mask of keyframes and the keyframe poses
(parent-relative rotations and root positions; values at non-keyframes are
ignored). From it come

- the per-frame DiT features ``feats`` (B, T, F), F = 9J + 9: root-relative joint
  positions (3J), root-relative global 6D rotations (6J), root orientation (6) and
  root position (3), z-scored with the VAE's statistics and zero at non-keyframes;
- the geometric targets at keyframes (root-relative positions, global rotation
  matrices, root orientation, root translation) used by training and guidance;
- the SLERP reference motion (native kernel) and the Gaussian keyframe weights
  (native kernel) that IMG blends with the decoded motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np
import torch

from ..errors import KeyframeError
from ..ops.geometry import quat_to_matrix, sixd_to_matrix

__all__ = ["KeyframeBatch", "key_feature_dim", "key_features_from_raw", "raw_key_features", "keyframe_loss", "batch_from_features", "slerp_reference_torch"]


def key_feature_dim(n_joints: int) -> int:
    return 9 * n_joints + 9


def _feature_slices(vae, dtype) -> Tuple[torch.Tensor, torch.Tensor]:
    j = vae.skeleton.n_joints
    lm = vae.local_mean.reshape(j, 15)
    ls = vae.local_std.reshape(j, 15)
    mean = torch.cat([lm[:, 0:3].reshape(-1), lm[:, 6:12].reshape(-1), vae.global_mean[:9]])
    std = torch.cat([ls[:, 0:3].reshape(-1), ls[:, 6:12].reshape(-1), vae.global_std[:9]])
    return mean.to(dtype), std.to(dtype)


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


@dataclass
class KeyframeBatch:
    """B keyframe sets on canonical windows of T frames (see module docstring)."""

    mask: torch.Tensor  # (B, T) bool
    local_rot: torch.Tensor  # (B, T, J, 4) xyzw
    root_pos: torch.Tensor  # (B, T, 3)
    raw_feats: torch.Tensor = field(repr=False)  # (B, T, F) unnormalised
    feats: torch.Tensor = field(repr=False)  # (B, T, F) z-scored, zero at non-keyframes
    key_frames: torch.Tensor = field(repr=False)  # (B, K) frame indices, padded with 0
    key_valid: torch.Tensor = field(repr=False)  # (B, K) bool
    ref_rot: Optional[torch.Tensor] = field(default=None, repr=False)  # (B, T, J, 4) SLERP reference
    ref_root: Optional[torch.Tensor] = field(default=None, repr=False)  # (B, T, 3)

    @classmethod
    def build(cls, vae, local_rot: torch.Tensor, root_pos: torch.Tensor, mask: torch.Tensor) -> "KeyframeBatch":
        """Validate and derive everything from keyframe poses and a mask."""
        if mask.dim() != 2:
            raise KeyframeError(f"key_mask: expected shape (B, T), got {tuple(mask.shape)}")
        b, t = mask.shape
        j = vae.skeleton.n_joints
        if tuple(local_rot.shape) != (b, t, j, 4):
            raise KeyframeError(f"key_rot: expected shape ({b}, {t}, {j}, 4) for the model's {j}-joint skeleton, got {tuple(local_rot.shape)}")
        if tuple(root_pos.shape) != (b, t, 3):
            raise KeyframeError(f"key_root: expected shape ({b}, {t}, 3), got {tuple(root_pos.shape)}")
        if t > vae.window:
            raise KeyframeError(f"length: at most {vae.window} frames for this model, got {t}")
        mask = mask.to(torch.bool)
        counts = mask.sum(1)
        if bool((counts == 0).any()):
            raise KeyframeError(f"key_mask: every sample needs at least one keyframe (samples {torch.nonzero(counts == 0).flatten().tolist()[:5]} have none)")
        sel_r = local_rot[mask]
        sel_p = root_pos[mask]
        if not bool(torch.isfinite(sel_r).all() and torch.isfinite(sel_p).all()):
            raise KeyframeError("keyframes contain NaN or inf")
        if bool((sel_r.norm(dim=-1) < 1e-6).any()):
            raise KeyframeError("keyframes contain a zero quaternion")
        # the SLERP reference, computed once per batch: it fills the non-keyframes (so the
        # features are finite) and is what IMG, latent-opt and the slerp baseline read
        ref_r, ref_p = slerp_reference_torch(local_rot, root_pos, mask)
        lr = torch.where(mask[..., None, None], local_rot, ref_r.to(local_rot.dtype)).float()
        rp = torch.where(mask[..., None], root_pos, ref_p.to(root_pos.dtype)).float()
        f = vae.features(quat_to_matrix(lr), rp)
        raw = raw_key_features(f)
        feats = key_features_from_raw(vae, raw) * mask[..., None]
        k = int(counts.max())
        order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)[:, :k]
        valid = torch.arange(k)[None, :] < counts[:, None]
        frames = torch.where(valid, order, torch.zeros_like(order))
        return cls(mask, lr, rp, raw, feats, frames, valid, ref_r.float(), ref_p.float())

    @property
    def batch(self) -> int:
        return int(self.mask.shape[0])

    @property
    def length(self) -> int:
        return int(self.mask.shape[1])

    def gather(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, ...) -> (B, K, ...) at the keyframes (padded entries repeat frame 0)."""
        idx = self.key_frames.reshape(self.batch, -1, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
        return torch.gather(x, 1, idx)

    def targets(self, j: int) -> Dict[str, torch.Tensor]:
        """Geometric targets at the keyframes, each (B, K, ...)."""
        raw = self.gather(self.raw_feats)
        b, k = raw.shape[:2]
        pos = raw[..., : 3 * j].reshape(b, k, j, 3)
        rot6 = raw[..., 3 * j : 9 * j].reshape(b, k, j, 6)
        root_mats = sixd_to_matrix(raw[..., 9 * j : 9 * j + 6])
        root_pos = raw[..., 9 * j + 6 : 9 * j + 9]
        return {
            "rel_pos": pos,
            "glob_mats": sixd_to_matrix(rot6),
            "root_mats": root_mats,
            "root_pos": root_pos,
            "world_pos": _world(root_mats, pos, root_pos),
        }

    def slerp_reference(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """The native SLERP reference motion (B, T, J, 4), (B, T, 3) (computed by :meth:`build`)."""
        if self.ref_rot is None or self.ref_root is None:
            ref_r, ref_p = slerp_reference_torch(self.local_rot, self.root_pos, self.mask)
            self.ref_rot, self.ref_root = ref_r.to(self.local_rot.dtype), ref_p.to(self.root_pos.dtype)
        return self.ref_rot, self.ref_root

    def weights(self, window: int) -> torch.Tensor:
        """Gaussian keyframe weights (B, T) from the native kernel (1 at keyframes)."""
        from ..kinematics import keyframe_weights

        return torch.from_numpy(np.ascontiguousarray(keyframe_weights(self.mask.numpy(), window))).float()


def slerp_reference_torch(local_rot: torch.Tensor, root_pos: torch.Tensor, mask: torch.Tensor):
    """The native SLERP reference through each row's keyframes (mask (B, T)), as float64
    tensors: :func:`ninb.kinematics.slerp_reference_masked` on torch tensors."""
    from ..kinematics import slerp_reference_masked

    if bool((mask.sum(1) == 0).any()):
        raise KeyframeError("key_mask: every sample needs at least one keyframe")
    rot, root = slerp_reference_masked(local_rot.detach().double(), root_pos.detach().double(), mask)
    return torch.from_numpy(rot), torch.from_numpy(root)


def _world(root_mats: torch.Tensor, rel_pos: torch.Tensor, root_pos: torch.Tensor) -> torch.Tensor:
    """Global joint positions (B, K, J, 3) from root orientation, root-relative positions and root position."""
    return (root_mats.unsqueeze(2) @ rel_pos.unsqueeze(-1)).squeeze(-1) + root_pos.unsqueeze(2)


def keyframe_loss(vae, z: torch.Tensor, kb: KeyframeBatch, weights: Optional[Dict[str, float]] = None,
                  targets: Optional[Dict[str, torch.Tensor]] = None) -> torch.Tensor:
    """Per-sample geometric keyframe loss of unnormalised latents z (B, D):
    ``w_pos L1(rel pos) + w_trans L1(root pos) + w_rot geo(joint rot) + w_ori geo(root orient)
    + w_world L2(world pos)`` averaged over each sample's keyframes (decoding only the keyframe
    times). ``world`` is the mean Euclidean error of the global joint positions (the keyframe
    error metric itself, in metres); its weight defaults to 0 (the training loss)."""
    from ..ops.geometry import geodesic_angle

    w = {"pos": 10.0, "trans": 1.0, "rot": 1.0, "ori": 1.0, "world": 0.0, **(weights or {})}
    unknown = set(w) - {"pos", "trans", "rot", "ori", "world"}
    if unknown:
        raise KeyframeError(f"loss_weights: unknown terms {sorted(unknown)}; expected pos, trans, rot, ori, world")
    j = vae.skeleton.n_joints
    tg = targets if targets is not None else kb.targets(j)
    out = vae.decode(z, kb.key_frames.float(), full=False)
    valid = kb.key_valid.to(z.dtype)
    n = valid.sum(1).clamp_min(1.0)
    l_pos = (out["rel_pos"] - tg["rel_pos"]).abs().mean((-1, -2))
    l_trans = (out["root_pos"] - tg["root_pos"]).abs().mean(-1)
    l_rot = geodesic_angle(out["glob_mats"][:, :, 1:], tg["glob_mats"][:, :, 1:]).mean(-1)
    l_ori = geodesic_angle(out["root_mats"], tg["root_mats"])
    per = w["pos"] * l_pos + w["trans"] * l_trans + w["rot"] * l_rot + w["ori"] * l_ori
    if w["world"]:
        world = _world(out["root_mats"], out["rel_pos"], out["root_pos"])
        want = tg["world_pos"] if "world_pos" in tg else _world(tg["root_mats"], tg["rel_pos"], tg["root_pos"])
        # eps inside the root keeps the gradient finite where a joint sits exactly on its target
        per = per + w["world"] * ((world - want).pow(2).sum(-1) + 1e-12).sqrt().mean(-1)
    return (per * valid).sum(1) / n


def batch_from_features(raw_feats: torch.Tensor, mask: torch.Tensor, vae) -> KeyframeBatch:
    """A KeyframeBatch from precomputed unnormalised key features (training path:
    no SLERP reference, poses not kept)."""
    mask = mask.to(torch.bool)
    counts = mask.sum(1)
    k = max(1, int(counts.max()))
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)[:, :k]
    valid = torch.arange(k)[None, :] < counts[:, None]
    frames = torch.where(valid, order, torch.zeros_like(order))
    feats = key_features_from_raw(vae, raw_feats) * mask[..., None]
    empty = torch.empty(0)
    return KeyframeBatch(mask, empty, empty, raw_feats, feats, frames, valid)
