"""DPS (diffusion posterior sampling) as the sampler's z_prev hook.

After each update but the last, ``z_{t-1} -= ζ ∇_{z_t} L_geo(D(ẑ0(z_t)))``: the gradient runs
through the denoiser (the hook asks the sampler for its graph), as a damped Polyak step of
scale ``dps_scale``. Being a hook, DPS shares the sampling loop, its noise and its seeds.
"""

from __future__ import annotations

import torch

from ..diffusion import SamplerHooks, StepContext
from .conditioning import KeyframeBatch, keyframe_loss
from .config import GuidanceConfig
from .steps import polyak_step

__all__ = ["DPSHooks"]


class DPSHooks(SamplerHooks):
    """Moves each next latent down the keyframe loss of the current prediction."""

    denoiser_grad = True

    def __init__(self, vae, kb: KeyframeBatch, gcfg: GuidanceConfig) -> None:
        self.vae, self.kb, self.g = vae, kb, gcfg
        self.targets = kb.targets(vae.skeleton.n_joints)

    def z_prev(self, ctx: StepContext, z_t: torch.Tensor, z0: torch.Tensor, z_prev: torch.Tensor) -> torch.Tensor:
        if ctx.last:
            return z_prev
        with torch.enable_grad():
            loss = keyframe_loss(self.vae, self.vae.denormalize_latent(z0), self.kb, self.g.loss_weights, self.targets)
            (grad,) = torch.autograd.grad(loss.sum(), z_t)
        return z_prev - polyak_step(grad, loss.detach(), self.g.dps_scale, self.g.max_step_rms)
