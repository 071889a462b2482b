"""Every in-betweening method behind one function, :func:`run_method`.

Diffusion methods sample the z-scored latent with the DDIM sampler of
:mod:`ninb.diffusion` and CFG (``uncond + s (cond - uncond)``), and differ only in the
sampler hooks they pass:

- ``none``: CFG only (no hooks).
- ``img``, ``img-geo``, ``img-slerp``: a ẑ0 hook (:mod:`ninb.guidance.img`).
- ``dps``: a z_prev hook whose gradient runs through the denoiser (:mod:`ninb.guidance.dps`).

Gradient steps are damped Polyak steps ``λ_i · L / |∇L|² · ∇L``
(:func:`~ninb.guidance.steps.polyak_step`): the step that would zero the loss under its
linearisation, times ``λ_i``, capped in RMS per latent dimension by ``max_step_rms``. This
keeps one setting valid across models and loss units instead of a raw learning rate per
model. After any method, ``refine_steps`` keyframe-fitting steps may follow
(:mod:`ninb.guidance.refine`, a named post-process, off by default). The baselines (``slerp``, ``latent-opt``, ``dno``) are in
:mod:`ninb.guidance.baselines`. Names map to implementations in
:mod:`ninb.guidance.registry`, the one list of methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Tuple

import torch

from ..diffusion import DDIMSampler, Generators, NoiseSchedule
from .conditioning import KeyframeBatch
from .config import DEFAULT_CFG, GuidanceConfig
from .refine import refine_count, refine_latent
from .registry import METHODS, check_method, get_method
from .steps import make_denoiser, polyak_step

__all__ = ["METHODS", "GuidanceConfig", "MethodRun", "run_method", "polyak_step", "make_denoiser"]


@dataclass
class MethodRun:
    """What a method implementation receives (one in-betweening batch)."""

    vae: Any  # ninb.models.vae.MotionVAE (typed loosely: guidance sees only its interface)
    dit: Any  # ninb.models.dit.DiT
    schedule: NoiseSchedule
    kb: KeyframeBatch
    steps: int
    cfg_scale: float
    generator: Generators
    gcfg: GuidanceConfig
    progress: bool
    method: str
    #: ``kind -> model`` loader of the motion-space baselines (:mod:`ninb.guidance.frames`), or None
    frame_models: Any = None


def _sample(run: MethodRun, hooks_for) -> torch.Tensor:
    sampler = DDIMSampler(run.schedule, run.steps, eta=run.gcfg.eta)
    denoise = make_denoiser(run.dit, run.kb.feats, run.kb.mask, run.cfg_scale, run.gcfg, keep=run.kb.feat_keep)
    return sampler.sample(denoise, (run.kb.batch, run.vae.latent_dim), generator=run.generator,
                          device=run.kb.feats.device, hooks=hooks_for(sampler), progress=run.progress)


def run_cfg(run: MethodRun) -> torch.Tensor:
    with torch.no_grad():
        return _sample(run, lambda sampler: None)


def run_img(run: MethodRun) -> torch.Tensor:
    from .img import IMGHooks

    with torch.no_grad():
        return _sample(run, lambda sampler: IMGHooks(run.method, run.vae, run.kb, sampler, run.gcfg))


def run_dps(run: MethodRun) -> torch.Tensor:
    from .dps import DPSHooks

    return _sample(run, lambda sampler: DPSHooks(run.vae, run.kb, run.gcfg))


def _default_generator(device: torch.device) -> torch.Generator:
    return torch.Generator(device=device if device.type == "cuda" else "cpu").manual_seed(0)


def run_method(method: str, vae, dit, schedule: NoiseSchedule, kb: KeyframeBatch, steps: int = 100,
               cfg_scale: float = DEFAULT_CFG, generator: Generators = None,
               gcfg: Optional[GuidanceConfig] = None, progress: bool = False,
               frame_models: Any = None) -> Tuple[torch.Tensor, torch.Tensor]:
    """Run ``method`` on a keyframe batch -> (local rotations (B, T, J, 4), root positions (B, T, 3))
    on the canonical window (T = the batch's length).

    ``generator`` is one ``torch.Generator`` or a list of one per batch row (row k's noise
    then comes from generator k alone); None means a generator seeded with 0 (on the batch's
    device when that is a CUDA GPU). Everything runs on the device of ``kb``, the VAE and the DiT.
    """
    impl = get_method(check_method(method))
    run = MethodRun(vae, dit, schedule, kb, steps, cfg_scale,
                    generator if generator is not None else _default_generator(kb.feats.device),
                    gcfg or GuidanceConfig(), progress, method, frame_models)
    out = impl(run)
    n_refine = refine_count(method, run.gcfg)
    if isinstance(out, tuple):
        if n_refine == 0:
            return out
        with torch.no_grad():
            out = vae.normalize_latent(vae.encode_arrays(out[0].float(), out[1].float()))
    if n_refine:
        out = refine_latent(vae, out, kb, run.gcfg, n_refine)
    with torch.no_grad():
        q, r = vae.decode_arrays(vae.denormalize_latent(out),
                                 torch.arange(kb.length, dtype=torch.float32, device=out.device))
    return q, r
