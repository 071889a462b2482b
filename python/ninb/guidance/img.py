"""IMG (the paper's Algorithm 1) and its ablations as a ẑ0 hook of the sampler.

- ``img-geo``: the geometric term only: ``ẑ0' = ẑ0 - λ ∇_{ẑ0} L_geo(D(ẑ0))``.
- ``img-slerp``: the geometric term plus, instead of the manifold term, a reference term in
  motion space: a per-frame blend (weights ``w``) of the current decoded motion towards the
  SLERP reference, ``- γ_s ∇_{ẑ0} ||D(ẑ0) - ref||`` (no re-encoding).
- ``img``: the geometric term plus the manifold term ``γ ∇ ||ẑ0 - ẑ_inp||²`` with
  ``ẑ_inp = E(w·SLERP(y) + (1 - w)·D(ẑ0))`` (detached), w the native Gaussian
  keyframe weights, SLERP(y) the native reference motion. With partial keys the blend is
  :meth:`~ninb.guidance.conditioning.KeyframeBatch.blend` (SLERP through the full-body keys,
  the root shifted onto the root constraints), the geometric term is their masked loss and its
  step is :data:`~ninb.guidance.conditioning.PARTIAL_GEO_FACTOR` times larger.

The hook acts during the last ``guide_frac`` of the steps. ``λ = geo_scale``, applied as a
damped Polyak step (:func:`~ninb.guidance.steps.polyak_step`); ``inner_steps`` repeats the
geometric step. The three differ in one term only and take the same number of geometric steps
(so ablations compare like for like); a keyframe refinement after sampling is
:mod:`ninb.guidance.refine`, not part of the hook.
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from ..diffusion import DDIMSampler, SamplerHooks, StepContext
from ..ops.geometry import geodesic_angle, matrix_to_quat, nlerp_quats, quat_to_matrix
from .conditioning import PARTIAL_GEO_FACTOR, KeyframeBatch
from .config import GuidanceConfig
from .steps import decode_full, geo_grad, polyak_step

__all__ = ["IMGHooks", "IMG_METHODS"]

IMG_METHODS = ("img", "img-geo", "img-slerp")


class IMGHooks(SamplerHooks):
    """The ẑ0 hook of the IMG family (see the module docstring)."""

    def __init__(self, method: str, vae, kb: KeyframeBatch, sampler: DDIMSampler, gcfg: GuidanceConfig) -> None:
        self.method, self.vae, self.kb, self.sampler, self.g = method, vae, kb, sampler, gcfg
        self.targets = kb.targets(vae.skeleton.n_joints)
        n = len(sampler)
        self.first_guided = n - max(1, int(math.ceil(gcfg.guide_frac * n)))
        if method in ("img", "img-slerp"):
            self.ref_rot, self.ref_root = kb.slerp_reference()
            self.w = kb.weights(gcfg.window)
        self.last_loss: Optional[torch.Tensor] = None

    def _lambda(self) -> float:
        return self.g.geo_scale * (PARTIAL_GEO_FACTOR if self.kb.partial is not None else 1.0)

    def _blend(self, dec) -> tuple:
        if self.kb.partial is not None:  # partial keys: the root shifted onto its constraints too
            return self.kb.blend(matrix_to_quat(dec["local_mats"]), dec["root_pos"], self.g.window)
        q = nlerp_quats(matrix_to_quat(dec["local_mats"]), self.ref_rot, self.w)
        root = (1 - self.w[..., None]) * dec["root_pos"] + self.w[..., None] * self.ref_root
        return q, root

    def _reference(self, zn: torch.Tensor):
        with torch.no_grad():
            return self._blend(decode_full(self.vae, zn, self.kb.length))

    def z0(self, ctx: StepContext, z_t: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        if ctx.step_index < self.first_guided:
            return z0
        vae, g = self.vae, self.g
        lam = self._lambda()
        slerp_step = None
        if self.method == "img-slerp":
            q_ref, root_ref = self._reference(z0)
            ref_mats = quat_to_matrix(q_ref)
            with torch.enable_grad():
                x = z0.detach().requires_grad_(True)
                dec = decode_full(vae, x, self.kb.length)
                loss = (geodesic_angle(dec["local_mats"], ref_mats).mean((-1, -2))
                        + (dec["root_pos"] - root_ref).abs().mean((-1, -2)))
                (grad,) = torch.autograd.grad(loss.sum(), x)
            slerp_step = polyak_step(grad, loss.detach(), g.slerp_scale, g.max_step_rms)
        if self.method == "img":
            q_ref, root_ref = self._reference(z0)
            with torch.no_grad():
                z_inp = vae.normalize_latent(vae.encode_mats(quat_to_matrix(q_ref), root_ref))
            man_grad = 2.0 * (z0 - z_inp)
        grad, loss = geo_grad(vae, z0, self.kb, self.targets, g.loss_weights)
        new = z0 - polyak_step(grad, loss, lam, g.max_step_rms)
        if self.method == "img":
            new = new - g.manifold_scale * man_grad
        elif slerp_step is not None:
            new = new - slerp_step
        for _ in range(max(0, g.inner_steps - 1)):
            grad, loss = geo_grad(vae, new, self.kb, self.targets, g.loss_weights)
            new = new - polyak_step(grad, loss, lam, g.max_step_rms)
        self.last_loss = loss
        return new.detach()
