"""Keyframe refinement: a named post-process after any method's sampling.

``refine_steps`` damped Polyak steps (:func:`~ninb.guidance.steps.polyak_step`, scale
``geo_scale``, RMS cap ``max_step_rms``) down the keyframe loss of the decoded output, on the
z-scored latent the method returned. It is not part of any method of the paper (IMG's
Algorithm 1 has no such step), so the evaluation reports every method with and without it at
the same count: a method must not win on keyframe error by having more fitting steps.

Methods that return poses (``slerp``) are encoded first (the VAE's posterior mean), so the
refinement applies to every method.

``final_inner_steps`` (the shipped model.json's 40) is the IMG methods' older name for the same
thing: it stands for ``final_inner_steps - inner_steps`` refinement steps after an IMG method
(the last sampling step's own ``inner_steps`` plus these give the ``final_inner_steps`` fitting
steps it always meant); ``refine_steps`` > 0 takes precedence over it.
"""

from __future__ import annotations

import torch

from .conditioning import KeyframeBatch
from .config import GuidanceConfig
from .steps import geo_grad, polyak_step

__all__ = ["refine_count", "refine_latent"]

_IMG = ("img", "img-geo", "img-slerp")


def refine_count(method: str, gcfg: GuidanceConfig) -> int:
    """Refinement steps that ``method`` gets under ``gcfg`` (see the module docstring)."""
    if gcfg.refine_steps > 0:
        return int(gcfg.refine_steps)
    if method in _IMG and gcfg.final_inner_steps is not None:
        return max(0, int(gcfg.final_inner_steps) - int(gcfg.inner_steps))
    return 0


def refine_latent(vae, zn: torch.Tensor, kb: KeyframeBatch, gcfg: GuidanceConfig, steps: int) -> torch.Tensor:
    """``steps`` keyframe-fitting steps on z-scored latents (B, D); returns new latents (detached)."""
    targets = kb.targets(vae.skeleton.n_joints)
    z = zn.detach()
    for _ in range(steps):
        grad, loss = geo_grad(vae, z, kb, targets, gcfg.loss_weights)
        z = (z - polyak_step(grad, loss, gcfg.geo_scale, gcfg.max_step_rms)).detach()
    return z
