"""Every in-betweening method behind one function, :func:`run_method`.

Diffusion methods sample the z-scored latent with the DDIM sampler of
:mod:`ninb.diffusion` and CFG (``uncond + s (cond - uncond)``):

- ``none``: CFG only.
- ``dps``: diffusion posterior sampling: after each DDIM step,
  ``z_{t-1} -= ζ ∇_{z_t} L_geo(D(ẑ0(z_t)))`` (the gradient runs through the denoiser).
- ``img-geo``: IMG with the geometric term only: ``ẑ0' = ẑ0 - λ ∇_{ẑ0} L_geo(D(ẑ0))``.
- ``img-slerp``: IMG whose reference is a per-frame SLERP between the current decoded
  motion and the keyframes (weights ``w``): ``ẑ0' = ẑ0 - γ_s ∇_{ẑ0} ||D(ẑ0) - ref||`` in
  motion space (no re-encoding).
- ``img``: the full IMG: geometric term plus the manifold term
  ``γ ∇ ||ẑ0 - ẑ_inp||²`` with ``ẑ_inp = E(w·SLERP(y) + (1 - w)·D(ẑ0))`` (detached by default),
  w the native Gaussian keyframe weights, SLERP(y) the native reference motion.

IMG variants act during the last ``guide_frac`` of the steps (default 30 %).
Gradient steps (IMG's geometric term, ``img-slerp``'s reference term, DPS) are damped
Polyak steps ``λ_i · L / |∇L|² · ∇L`` (:func:`polyak_step`): the step that would zero
the loss under its linearisation, times ``λ_i``; ``λ_i = geo_scale`` (``step_schedule=
"constant"``) or ``geo_scale / sqrt(ᾱ_prev)`` (``"mpgd"``), capped in RMS per latent
dimension by ``max_step_rms``. This keeps one setting valid across models and loss
units instead of a raw learning rate per model; ``inner_steps`` repeats the geometric
step (``final_inner_steps``, when set, at the last sampling step, whose ẑ0' is the output). The manifold term is the plain gradient step ``γ · 2(ẑ0 - ẑ_inp)``.

Baselines: ``slerp`` (the native reference motion itself), ``latent-opt`` (NeMF:
encode the SLERP reference, then Adam lr 0.1 on the latent for 600 iterations with
StepLR(200, 0.7) on the keyframe loss), ``dno`` (noise optimisation through a
10-step deterministic DDIM, Adam lr 5e-2 with warm-up and cosine decay, 300 steps,
per-sample unit-norm gradients).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable, Dict, Optional, Tuple

import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..diffusion import DDIMSampler, NoiseSchedule, ddim_differentiable
from ..errors import NinbValueError
from ..ops.geometry import geodesic_angle, matrix_to_quat, quat_to_matrix
from .conditioning import KeyframeBatch, keyframe_loss

__all__ = ["METHODS", "GuidanceConfig", "run_method", "polyak_step"]

METHODS = ("slerp", "latent-opt", "dno", "dps", "none", "img", "img-geo", "img-slerp")


@dataclass
class GuidanceConfig:
    """Guidance hyper-parameters (one set for all methods; each reads its own).

    Defaults were chosen on the validation split of the Bandai data with
    ``python -m ninb.eval.calibrate`` (Random K=5 and Start/End K=2, 32 windows, 100 steps): see EVAL.md.
    """

    eta: float = 0.0
    geo_scale: float = 0.5
    step_schedule: str = "constant"
    manifold_scale: float = 0.25
    slerp_scale: float = 0.9
    max_step_rms: float = 1.0
    window: int = 9
    guide_frac: float = 0.3
    inner_steps: int = 5
    final_inner_steps: Optional[int] = 40
    detach_inp: bool = True
    dps_scale: float = 0.25
    dno_steps: int = 300
    dno_lr: float = 5e-2
    dno_ode_steps: int = 10
    lo_steps: int = 600
    lo_lr: float = 0.1
    denoiser_precision: str = "auto"
    loss_weights: Dict[str, float] = field(
        default_factory=lambda: {"pos": 10.0, "trans": 1.0, "rot": 1.0, "ori": 1.0, "world": 30.0})

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GuidanceConfig":
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


def _bf16_native() -> bool:
    try:
        return bool(torch.cpu._is_avx512_bf16_supported())
    except AttributeError:  # older torch
        return False


def make_denoiser(dit, feats: torch.Tensor, mask: torch.Tensor, cfg_scale: float,
                  gcfg: "GuidanceConfig", device: str = "cpu") -> Callable:
    """``denoise(z_t, t) -> ẑ0`` (float32 in and out) for a keyframe condition, with CFG.

    The denoiser runs in bfloat16 when asked (``denoiser_precision="bf16"``) or, with
    ``"auto"``, when the CPU has native BF16 dot products (AVX512-BF16): a cached bfloat16
    copy of the DiT, about 2.3x faster than float32 on such CPUs (autocast, which re-casts
    the weights at every call, gave 1.9x); ẑ0 moves by about 1 % relative. The VAE and every
    guidance gradient stay float32; gradients still flow to ``z_t`` (DPS, DNO).
    """
    p = gcfg.denoiser_precision
    if p not in ("auto", "bf16", "fp32"):
        raise NinbValueError(f"denoiser_precision: expected 'auto', 'bf16' or 'fp32', got {p!r}")
    if p == "fp32" or (p == "auto" and not (device == "cpu" and _bf16_native())):
        return dit.denoiser(feats, mask, cfg_scale)
    inner = dit.cast_copy(torch.bfloat16).denoiser(feats.to(torch.bfloat16), mask, cfg_scale)

    def run(z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return inner(z_t.to(torch.bfloat16), t).float()

    return run


def _nlerp_quats(q0: torch.Tensor, q1: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Per-frame blend (1 - w) q0 + w q1 on the same hemisphere, renormalised; w (B, T)."""
    sign = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    w = w[..., None, None]
    return F.normalize((1 - w) * q0 + w * sign * q1, dim=-1)


def _decode_full(vae, zn: torch.Tensor, t: int) -> Dict[str, torch.Tensor]:
    return vae.decode(vae.denormalize_latent(zn), torch.arange(t, dtype=torch.float32))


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


def _geo_grad(vae, zn: torch.Tensor, kb: KeyframeBatch, targets, weights) -> Tuple[torch.Tensor, torch.Tensor]:
    with torch.enable_grad():
        x = zn.detach().requires_grad_(True)
        loss = keyframe_loss(vae, vae.denormalize_latent(x), kb, weights, targets)
        (g,) = torch.autograd.grad(loss.sum(), x)
    return g, loss.detach()


class _IMGHook:
    """The per-step z0 hook of the IMG family (see the module docstring)."""

    def __init__(self, method: str, vae, kb: KeyframeBatch, sampler: DDIMSampler, gcfg: GuidanceConfig) -> None:
        self.method, self.vae, self.kb, self.sampler, self.g = method, vae, kb, sampler, gcfg
        self.targets = kb.targets(vae.skeleton.n_joints)
        n = len(sampler)
        self.first_guided = n - max(1, int(math.ceil(gcfg.guide_frac * n)))
        if method in ("img", "img-slerp"):
            self.ref_rot, self.ref_root = kb.slerp_reference()
            self.w = kb.weights(gcfg.window)
        self.last_loss: Optional[torch.Tensor] = None

    def _lambda(self, t_prev: int) -> float:
        if self.g.step_schedule == "mpgd":
            return self.g.geo_scale / math.sqrt(self.sampler.schedule.alpha_bar(t_prev))
        return self.g.geo_scale

    def _reference(self, zn: torch.Tensor):
        with torch.no_grad():
            dec = _decode_full(self.vae, zn, self.kb.length)
            q = matrix_to_quat(dec["local_mats"])
            q = _nlerp_quats(q, self.ref_rot, self.w)
            root = (1 - self.w[..., None]) * dec["root_pos"] + self.w[..., None] * self.ref_root
        return q, root

    def __call__(self, i: int, t: int, t_prev: int, z_t: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        if i < self.first_guided:
            return z0
        vae, g = self.vae, self.g
        lam = self._lambda(t_prev)
        if self.method == "img-slerp":
            q_ref, root_ref = self._reference(z0)
            ref_mats = quat_to_matrix(q_ref)
            with torch.enable_grad():
                x = z0.detach().requires_grad_(True)
                dec = _decode_full(vae, x, self.kb.length)
                loss = (geodesic_angle(dec["local_mats"], ref_mats).mean((-1, -2))
                        + (dec["root_pos"] - root_ref).abs().mean((-1, -2)))
                (grad,) = torch.autograd.grad(loss.sum(), x)
            return (z0 - polyak_step(grad, loss.detach(), g.slerp_scale, g.max_step_rms)).detach()
        new = z0
        if self.method == "img":
            q_ref, root_ref = self._reference(z0)
            with torch.set_grad_enabled(not g.detach_inp):
                z_inp = vae.normalize_latent(vae.encode_mats(quat_to_matrix(q_ref), root_ref))
            if g.detach_inp:
                man_grad = 2.0 * (z0 - z_inp)
            else:
                with torch.enable_grad():
                    x = z0.detach().requires_grad_(True)
                    q_r, r_r = self._reference_grad(x)
                    zi = vae.normalize_latent(vae.encode_mats(quat_to_matrix(q_r), r_r))
                    (man_grad,) = torch.autograd.grad(((x - zi) ** 2).sum(), x)
        geo_grad, loss = _geo_grad(vae, z0, self.kb, self.targets, g.loss_weights)
        new = z0 - polyak_step(geo_grad, loss, lam, g.max_step_rms)
        if self.method == "img":
            new = new - g.manifold_scale * man_grad
        last = i == len(self.sampler) - 1
        inner = g.final_inner_steps if (last and g.final_inner_steps is not None) else g.inner_steps
        for _ in range(max(0, inner - 1)):
            geo_grad, loss = _geo_grad(vae, new, self.kb, self.targets, g.loss_weights)
            new = new - polyak_step(geo_grad, loss, lam, g.max_step_rms)
        self.last_loss = loss
        return new.detach()

    def _reference_grad(self, zn: torch.Tensor):
        dec = _decode_full(self.vae, zn, self.kb.length)
        q = _nlerp_quats(matrix_to_quat(dec["local_mats"]), self.ref_rot, self.w)
        root = (1 - self.w[..., None]) * dec["root_pos"] + self.w[..., None] * self.ref_root
        return q, root


def _sample_dps(dit, vae, schedule, kb, steps, cfg_scale, gen, gcfg: GuidanceConfig, progress: bool) -> torch.Tensor:
    sampler = DDIMSampler(schedule, steps, eta=gcfg.eta)
    denoise = make_denoiser(dit, kb.feats, kb.mask, cfg_scale, gcfg)
    targets = kb.targets(vae.skeleton.n_joints)
    z = torch.randn((kb.batch, vae.latent_dim), generator=gen)
    for i in tqdm(range(len(sampler)), disable=not progress, desc="dps"):
        t = sampler.timesteps[i]
        tv = torch.full((kb.batch,), t, dtype=torch.long)
        with torch.enable_grad():
            x = z.detach().requires_grad_(True)
            z0 = denoise(x, tv)
            loss = keyframe_loss(vae, vae.denormalize_latent(z0), kb, gcfg.loss_weights, targets)
            (g,) = torch.autograd.grad(loss.sum(), x)
        noise = torch.randn(z.shape, generator=gen) if sampler.noise_std(i) > 0 else None
        z = sampler.update(i, z, z0.detach(), noise=noise)
        if i < len(sampler) - 1:
            z = z - polyak_step(g, loss.detach(), gcfg.dps_scale, gcfg.max_step_rms)
    return z.detach()


def _sample_dno(dit, vae, schedule, kb, cfg_scale, gen, gcfg: GuidanceConfig, progress: bool) -> torch.Tensor:
    denoise = make_denoiser(dit, kb.feats, kb.mask, cfg_scale, gcfg)
    targets = kb.targets(vae.skeleton.n_joints)
    z_T = torch.randn((kb.batch, vae.latent_dim), generator=gen).requires_grad_(True)
    opt = torch.optim.Adam([z_T], lr=gcfg.dno_lr)
    n = gcfg.dno_steps
    warm = max(1, n // 6)
    with torch.enable_grad():
        for it in tqdm(range(n), disable=not progress, desc="dno"):
            lr = gcfg.dno_lr * (it + 1) / warm if it < warm else gcfg.dno_lr * 0.5 * (1 + math.cos(math.pi * (it - warm) / max(1, n - warm)))
            for gp in opt.param_groups:
                gp["lr"] = lr
            z0 = ddim_differentiable(denoise, z_T, gcfg.dno_ode_steps, schedule)
            loss = keyframe_loss(vae, vae.denormalize_latent(z0), kb, gcfg.loss_weights, targets)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            with torch.no_grad():
                z_T.grad /= z_T.grad.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            opt.step()
        with torch.no_grad():
            return ddim_differentiable(denoise, z_T.detach(), gcfg.dno_ode_steps, schedule)


def _latent_opt(vae, kb, gcfg: GuidanceConfig, progress: bool) -> torch.Tensor:
    ref_rot, ref_root = kb.slerp_reference()
    targets = kb.targets(vae.skeleton.n_joints)
    with torch.no_grad():
        z0 = vae.normalize_latent(vae.encode_arrays(ref_rot.float(), ref_root.float()))
    x = z0.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=gcfg.lo_lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=200, gamma=0.7)
    with torch.enable_grad():
        for _ in tqdm(range(gcfg.lo_steps), disable=not progress, desc="latent-opt"):
            loss = keyframe_loss(vae, vae.denormalize_latent(x), kb, gcfg.loss_weights, targets)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            opt.step()
            sched.step()
    return x.detach()


def run_method(method: str, vae, dit, schedule: NoiseSchedule, kb: KeyframeBatch, steps: int = 100,
               cfg_scale: float = 1.2, generator: Optional[torch.Generator] = None,
               gcfg: Optional[GuidanceConfig] = None, progress: bool = False) -> Tuple[torch.Tensor, torch.Tensor]:
    """Run ``method`` on a keyframe batch -> (local rotations (B, T, J, 4), root positions (B, T, 3))
    on the canonical window (T = the batch's length)."""
    if method not in METHODS:
        raise NinbValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    gcfg = gcfg or GuidanceConfig()
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    if method == "slerp":
        r, p = kb.slerp_reference()
        return r.float(), p.float()
    if method == "latent-opt":
        zn = _latent_opt(vae, kb, gcfg, progress)
    elif method == "dno":
        zn = _sample_dno(dit, vae, schedule, kb, cfg_scale, gen, gcfg, progress)
    elif method == "dps":
        zn = _sample_dps(dit, vae, schedule, kb, steps, cfg_scale, gen, gcfg, progress)
    else:
        sampler = DDIMSampler(schedule, steps, eta=gcfg.eta)
        hook = None if method == "none" else _IMGHook(method, vae, kb, sampler, gcfg)
        denoise = make_denoiser(dit, kb.feats, kb.mask, cfg_scale, gcfg)
        with torch.no_grad():
            zn = sampler.sample(denoise, (kb.batch, vae.latent_dim), generator=gen, hook=hook, progress=progress)
    with torch.no_grad():
        q, r = vae.decode_arrays(vae.denormalize_latent(zn), torch.arange(kb.length, dtype=torch.float32))
    return q, r
