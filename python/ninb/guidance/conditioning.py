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

**Partial keys** (:mod:`ninb.keyframes`: some joints' global positions, the root position or
only its ground x/z, the facing) arrive as a *constraint tensor* in place of the (B, T) mask:
(B, T, 4J + 4) float, built by :func:`pack_partial` (layout there). Then

- a DiT trained with partial keys (v2: ``key_feat_dim`` 2F, :func:`reads_channel_masks`) sees every
  constrained frame as a token whose features carry a channel mask beside them
  (:func:`token_features`, :attr:`KeyframeBatch.feat_keep`: the root position channels of partial
  keys); v1's DiT sees only the **full-body** keys (:data:`PARTIAL_TOKENS` ``"drop"``): it was
  trained on full-body keys only, and a token with most features zeroed is far outside what it
  saw: such tokens (``"zero"``) lower the key error but raise FID 1.7-2.5x (measured
  on v1's DiT); a row with no full-body key is sampled unconditionally and
  guidance alone meets its constraints;
- the keyframe loss of a partial key is the mean world-space L2 error of what it constrains
  (each constrained joint, and the root over its constrained axes), weighted
  ``w_pos + w_world``, plus ``w_ori`` times the heading error (chord of the unit forward
  vectors, ~radians) when it keys the facing; full-body keys keep the loss above;
- IMG's and the refinement's geometric step is :data:`PARTIAL_GEO_FACTOR` times larger for a
  batch with partial keys, and the IMG methods' implicit refinement is at least
  :data:`ninb.guidance.refine.PARTIAL_REFINE_STEPS` steps;
- IMG's reference motion (:meth:`KeyframeBatch.blend`) blends rotations towards the SLERP
  through the full-body keys only, and shifts the decoded root onto the root constraints
  (per axis, the offsets at the keys interpolated linearly and weighted by the Gaussian
  keyframe weights of that axis' keys).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np
import torch

from ..errors import KeyframeError
from ..ops.geometry import nlerp_quats, quat_to_matrix, sixd_to_matrix
from .keys import (key_feature_dim, key_feature_stats, key_features_from_raw, pack_partial,  # noqa: F401
                   partial_channels, raw_key_features, root_position_channels, unpack_partial)

__all__ = ["KeyframeBatch", "PartialTargets", "PARTIAL_TOKENS", "PARTIAL_GEO_FACTOR", "key_feature_dim", "key_features_from_raw", "key_feature_stats",
           "raw_key_features", "keyframe_loss", "batch_from_features", "slerp_reference_torch", "pack_partial",
           "unpack_partial", "partial_channels", "token_features", "reads_channel_masks", "root_position_channels"]

#: what v1's DiT sees of partial keys: ``"drop"`` (only full-body keys become tokens),
#: ``"zero"`` (every constrained frame is a token, its unconstrained features zero in z-score
#: units, i.e. the training mean, and only the constrained root axes kept)
PARTIAL_TOKENS = "drop"
#: partial keys take the geometric (IMG and refinement) step this many times larger: with no
#: DiT token pulling towards them the geometric term does all of the fitting (0.5 -> 0.8 for the
#: v1 model; EVAL.md, "Constraints", has what it gives v2)
PARTIAL_GEO_FACTOR = 1.6
_TOKEN_MODES = ("drop", "zero")


def _check_key_shapes(vae, local_rot: torch.Tensor, root_pos: torch.Tensor, b: int, t: int) -> None:
    """Keyframe poses (B, T, J, 4) and roots (B, T, 3) of the model's skeleton, T within its window."""
    j = vae.skeleton.n_joints
    if tuple(local_rot.shape) != (b, t, j, 4):
        raise KeyframeError(f"key_rot: expected shape ({b}, {t}, {j}, 4) for the model's {j}-joint skeleton, "
                            f"got {tuple(local_rot.shape)}")
    if tuple(root_pos.shape) != (b, t, 3):
        raise KeyframeError(f"key_root: expected shape ({b}, {t}, 3), got {tuple(root_pos.shape)}")
    if t > vae.window:
        raise KeyframeError(f"length: at most {vae.window} frames for this model, got {t}")


@dataclass
class PartialTargets:
    """Partial-key targets gathered at each row's keys (B, K, ...) (see the module docstring)."""

    full: torch.Tensor  # (B, K) bool: full-body keys (the pose targets of targets() apply)
    joints: torch.Tensor  # (B, K, J) bool: global positions constrained (never the root joint)
    facing_on: torch.Tensor  # (B, K) bool
    root_axes: torch.Tensor  # (B, K, 3) bool
    positions: torch.Tensor  # (B, K, J, 3)
    root: torch.Tensor  # (B, K, 3)
    facing: torch.Tensor  # (B, K) radians
    hips: Tuple[int, int]  # the skeleton's (left, right) hip pair, for the heading
    # per frame, for IMG's reference
    frame_full: torch.Tensor = field(repr=False)  # (B, T) bool
    frame_axes: torch.Tensor = field(repr=False)  # (B, T, 3) bool
    frame_root: torch.Tensor = field(repr=False)  # (B, T, 3)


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
    partial: Optional[PartialTargets] = field(default=None, repr=False)  # partial keys (else None)
    #: (B, T, F) bool: the feature channels the DiT's tokens carry (None: every channel of a key frame)
    feat_keep: Optional[torch.Tensor] = field(default=None, repr=False)

    @classmethod
    def build(cls, vae, local_rot: torch.Tensor, root_pos: torch.Tensor, mask: torch.Tensor,
              partial_tokens: Optional[str] = None) -> "KeyframeBatch":
        """Validate and derive everything from keyframe poses and a mask: (B, T) bool for
        full-body keys, or the constraint tensor of :func:`pack_partial` (B, T, 4J + 4).
        ``partial_tokens``: what the DiT sees of partial keys (default :data:`PARTIAL_TOKENS`)."""
        if mask.dim() == 3:
            return cls._build_partial(vae, local_rot, root_pos, mask, partial_tokens or PARTIAL_TOKENS)
        if mask.dim() != 2:
            raise KeyframeError(f"key_mask: expected shape (B, T), got {tuple(mask.shape)}")
        b, t = mask.shape
        j = vae.skeleton.n_joints
        _check_key_shapes(vae, local_rot, root_pos, b, t)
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
        valid = torch.arange(k, device=mask.device)[None, :] < counts[:, None]
        frames = torch.where(valid, order, torch.zeros_like(order))
        return cls(mask, lr, rp, raw, feats, frames, valid, ref_r.float(), ref_p.float())

    @classmethod
    def _build_partial(cls, vae, local_rot: torch.Tensor, root_pos: torch.Tensor, cons: torch.Tensor,
                       tokens: str) -> "KeyframeBatch":
        if tokens not in _TOKEN_MODES:
            raise KeyframeError(f"partial_tokens: expected one of {', '.join(_TOKEN_MODES)}, got {tokens!r}")
        j = vae.skeleton.n_joints
        b, t = cons.shape[:2]
        if cons.shape[2] != partial_channels(j):
            raise KeyframeError(f"key_mask: a constraint tensor of a {j}-joint skeleton has {partial_channels(j)} "
                                f"channels (pack_partial), got shape {tuple(cons.shape)}")
        _check_key_shapes(vae, local_rot, root_pos, b, t)
        u = unpack_partial(cons.float(), j)
        jm, axes = u["joints"], u["root_axes"]
        keyed = jm.any(-1) | axes.any(-1)
        full = jm.all(-1) & axes.all(-1)
        counts = keyed.sum(1)
        if bool((counts == 0).any()):
            raise KeyframeError(f"key_mask: every sample needs at least one keyframe (samples {torch.nonzero(counts == 0).flatten().tolist()[:5]} have none)")
        pos_on = jm.clone()
        pos_on[..., 0] = False
        pos_on &= ~full[..., None]
        face_on = jm[..., 0] & ~full
        checks = [local_rot[full], root_pos[full], root_pos[axes.any(-1)], u["positions"][pos_on], u["facing"][face_on]]
        if not all(bool(torch.isfinite(c).all()) for c in checks):
            raise KeyframeError("keyframes contain NaN or inf")
        if bool((local_rot[full].norm(dim=-1) < 1e-6).any()):
            raise KeyframeError("keyframes contain a zero quaternion")
        # poses: the full-body keys, the SLERP through them elsewhere (rows without any: the
        # identity and the keys' roots, only the features of constrained frames are read)
        ref_r = torch.zeros(b, t, j, 4, dtype=torch.float64, device=local_rot.device)
        ref_r[..., 3] = 1.0
        ref_p = root_pos.detach().double().clone()
        rows = torch.nonzero(full.any(1)).flatten()
        if len(rows):
            r, p_ = slerp_reference_torch(local_rot[rows], root_pos[rows], full[rows])
            ref_r[rows], ref_p[rows] = r, p_
        lr = torch.where(full[..., None, None], local_rot, ref_r.to(local_rot.dtype)).float()
        rp = torch.where(full[..., None] | axes, root_pos, ref_p.to(root_pos.dtype)).float()
        raw = raw_key_features(vae.features(quat_to_matrix(lr), rp))
        z = key_features_from_raw(vae, raw)
        if tokens == "drop":
            dit_mask = full
            feats = z * full[..., None]
            token_keep = full[..., None].expand_as(z)
        else:
            dit_mask = keyed.clone()
            keep = torch.zeros_like(z, dtype=torch.bool)
            keep[full] = True
            keep[..., root_position_channels(j)] |= axes  # the root position channels of constrained axes
            token_keep = keep & dit_mask[..., None]
            feats = z * token_keep
        k = int(counts.max())
        order = torch.argsort((~keyed).to(torch.int8), dim=1, stable=True)[:, :k]
        valid = torch.arange(k, device=keyed.device)[None, :] < counts[:, None]
        frames = torch.where(valid, order, torch.zeros_like(order))

        def g(x: torch.Tensor) -> torch.Tensor:
            idx = frames.reshape(b, k, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
            return torch.gather(x, 1, idx)

        vk = valid
        pt = PartialTargets(full=g(full) & vk, joints=g(pos_on) & vk[..., None], facing_on=g(face_on) & vk,
                            root_axes=g(axes & ~full[..., None]) & vk[..., None],
                            positions=torch.nan_to_num(g(u["positions"])).float(),
                            root=g(root_pos.float()), facing=torch.nan_to_num(g(u["facing"])).float(),
                            hips=vae.skeleton.hip_pair(), frame_full=full, frame_axes=axes, frame_root=root_pos.float())
        return cls(dit_mask, lr, rp, raw, feats, frames, valid, ref_r.float(), ref_p.float(), pt, token_keep)

    @property
    def pose_mask(self) -> torch.Tensor:
        """(B, T) bool: frames whose whole pose is a target (the full-body keys)."""
        return self.mask if self.partial is None else self.partial.frame_full

    def blend(self, q: torch.Tensor, root: torch.Tensor, window: int) -> Tuple[torch.Tensor, torch.Tensor]:
        """IMG's reference motion from a decoded one (quaternions (B, T, J, 4), root (B, T, 3)):
        rotations nlerped towards the SLERP reference with the keyframe weights of the
        full-body keys; the root moved onto the root constraints (see the module docstring;
        for full-body keys only, the blend towards the SLERP reference's root)."""
        ref_rot, ref_root = self.slerp_reference()
        w = self.weights(window)
        q_out = nlerp_quats(q, ref_rot, w)
        if self.partial is None:
            return q_out, (1 - w[..., None]) * root + w[..., None] * ref_root
        interp, wa = self._root_fields(window)
        axes = self.partial.frame_axes.to(root.dtype)
        off = (self.partial.frame_root.to(root.dtype) - root) * axes  # (B, T, 3), 0 away from keys
        field_ = torch.einsum("bats,bsa->bta", interp.to(root.dtype), off)
        return q_out, root + wa.to(root.dtype) * field_

    def _root_fields(self, window: int) -> Tuple[torch.Tensor, torch.Tensor]:
        """Per (row, axis): the (T, T) matrix interpolating values at that axis' keyed frames
        linearly (held before the first / after the last), and the (B, T, 3) keyframe weights."""
        assert self.partial is not None
        cache = self.__dict__.setdefault("_root_cache", {})
        if window in cache:
            return cache[window]
        from ..kinematics import keyframe_weights

        axes = self.partial.frame_axes.cpu().numpy()  # (B, T, 3); read once per batch (cached)
        b, t = axes.shape[:2]
        mat = np.zeros((b, 3, t, t), dtype=np.float32)
        grid = np.arange(t)
        for i in range(b):
            for a in range(3):
                f = np.flatnonzero(axes[i, :, a])
                if not len(f):
                    continue
                hi = np.clip(np.searchsorted(f, grid, side="left"), 0, len(f) - 1)
                lo = np.clip(hi - 1, 0, len(f) - 1)
                lo = np.where(f[hi] == grid, hi, lo)
                span = np.maximum(f[hi] - f[lo], 1)
                u = np.clip((grid - f[lo]) / span, 0.0, 1.0)
                np.add.at(mat[i, a], (grid, f[lo]), 1.0 - u)
                np.add.at(mat[i, a], (grid, f[hi]), u)
        wa = keyframe_weights(np.ascontiguousarray(axes.transpose(0, 2, 1)), window).transpose(0, 2, 1)
        dev = self.partial.frame_axes.device
        out = (torch.from_numpy(mat).to(dev), torch.from_numpy(np.ascontiguousarray(wa)).float().to(dev))
        cache[window] = out
        return out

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
        root_pos = raw[..., root_position_channels(j)]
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
        """Gaussian keyframe weights (B, T) (1 at keyframes): the native kernel on the CPU, its
        torch equivalent (:mod:`ninb.ops.reference`) on the mask's device elsewhere."""
        if self.mask.device.type != "cpu":
            from ..ops.reference import keyframe_weights as weights_on_device

            return weights_on_device(self.pose_mask, window).float()
        from ..kinematics import keyframe_weights

        return torch.from_numpy(np.ascontiguousarray(keyframe_weights(self.pose_mask.numpy(), window))).float()


def slerp_reference_torch(local_rot: torch.Tensor, root_pos: torch.Tensor, mask: torch.Tensor):
    """The native SLERP reference through each row's keyframes (mask (B, T)), as float64
    tensors: :func:`ninb.kinematics.slerp_reference_masked` on torch tensors on the CPU, its
    torch equivalent (:mod:`ninb.ops.reference`) on their own device elsewhere."""
    from ..kinematics import slerp_reference_masked

    if bool((mask.sum(1) == 0).any()):
        raise KeyframeError("key_mask: every sample needs at least one keyframe")
    if local_rot.device.type != "cpu":
        from ..ops.reference import slerp_reference_masked as reference_on_device

        return reference_on_device(local_rot, root_pos, mask.to(local_rot.device))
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
    world = _world(out["root_mats"], out["rel_pos"], out["root_pos"]) if w["world"] or kb.partial is not None else None
    if world is not None and w["world"]:
        want = tg["world_pos"] if "world_pos" in tg else _world(tg["root_mats"], tg["rel_pos"], tg["root_pos"])
        # eps inside the root keeps the gradient finite where a joint sits exactly on its target
        per = per + w["world"] * ((world - want).pow(2).sum(-1) + 1e-12).sqrt().mean(-1)
    if kb.partial is not None and world is not None:
        per = torch.where(kb.partial.full, per, _partial_loss(world, out["root_pos"], kb.partial, w))
    return (per * valid).sum(1) / n


def _partial_loss(world: torch.Tensor, root: torch.Tensor, pt: PartialTargets, w: Dict[str, float]) -> torch.Tensor:
    """(B, K) loss of partial keys (see the module docstring): the mean L2 world-space error over
    the constrained joints and the root (its constrained axes counted as one point), times
    ``w_pos + w_world``, plus ``w_ori`` times the heading error."""
    dt = world.dtype
    d = ((world - pt.positions.to(dt)).pow(2).sum(-1) + 1e-12).sqrt()  # (B, K, J)
    axes = pt.root_axes.to(dt)
    d_root = (((root - pt.root.to(dt)) * axes).pow(2).sum(-1) + 1e-12).sqrt()  # (B, K)
    has_root = pt.root_axes.any(-1).to(dt)
    count = pt.joints.to(dt).sum(-1) + has_root
    l_pos = ((d * pt.joints.to(dt)).sum(-1) + d_root * has_root) / count.clamp_min(1.0)
    left, right = pt.hips
    across = world[:, :, left] - world[:, :, right]
    fwd = torch.stack([-across[..., 2], across[..., 0]], -1)
    fwd = fwd / (fwd.pow(2).sum(-1, keepdim=True) + 1e-12).sqrt()
    want = torch.stack([torch.sin(pt.facing), torch.cos(pt.facing)], -1).to(dt)
    l_face = ((fwd - want).pow(2).sum(-1) + 1e-12).sqrt() * pt.facing_on.to(dt)
    return (w["pos"] + w["world"]) * l_pos + w["ori"] * l_face


def token_features(feats: torch.Tensor, mask: torch.Tensor, keep: Optional[torch.Tensor], with_masks: bool) -> torch.Tensor:
    """What the DiT's keyframe tokens read: the z-scored features (B, T, F), and for a DiT that
    reads channel masks (``key_feat_dim == 2F``, :func:`reads_channel_masks`) the channel mask
    beside them (``keep``, or every channel of the ``mask`` frames), so that a zero feature and an
    unconstrained one differ."""
    if not with_masks:
        return feats
    k = mask[..., None].expand_as(feats) if keep is None else keep
    return torch.cat([feats, k.to(feats.dtype)], dim=-1)


def reads_channel_masks(dit, n_joints: int) -> bool:
    """Whether ``dit`` takes channel-masked keyframe tokens (trained with partial keys, v2)."""
    return dit is not None and int(dit.config.key_feat_dim) == 2 * key_feature_dim(n_joints)


def batch_from_features(raw_feats: torch.Tensor, mask: torch.Tensor, vae) -> KeyframeBatch:
    """A KeyframeBatch from precomputed unnormalised key features (training path:
    no SLERP reference, poses not kept)."""
    mask = mask.to(torch.bool)
    counts = mask.sum(1)
    k = max(1, int(counts.max()))
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)[:, :k]
    valid = torch.arange(k, device=mask.device)[None, :] < counts[:, None]
    frames = torch.where(valid, order, torch.zeros_like(order))
    feats = key_features_from_raw(vae, raw_feats) * mask[..., None]
    empty = torch.empty(0)
    return KeyframeBatch(mask, empty, empty, raw_feats, feats, frames, valid)
