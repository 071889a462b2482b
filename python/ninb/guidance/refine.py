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

**Partial keys** get at least :data:`PARTIAL_REFINE_STEPS` steps of that implicit IMG refinement
(not of an explicit ``refine_steps``, which is used as given): v1's DiT was trained on
full-body keys only and does not pull the sample onto joint-position or root constraints, so
the fitting falls to guidance, and 35 steps leave a heavy tail of windows several centimetres
off (on 8 test windows: constrained-joint error 3.7 cm with 35 steps, 1.5
cm with 200; EVAL.md, "Constraints", has the shipped model's figures). The steps decode only the
key frames, so they cost little. Their
step, like IMG's, is ``PARTIAL_GEO_FACTOR`` times larger for partial keys.
"""

from __future__ import annotations

import torch

from .. import cancellation
from .conditioning import PARTIAL_GEO_FACTOR, KeyframeBatch
from .config import GuidanceConfig
from .steps import geo_grad, polyak_step

__all__ = ["refine_count", "refine_latent", "PARTIAL_REFINE_STEPS"]

#: the least implicit (``final_inner_steps``) refinement of the IMG methods for partial keys
PARTIAL_REFINE_STEPS = 200

_IMG = ("img", "img-geo", "img-slerp")


def refine_count(method: str, gcfg: GuidanceConfig) -> int:
    """Refinement steps that ``method`` gets under ``gcfg`` (see the module docstring)."""
    if gcfg.refine_steps > 0:
        return int(gcfg.refine_steps)
    if method in _IMG and gcfg.final_inner_steps is not None:
        return max(0, int(gcfg.final_inner_steps) - int(gcfg.inner_steps))
    return 0


def refine_latent(vae, zn: torch.Tensor, kb: KeyframeBatch, gcfg: GuidanceConfig, steps: int) -> torch.Tensor:
    """``steps`` keyframe-fitting steps on z-scored latents (B, D); returns new latents (detached).

    With partial keys the step is :data:`~ninb.guidance.conditioning.PARTIAL_GEO_FACTOR` times
    larger and, with no explicit ``gcfg.refine_steps`` (the count then comes from the IMG
    methods' ``final_inner_steps``), there are at least :data:`PARTIAL_REFINE_STEPS` steps."""
    scale = gcfg.geo_scale
    if kb.partial is not None:
        scale *= PARTIAL_GEO_FACTOR
        if gcfg.refine_steps == 0 and steps > 0:
            steps = max(steps, PARTIAL_REFINE_STEPS)
    targets = kb.targets(vae.skeleton.n_joints)
    z = zn.detach()
    for _ in range(steps):
        cancellation.check()
        grad, loss = geo_grad(vae, z, kb, targets, gcfg.loss_weights)
        z = (z - polyak_step(grad, loss, scale, gcfg.max_step_rms)).detach()
    return z
