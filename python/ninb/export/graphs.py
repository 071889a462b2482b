"""The networks of one sampling run as export-ready modules with fixed shapes.

* :class:`DiTStep`: one classifier-free-guided denoiser call. Both branches run as one batch
  of two (conditional, then condition-dropped), over every frame of the window with a key
  padding mask instead of packing the keyframes to the front (the packed form's argsort and
  data-dependent ``K`` do not export): masked keys get zero attention weight, so the result is
  the packed one's up to rounding (:meth:`ninb.models.dit.DiT.keyframe_tokens`).
* :class:`Decoder`: the VAE's implicit decoder at every frame of the window, from a z-scored
  latent to parent-relative rotation matrices (joint 0 global) and root positions.

Both take and return float32 only, so that any ONNX runtime (onnxruntime, tract, Unity's)
runs them without type casts at the boundary.
"""

from __future__ import annotations

from typing import Tuple

import torch
from torch import nn

from ..guidance.conditioning import reads_channel_masks


class DiTStep(nn.Module):
    """``(z_t (1, D), t (1,), key_feats (1, W, F), key_mask (1, W), cfg (1,)) -> z0 (1, D)``.

    ``key_feats`` are the z-scored key features (zero at non-keyframes) and ``key_mask`` is 1 at
    keyframes, 0 elsewhere. ``cfg`` is the guidance scale: ``uncond + cfg (cond - uncond)``.
    A DiT that reads channel masks gets the mask beside the features, as in sampling.
    """

    def __init__(self, dit, n_joints: int, window: int) -> None:
        super().__init__()
        self.dit = dit
        self.window = int(window)
        self.with_masks = reads_channel_masks(dit, n_joints)

    def forward(self, z_t: torch.Tensor, t: torch.Tensor, key_feats: torch.Tensor, key_mask: torch.Tensor,
                cfg: torch.Tensor) -> torch.Tensor:
        dit = self.dit
        m = key_mask[..., None]
        feats = key_feats * m
        emb = dit.key_embed
        if self.with_masks:
            # the embedding of [feats, mask broadcast over the channels] as two terms: the mask
            # half of the weight summed over its columns, times the mask. The concatenated form
            # (Expand then Concat into the MatMul) is what tract's declutter pass evaluates wrongly
            # (z0 off by 5e-2 against onnxruntime and torch; the undecluttered plan agrees)
            f = feats.shape[-1]
            tok = (feats @ emb.weight[:, :f].t() + m * emb.weight[:, f:].sum(1) + emb.bias)
        else:
            tok = emb(feats)
        tok = tok + dit.frame_pe[: self.window].to(feats.dtype)[None]
        tok = torch.cat([tok, dit.null_token.to(tok.dtype).expand(1, 1, -1)], dim=1)
        context = tok.expand(2, -1, -1)
        ones = torch.ones_like(key_mask[:, :1])
        cond_valid = torch.cat([key_mask, ones], dim=1)
        drop_valid = torch.cat([torch.zeros_like(key_mask), ones], dim=1)
        valid = torch.cat([cond_valid, drop_valid], dim=0) > 0.5
        x = dit._embed_latent(z_t)
        x = torch.cat([x, x], dim=0)
        c = dit.t_embed(t)
        for blk in dit.blocks:
            x = blk(x, c, context, valid)
        out = dit._unembed(x, c)
        cond, uncond = out[:1], out[1:]
        return uncond + cfg[:, None] * (cond - uncond)


class Decoder(nn.Module):
    """``z (1, D) z-scored -> (local_mats (1, W, J, 3, 3), root_pos (1, W, 3))`` at frames 0..W-1."""

    def __init__(self, vae) -> None:
        super().__init__()
        self.vae = vae
        self.register_buffer("frames", torch.arange(vae.window, dtype=torch.float32), persistent=False)

    def forward(self, z: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        out = self.vae.decode(self.vae.denormalize_latent(z), self.frames)
        return out["local_mats"], out["root_pos"]
