"""The baselines: the SLERP reference itself, NeMF's latent optimisation, and DNO.

- ``slerp``: the native SLERP reference motion through the keyframes (full-body keys only).
- ``latent-opt`` (NeMF): encode the SLERP reference, then Adam (lr ``lo_lr``, StepLR(200,
  0.7)) on the latent for ``lo_steps`` iterations on the keyframe loss. With partial keys it
  starts from the decoded latent mean blended onto the keys (there is no full pose to SLERP).
- ``dno``: noise optimisation through a ``dno_ode_steps``-step deterministic DDIM (the
  sampler's own step, kept differentiable), Adam lr ``dno_lr`` with warm-up and cosine
  decay, ``dno_steps`` iterations, per-sample unit-norm gradients.
"""

from __future__ import annotations

import math

import torch
from tqdm import tqdm

from typing import Tuple

from .. import cancellation
from ..diffusion import ddim_differentiable, randn_rows
from ..errors import KeyframeError
from ..ops.geometry import matrix_to_quat
from .conditioning import keyframe_loss
from .methods import MethodRun
from .steps import decode_full, make_denoiser

__all__ = ["run_slerp", "run_latent_opt", "run_dno"]


def run_slerp(run: MethodRun):
    if run.kb.partial is not None:
        raise KeyframeError("method: 'slerp' interpolates full-body poses and cannot honour partial keys "
                            "(joint positions, root paths, facing); use a diffusion method or latent-opt")
    r, p = run.kb.slerp_reference()
    return r.float(), p.float()


def _partial_start(run: MethodRun) -> Tuple[torch.Tensor, torch.Tensor]:
    """latent-opt's starting motion for partial keys: the decoded latent mean (the prior's
    centre) blended onto the keys as IMG's reference is (SLERP through any full-body keys, the
    root shifted onto the root constraints)."""
    vae, kb = run.vae, run.kb
    dec = decode_full(vae, torch.zeros(kb.batch, vae.latent_dim, device=kb.feats.device), kb.length)
    return kb.blend(matrix_to_quat(dec["local_mats"]), dec["root_pos"], run.gcfg.window)


def run_latent_opt(run: MethodRun) -> torch.Tensor:
    vae, kb, g = run.vae, run.kb, run.gcfg
    targets = kb.targets(vae.skeleton.n_joints)
    with torch.no_grad():
        ref_rot, ref_root = kb.slerp_reference() if kb.partial is None else _partial_start(run)
        z0 = vae.normalize_latent(vae.encode_arrays(ref_rot.float(), ref_root.float()))
    x = z0.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=g.lo_lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=200, gamma=0.7)
    with torch.enable_grad():
        for _ in tqdm(range(g.lo_steps), disable=not run.progress, desc="latent-opt"):
            cancellation.check()
            loss = keyframe_loss(vae, vae.denormalize_latent(x), kb, g.loss_weights, targets)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            opt.step()
            sched.step()
    return x.detach()


def run_dno(run: MethodRun) -> torch.Tensor:
    vae, kb, g = run.vae, run.kb, run.gcfg
    denoise = make_denoiser(run.dit, kb.feats, kb.mask, run.cfg_scale, g, keep=kb.feat_keep)
    targets = kb.targets(vae.skeleton.n_joints)
    z_T = randn_rows((kb.batch, vae.latent_dim), run.generator, kb.feats.device).requires_grad_(True)
    opt = torch.optim.Adam([z_T], lr=g.dno_lr)
    n = g.dno_steps
    warm = max(1, n // 6)
    with torch.enable_grad():
        for it in tqdm(range(n), disable=not run.progress, desc="dno"):
            cancellation.check()
            if it < warm:
                lr = g.dno_lr * (it + 1) / warm
            else:
                lr = g.dno_lr * 0.5 * (1 + math.cos(math.pi * (it - warm) / max(1, n - warm)))
            for gp in opt.param_groups:
                gp["lr"] = lr
            z0 = ddim_differentiable(denoise, z_T, g.dno_ode_steps, run.schedule)
            loss = keyframe_loss(vae, vae.denormalize_latent(z0), kb, g.loss_weights, targets)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            grad = z_T.grad
            assert grad is not None  # the loss depends on z_T
            with torch.no_grad():
                grad /= grad.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            opt.step()
        with torch.no_grad():
            return ddim_differentiable(denoise, z_T.detach(), g.dno_ode_steps, run.schedule)
