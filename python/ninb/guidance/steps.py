"""Pieces every guidance method shares: the CFG denoiser (and its precision), the damped
Polyak step, the keyframe-loss gradient and the decode of a whole window."""

from __future__ import annotations

from typing import Callable, Dict, Optional, Tuple

import torch

from .conditioning import KeyframeBatch, keyframe_loss
from .config import GuidanceConfig

__all__ = ["make_denoiser", "polyak_step", "geo_grad", "decode_full"]


def _bf16_native() -> bool:
    try:
        return bool(torch.cpu._is_avx512_bf16_supported())
    except AttributeError:  # older torch
        return False


def make_denoiser(dit, feats: torch.Tensor, mask: torch.Tensor, cfg_scale: float,
                  gcfg: GuidanceConfig, device: Optional[str] = None,
                  keep: Optional[torch.Tensor] = None) -> Callable:
    """``denoise(z_t, t) -> ẑ0`` (float32 in and out) for a keyframe condition, with CFG.

    ``t`` is the sampler's (B,) timestep vector, one value for the whole batch (the samplers
    build it with ``torch.full``): only ``t[0]`` is passed on, so the DiT embeds it once without
    checking on the host that the entries agree (a device sync per step on a GPU).
    ``device`` (default: ``feats``' device type) decides what ``"auto"`` precision means.
    A DiT that reads channel masks gets ``keep`` (:attr:`KeyframeBatch.feat_keep`) beside the
    features (:func:`~ninb.guidance.conditioning.token_features`).

    The denoiser runs in bfloat16 when asked (``denoiser_precision="bf16"``) or, with
    ``"auto"``, when the CPU has native BF16 dot products (AVX512-BF16): a cached bfloat16
    copy of the DiT (autocast would re-cast the weights at every call; BENCHMARKS.md has
    the speeds); ẑ0 moves by about 1 % relative. The VAE and every guidance gradient stay
    float32; gradients still flow to ``z_t`` (DPS, DNO).
    """
    from .conditioning import token_features

    feats = token_features(feats, mask, keep, int(dit.config.key_feat_dim) == 2 * feats.shape[-1])
    p = gcfg.denoiser_precision
    device = device or feats.device.type
    if p == "fp32" or (p == "auto" and not (device == "cpu" and _bf16_native())):
        net, cast = dit, None
    else:
        net, cast = dit.cast_copy(torch.bfloat16), torch.bfloat16
        feats = feats.to(torch.bfloat16)
    cond = net.prepare(feats, mask)

    def run(z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        t0 = t[0] if t.dim() == 1 else t
        if cast is None:
            return net.forward_prepared(z_t, t0, cond, cfg_scale)
        return net.forward_prepared(z_t.to(cast), t0, cond, cfg_scale).float()

    return run


def decode_full(vae, zn: torch.Tensor, t: int) -> Dict[str, torch.Tensor]:
    """Decode z-scored latents at frames 0..t-1."""
    return vae.decode(vae.denormalize_latent(zn), torch.arange(t, dtype=torch.float32, device=zn.device))


def polyak_step(grad: torch.Tensor, loss: torch.Tensor, scale: float, max_rms: float) -> torch.Tensor:
    """Per-sample damped Polyak step ``scale * L / |g|^2 * g`` (the step that zeroes the
    loss under its linearisation, times ``scale``), its RMS per latent dimension capped
    at ``max_rms``. Scale-free: it needs no tuning to the loss or latent units."""
    b = grad.shape[0]
    g = grad.reshape(b, -1)
    coef = scale * loss.reshape(b, 1) / (g.pow(2).sum(1, keepdim=True) + 1e-12)
    step = coef * g
    rms = step.pow(2).mean(1, keepdim=True).sqrt()
    step = step * torch.clamp(max_rms / (rms + 1e-12), max=1.0)
    return step.reshape(grad.shape)


def geo_grad(vae, zn: torch.Tensor, kb: KeyframeBatch, targets, weights) -> Tuple[torch.Tensor, torch.Tensor]:
    """(∇ of the per-sample keyframe loss w.r.t. z-scored latents, the loss)."""
    with torch.enable_grad():
        x = zn.detach().requires_grad_(True)
        loss = keyframe_loss(vae, vae.denormalize_latent(x), kb, weights, targets)
        (g,) = torch.autograd.grad(loss.sum(), x)
    return g, loss.detach()
