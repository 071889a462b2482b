"""The motion-space baselines as methods: ``condmdi`` and ``tst`` (:mod:`ninb.models.frames`).

Both work on the same canonical window as every other method (the keys placed at their first
key by the pipeline) and return poses directly, so any post-process (refinement, ``exact``,
``cleanup``) applies to them as to the others.

* ``condmdi``: DDIM over the z-scored frames (``steps``, ``eta``) with the model's own noise
  schedule; at every step but the last the prediction's key frames are **imputed** with the keys
  (so the next, noisier-by-one frames carry them), and after each of those updates a
  **reconstruction-guidance** step moves the next frames down the squared error of the raw
  prediction at the keys (its gradient through the denoiser, a damped Polyak step of scale
  ``recon_scale``, as DPS does in latent space). The output is the last step's prediction itself,
  as CondMDI samples: its key frames are the model's, near the keys but not written over them
  (``exact=True`` writes them, as for every method).
* ``tst``: the two-stage transformer on the SLERP/linear interpolation through the keys
  (:attr:`KeyframeBatch.local_rot`/``root_pos``: the keys at their frames, the reference elsewhere); its
  stage-2 output, with the keys re-imposed. Deterministic: ``seed`` changes nothing.

Both take full-body keys only (a :class:`~ninb.errors.KeyframeError` otherwise).
"""

from __future__ import annotations

from typing import Tuple

import torch

from ..diffusion import DDIMSampler, SamplerHooks, StepContext
from ..errors import KeyframeError
from ..models.frames import frame_features, from_frame_features
from .steps import polyak_step

__all__ = ["run_condmdi", "run_tst", "ImputationHooks"]


class ImputationHooks(SamplerHooks):
    """Keyframe imputation on the prediction and reconstruction guidance on the next frames."""

    denoiser_grad = True

    def __init__(self, keys: torch.Tensor, mask: torch.Tensor, scale: float, max_rms: float) -> None:
        self.keys, self.m = keys, mask[..., None].to(keys.dtype)
        self.scale, self.max_rms = scale, max_rms

    def z0(self, ctx: StepContext, z_t: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        return z0 if ctx.last else torch.where(self.m > 0, self.keys, z0)

    def z_prev(self, ctx: StepContext, z_t: torch.Tensor, z0: torch.Tensor, z_prev: torch.Tensor) -> torch.Tensor:
        if ctx.last or self.scale == 0:
            return z_prev
        with torch.enable_grad():
            err = ((z0 - self.keys) ** 2 * self.m).sum((1, 2)) / self.m.sum((1, 2)).clamp_min(1.0)
            (grad,) = torch.autograd.grad(err.sum(), z_t)
        return z_prev - polyak_step(grad, err.detach(), self.scale, self.max_rms)


def _inputs(run, kind: str):
    kb = run.kb
    if kb.partial is not None:
        raise KeyframeError(f"method {kind}: full-body keyframes only (this model was trained on them); "
                            "use an img method for partial keys")
    if run.frame_models is None:
        raise KeyframeError(f"method {kind}: this pipeline has no frame models")
    model = run.frame_models(kind)
    dev = kb.local_rot.device
    model = model.to(dev)
    x = model.normalize(frame_features(kb.local_rot, kb.root_pos).to(dev, torch.float32))
    return model, x, kb.mask


def _poses(model, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    return from_frame_features(model.denormalize(x), model.config.n_joints)


def run_tst(run) -> Tuple[torch.Tensor, torch.Tensor]:
    model, x, mask = _inputs(run, "tst")
    with torch.no_grad():
        _, out = model(x, x, mask)
        out = torch.where(mask[..., None], x, out)
    return _poses(model, out)


def run_condmdi(run) -> Tuple[torch.Tensor, torch.Tensor]:
    model, keys, mask = _inputs(run, "condmdi")
    sampler = DDIMSampler(model.schedule, run.steps, eta=run.gcfg.eta)
    hooks = ImputationHooks(keys, mask, run.gcfg.recon_scale, run.gcfg.max_step_rms)

    def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return model(x_t, t, keys, mask)

    with torch.no_grad():
        out = sampler.sample(denoise, tuple(keys.shape), generator=run.generator, device=keys.device, hooks=hooks,
                             progress=run.progress)
    return _poses(model, out)
